"""The compiled plant actuator against the same physics written with the NumPy building blocks.

``PlantActuator.step`` runs its substep loop compiled (one call per SUMO step). The reference here
runs the loop the module docstring describes with the NumPy pieces each tested on their own
(``AccelerationPID``, ``switch_pedals``, ``LongitudinalModel.substep``), on the same state; the
two must agree to 1e-9 through mode changes, RISK, standstill, grade, a derivative term and dead
times of zero substeps.
"""

import dataclasses

import numpy as np
import pytest

from sumo_cavoid.control.actuation import ActuationParams, PlantActuator, switch_pedals
from sumo_cavoid.control.interface import reindex_state
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.vehicle import G_MPS2

RISK = int(Mode.RISK)
MODES = [int(m) for m in Mode]


def reference_step(act: PlantActuator, a_des, mode, mu):
    """One SUMO step of ``act`` with NumPy: PID, switching and tables, then the model."""
    a_des, mode, mu = (np.asarray(x) for x in (a_des, mode, mu))
    limit, risk = mu * G_MPS2, mode == RISK
    act.pid.reset(mode != act.previous_mode)
    act.previous_mode = mode.copy()
    start = act.model.speed_mps.copy()
    for _ in range(act.substeps):
        error = a_des - act.measured_accel_mps2
        comp = act.pid.step(error, act.model.substep_s, act._blocked_up, act._blocked_down)
        accel_cmd = np.minimum(np.maximum(a_des + comp, -limit), limit)
        cmd = switch_pedals(a_des + act.pid.integral_mps2, accel_cmd, act.model.speed_mps, mode,
                            act.pedal, act.tables, act.params.hysteresis_mps2)  # fmt: skip
        act.pedal = cmd.pedal
        act.measured_accel_mps2 = act.model.substep(cmd.throttle_pct, cmd.brake_mpa, mu)
        act.pid.reset(risk)
        act._blocked_up = (accel_cmd >= limit) | (cmd.throttle_pct >= 100.0)
        act._blocked_down = (
            (accel_cmd <= -limit)
            | (cmd.brake_mpa >= act.tables.vehicle.brake_max_mpa)
            | (act.model.speed_mps <= 0)
        )
    speed = act.model.speed_mps
    return (speed - start) / act.dt_s, speed.copy(), cmd.throttle_pct, cmd.brake_mpa


def demands(rng, n, steps):
    """Steps of a_des (braking to a stop, accelerating, noise) and modes changing now and then."""
    mode = np.full(n, int(Mode.FOLLOW))
    for k in range(steps):
        if k % 23 == 0:
            mode = rng.choice(MODES, n)
        base = -6.0 if (k // 40) % 2 else 1.5  # long brakings bring the slow cars to a stop
        yield base + rng.normal(0.0, 2.0, n), mode


@pytest.mark.parametrize(
    "params",
    [
        ActuationParams(),
        ActuationParams(pid_kd=0.05, plant_grade_pct=6.0, plant_mass_factor=1.4),
        # 0.1 s substeps: the 0.03 s brake dead time rounds to no substep at all
        ActuationParams(plant_substep_s=0.1, hysteresis_mps2=0.0, plant_grade_pct=-4.0),
    ],
)
def test_compiled_plant_equals_the_numpy_formulas(params):
    rng = np.random.default_rng(7)
    n = 40
    speed0 = np.concatenate([rng.uniform(0.0, 3.0, n // 2), rng.uniform(10.0, 40.0, n // 2)])
    compiled = PlantActuator(params, n, 0.1, speed0)
    reference = PlantActuator(params, n, 0.1, speed0)
    mu = rng.uniform(0.3, 1.0, n)
    seen_risk = seen_stop = False
    for a_des, mode in demands(rng, n, 300):
        got = compiled.step(a_des, mode, mu)
        want = reference_step(reference, a_des, mode, mu)
        for g, w in zip((got.accel_mps2, got.speed_mps, got.throttle_pct, got.brake_mpa), want,
                        strict=True):  # fmt: skip
            np.testing.assert_allclose(g, w, rtol=0.0, atol=1e-9)
        np.testing.assert_array_equal(compiled.pedal, reference.pedal)
        seen_risk |= bool((mode == RISK).any())
        seen_stop |= bool((got.speed_mps == 0.0).any())
    assert seen_risk and seen_stop  # the branches the kernel has were all taken


def test_compiled_plant_keeps_each_vehicles_state_through_a_reindex():
    """Vehicles leave and join (a study): the kept ones go on as if nothing happened."""
    params = ActuationParams()
    rng = np.random.default_rng(3)
    whole = PlantActuator(params, 4, 0.1, [20.0, 25.0, 30.0, 15.0])
    part = PlantActuator(params, 4, 0.1, [20.0, 25.0, 30.0, 15.0])
    mode = np.full(4, int(Mode.FOLLOW))
    for _ in range(10):
        a = rng.normal(0.0, 1.5, 4)
        whole.step(a, mode, 0.8)
        part.step(a, mode, 0.8)
    rows = np.array([2, 0], dtype=np.intp)  # vehicles 1 and 3 leave, 2 comes first
    reindex_state(part, rows, PlantActuator(params, 0, 0.1, []))
    for _ in range(10):
        a = rng.normal(0.0, 1.5, 4)
        full = whole.step(a, mode, 0.8)
        kept = part.step(a[rows], mode[rows], 0.8)
        np.testing.assert_array_equal(kept.speed_mps, full.speed_mps[rows])


def test_one_flat_constant_array_reads_what_the_parts_hold():
    """The kernel's constants are the PID's, the tables' car's and the simulated car's."""
    params = dataclasses.replace(ActuationParams(), pid_kp=3.0, plant_mass_factor=1.2)
    act = PlantActuator(params, 1, 0.1, [10.0])
    k = act._constants
    assert k[0] == act.substeps == 10 and k[2] == 3.0
    assert k[11] == act.tables.vehicle.mass_kg and k[22] == act.model.params.mass_kg
    assert k[22] == pytest.approx(1.2 * k[11])
