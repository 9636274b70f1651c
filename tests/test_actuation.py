"""Tests of the actuation: calibration tables, PID compensation, pedal switching, actuators."""

import dataclasses
from importlib import resources

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sumo_cavoid.common import config
from sumo_cavoid.control.actuation import (
    ACTUATION_PREFIXES,
    AccelerationPID,
    ActuationParams,
    LagActuator,
    Pedal,
    make_actuator,
    switch_pedals,
)
from sumo_cavoid.control.calibration import CalibrationTable, build_calibration, load_calibration
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.vehicle import (
    G_MPS2,
    NOMINAL,
    coast_accel,
    max_engine_force_n,
    resistance_force_n,
    steady_accel,
)
from sumo_cavoid.study.metrics import pedal_switches, rms_tracking_error

DT_S = 0.1  # the SUMO step the loop runs at
TABLES = load_calibration()
FOLLOW = int(Mode.FOLLOW)


def run_plant(a_des, params=None, speed_mps=25.0, mu=0.9, mode=FOLLOW):
    """Drive one plant-actuated car through the demand series; return the per-step arrays."""
    actuator = make_actuator("plant", params or ActuationParams(), 1, DT_S, speed_mps)
    steps = [actuator.step([a], [mode], mu) for a in a_des]
    return {
        field.name: np.array([getattr(s, field.name)[0] for s in steps])
        for field in dataclasses.fields(steps[0])
    }


# ---------------------------------------------------------------------------------------------
# Calibration tables


def test_shipped_tables_equal_what_the_script_generates_now():
    folder = resources.files("sumo_cavoid") / "data" / "calibration"
    generated = build_calibration().csv_files()
    assert sorted(generated) == ["brake_mpa.csv", "throttle_pct.csv"]
    for name, text in generated.items():
        assert (folder / name).read_text(encoding="utf-8") == text, (
            f"{name} is stale: run scripts/make_calibration.py"
        )


def test_csv_header_names_axes_and_units():
    text = TABLES.throttle.to_csv()
    assert "throttle_pct [%]" in text and "accel_mps2 [m/s^2]" in text and "speed_mps [m/s]" in text
    again = CalibrationTable.from_csv("throttle_pct", text)
    np.testing.assert_array_equal(again.values, TABLES.throttle.values)
    np.testing.assert_array_equal(again.speed_mps, TABLES.throttle.speed_mps)


def test_lookup_is_exact_on_the_grid_and_clipped_outside():
    table = TABLES.brake
    a, v = np.meshgrid(table.accel_mps2, table.speed_mps, indexing="ij")
    np.testing.assert_allclose(table.lookup(a, v), table.values, atol=1e-12)
    assert table.lookup(-50.0, 80.0) == pytest.approx(table.values[0, -1])


def test_round_trip_table_pedal_gives_the_commanded_acceleration_at_steady_state():
    """Tolerances: 1e-3 m/s^2 inside a pedal's range (CSV rounding to 1e-4 % / 1e-4 MPa, and the
    bilinear error of the quadratic drag between 1 m/s speed points); 0.03 m/s^2 within 0.1 m/s^2
    of the coasting kink (the rows are 0.1 apart: the kink is rounded by at most a quarter of
    that); 0.15 m/s^2 at the top of the throttle's range, where full throttle's limit runs
    diagonally through the cells (the PID covers the rest there)."""
    rng = np.random.default_rng(1)
    speed = rng.uniform(0.0, 50.0, 100_000)
    accel = rng.uniform(-9.5, 6.5, 100_000)
    coast = coast_accel(speed, NOMINAL)
    resist = resistance_force_n(speed, NOMINAL)
    top = (max_engine_force_n(speed, NOMINAL) - resist) / NOMINAL.mass_kg
    bottom = (-NOMINAL.brake_gain_npmpa * NOMINAL.brake_max_mpa - resist) / NOMINAL.mass_kg

    throttle = TABLES.throttle.lookup(accel, speed)
    brake = TABLES.brake.lookup(accel, speed)
    err_throttle = np.abs(steady_accel(speed, throttle, 0.0, NOMINAL) - accel)
    err_brake = np.abs(steady_accel(speed, 0.0, brake, NOMINAL) - accel)
    on_throttle = (accel > coast) & (accel < top)
    on_brake = (accel < coast) & (accel > bottom)
    near_coast = np.abs(accel - coast) < 0.1
    interior = on_throttle & ~near_coast & (accel < top - 0.5)
    assert err_throttle[interior].max() < 1e-3
    assert err_brake[on_brake & ~near_coast].max() < 1e-3
    assert err_throttle[on_throttle & near_coast].max() < 0.03
    assert err_brake[on_brake & near_coast].max() < 0.03
    assert err_throttle[on_throttle].max() < 0.15
    # Outside its range each pedal is at its end stop (but for the kink's smear across the speed
    # cells: the coasting line is curved, the interpolation between two speeds is straight).
    assert np.all(throttle[accel < coast - 0.1] < 0.01)
    assert np.all(brake[accel > coast + 0.1] < 0.001)
    assert np.all((throttle >= 0.0) & (throttle <= 100.0))
    assert np.all((brake >= 0.0) & (brake <= NOMINAL.brake_max_mpa))


# ---------------------------------------------------------------------------------------------
# PID


def test_pid_anti_windup_freezes_the_integral_while_blocked():
    pid = AccelerationPID(4.0, 2.0, 0.0, 5.0, 2)
    error = np.array([1.0, 1.0])
    for _ in range(1000):
        out = pid.step(error, 0.01, blocked_up=np.array([True, False]))
    assert pid.integral_mps2[0] == 0.0
    assert out[1] == 5.0  # clipped at the output limit
    # Conditional integration stops the integral once the output is at its limit.
    assert pid.integral_mps2[1] <= 5.0 - 4.0 + 2.0 * 0.01
    pid.reset(np.array([False, True]))
    assert pid.integral_mps2[1] == 0.0 and pid.integral_mps2[0] == 0.0


def test_pid_is_proportional_plus_integral():
    pid = AccelerationPID(4.0, 2.0, 0.0, 5.0, 1)
    outputs = [pid.step(np.array([0.1]), 0.01)[0] for _ in range(100)]
    assert outputs[0] == pytest.approx(4.0 * 0.1 + 2.0 * 0.1 * 0.01)
    assert outputs[-1] == pytest.approx(4.0 * 0.1 + 2.0 * 0.1 * 1.0)


def braking_and_accelerating_profile():
    """Ramps of 1.5 m/s^3 (a comfortable jerk) between holds at -3, 0, +1.5, 0, -1.5 and 0."""
    t = np.arange(0.0, 40.0, DT_S)
    knots_t = [0, 2, 4, 7, 9, 13, 15, 20, 22, 26, 28, 32, 34, 40]
    knots_a = [0, 0, -3, -3, 0, 0, 1.5, 1.5, 0, 0, -1.5, -1.5, 0, 0]
    return np.interp(t, knots_t, knots_a)


def test_pid_cuts_the_tracking_error_of_the_tables_alone_by_more_than_three():
    a_des = braking_and_accelerating_profile()
    with_pid = run_plant(a_des)
    tables_only = run_plant(a_des, ActuationParams(pid_kp=0.0, pid_ki=0.0))
    assert with_pid["speed_mps"].min() > 5.0  # the demand stays reachable: the car never stops
    rms_pid = rms_tracking_error(a_des, with_pid["accel_mps2"])
    rms_open = rms_tracking_error(a_des, tables_only["accel_mps2"])
    # Measured: 0.038 m/s^2 with the PID, 0.186 m/s^2 without (ratio 4.9). Without the PID the
    # heavier, draggier car misses every hold by ~9 %; what is left with it is the dead time
    # and lags at the ramps' corners and at the throttle/brake hand-overs.
    assert rms_open > 3.0 * rms_pid


def test_pid_integral_resets_when_the_mode_changes():
    actuator = make_actuator("plant", ActuationParams(), 2, DT_S, 25.0)
    for _ in range(50):  # the heavier car needs extra braking: the integral carries it
        actuator.step([-3.0, -3.0], [FOLLOW, FOLLOW], 0.9)
    before = actuator.pid.integral_mps2.copy()
    assert np.all(before < -0.1)
    actuator.step([-3.0, -3.0], [FOLLOW, Mode.CRUISE], 0.9)
    assert actuator.pid.integral_mps2[0] == pytest.approx(before[0], abs=0.01)
    assert abs(actuator.pid.integral_mps2[1]) < 0.05  # one step's worth since the reset


def test_pid_does_not_wind_up_while_the_car_stands_still():
    a_des = np.r_[np.full(100, -2.0), np.full(50, 1.0)]
    out = run_plant(a_des, speed_mps=5.0)
    assert out["speed_mps"][99] == 0.0
    # Within a second of the demand turning positive the car is moving off at ~1 m/s^2.
    assert out["accel_mps2"][110] > 0.5


# ---------------------------------------------------------------------------------------------
# Switching logic (Fig. 11)


def test_risk_gives_full_brake_and_minimum_throttle():
    cmd = switch_pedals(
        [1.0, -1.0], [1.0, -1.0], [20.0, 20.0], [Mode.RISK, Mode.RISK], [0, 1], TABLES, 0.3
    )
    np.testing.assert_array_equal(cmd.pedal, [Pedal.BRAKE, Pedal.BRAKE])
    np.testing.assert_array_equal(cmd.brake_mpa, [NOMINAL.brake_max_mpa] * 2)
    np.testing.assert_array_equal(cmd.throttle_pct, [0.0, 0.0])


def test_hysteresis_band_holds_the_previous_pedal():
    speed = np.full(2, 20.0)
    coast = coast_accel(speed, NOMINAL)
    inside = coast - 0.15  # inside the 0.3 band below the coasting acceleration
    cmd = switch_pedals(inside, inside, speed, [FOLLOW] * 2, [0, 1], TABLES, 0.3)
    np.testing.assert_array_equal(cmd.pedal, [Pedal.THROTTLE, Pedal.BRAKE])
    np.testing.assert_array_equal(cmd.throttle_pct, [0.0, 0.0])  # the throttle side coasts
    assert cmd.brake_mpa[1] > 0.0


@settings(max_examples=200, deadline=None)
@given(
    demand=st.lists(st.floats(-9.0, 6.0), min_size=1, max_size=60),
    offset=st.lists(st.floats(-3.0, 3.0), min_size=60, max_size=60),
    speed=st.floats(0.0, 55.0),
    hysteresis=st.floats(0.0, 1.0),
    risk=st.lists(st.booleans(), min_size=60, max_size=60),
)
def test_switching_never_commands_both_pedals(demand, offset, speed, hysteresis, risk):
    pedal = np.array([Pedal.THROTTLE])
    coast = coast_accel(speed, NOMINAL)
    for k, a in enumerate(demand):
        mode = [Mode.RISK if risk[k] else Mode.FOLLOW]
        cmd = switch_pedals([a], [a + offset[k]], [speed], mode, pedal, TABLES, hysteresis)
        assert not (cmd.throttle_pct[0] > 0 and cmd.brake_mpa[0] > 0)
        if risk[k] or a < coast - hysteresis:
            assert cmd.pedal[0] == Pedal.BRAKE
        elif a > coast:
            assert cmd.pedal[0] == Pedal.THROTTLE
        else:  # inside the band: the previous pedal holds
            assert cmd.pedal[0] == pedal[0]
        pedal = cmd.pedal


@settings(max_examples=15, deadline=None)
@given(
    demand=st.lists(st.floats(-8.0, 3.0), min_size=5, max_size=40),
    speed=st.floats(0.0, 40.0),
)
def test_plant_actuator_never_commands_both_pedals(demand, speed):
    out = run_plant(np.repeat(demand, 3), speed_mps=speed)
    assert not np.any((out["throttle_pct"] > 0) & (out["brake_mpa"] > 0))
    assert np.all(out["speed_mps"] >= 0.0)
    assert np.all(np.isfinite(out["accel_mps2"]))


def test_follow_like_demand_switches_pedals_at_most_twice():
    """Decelerate at 4 m/s^2 for 4 s, ease to 0 over 3 s, hold, with noise of +-0.1 m/s^2.

    Bound 2: the demand (a_des + PID integral) crosses the coasting line once going down (to the
    brake) and once coming up (back to the throttle). After that it stays within 0.1 m/s^2 (the
    noise) plus the integral's model-error share (a few 0.01 m/s^2, positive: the car is
    heavier and draggier) of 0, while returning to the brake needs it 0.3 m/s^2 (the hysteresis)
    below the coasting acceleration (-0.13 m/s^2 at the final ~8 m/s): it cannot cross.
    """
    t = np.arange(0.0, 30.0, DT_S)
    rng = np.random.default_rng(3)
    for _ in range(5):
        a_des = np.interp(t, [0, 4, 7, 30], [-4, -4, 0, 0]) + rng.uniform(-0.1, 0.1, t.size)
        out = run_plant(a_des, speed_mps=30.0)
        assert pedal_switches(out["throttle_pct"], out["brake_mpa"]) <= 2
        assert out["speed_mps"][-1] > 5.0


# ---------------------------------------------------------------------------------------------
# The three actuators


def test_plant_risk_brakes_fully_within_mu_g():
    actuator = make_actuator("plant", ActuationParams(), 2, DT_S, 100 / 3.6)
    for _ in range(100):
        step = actuator.step([0.0, 0.0], [Mode.RISK] * 2, [0.9, 0.3])
        assert np.all(step.brake_mpa == NOMINAL.brake_max_mpa)
        assert np.all(step.throttle_pct == 0.0)
        assert np.all(step.accel_mps2 >= -np.array([0.9, 0.3]) * G_MPS2 - 1e-9)
    assert step.speed_mps[0] == 0.0


def test_lag_reaches_63_percent_in_one_time_constant():
    params = ActuationParams(lag_time_constant_s=0.5)
    actuator = make_actuator("lag", params, 1, DT_S, 20.0)
    assert isinstance(actuator, LagActuator)
    for _ in range(5):  # 0.5 s
        step = actuator.step([2.0], [FOLLOW], 0.9)
    assert step.accel_mps2[0] == pytest.approx(2.0 * (1.0 - np.exp(-1.0)))
    assert np.isnan(step.throttle_pct[0]) and np.isnan(step.brake_mpa[0])


def test_lag_is_bounded_by_mu_g_and_stops_without_reversing():
    actuator = make_actuator("lag", ActuationParams(), 1, DT_S, 3.0)
    steps = [actuator.step([-20.0], [FOLLOW], 0.3) for _ in range(40)]
    accels = np.array([s.accel_mps2[0] for s in steps])
    assert accels.min() >= -0.3 * G_MPS2 - 1e-12
    assert steps[-1].speed_mps[0] == 0.0 and steps[-1].accel_mps2[0] == 0.0


def test_ideal_delivers_the_command_clipped_at_mu_g():
    actuator = make_actuator("ideal", ActuationParams(), 3, DT_S, [20.0, 20.0, 0.5])
    step = actuator.step([-2.0, -15.0, -8.0], [FOLLOW] * 3, 0.9)
    np.testing.assert_allclose(step.accel_mps2, [-2.0, -0.9 * G_MPS2, -5.0])  # 0.5 m/s -> 0
    np.testing.assert_allclose(step.speed_mps, [19.8, 20.0 - 0.9 * G_MPS2 * DT_S, 0.0])
    step = actuator.step([1.0, 1.0, -1.0], [FOLLOW, Mode.RISK, FOLLOW], 0.5)
    np.testing.assert_allclose(step.accel_mps2, [1.0, -0.5 * G_MPS2, 0.0])
    assert step.speed_mps[2] == 0.0


def test_vehicles_are_independent():
    a_des = braking_and_accelerating_profile()[:100]
    together = make_actuator("plant", ActuationParams(), 2, DT_S, [25.0, 15.0])
    alone = make_actuator("plant", ActuationParams(), 1, DT_S, 15.0)
    for a in a_des:
        both = together.step([a, -a], [FOLLOW] * 2, [0.9, 0.5])
        one = alone.step([-a], [FOLLOW], 0.5)
    np.testing.assert_allclose(both.speed_mps[1], one.speed_mps[0])


def test_unknown_actuator_kind_is_rejected():
    with pytest.raises(ValueError, match="unknown actuation"):
        make_actuator("carsim", ActuationParams(), 1, DT_S, 0.0)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# Parameters and metrics


def test_params_build_from_the_controller_table_and_check_ranges():
    params = config.build(ActuationParams, {"pid_kp": 3, "hysteresis_mps2": 0.2}, "controller")
    assert params.pid_kp == 3.0 and params.pid_ki == 2.0
    with pytest.raises(config.ConfigError, match=r"controller\.pid_kpp.*pid_kp"):
        config.build(ActuationParams, {"pid_kpp": 3}, "controller")
    with pytest.raises(config.ConfigError, match=r"controller\.lag_time_constant_s"):
        config.build(ActuationParams, {"lag_time_constant_s": 0.0}, "controller")
    with pytest.raises(config.ConfigError, match=r"controller\.plant_mass_factor"):
        config.build(ActuationParams, {"plant_mass_factor": 5.0}, "controller")


def test_param_names_carry_the_actuation_prefixes():
    for field in dataclasses.fields(ActuationParams):
        assert field.name.startswith(ACTUATION_PREFIXES), field.name


def test_pedal_switches_counts_changes_between_throttle_and_brake():
    throttle = [5, 0, 0, 0, 0, 3, 0, np.nan]
    brake = [0, 0, 1, 0, 2, 0, 0, np.nan]  # coasting between brake applications is no switch
    assert pedal_switches(throttle, brake) == 2
    assert pedal_switches([np.nan] * 3, [np.nan] * 3) == 0


def test_rms_tracking_error_ignores_missing_steps():
    assert rms_tracking_error([1.0, 2.0, np.nan], [0.0, 2.0, 1.0]) == pytest.approx(np.sqrt(0.5))
    assert np.isnan(rms_tracking_error([], []))
