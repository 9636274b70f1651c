"""Horizon prediction of eqs. 9-14 at hand-computed points, with stop and cap clipping."""

import numpy as np
import pytest

from sumo_cavoid.control.prediction import (
    ego_motion,
    horizon_times,
    leader_displacement,
    max_accel_within_reach,
    predicted_gap,
)

T = horizon_times(10.0, 0.1)


def test_horizon():
    assert T.size == 100 and T[0] == pytest.approx(0.1) and T[-1] == pytest.approx(10.0)


def test_plain_formula_while_moving():
    v, s = ego_motion(20.0, -1.0, T, 22.0)
    # t = 10: v = 20 - 10 = 10, s = 200 - 50 = 150
    assert v[-1] == pytest.approx(10.0) and s[-1] == pytest.approx(150.0)


def test_ego_that_would_reverse_stops():
    v, s = ego_motion(10.0, -2.0, T, 11.0)
    # stops at t = 5 s after 10^2 / (2*2) = 25 m; the plain formula at t = 10 would give
    # 100 - 100 = 0 m and v = -10 m/s
    assert v[-1] == 0.0
    assert s[-1] == pytest.approx(25.0)
    assert s[49] == pytest.approx(25.0)  # t = 5.0
    assert s[29] == pytest.approx(10 * 3 - 9)  # t = 3: 30 - 2*9/2 = 21
    assert np.all(np.diff(s) >= -1e-12)


def test_ego_speed_capped():
    v, s = ego_motion(20.0, 1.0, T, 22.0)
    # cap reached at t = 2 s after 40 + 2 = 42 m; at t = 10: 42 + 22*8 = 218
    assert v[-1] == pytest.approx(22.0)
    assert s[-1] == pytest.approx(218.0)


def test_leader_constant_speed_and_stopping_leader():
    assert leader_displacement(10.0, T)[-1] == pytest.approx(100.0)
    s2 = leader_displacement(10.0, T, -4.0)
    # stops at 2.5 s after 100 / 8 = 12.5 m and stays
    assert s2[24] == pytest.approx(12.5) and s2[-1] == pytest.approx(12.5)
    assert s2[9] == pytest.approx(10 - 2)  # t = 1: 10 - 4/2


def test_gap_with_stopping_leader():
    _, s1 = ego_motion(10.0, 0.0, T, 11.0)
    s2 = leader_displacement(10.0, T, -4.0)
    gap = predicted_gap(40.0, s1, s2)
    # t = 10: 40 - (100 - 12.5) = -47.5
    assert gap[-1] == pytest.approx(-47.5)


def test_max_accel_within_reach_is_the_feasibility_boundary():
    rng = np.random.default_rng(3)
    v1 = rng.uniform(0, 30, 200)
    vc = np.maximum(1.1 * rng.uniform(1, 30, 200), v1)
    reach = rng.uniform(-5, 200, (200, 1)) + rng.uniform(0, 30, (200, 1)) * T
    a = max_accel_within_reach(v1, vc, T, reach)
    fin = np.isfinite(a)
    _, s = ego_motion(v1[fin, None], a[fin, None], T, vc[fin, None])
    assert np.all(s <= reach[fin] + 1e-7)  # at the boundary every point is within reach
    _, s = ego_motion(v1[fin, None], a[fin, None] + 1e-6, T, vc[fin, None])
    assert np.all(np.any(s > reach[fin], axis=1))  # just above, one point is not
    # +inf: even the fastest motion (at v_c from the start) stays within reach at every t_i;
    # -inf: some reach is negative (the ego is already too close, whatever it does)
    up, down = a == np.inf, a == -np.inf
    assert up.sum() > 20 and down.sum() > 0  # the draw covers both ends
    assert np.all(vc[up, None] * T <= reach[up] + 1e-9)
    assert np.all(np.any(reach[down] < 0, axis=1))
    assert np.all(np.any(reach[~up & ~down] < vc[~up & ~down, None] * T, axis=1))


def test_max_accel_within_reach_never_nan():
    """A speed whose square underflows, at a reach of exactly 0: stopping at once is -inf."""
    t = np.array([1.0, 2.0])
    a = max_accel_within_reach([1e-308, 0.0], [1e-308, 1.0], t, [[0.0, 1.0], [0.5, 1.0]])
    assert a[0] == -np.inf
    assert a[1] == pytest.approx(0.5)  # from rest: 0.5 m in 1 s allows a = 1, 1 m in 2 s a = 0.5
