"""Tests of the curve geometry: along-path distance and lateral offset in the three modes."""

from __future__ import annotations

import math
from decimal import Decimal, getcontext

import numpy as np
import pytest

from sumo_cavoid.control.geometry import path_coordinates, point_on_path
from sumo_cavoid.control.targeting import select_targets

RADII_M = [250.0, -250.0, 500.0, -500.0, 1000.0, -1000.0]


def arc_point(arc_m, radius_m, offset_m=0.0):
    """Independent reference (in R, not C): the point ``arc_m`` along the circle, offset left."""
    a = np.asarray(arc_m) / radius_m
    r = radius_m - offset_m  # signed: left offset moves toward the centre of a left curve
    return r * np.sin(a), radius_m - r * np.cos(a)


@pytest.mark.parametrize("radius_m", RADII_M)
def test_exact_puts_the_ego_arc_at_zero_offset_and_arc_length(radius_m):
    arc = np.linspace(1.0, 200.0, 200)
    x, y = arc_point(arc, radius_m)
    along, lateral = path_coordinates(x, y, 1.0 / radius_m, "exact")
    np.testing.assert_allclose(lateral, 0.0, atol=1e-9)
    np.testing.assert_allclose(along, arc, rtol=1e-12)


@pytest.mark.parametrize("radius_m", RADII_M)
@pytest.mark.parametrize("offset_m", [-4.0, -2.0, 2.0, 4.0])
def test_exact_recovers_the_offset_of_a_parallel_lane(radius_m, offset_m):
    arc = np.linspace(1.0, 200.0, 50)
    x, y = arc_point(arc, radius_m, offset_m)
    along, lateral = path_coordinates(x, y, 1.0 / radius_m, "exact")
    np.testing.assert_allclose(lateral, offset_m, atol=1e-9)
    np.testing.assert_allclose(along, arc, rtol=1e-12)  # the foot point's arc length


def test_point_on_path_is_the_inverse_of_exact():
    arc, offset = np.meshgrid(np.linspace(-100, 200, 31), np.linspace(-6, 6, 7))
    for c in (0.0, 1e-9, 1 / 250, -1 / 250):
        x, y = point_on_path(arc, c, offset)
        along, lateral = path_coordinates(x, y, c, "exact")
        np.testing.assert_allclose(along, arc, atol=1e-9)
        np.testing.assert_allclose(lateral, offset, atol=1e-9)


@pytest.mark.parametrize("radius_m", RADII_M)
def test_paper_is_exact_on_the_path(radius_m):
    arc = np.linspace(1.0, 200.0, 200)
    x, y = arc_point(arc, radius_m)
    along, lateral = path_coordinates(x, y, 1.0 / radius_m, "paper")
    np.testing.assert_allclose(lateral, 0.0, atol=1e-9)
    np.testing.assert_allclose(along, arc, rtol=1e-12)


@pytest.mark.parametrize("radius_m", RADII_M)
def test_paper_agrees_with_exact_off_the_path_for_small_central_angles(radius_m):
    """Tolerance, derived (and checked over this grid to hold with < 0.2 % to spare).

    Write ``N = y - C rho^2 / 2`` (zero on the path) and ``alpha = 2 asin(rho |C| / 2)`` (the
    paper's central angle). Paper's eq. 8 gives ``l_p = N / cos(alpha)``. The exact offset is
    ``l_e = (2y - C rho^2) / (1 + sqrt(C^2 x^2 + (1 - C y)^2))``, and since
    ``C^2 x^2 + (1 - Cy)^2 = 1 - 2 C N``, ``l_e = 2 N / (1 + sqrt(1 - 2 C N))``. So
    ``l_p / l_e = (1 + sqrt(1 - 2 C N)) / (2 cos(alpha))``, whence
    ``|l_p - l_e| <= |l_e| ((1 + |C l_e|) / cos(alpha) - 1)``, about ``|l| (alpha^2 / 2 + |C l|)``.

    Along the path the paper takes the arc of a chord of length ``rho``; an object at offset
    ``l`` whose foot point is at arc ``s`` is at chord ``rho^2 = l^2 + 4 R (R - l) sin^2(s/2R)``.
    Differentiating ``2R asin(rho / 2R)`` gives, to leading order,
    ``|s_p - s| <= |l| tan(alpha / 2) + l^2 / (2 s)``: the first term from the curve, the second
    because the range to an object beside the ego is longer than the distance along the road.

    Domain: central angle up to 0.4 rad, |l| <= 6 m (adjacent lanes), s >= 5 m. At R = 250 m,
    s = 100 m and l = 4 m that is 0.33 m laterally and 0.88 m along.
    """
    c = 1.0 / radius_m
    arc = np.linspace(5.0, 0.4 * abs(radius_m), 120)[:, None]
    offset = np.linspace(-6.0, 6.0, 25)[None, :]
    x, y = arc_point(arc, radius_m, offset)
    along_e, lat_e = path_coordinates(x, y, c, "exact")
    along_p, lat_p = path_coordinates(x, y, c, "paper")
    alpha = 2.0 * np.arcsin(np.hypot(x, y) * abs(c) / 2.0)
    lat_bound = np.abs(lat_e) * ((1.0 + np.abs(c * lat_e)) / np.cos(alpha) - 1.0)
    along_bound = np.abs(lat_e) * np.tan(alpha / 2.0) + lat_e**2 / (2.0 * along_e)
    assert np.all(np.abs(lat_p - lat_e) <= 1.01 * lat_bound + 1e-9)
    assert np.all(np.abs(along_p - along_e) <= 1.01 * along_bound + 1e-9)


def test_paper_guard_no_chord_longer_than_the_diameter():
    along, lateral = path_coordinates(np.array([30.0, 60.0]), np.array([0.0, 0.0]), 1 / 25, "paper")
    assert np.isfinite(along[0]) and np.isfinite(lateral[0])  # rho = 30 <= 2|R| = 50
    assert np.isnan(along[1]) and np.isnan(lateral[1])  # rho = 60 > 50: no such chord


def test_exact_equals_none_on_a_straight_road():
    rng = np.random.default_rng(1)
    x = rng.uniform(-50, 200, 500)
    y = rng.uniform(-30, 30, 500)
    along0, lat0 = path_coordinates(x, y, 0.0, "exact")
    np.testing.assert_array_equal(along0, x)  # C = 0: exactly the straight corridor
    np.testing.assert_array_equal(lat0, y)
    # C = 1e-9 (R = 1000 km): the circle departs from the tangent by C rho^2 / 2 at most.
    c = 1e-9
    along, lat = path_coordinates(x, y, c, "exact")
    bound = 2.0 * c * (x * x + y * y)
    assert np.all(np.abs(lat - y) <= bound)
    assert np.all(np.abs(along - x) <= bound + 1e-12 * np.abs(x))


def test_paper_tends_to_the_range_along_and_to_none_across_on_a_straight_road():
    """docs/method.md section 2 takes the along distance as the arc 2 phi |R| of the chord rho.

    As C -> 0 that arc becomes the chord itself, rho, not eq. 7's x = rho cos(theta): for an
    object in the corridor (|y| <= 2 m) they differ by rho - x <= y^2 / (2 x), 0.2 m at 10 m
    ahead and 1 cm at 200 m. The lateral offset tends to y, as in "none".
    """
    rng = np.random.default_rng(2)
    x = rng.uniform(5, 200, 500)
    y = rng.uniform(-2, 2, 500)
    rho = np.hypot(x, y)
    along0, lat0 = path_coordinates(x, y, 0.0, "paper")
    np.testing.assert_allclose(along0, rho, rtol=1e-14)
    np.testing.assert_array_equal(lat0, y)
    assert np.all(along0 - x <= y * y / (2 * x) + 1e-12)
    c = 1e-9
    along, lat = path_coordinates(x, y, c, "paper")
    assert np.all(np.abs(lat - y) <= 2.0 * c * rho**2)
    np.testing.assert_allclose(along, rho, rtol=1e-14)  # arc - chord ~ rho^3 C^2 / 24


def test_none_ignores_the_curvature_and_broadcasts():
    x = np.array([[10.0, 20.0]])
    along, lat = path_coordinates(x, x / 10, np.array([[0.01], [-0.02]]), "none")
    assert along.shape == (2, 2)
    np.testing.assert_array_equal(along, [[10.0, 20.0], [10.0, 20.0]])
    np.testing.assert_array_equal(lat, [[1.0, 2.0], [1.0, 2.0]])


def test_unknown_mode_is_rejected():
    with pytest.raises(ValueError, match="compensation mode"):
        path_coordinates(1.0, 0.0, 0.0, "straight")  # type: ignore[arg-type]


def _decimal_atan(t: Decimal) -> Decimal:
    """atan(t) for |t| < 0.1 by its Taylor series, to the Decimal context's precision."""
    term, total, k, t2 = t, t, 1, t * t
    eps = Decimal(10) ** -(getcontext().prec + 2)
    while abs(term) > eps:
        term = -term * t2
        total += term / (2 * k + 1)
        k += 1
    return total


def _reference_exact(x: float, y: float, c: float) -> tuple[Decimal, Decimal]:
    """The R-form of docs/method.md section 2 in 60-digit decimal arithmetic, from exact inputs."""
    getcontext().prec = 60
    dx, dy, r = Decimal(x), Decimal(y), 1 / Decimal(c)
    s = 1 if c > 0 else -1
    lateral = r - s * (dx * dx + (r - dy) ** 2).sqrt()
    along = abs(r) * _decimal_atan(dx / (abs(r) - s * dy))
    return along, lateral


@pytest.mark.parametrize("radius_m", [1e4, -1e6, 1e9, -1e12, 1e15])
def test_exact_stays_accurate_at_very_large_radius(radius_m):
    c = 1.0 / radius_m
    points = [(150.0, 1.3), (60.0, -3.7), (199.9, 0.01), (5.0, 2.0)]
    for x, y in points:
        along, lateral = path_coordinates(x, y, c, "exact")
        ref_along, ref_lat = _reference_exact(x, y, c)
        assert abs(Decimal(float(lateral)) - ref_lat) < Decimal("1e-12")
        assert abs(Decimal(float(along)) - ref_along) < Decimal("1e-12")


def test_the_textbook_form_would_not_be_accurate_at_very_large_radius():
    # Why the C-form: R - hypot(x, R - y) loses everything below the ulp of R (0.125 m at 1e15).
    radius, x, y = 1e15, 150.0, 1.3
    naive = radius - math.hypot(x, radius - y)
    _, ref = _reference_exact(x, y, 1.0 / radius)
    assert abs(Decimal(naive) - ref) > Decimal("1e-3")


def test_paper_situation_needs_compensation():
    """Paper section 5.3: ego in the inner lane of a 4 m two-lane curve, R = 250 m.

    At the start, leader 1 is 65 m ahead in the ego's lane and leader 2 100 m ahead in the outer
    lane. On R = 250 m the ego's own lane is 8.4 m to the left of the straight corridor at 65 m,
    and leader 2 16 m: an uncompensated radar loses its leader and sees no one. Later, once the
    slower leader 2 has been overtaken by leader 1 and is ~45 m ahead, the outer lane crosses the
    straight corridor (it lies within +-2 m of the tangent for arc ~32 to ~55 m) while leader 1
    at 60 m is still out of it: the straight corridor then picks the adjacent-lane vehicle,
    the spurious switch of the paper's Fig. 15. With compensation leader 1 is the target in both.
    """
    lane_w = 4.0
    for sign in (1.0, -1.0):  # a left and a right curve
        radius = sign * 250.0
        outer = -sign * lane_w  # the outer lane is on the outside of the curve
        for arc1, arc2 in [(65.0, 100.0), (60.0, 45.0)]:
            x1, y1 = arc_point(arc1, radius)
            x2, y2 = arc_point(arc2, radius, outer)
            x = np.array([[x1, x2]])
            y = np.array([[y1, y2]])
            valid = np.ones((1, 2), dtype=bool)
            c = np.array([[1.0 / radius]])

            along, lat = path_coordinates(x, y, c, "none")
            chosen_none = select_targets(along, lat, valid, lane_w)[0]
            assert abs(y1) > lane_w / 2  # leader 1 is outside the straight corridor
            if arc2 < arc1:
                assert abs(y2) <= lane_w / 2
                assert chosen_none == 1  # the adjacent-lane vehicle: the failure
            else:
                assert chosen_none == -1  # nobody: the leader is lost

            for mode in ("exact", "paper"):
                along, lat = path_coordinates(x, y, c, mode)
                assert select_targets(along, lat, valid, lane_w)[0] == 0, (mode, sign, arc1)
                assert abs(lat[0, 1]) > lane_w / 2
