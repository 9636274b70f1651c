"""Tests of the emulated radar, the yaw-rate sensor and the curvature estimate."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sumo_cavoid.common import config
from sumo_cavoid.control.sensors import (
    SensorParams,
    YawRateSensor,
    _binned_pairs,
    _gated_pairs,
    curvature,
    nearest_body_point,
    radar,
)

IDEAL = SensorParams()


def scan(ego, objs, params=IDEAL, seed=0, exclude=None):
    """Radar of egos ``(x, y, heading, speed)`` against objects ``(x, y, heading, speed, L, W)``."""
    ego = np.atleast_2d(np.asarray(ego, dtype=float))
    objs = np.atleast_2d(np.asarray(objs, dtype=float))
    return radar(
        ego[:, :2],
        ego[:, 2],
        ego[:, 3],
        objs[:, :2],
        objs[:, 2],
        objs[:, 3],
        objs[:, 4],
        objs[:, 5],
        params,
        np.random.default_rng(seed),
        exclude=exclude,
    )


# --- parameters ---------------------------------------------------------------------------------


def test_params_build_from_a_table_and_reject_bad_values():
    p = config.build(SensorParams, {"radar_range_m": 150, "dropout": 0.1}, "sensors")
    assert p.radar_range_m == 150.0 and p.dropout == 0.1 and p.target_hold_s == 0.5
    assert SensorParams.from_table(None) == SensorParams()
    for table, field in [
        ({"dropout": 1.5}, "sensors.dropout"),
        ({"range_noise_m": -1.0}, "sensors.range_noise_m"),
        ({"radar_range_m": 0.0}, "sensors.radar_range_m"),
        ({"radar_fov_deg": 400.0}, "sensors.radar_fov_deg"),
        ({"radar_rnage_m": 100.0}, "sensors.radar_rnage_m"),
    ]:
        with pytest.raises(config.ConfigError) as err:
            config.build(SensorParams, table, "sensors")
        assert err.value.field == field


# --- radar geometry -----------------------------------------------------------------------------


def test_range_to_a_vehicle_straight_ahead_is_bumper_to_bumper():
    # Leader's front bumper at 25 m, length 5 m: its rear bumper is at 20 m.
    d = scan([0, 0, 0, 20], [25, 0, 0, 20, 5, 2])
    assert d.valid[0, 0]
    assert d.range_m[0, 0] == pytest.approx(20.0)
    assert d.bearing_rad[0, 0] == pytest.approx(0.0)


def test_range_to_an_offset_vehicle_is_to_its_nearest_rear_corner():
    # Centre line 3 m to the left, width 2 m: the nearest point is the rear-right corner (20, 2).
    d = scan([0, 0, 0, 20], [25, 3, 0, 20, 5, 2])
    assert d.range_m[0, 0] == pytest.approx(math.hypot(20, 2))
    assert d.bearing_rad[0, 0] == pytest.approx(math.atan2(2, 20))  # left positive
    d = scan([0, 0, 0, 20], [25, -3, 0, 20, 5, 2])
    assert d.bearing_rad[0, 0] == pytest.approx(-math.atan2(2, 20))


def test_range_to_a_crossing_vehicle_is_to_its_side():
    # Heading north, front bumper at (20, 3): the body covers x in [19, 21], y in [-2, 3].
    d = scan([0, 0, 0, 20], [20, 3, math.pi / 2, 10, 5, 2])
    assert d.range_m[0, 0] == pytest.approx(19.0)
    assert d.bearing_rad[0, 0] == pytest.approx(0.0, abs=1e-12)


def test_range_to_an_angled_vehicle_is_to_its_rear_left_corner():
    # Heading 45 deg, front bumper at (30, 0), 5 m x 2 m: by hand, the corner nearest the origin
    # is the rear-left one, (30, 0) - 5 u + 1 n with u = (c, c), n = (-c, c), c = cos 45 deg.
    c = math.cos(math.pi / 4)
    corner = (30 - 6 * c, -4 * c)
    d = scan([0, 0, 0, 20], [30, 0, math.pi / 4, 10, 5, 2])
    assert d.range_m[0, 0] == pytest.approx(math.hypot(*corner))
    assert d.bearing_rad[0, 0] == pytest.approx(math.atan2(corner[1], corner[0]))


def test_measurements_do_not_depend_on_the_network_frame():
    rng = np.random.default_rng(3)
    objs = np.column_stack(
        [
            rng.uniform(5, 150, 20),
            rng.uniform(-10, 10, 20),
            rng.uniform(-0.5, 0.5, 20),
            rng.uniform(0, 30, 20),
            np.full(20, 5.0),
            np.full(20, 1.8),
        ]
    )
    base = scan([0, 0, 0, 20], objs, SensorParams(radar_fov_deg=120))
    rot, (tx, ty) = 2.4, (1234.5, -987.6)  # rotate and translate the whole scene
    cr, sr = math.cos(rot), math.sin(rot)
    moved = objs.copy()
    moved[:, 0] = cr * objs[:, 0] - sr * objs[:, 1] + tx
    moved[:, 1] = sr * objs[:, 0] + cr * objs[:, 1] + ty
    moved[:, 2] = objs[:, 2] + rot
    other = scan([tx, ty, rot, 20], moved, SensorParams(radar_fov_deg=120))
    np.testing.assert_array_equal(base.valid, other.valid)
    np.testing.assert_allclose(other.range_m, base.range_m, rtol=1e-9)
    np.testing.assert_allclose(other.bearing_rad, base.bearing_rad, atol=1e-9)
    np.testing.assert_allclose(other.range_rate_mps, base.range_rate_mps, atol=1e-9)


def test_the_distance_gate_loses_no_detection():
    # Brute force over all pairs, with long vehicles whose fronts lie beyond the range.
    rng = np.random.default_rng(8)
    n, m = 30, 60
    ego = np.column_stack([rng.uniform(0, 400, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    obj_xy = rng.uniform(-200, 600, (m, 2))
    psi = rng.uniform(-np.pi, np.pi, m)
    length = rng.uniform(3, 25, m)
    width = rng.uniform(1.5, 2.6, m)
    p = SensorParams(
        radar_range_m=120.0, radar_fov_deg=90.0, radar_near_range_m=50.0, radar_near_fov_deg=150.0
    )
    d = radar(ego[:, :2], ego[:, 2], np.full(n, 10.0), obj_xy, psi, np.full(m, 5.0), length,
              width, p, rng)  # fmt: skip
    near = nearest_body_point(ego[:, :2], obj_xy, psi, length, width)
    rel = near - ego[:, None, :2]
    rho = np.hypot(rel[..., 0], rel[..., 1])
    bearing = np.angle(np.exp(1j * (np.arctan2(rel[..., 1], rel[..., 0]) - ego[:, 2:3])))
    off = np.abs(bearing)
    expected = (rho <= 120.0) & (
        (off <= math.radians(45.0)) | ((rho <= 50.0) & (off <= math.radians(75.0)))
    )
    assert (expected & (off > math.radians(45.0))).sum() >= 2  # the near zone's own
    assert expected.sum() > 20
    np.testing.assert_array_equal(d.valid, expected)
    np.testing.assert_allclose(d.range_m[expected], rho[expected], rtol=1e-12)


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(0, 8),
    m=st.integers(0, 12),
    data=st.data(),
)
def test_pair_search_finds_the_dense_gate_pairs_in_row_major_order(n, m, data):
    """The sorted search over one axis returns exactly the pairs of the plain n x m distance
    test, in its order, whatever the layout: clusters, repeated coordinates, NaN positions or
    reaches."""
    coord = st.sampled_from([0.0, 50.0, 100.0]) | st.floats(-300, 300) | st.just(math.nan)
    ego = data.draw(hnp.arrays(float, (n, 2), elements=coord))
    obj = data.draw(hnp.arrays(float, (m, 2), elements=coord))
    reach = data.draw(hnp.arrays(float, (m,), elements=st.floats(0, 200) | st.just(math.nan)))
    with np.errstate(invalid="ignore"):
        want = _gated_pairs(ego, obj, reach, dense_below=n * m + 1)  # the plain n x m test
        i, j = _gated_pairs(ego, obj, reach, dense_below=0)  # the sorted search
    np.testing.assert_array_equal(i, want[0])
    np.testing.assert_array_equal(j, want[1])
    # compiled, less each ego's own column
    exclude = data.draw(hnp.arrays(np.intp, (n,), elements=st.integers(-1, max(m - 1, -1))))
    ego_x, ego_y = np.ascontiguousarray(ego[:, 0]), np.ascontiguousarray(ego[:, 1])
    obj_x, obj_y = np.ascontiguousarray(obj[:, 0]), np.ascontiguousarray(obj[:, 1])
    i, j = _binned_pairs(ego_x, ego_y, obj_x, obj_y, reach, exclude)
    own = want[1] == exclude[want[0]]
    np.testing.assert_array_equal(i, want[0][~own])
    np.testing.assert_array_equal(j, want[1][~own])


def test_range_rate_is_negative_closing_and_positive_opening():
    d = scan([0, 0, 0, 20], [[45, 0, 0, 10, 5, 2], [85, 0, 0, 25, 5, 2], [65, 0, 0, 20, 5, 2]])
    np.testing.assert_allclose(d.range_rate_mps[0], [-10.0, 5.0, 0.0], atol=1e-12)
    # Off the axis only the line-of-sight component is measured.
    d = scan([0, 0, 0, 20], [25, 3, 0, 10, 5, 2])
    assert d.range_rate_mps[0, 0] == pytest.approx(-10.0 * math.cos(math.atan2(2, 20)))


def test_field_of_view_and_range_limits():
    p = SensorParams(radar_range_m=200.0, radar_fov_deg=20.0)
    b_in, b_out = math.radians(9.5), math.radians(10.5)
    # Point-like objects (tiny body) placed by bearing and range from the ego's bumper.
    objs = [
        [100 * math.cos(b_in), 100 * math.sin(b_in), 0, 0, 1e-6, 1e-6],
        [100 * math.cos(b_out), 100 * math.sin(b_out), 0, 0, 1e-6, 1e-6],
        [100 * math.cos(b_out), -100 * math.sin(b_out), 0, 0, 1e-6, 1e-6],
        [199.0, 0, 0, 0, 1e-6, 1e-6],
        [201.0, 0, 0, 0, 1e-6, 1e-6],
        [-30.0, 0, 0, 0, 5, 2],  # behind
    ]
    d = scan([0, 0, 0, 20], objs, p)
    np.testing.assert_array_equal(d.valid[0], [True, False, False, True, False, False])
    assert np.all(np.isnan(d.range_m[0, ~d.valid[0]]))  # undetected entries hold NaN


def test_the_field_of_view_turns_with_the_ego():
    # Ego heading north-west; an object 50 m ahead along that heading is straight ahead.
    h = math.radians(135)
    obj = [50 * math.cos(h), 50 * math.sin(h), h, 10, 1e-6, 1e-6]
    d = scan([0, 0, h, 20], obj)
    assert d.valid[0, 0] and d.bearing_rad[0, 0] == pytest.approx(0.0, abs=1e-9)


def test_an_ego_never_sees_itself():
    # Two egos on one lane, both among the objects (SUMO's vehicle list).
    egos = [[0, 0, 0, 20], [30, 0, 0, 20]]
    objs = [[0, 0, 0, 20, 5, 2], [30, 0, 0, 20, 5, 2], [80, 0, 0, 15, 5, 2]]
    d = scan(egos, objs, exclude=np.array([0, 1]))
    np.testing.assert_array_equal(d.valid, [[False, True, True], [False, False, True]])
    assert d.range_m[0, 1] == pytest.approx(25.0)
    d = scan(egos[:1], objs[1:], exclude=np.array([-1]))  # -1: the ego is not in the arrays
    assert d.valid.all()


def test_a_collision_reads_range_zero_toward_the_body_centre():
    d = scan([0, 0, 0, 20], [4, 0.2, 0, 10, 5, 2])  # the ego's bumper is inside the leader's body
    assert d.valid[0, 0]
    assert d.range_m[0, 0] == 0.0
    assert d.range_rate_mps[0, 0] < 0.0


def test_nan_inputs_are_not_detected_and_raise_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d = scan([0, 0, 0, 20], [[np.nan, 0, 0, 10, 5, 2], [40, 0, 0, np.nan, 5, 2]])
    assert not d.valid.any()


def test_empty_object_list():
    d = scan([0, 0, 0, 20], np.zeros((0, 6)))
    assert d.valid.shape == (1, 0)


# --- noise and dropout --------------------------------------------------------------------------


def _many_objects(m=50):
    return np.column_stack(
        [np.linspace(20, 150, m), np.zeros(m), np.zeros(m), np.full(m, 10.0), np.full(m, 1e-3),
         np.full(m, 1e-3)]
    )  # fmt: skip


def test_dropout_rate_matches_the_configured_probability():
    p = SensorParams(dropout=0.3)
    egos = np.column_stack([np.zeros(40), np.zeros(40), np.zeros(40), np.full(40, 20.0)])
    rng = np.random.default_rng(11)
    objs = _many_objects()
    missing = []
    for _ in range(25):
        d = radar(egos[:, :2], egos[:, 2], egos[:, 3], objs[:, :2], objs[:, 2], objs[:, 3],
                  objs[:, 4], objs[:, 5], p, rng)  # fmt: skip
        missing.append(1.0 - d.valid.mean())
    share = float(np.mean(missing))
    sigma = math.sqrt(0.3 * 0.7 / (25 * 40 * 50))  # binomial standard error, 0.002
    assert abs(share - 0.3) < 4 * sigma


def test_noise_has_the_configured_spread_and_is_reproducible():
    p = SensorParams(range_noise_m=0.5, range_rate_noise_mps=0.2, bearing_noise_deg=0.3)
    egos = [[0, 0, 0, 20]] * 200
    a = scan(egos, _many_objects(), p, seed=5)
    b = scan(egos, _many_objects(), p, seed=5)
    c = scan(egos, _many_objects(), p, seed=6)
    ideal = scan(egos, _many_objects())
    for field in ("range_m", "bearing_rad", "range_rate_mps"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert not np.array_equal(getattr(a, field), getattr(c, field))
    for field, sd in [
        ("range_m", 0.5),
        ("range_rate_mps", 0.2),
        ("bearing_rad", math.radians(0.3)),
    ]:
        err = getattr(a, field) - getattr(ideal, field)
        assert abs(err.mean()) < 4 * sd / math.sqrt(err.size)
        assert err.std() == pytest.approx(sd, rel=0.03)


# --- yaw rate and curvature ---------------------------------------------------------------------


def sumo_like_headings(
    radius_m, speed_mps, dt_s, duration_s, spacing_m, length_m, start_rad, quantum_m=0.0
):
    """Headings of a vehicle driving a polyline of a circle, as SUMO reports them.

    The lane is a polyline with a vertex every ``spacing_m`` on the circle, rounded to
    ``quantum_m`` (netconvert writes coordinates with 2 decimals by default: 0.01). SUMO's
    angle is the direction from the vehicle's back position to its front position on that
    polyline (``MSVehicle::computeAngle``), both at their offsets along the lane.
    """
    sign = 1.0 if radius_m > 0 else -1.0
    r = abs(radius_m)
    th = np.arange(0.0, 3000.0 / r, spacing_m / r)
    # Circle through the origin, heading start_rad there, turning by sign.
    phi = start_rad - sign * np.pi / 2 + sign * th
    centre = -r * np.array([math.cos(start_rad - sign * np.pi / 2),
                            math.sin(start_rad - sign * np.pi / 2)])  # fmt: skip
    pts = centre + r * np.column_stack([np.cos(phi), np.sin(phi)])
    if quantum_m > 0.0:
        pts = np.round(pts / quantum_m) * quantum_m
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])

    def at(s):
        i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
        f = (s - cum[i]) / (cum[i + 1] - cum[i])
        return pts[i] + f[:, None] * (pts[i + 1] - pts[i])

    s = length_m + 1.0 + speed_mps * np.arange(0.0, duration_s, dt_s)
    front, back = at(s), at(s - length_m)
    return np.arctan2(front[:, 1] - back[:, 1], front[:, 0] - back[:, 0])


def settled_curvature_error(params, radius_m, spacing_m, quantum_m):
    """Worst relative curvature error after 5 tau, 30 m/s for 40 s on a SUMO-like polyline."""
    dt, v = 0.1, 30.0
    # Start heading near +-pi so the run crosses the wrap (and, on 1200 m of a 1571 m circle,
    # nearly every heading).
    h = sumo_like_headings(
        radius_m, v, dt, 40.0, spacing_m, 5.0, math.copysign(3.0, radius_m), quantum_m
    )
    assert np.any(np.abs(np.diff(h)) > math.pi)  # the reported heading does wrap
    sensor = YawRateSensor(1, params, dt, np.random.default_rng(0))
    c = np.array([curvature(sensor.update(hk[None]), v, params)[0] for hk in h])
    settled = c[int(5 * params.yaw_filter_time_constant_s / dt) :]
    return float(np.max(np.abs(settled * radius_m - 1.0)))


@pytest.mark.parametrize("radius_m", [250.0, -250.0])
@pytest.mark.parametrize("spacing_m", [1.0, 2.0, 3.0])
@pytest.mark.parametrize("quantum_m", [0.0, 0.01])
def test_filtered_curvature_is_within_2_percent_on_a_sampled_circle(radius_m, spacing_m, quantum_m):
    # Default sensor (tau = 1 s, order 2); measured worst cases: 0.4 % exact vertices, 0.8 %
    # with 1 cm vertices.
    assert settled_curvature_error(SensorParams(), radius_m, spacing_m, quantum_m) < 0.02


def test_two_sections_reject_sumo_heading_jitter_better_than_one():
    one = settled_curvature_error(SensorParams(yaw_filter_order=1), 250.0, 1.0, 0.01)
    two = settled_curvature_error(SensorParams(yaw_filter_order=2), 250.0, 1.0, 0.01)
    assert two < 0.6 * one
    assert two < 0.01


@pytest.mark.parametrize(("order", "settle_tau"), [(1, 3.9), (2, 2.9)])
def test_curve_entry_settles_without_overshoot(order, settle_tau):
    """A step in yaw rate reaches 98 % in 3.9 tau (one section) or 2.9 tau (two of tau / 2)."""
    tau, dt, omega = 0.8, 0.02, 0.12
    p = SensorParams(yaw_filter_time_constant_s=tau, yaw_filter_order=order)
    sensor = YawRateSensor(1, p, dt)
    sensor.update([0.0])
    sensor.update([0.0])  # seeded on a straight road: 0
    h, out = 0.0, []
    for _ in range(400):
        h += omega * dt
        out.append(sensor.update([h])[0])
    out = np.array(out)
    assert np.all(np.diff(out) >= 0) and np.all(out <= omega + 1e-12)  # no overshoot
    t_settle = dt * (1 + np.argmax(out >= 0.98 * omega))
    assert t_settle == pytest.approx(settle_tau * tau, rel=0.03)


def test_filter_order_is_checked():
    with pytest.raises(config.ConfigError, match="yaw_filter_order"):
        config.build(SensorParams, {"yaw_filter_order": 3}, "sensors")


def test_heading_wrap_around_does_not_spike():
    sensor = YawRateSensor(2, SensorParams(yaw_filter_time_constant_s=0.0), 0.1)
    # Vehicle 0 turns left through +pi, vehicle 1 right through -pi, both at 0.2 rad/s.
    h0 = math.pi - 0.05 + 0.02 * np.arange(6)
    h1 = -math.pi + 0.05 - 0.02 * np.arange(6)
    h0 = np.where(h0 > math.pi, h0 - 2 * math.pi, h0)
    h1 = np.where(h1 <= -math.pi, h1 + 2 * math.pi, h1)
    rates = np.array([sensor.update([a, b]) for a, b in zip(h0, h1, strict=True)])
    np.testing.assert_allclose(rates[1:, 0], 0.2, atol=1e-9)
    np.testing.assert_allclose(rates[1:, 1], -0.2, atol=1e-9)


def test_first_update_returns_zero_and_nan_heading_holds_the_last_output():
    sensor = YawRateSensor(1, SensorParams(yaw_filter_time_constant_s=0.5, yaw_filter_order=1), 0.1)
    assert sensor.update([1.0])[0] == 0.0
    assert sensor.update([1.01])[0] == pytest.approx(0.1)  # seeded with the raw rate
    assert sensor.update([np.nan])[0] == pytest.approx(0.1)
    assert sensor.update([1.02])[0] == pytest.approx(0.1)  # 0.01 rad over the held step
    sensor.reset()
    assert sensor.update([2.0])[0] == 0.0


def test_yaw_noise_is_filtered_and_reproducible():
    p = SensorParams(yaw_rate_noise_radps=0.05, yaw_filter_time_constant_s=1.0, yaw_filter_order=1)
    out = []
    for _ in range(2):
        sensor = YawRateSensor(500, p, 0.1, np.random.default_rng(4))
        for _ in range(50):
            r = sensor.update(np.zeros(500))
        out.append(r)
    np.testing.assert_array_equal(out[0], out[1])
    alpha = 1 - math.exp(-0.1)
    expected_sd = 0.05 * math.sqrt(alpha / (2 - alpha))  # stationary first-order low-pass
    assert out[0].std() == pytest.approx(expected_sd, rel=0.15)


def test_curvature_guards():
    p = SensorParams(min_speed_for_curvature_mps=2.0)
    c = curvature([0.12, 0.12, 0.12, np.nan, 0.12, -0.04], [30.0, 1.0, 0.0, 30.0, np.nan, 20.0], p)
    np.testing.assert_allclose(c, [0.004, 0.0, 0.0, 0.0, 0.0, -0.002])
    assert np.all(np.isfinite(c))


def test_curvature_estimate_stays_on_the_curve_while_braking_to_a_stop():
    """Braking at 8 m/s^2 on R = 150 m: C stays near 1/R, and is held once the car has stopped.

    (Dividing the lagged yaw rate by the current speed read up to 4.2 / R here.)"""
    from sumo_cavoid.control.sensors import CurvatureEstimator

    r, dt = 150.0, 0.1
    params = SensorParams()
    est = CurvatureEstimator(1, params, dt)
    v, s, readings, speeds = 20.0, 0.0, [], []
    for k in range(80):
        if k >= 30:  # 3 s at constant speed, then a full stop in 2.5 s
            v = max(v - 8.0 * dt, 0.0)
        s += v * dt
        readings.append(est.update(np.array([s / r]), np.array([v]))[0])
        speeds.append(v)
    c = np.array(readings) * r
    assert np.all(np.abs(c[20:] - 1.0) < 0.02)  # filtered yaw rate / filtered speed: same lag
    assert np.all(c[-10:] == c[-1])  # stopped: the last curvature is held, not reset to 0


@pytest.mark.parametrize(
    ("range_m", "bearing_deg", "seen"),
    [(20.0, 55.0, True), (20.0, 65.0, False), (60.0, 30.0, False), (60.0, 9.0, True),
     (150.0, 9.0, True), (39.0, -59.0, True), (41.0, -59.0, False)],
)  # fmt: skip
def test_the_default_radar_sees_wide_near_and_narrow_far(range_m, bearing_deg, seen):
    """The default field (docs/method.md section 8): +-10 deg out to 200 m, +-60 deg within
    40 m. A car's nearest point (the centre of its rear, the car facing away) placed at that
    range and bearing from the radar."""
    b = math.radians(bearing_deg)
    length = 4.5
    rear = np.array([range_m * math.cos(b), range_m * math.sin(b)])
    front = rear + length * np.array([math.cos(b), math.sin(b)])  # facing along the line of sight
    d = radar([[0.0, 0.0]], [0.0], [10.0], front[None], [b], [10.0], [length], [1.8],
              SensorParams(), np.random.default_rng(0))  # fmt: skip
    assert bool(d.valid[0, 0]) is seen
    if seen:
        assert d.range_m[0, 0] == pytest.approx(range_m, abs=1e-9)
