"""Curve geometry of radar objects: along-path distance and lateral offset (paper eqs. 5-8).

Pure NumPy functions (no SUMO), in the spirit of sumolib's geometry helpers. Everything is in
the ego frame: the origin is the centre of the ego's front bumper (where the radar sits), ``x``
points ahead along the ego's heading and ``y`` to the left, in metres. The ego's predicted path
is the circle of signed curvature ``C = 1/R`` (left positive) tangent to the heading at the
origin; its centre is at ``(0, R)``. ``C = 0`` is the straight line ``y = 0``.

Three ways of placing an object relative to that path, the paper's yaw-rate modes (a scenario
chooses one of them or ``"map"``, the lane map's path of ``lanemap``; docs/method.md section 2):

``"none"``
    The straight-line corridor of a naive radar: along = ``x``, lateral = ``y``.
``"paper"``
    Yin et al.'s chord construction, eqs. 6-8: exact for objects on the path, approximate off it.
``"exact"``
    Polar coordinates about the circle's centre: the signed distance from the circle and the arc
    length to the object's foot point. Exact for any curvature of either sign.

Both curved modes are written in terms of ``C`` rather than ``R`` so that they stay accurate as
``R -> infinity`` and equal ``"none"`` at ``C = 0`` exactly (no ``1/C`` anywhere, no ``R - R``
cancellation).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

Compensation = Literal["none", "paper", "exact"]  # the yaw-rate modes
COMPENSATION_MODES: tuple[str, ...] = ("none", "paper", "exact")  # their codes: the index

# Below this |t| the series of atan(t)/t and asin(t)/t replaces the quotient (0/0 at t = 0). Two
# terms are exact to t**4 / 5 < 1e-33 here, far below double precision.
_SERIES_BELOW = 1e-8


def _atan_over(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``atan(t) / t``, equal to 1 at ``t = 0`` and accurate for tiny ``t``."""
    small = np.abs(t) < _SERIES_BELOW
    safe = np.where(small, 1.0, t)
    return np.where(small, 1.0 - t * t / 3.0, np.arctan(safe) / safe)


def _asin_over(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``asin(t) / t`` for ``|t| <= 1``, equal to 1 at ``t = 0``; NaN for ``|t| > 1``."""
    small = np.abs(t) < _SERIES_BELOW
    safe = np.where(small, 1.0, t)
    with np.errstate(invalid="ignore"):
        return np.where(small, 1.0 + t * t / 6.0, np.arcsin(safe) / safe)


def ego_frame(
    range_m: ArrayLike, bearing_rad: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Radar polar measurement to the ego frame: ``x = rho cos(theta)``, ``y = rho sin(theta)``.

    ``theta`` is the bearing relative to the ego's heading, left positive (paper eq. 7 uses
    ``x``; ``y`` feeds eq. 8).
    """
    rho = np.asarray(range_m, dtype=float)
    theta = np.asarray(bearing_rad, dtype=float)
    with np.errstate(invalid="ignore"):  # inf * sin(0) is NaN: a faulty reading, not a candidate
        return rho * np.cos(theta), rho * np.sin(theta)


def path_coordinates_none(
    x_m: ArrayLike, y_m: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Straight-line corridor: along = ``x``, lateral = ``y`` (what an uncompensated radar does)."""
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    return np.array(x, dtype=float), np.array(y, dtype=float)


def path_coordinates_paper(
    x_m: ArrayLike, y_m: ArrayLike, curvature_1pm: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Yin et al.'s distance compensation, eqs. 6-8 as docs/method.md section 2 reads them.

    With ``rho = hypot(x, y)``, an object at straight-line range ``rho`` *on* the path is the end
    of a chord of length ``rho``, so its central angle ``2 phi`` has
    ``sin(phi) = rho / (2 |R|) = rho |C| / 2``. Then

    - eq. 6: the path's lateral offset there, ``d1 = 2 |R| sin^2(phi) = |C| rho^2 / 2``;
    - eq. 7: longitudinal distance ``d_x = rho cos(theta) = x`` (not used for selection here:
      the along-path distance is the arc ``2 phi |R| = rho asin(t) / t`` with ``t = rho |C| / 2``);
    - eq. 8: lateral offset from the path toward the curve's centre,
      ``d_y = (sign(R) y - d1) / cos(2 phi)``, with ``cos(2 phi) = 1 - C^2 rho^2 / 2``.
      The offset to the left is ``sign(R) d_y = (y - C rho^2 / 2) / (1 - C^2 rho^2 / 2)``.

    Guard: for ``rho > 2 |R|`` no chord of that length exists, and both outputs are NaN (the
    object is not a candidate). Near ``2 phi = 90 deg`` the division of eq. 8 grows without bound
    (and changes sign beyond), as the paper's formula does; the paper assumes radii much larger
    than the radar range, where ``2 phi`` stays small.

    Returns
    -------
    along_m, lateral_m : arrays broadcast from the inputs.
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    c = np.asarray(curvature_1pm, dtype=float)
    rho2 = x * x + y * y
    rho = np.sqrt(rho2)
    t = rho * np.abs(c) / 2.0  # sin(phi), eq. 6's chord half-angle
    no_chord = t > 1.0
    along = rho * _asin_over(t)  # arc 2 phi |R|
    cos_2phi = 1.0 - c * c * rho2 / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        lateral = (y - c * rho2 / 2.0) / cos_2phi  # eq. 8 with d1 of eq. 6, turned to the left
    along = np.where(no_chord, np.nan, along)
    lateral = np.where(no_chord, np.nan, lateral)
    return along, lateral


def path_coordinates_exact(
    x_m: ArrayLike, y_m: ArrayLike, curvature_1pm: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact signed offset from, and arc length along, the ego's circular path.

    Polar coordinates about the circle's centre ``(0, R)``:

    - lateral offset to the left ``= R - sign(R) hypot(x, R - y)``, rewritten without ``R`` as
      ``(2 y - C (x^2 + y^2)) / (1 + hypot(C x, 1 - C y))`` (multiply by the conjugate and divide
      by ``|R|``): no cancellation of two large numbers, and ``= y`` at ``C = 0``;
    - along-path distance ``= |R| atan2(x, |R| - sign(R) y) = atan2(|C| x, 1 - C y) / |C|``. Where
      ``1 - C y > 0`` (the object is on the ego's side of the line through the centre parallel
      to the heading, which is always the case for ``|y| < |R|``) it is computed as
      ``u atan(|C| u) / (|C| u)`` with ``u = x / (1 - C y)``, which tends to ``x`` as ``C -> 0``.

    Objects behind the ego's bumper have negative along distance (the angle about the centre is
    taken in ``(-pi, pi]``), so they are never candidates; an object more than half a circle
    ahead also appears behind, which needs ``|R| < range / 2`` and is beyond any sensible radar
    range on a road. An object exactly at the centre has along 0 and lateral ``R``.

    Returns
    -------
    along_m, lateral_m : arrays broadcast from the inputs.
    """
    x = np.asarray(x_m, dtype=float)
    y = np.asarray(y_m, dtype=float)
    c = np.asarray(curvature_1pm, dtype=float)
    abs_c = np.abs(c)
    one_minus_cy = 1.0 - c * y
    lateral = (2.0 * y - c * (x * x + y * y)) / (1.0 + np.hypot(c * x, one_minus_cy))

    near_side = one_minus_cy > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        u = x / np.where(near_side, one_minus_cy, 1.0)
        along_near = u * _atan_over(abs_c * u)
        # Only reached with C y >= 1, so |C| >= 1/|y| is far from zero.
        along_far = np.arctan2(abs_c * x, one_minus_cy) / np.where(near_side, 1.0, abs_c)
    along = np.where(near_side, along_near, along_far)
    return along, lateral


def path_coordinates(
    x_m: ArrayLike, y_m: ArrayLike, curvature_1pm: ArrayLike, mode: Compensation
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Along-path distance and lateral offset (left positive) of objects, by compensation mode.

    Parameters
    ----------
    x_m, y_m : array_like
        Object positions in the ego frame (ahead, left), metres.
    curvature_1pm : array_like
        Signed path curvature ``C = omega / v`` (paper eq. 5), left positive, 1/m; broadcast
        against ``x_m`` (pass ``C[:, None]`` for one curvature per ego row).
    mode : {"none", "paper", "exact"}
        See the module docstring.

    Returns
    -------
    along_m, lateral_m : ndarray
        NaN where the mode cannot place the object (``"paper"``: ``rho > 2 |R|``) or an input is
        NaN.
    """
    if mode == "exact":
        return path_coordinates_exact(x_m, y_m, curvature_1pm)
    if mode == "paper":
        return path_coordinates_paper(x_m, y_m, curvature_1pm)
    if mode == "none":
        along, lateral = path_coordinates_none(x_m, y_m)
        shape = np.broadcast_shapes(along.shape, np.shape(curvature_1pm))
        return np.broadcast_to(along, shape).copy(), np.broadcast_to(lateral, shape).copy()
    raise ValueError(f"unknown compensation mode {mode!r}; expected one of {COMPENSATION_MODES}")


def point_on_path(
    arc_m: ArrayLike, curvature_1pm: ArrayLike, offset_m: ArrayLike = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Ego-frame position of the point at arc length ``arc_m`` along the path, ``offset_m`` left.

    The inverse of :func:`path_coordinates_exact` (for ``|arc C| < pi``), handy for scenarios and
    tests: ``x = (R - offset) sin(a)``, ``y = R - (R - offset) cos(a)`` with ``a = s C``, written
    without ``R`` as ``x = (1 - C offset) s sin(a)/a`` and
    ``y = C s^2 (1 - cos(a))/a^2 + offset cos(a)``, so ``C = 0`` is the straight line.
    """
    s = np.asarray(arc_m, dtype=float)
    c = np.asarray(curvature_1pm, dtype=float)
    off = np.asarray(offset_m, dtype=float)
    a = s * c  # central angle, signed
    # sin(a)/a and (1 - cos(a))/a^2 = 2 sin^2(a/2)/a^2, both finite at a = 0.
    sinc = np.sinc(a / np.pi)
    half = np.sinc(a / (2.0 * np.pi))
    one_minus_cos_over_a2 = 0.5 * half * half
    x = (1.0 - c * off) * s * sinc
    # y = R (1 - cos a) + off cos a = C s^2 (1 - cos a)/a^2 + off cos a
    y = c * s * s * one_minus_cos_over_a2 + off * np.cos(a)
    return x, y


@njit(cache=True, nogil=True, error_model="numpy")
def path_point(x, y, c, mode):  # pragma: no cover (compiled)
    """:func:`path_coordinates` of one point, compiled: ``(along, lateral)``; ``mode`` is the
    position of the mode in :data:`COMPENSATION_MODES` (the same formulas, element by element)."""
    if mode == 0:
        return x, y
    if mode == 1:
        rho2 = x * x + y * y
        rho = np.sqrt(rho2)
        t = rho * abs(c) / 2.0
        if t > 1.0:
            return np.nan, np.nan
        asin_over = 1.0 + t * t / 6.0 if abs(t) < _SERIES_BELOW else np.arcsin(t) / t
        return rho * asin_over, (y - c * rho2 / 2.0) / (1.0 - c * c * rho2 / 2.0)
    abs_c = abs(c)
    one_minus_cy = 1.0 - c * y
    lateral = (2.0 * y - c * (x * x + y * y)) / (1.0 + np.hypot(c * x, one_minus_cy))
    if one_minus_cy > 0.0:
        u = x / one_minus_cy
        t = abs_c * u
        atan_over = 1.0 - t * t / 3.0 if abs(t) < _SERIES_BELOW else np.arctan(t) / t
        return u * atan_over, lateral
    return np.arctan2(abs_c * x, one_minus_cy) / abs_c, lateral
