"""The compiled plan() against the same decisions written with NumPy from its parts.

plan() runs sanitising, limits, cruise, follow and RISK compiled, one call per step; the
reference is planner._plan_numpy, composed of the NumPy functions each tested on their own
(sanitise_readings, cruise_accel, follow_plan and the solver they call). They must agree to 1e-9
on states that reach every branch: sensor faults, contact, standstill, speeds above v_max, a
latched RISK, both comfort profiles, both leader models and both centres of S_j.
"""

from dataclasses import replace

import numpy as np
import pytest

from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.control.planner import _plan_numpy, plan

BASE = PlannerParams()
VARIANTS = [
    BASE,
    replace(BASE, comfort="none", leader_model="constant_speed", v_max_factor=1.1),
    replace(BASE, sigmoid_centre="s_min", gap_recovery_s=0.0, standstill_hold=False),
]


def states(rng, n):
    """Random readings, with a share of every fault and edge plan() documents."""
    v1 = rng.uniform(0.0, 35.0, n)
    v1[rng.random(n) < 0.1] = 0.0
    v_des = rng.uniform(5.0, 35.0, n)
    gap = rng.uniform(-2.0, 150.0, n)
    v2 = np.maximum(v1 + rng.normal(0.0, 5.0, n), 0.0)
    v2[rng.random(n) < 0.1] = 0.0
    mu = rng.uniform(0.1, 1.0, n)
    a2 = rng.normal(0.0, 3.0, n)
    prev = rng.normal(0.0, 2.0, n)
    latched = rng.random(n) < 0.2
    faults = (
        (v1, (np.nan, np.inf)), (v_des, (np.nan,)), (gap, (np.nan, np.inf, -np.inf, 0.0)),
        (v2, (np.nan, -1.0)), (mu, (np.nan, 5.0)), (a2, (np.nan, 1e3)), (prev, (np.nan, np.inf)),
    )  # fmt: skip
    for values, bad in faults:
        where = rng.random(n) < 0.05
        values[where] = rng.choice(bad, where.sum())
    return v1, v_des, gap, v2, mu, a2, prev, latched


@pytest.mark.parametrize("params", VARIANTS)
def test_compiled_plan_equals_the_numpy_reference(params):
    rng = np.random.default_rng(11)
    v1, v_des, gap, v2, mu, a2, prev, latched = states(rng, 3000)
    kw = dict(leader_accel_mps2=a2, prev_accel_mps2=prev, dt_s=0.1, risk_latched=latched)
    got = plan(v1, v_des, gap, v2, mu, params, **kw)
    want = _plan_numpy(v1, v_des, gap, v2, mu, params, **kw)
    np.testing.assert_allclose(got.accel_mps2, want.accel_mps2, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(got.cost, want.cost, rtol=1e-9, atol=0.0)
    np.testing.assert_allclose(got.d_des_m, want.d_des_m, rtol=0.0, atol=1e-9)
    np.testing.assert_array_equal(got.mode, want.mode)
    np.testing.assert_array_equal(got.constraint_active, want.constraint_active)
    assert got.mode.dtype == want.mode.dtype
    assert set(np.unique(got.mode)) == {m.value for m in Mode}  # every mode was reached


def test_compiled_plan_broadcasts_as_the_reference():
    """Scalars and shapes broadcast as before; the defaults of the optional inputs hold."""
    got = plan(20.0, [25.0, 20.0], 40.0, 18.0, 0.9, BASE)
    want = _plan_numpy(20.0, [25.0, 20.0], 40.0, 18.0, 0.9, BASE)
    assert got.accel_mps2.shape == (2,)
    np.testing.assert_allclose(got.accel_mps2, want.accel_mps2, rtol=0.0, atol=1e-9)
    assert plan([], [], [], [], [], BASE).accel_mps2.shape == (0,)
