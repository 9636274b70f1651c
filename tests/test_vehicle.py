"""Tests of the longitudinal plant: stopping physics, the adhesion bound, no rolling backwards."""

import math

import numpy as np
import pytest

from sumo_cavoid.control.vehicle import (
    DEFAULT_PLANT,
    G_MPS2,
    NOMINAL,
    LongitudinalModel,
    VehicleParams,
    coast_accel,
    max_engine_force_n,
    steady_accel,
)

SUBSTEP_S = 0.01


def full_brake_stop(params: VehicleParams, speed_mps: float, mu: float):
    """Full pressure from ``speed_mps`` with the pedals released before: (distance, accels)."""
    model = LongitudinalModel(params, [speed_mps], substep_s=SUBSTEP_S)
    distance_m, accels = 0.0, []
    while model.speed_mps[0] > 0.0:
        before = model.speed_mps[0]
        accels.append(model.step(0.0, params.brake_max_mpa, mu, SUBSTEP_S)[0])
        distance_m += 0.5 * (before + model.speed_mps[0]) * SUBSTEP_S
        if len(accels) > 10_000:
            pytest.fail("the car did not stop within 100 s")
    return distance_m, np.array(accels)


def stopping_bound_m(params: VehicleParams, speed_mps: float, mu: float) -> float:
    """Stopping distance with full pressure applied at t = 0, by hand (drag and rolling ignored).

    Nothing happens during the dead time; then the pressure rises as p_max (1 - exp(-t/tau)), so
    the deceleration is A (1 - exp(-t/tau)) with A = K_b p_max / m until it reaches the adhesion
    limit mu g at t_s = -tau ln(1 - mu g / A); after that it is mu g to standstill. Ignoring the
    road loads makes this an upper bound (they only help to stop).
    """
    tau = params.brake_time_constant_s
    dead = round(params.brake_dead_time_s / SUBSTEP_S) * SUBSTEP_S
    accel_full = params.brake_gain_npmpa * params.brake_max_mpa / params.mass_kg
    limit = mu * G_MPS2
    t_s = -tau * math.log(1.0 - limit / accel_full)
    lag_term = 1.0 - math.exp(-t_s / tau)
    speed_lost = accel_full * (t_s - tau * lag_term)
    rise_m = speed_mps * t_s - accel_full * (t_s**2 / 2 - tau * t_s + tau**2 * lag_term)
    return speed_mps * dead + rise_m + (speed_mps - speed_lost) ** 2 / (2 * limit)


def test_full_brake_from_100_kmh_stops_within_the_physical_bound():
    speed = 100 / 3.6
    distance, _ = full_brake_stop(DEFAULT_PLANT, speed, mu=0.9)
    bound = stopping_bound_m(DEFAULT_PLANT, speed, mu=0.9)
    # The bound is 46.6 m (measured 46.3 m) against 43.7 m for an instantaneous 0.9 g.
    assert distance <= bound
    assert distance >= 0.95 * bound
    assert bound > speed**2 / (2 * 0.9 * G_MPS2)


def test_low_adhesion_never_decelerates_beyond_mu_g():
    _, accels = full_brake_stop(DEFAULT_PLANT, 100 / 3.6, mu=0.3)
    assert accels.min() >= -0.3 * G_MPS2 - 1e-9
    assert accels.min() == pytest.approx(-0.3 * G_MPS2)


def test_stopped_car_with_brakes_does_not_roll_backwards_even_uphill():
    uphill = VehicleParams(grade_pct=10.0)
    model = LongitudinalModel(uphill, [0.0, 0.5], substep_s=SUBSTEP_S)
    for _ in range(200):
        accel = model.step(0.0, [5.0, 0.0], 0.9, 0.1)
        assert np.all(model.speed_mps >= 0.0)
    assert np.all(model.speed_mps == 0.0)
    assert np.all(accel == 0.0)


def test_step_advances_whole_substeps_only():
    model = LongitudinalModel(NOMINAL, [10.0], substep_s=0.01)
    model.step(0.0, 0.0, 0.9, 0.1)  # ten substeps
    with pytest.raises(ValueError, match="substeps"):
        model.step(0.0, 0.0, 0.9, 0.015)


def test_coasting_matches_the_road_loads():
    speed = np.array([0.0, 10.0, 30.0])
    drag = 0.5 * 1.225 * 0.30 * 2.2 * speed**2
    expected = -(drag + 0.012 * 1500 * G_MPS2) / 1500
    np.testing.assert_allclose(coast_accel(speed, NOMINAL), expected)
    np.testing.assert_allclose(steady_accel(speed, 0.0, 0.0, NOMINAL), expected)


def test_engine_envelope_is_torque_then_power_limited():
    force = max_engine_force_n([0.0, 5.0, 40.0], NOMINAL)
    assert force[0] == force[1] == pytest.approx(250 * 13.0 * 0.9 / 0.31)
    assert force[2] == pytest.approx(110e3 * 0.9 / 40.0)


def test_dead_time_delays_the_first_response():
    model = LongitudinalModel(NOMINAL, [20.0], substep_s=0.01)
    coast = coast_accel(model.speed_mps, NOMINAL)[0]
    first = [model.step(0.0, 10.0, 0.9, 0.01)[0] for _ in range(3)]
    # 30 ms of brake dead time: three substeps of coasting before any pressure arrives.
    np.testing.assert_allclose(first, coast, rtol=1e-2)
    assert model.step(0.0, 10.0, 0.9, 0.01)[0] < coast - 0.5


def test_throttle_dead_time_then_first_order_lag_by_hand():
    """Full throttle from a settled 0 %: 50 ms (5 substeps) of nothing, then 1 - (1 - alpha)^k.

    alpha = 1 - exp(-0.01 / 0.30) per 10 ms substep, so after the dead time and k substeps the
    throttle the engine sees is 100 (1 - exp(-0.01 k / 0.30)) %.
    """
    model = LongitudinalModel(NOMINAL, [10.0], substep_s=0.01)
    seen = []
    for _ in range(20):
        model.substep(np.array([100.0]), np.array([0.0]), np.array([0.9]))
        seen.append(model.throttle_lag_pct[0])
    assert seen[:5] == [0.0] * 5  # the dead time: nothing yet
    k = np.arange(1, 16)
    np.testing.assert_allclose(seen[5:], 100.0 * (1.0 - np.exp(-0.01 * k / 0.30)), rtol=1e-12)


def test_substep_is_step_over_one_substep():
    a, b = (LongitudinalModel(NOMINAL, [15.0, 0.0], substep_s=0.01) for _ in range(2))
    for throttle, brake in ((40.0, 0.0), (0.0, 3.0), (100.0, 0.0)):
        ra = a.step([throttle] * 2, [brake] * 2, 0.8, 0.01)
        rb = b.substep(np.full(2, throttle), np.full(2, brake), np.full(2, 0.8))
        np.testing.assert_array_equal(ra, rb)
        np.testing.assert_array_equal(a.speed_mps, b.speed_mps)


def test_coasting_up_a_10_percent_grade_by_hand():
    """At 20 m/s, no pedals, 10 % uphill (theta = atan 0.1):

    drag = 0.5 * 1.225 * 0.30 * 2.2 * 20^2 = 161.70 N; rolling = 0.012 * 1500 * 9.81 * cos(theta)
    = 175.70 N; grade = 1500 * 9.81 * sin(theta) = 1464.2 N; a = -(sum) / 1500 = -1.2011 m/s^2.
    """
    hill = VehicleParams(grade_pct=10.0)
    theta = math.atan(0.1)
    by_hand = (
        -(
            0.5 * 1.225 * 0.30 * 2.2 * 20.0**2
            + 0.012 * 1500 * 9.81 * math.cos(theta)
            + 1500 * 9.81 * math.sin(theta)
        )
        / 1500
    )
    assert by_hand == pytest.approx(-1.2011, abs=1e-4)
    assert coast_accel(np.array([20.0]), hill)[0] == pytest.approx(by_hand, rel=1e-12)
    assert steady_accel(np.array([20.0]), 0.0, 0.0, hill, 0.9)[0] == pytest.approx(by_hand)
