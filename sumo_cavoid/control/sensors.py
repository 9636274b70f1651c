"""Emulated sensors of the ego vehicle: a forward radar and a filtered yaw-rate sensor.

Pure NumPy, vectorised over vehicles; SUMO is read elsewhere and its state passed in as arrays.
Positions are metres in SUMO's network frame (x east, y north), headings radians
counter-clockwise from +x (the caller converts SUMO's angle: ``heading = radians(90 - angle)``).
A SUMO vehicle's position is the centre of its front bumper; its body is the rectangle of its
length behind that point along its heading and of its width across.

The yaw rate feeds the road-curvature estimate ``C = omega / v`` of paper eq. 5; the radar's
range, bearing and range rate feed the distance compensation of eqs. 6-8 (``geometry``) and the
target selection (``targeting``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from sumo_cavoid.common import config


@dataclasses.dataclass(frozen=True)
class SensorParams:
    """The scenario's ``[sensors]`` table: radar, yaw-rate sensor and target tracking.

    Attributes
    ----------
    radar_range_m : float
        Maximum detection range [m]; 200 m is typical of a 77 GHz long-range ACC radar.
    radar_fov_deg : float
        Full horizontal field of view [deg] (+-10 deg for 20), centred on the ego's heading.
    radar_near_range_m, radar_near_fov_deg : float
        The near zone of a dual-zone ACC radar: within ``radar_near_range_m`` the field of view
        is ``radar_near_fov_deg`` (or ``radar_fov_deg`` where that is wider); 0 m: no near zone.
    range_noise_m, range_rate_noise_mps, bearing_noise_deg : float
        Standard deviations of zero-mean Gaussian measurement noise [m, m/s, deg]; 0 = ideal.
    dropout : float
        Probability that a detection that would be made is missing this step (independent per
        ego, object and step).
    yaw_rate_noise_radps : float
        Standard deviation of white noise on the raw yaw-rate measurement [rad/s], before the
        sensor's low-pass filter.
    yaw_filter_time_constant_s : float
        Mean lag ``tau`` [s] of the yaw-rate sensor's low-pass filter (see
        :class:`YawRateSensor`); 0 = no filter. 1 s settles a curve entry to 2 % in 2.9 s (order 2)
        while keeping the curvature from SUMO's polyline headings within about 1 % at R = 250 m.
    yaw_filter_order : int
        1 (a first-order low-pass) or 2 (two first-order sections of ``tau / 2`` in cascade, the
        default: it rejects SUMO's heading jitter better at a shorter settling time).
    target_hold_s : float
        How long a lost target is predicted forward before it is dropped [s].
    min_speed_for_curvature_mps : float
        Below this ego speed the curvature ``omega / v`` is reported as 0 (straight): the
        quotient is ill-conditioned near standstill, where the curve hardly matters anyway.
    """

    radar_range_m: float = 200.0
    radar_fov_deg: float = 20.0
    radar_near_range_m: float = 40.0
    radar_near_fov_deg: float = 120.0
    range_noise_m: float = 0.0
    range_rate_noise_mps: float = 0.0
    bearing_noise_deg: float = 0.0
    dropout: float = 0.0
    yaw_rate_noise_radps: float = 0.0
    yaw_filter_time_constant_s: float = 1.0
    yaw_filter_order: int = 2
    target_hold_s: float = 0.5
    min_speed_for_curvature_mps: float = 2.0

    def problems(self) -> list[tuple[str, str]]:
        """Range checks, as ``(field, message)`` pairs (``sumo_cavoid.common.config.build``)."""
        return [
            *config.positive(self, "radar_range_m"),
            *config.within(self, "radar_fov_deg", 1e-9, 360.0),
            *config.within(self, "radar_near_fov_deg", 1e-9, 360.0),
            *config.non_negative(
                self,
                "radar_near_range_m",
                "range_noise_m",
                "range_rate_noise_mps",
                "bearing_noise_deg",
                "yaw_rate_noise_radps",
                "yaw_filter_time_constant_s",
                "target_hold_s",
                "min_speed_for_curvature_mps",
            ),
            *config.within(self, "dropout", 0.0, 1.0),
            *config.within(self, "yaw_filter_order", 1, 2),
        ]

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None) -> SensorParams:
        """Build from the scenario's ``[sensors]`` table, with validation (``config.build``)."""
        return config.build(cls, table, "sensors")


@dataclasses.dataclass(frozen=True)
class Detections:
    """One radar scan of ``n`` egos against ``m`` objects, kept as its detected pairs.

    A scan is mostly empty (a radar sees a few vehicles of a whole network), so only the
    detections are stored, in row-major order (by ego, then object). The dense ``(n, m)``
    views ``valid``, ``range_m``, ``bearing_rad`` and ``range_rate_mps`` (NaN where nothing was
    detected: out of range or field of view, the ego itself, a dropout, a NaN input) are built
    on access, for inspection and tests.

    Attributes
    ----------
    shape : (n, m)
    ego, obj : (k,) int arrays
        Row (ego) and column (object) of each detection.
    rho_m : (k,) float array
        Straight-line distance from the ego's front bumper centre to the nearest point of the
        object's body [m] (bumper to bumper for a vehicle straight ahead).
    theta_rad : (k,) float array
        Direction of that point relative to the ego's heading, left positive [rad].
    rho_rate_mps : (k,) float array
        Relative velocity along the line of sight [m/s], negative while closing (paper's
        ``dv = v2 - v1`` for a leader straight ahead).
    """

    shape: tuple[int, int]
    ego: NDArray[np.intp]
    obj: NDArray[np.intp]
    rho_m: NDArray[np.float64]
    theta_rad: NDArray[np.float64]
    rho_rate_mps: NDArray[np.float64]

    @classmethod
    def from_dense(
        cls, valid: ArrayLike, range_m: ArrayLike, bearing_rad: ArrayLike, range_rate_mps: ArrayLike
    ) -> Detections:
        """The scan whose dense views are these ``(n, m)`` arrays (``valid`` picks the pairs)."""
        ok = np.asarray(valid, dtype=bool)
        i, j = np.nonzero(ok)
        rho, theta, rate = (
            np.asarray(a, dtype=float)[i, j] for a in (range_m, bearing_rad, range_rate_mps)
        )
        return cls((ok.shape[0], ok.shape[1]), i, j, rho, theta, rate)

    def _dense(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.full(self.shape, np.nan)
        out[self.ego, self.obj] = values
        return out

    @property
    def valid(self) -> NDArray[np.bool_]:
        out = np.zeros(self.shape, dtype=bool)
        out[self.ego, self.obj] = True
        return out

    @property
    def range_m(self) -> NDArray[np.float64]:
        return self._dense(self.rho_m)

    @property
    def bearing_rad(self) -> NDArray[np.float64]:
        return self._dense(self.theta_rad)

    @property
    def range_rate_mps(self) -> NDArray[np.float64]:
        return self._dense(self.rho_rate_mps)


def _wrap(angle_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Wrap to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - angle_rad, 2.0 * np.pi)


def _nearest_point(
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    qx: NDArray[np.float64],
    qy: NDArray[np.float64],
    psi: NDArray[np.float64],
    length: NDArray[np.float64],
    half_w: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Elementwise nearest point of the body (front bumper q, heading psi) to the point p."""
    ux, uy = np.cos(psi), np.sin(psi)  # along the object's heading
    dx, dy = px - qx, py - qy
    # Object frame: a = along (0 at the front bumper, -length at the rear), b = left.
    a = np.clip(dx * ux + dy * uy, -length, 0.0)
    b = np.clip(-dx * uy + dy * ux, -half_w, half_w)
    return qx + a * ux - b * uy, qy + a * uy + b * ux


def nearest_body_point(
    point_xy: ArrayLike,
    obj_xy: ArrayLike,
    obj_heading_rad: ArrayLike,
    obj_length_m: ArrayLike,
    obj_width_m: ArrayLike,
) -> NDArray[np.float64]:
    """Nearest point of each object's body rectangle to each point, ``(n, m, 2)``.

    ``point_xy`` is ``(n, 2)``; the objects are ``(m,)`` (``obj_xy`` ``(m, 2)``). The body spans
    ``[-length, 0]`` along the heading from the front bumper centre ``obj_xy`` and
    ``[-width/2, width/2]`` across. A point inside the body is its own nearest point.
    """
    p = np.asarray(point_xy, dtype=float).reshape(-1, 2)
    q = np.asarray(obj_xy, dtype=float).reshape(-1, 2)
    x, y = _nearest_point(
        p[:, None, 0],
        p[:, None, 1],
        q[None, :, 0],
        q[None, :, 1],
        np.asarray(obj_heading_rad, dtype=float)[None, :],
        np.asarray(obj_length_m, dtype=float)[None, :],
        np.asarray(obj_width_m, dtype=float)[None, :] / 2.0,
    )
    return np.stack((x, y), axis=-1)


def radar(
    ego_xy: ArrayLike,
    ego_heading_rad: ArrayLike,
    ego_speed_mps: ArrayLike,
    obj_xy: ArrayLike,
    obj_heading_rad: ArrayLike,
    obj_speed_mps: ArrayLike,
    obj_length_m: ArrayLike,
    obj_width_m: ArrayLike,
    params: SensorParams,
    rng: np.random.Generator,
    exclude: ArrayLike | None = None,
) -> Detections:
    """Emulated forward radar of every ego against every object (dense ``n x m``).

    Measured from the ego's front bumper centre to the nearest point of the object's body
    rectangle. An object is detected when that nearest point is within ``radar_range_m`` and
    within ``+-radar_fov_deg / 2`` of the ego's heading, or, within ``radar_near_range_m``,
    of ``+-radar_near_fov_deg / 2`` (the near zone of a dual-zone radar). (Choosing the
    nearest point rather than "any part of the body" keeps every reported bearing inside the
    field of view; a vehicle whose nearest corner is just outside it is missed, as a radar at
    the edge of its beam may.) An ego whose bumper is inside an object's body (a collision)
    measures range 0, with the bearing and line of sight taken toward the body's centre.

    The range rate is the relative velocity ``v_obj - v_ego`` projected on the line of sight;
    for a rigid translating body the nearest point's distance changes at exactly that rate.
    Vehicles are treated as moving along their headings (no side slip; SUMO has none).

    Only pairs whose front bumpers are within ``radar_range_m + length + width / 2`` (no body
    point can be nearer than that bound allows) go through the body geometry, and those pairs
    are found by binning the objects in cells as wide as that reach (:func:`_binned_pairs`),
    so a large network costs about the vehicles each radar can reach, not ``n x m``.

    Noise (Gaussian, standard deviations in ``params``) and dropouts are drawn from ``rng``
    only for the terms that are switched on, one value per such pair in row-major order: range,
    bearing, range rate, dropout. The same seed and inputs give the same scan. A noisy range is
    clipped at 0.

    Parameters
    ----------
    ego_xy : (n, 2) array, ego_heading_rad, ego_speed_mps : (n,) arrays
    obj_xy : (m, 2) array, obj_heading_rad, obj_speed_mps, obj_length_m, obj_width_m : (m,)
    params : SensorParams
    rng : numpy.random.Generator
    exclude : (n,) int array, optional
        Column of each ego in the object arrays (``-1``: not among them), so an ego never
        detects itself.

    Returns
    -------
    Detections
    """
    ego_xy = np.asarray(ego_xy, dtype=float).reshape(-1, 2)
    obj_xy = np.asarray(obj_xy, dtype=float).reshape(-1, 2)
    n, m = ego_xy.shape[0], obj_xy.shape[0]
    ex = np.full(n, -1, dtype=np.intp) if exclude is None else np.asarray(exclude, dtype=np.intp)
    return radar_arrays(
        np.ascontiguousarray(ego_xy[:, 0]), np.ascontiguousarray(ego_xy[:, 1]),
        _floats(ego_heading_rad, n), _floats(ego_speed_mps, n),
        np.ascontiguousarray(obj_xy[:, 0]), np.ascontiguousarray(obj_xy[:, 1]),
        _floats(obj_heading_rad, m), _floats(obj_speed_mps, m), _floats(obj_length_m, m),
        _floats(obj_width_m, m), params, rng, ex.reshape(n),
    )  # fmt: skip


def _floats(values: ArrayLike, size: int) -> NDArray[np.float64]:
    return np.ascontiguousarray(np.asarray(values, dtype=float).reshape(size))


def radar_arrays(
    ego_x: NDArray[np.float64],
    ego_y: NDArray[np.float64],
    ego_heading_rad: NDArray[np.float64],
    ego_speed_mps: NDArray[np.float64],
    obj_x: NDArray[np.float64],
    obj_y: NDArray[np.float64],
    obj_heading_rad: NDArray[np.float64],
    obj_speed_mps: NDArray[np.float64],
    obj_length_m: NDArray[np.float64],
    obj_width_m: NDArray[np.float64],
    params: SensorParams,
    rng: np.random.Generator,
    exclude: NDArray[np.intp],
) -> Detections:
    """:func:`radar` on flat float64 arrays (``exclude`` -1 where an ego is not an object), the
    compiled path: the pairs and their geometry in two calls of Numba kernels, noise (when
    switched on) drawn from ``rng`` in between, in the same order as :func:`_radar_numpy`."""
    n, m = ego_x.size, obj_x.size
    if n * m < DENSE_PAIRS:  # rows of one array
        i, j = _dense_pairs(
            ego_x, ego_y, obj_x, obj_y, obj_length_m, obj_width_m, params.radar_range_m, exclude
        )
    else:
        reach = params.radar_range_m + obj_length_m + obj_width_m / 2.0
        i, j = _binned_pairs(ego_x, ego_y, obj_x, obj_y, reach, exclude)
    k = i.size
    noise = _NO_NOISE
    if (
        params.range_noise_m
        or params.bearing_noise_deg
        or params.range_rate_noise_mps
        or (params.dropout)
    ):  # one draw per pair and switched-on term: range, bearing, rate, dropout
        noise = np.zeros((4, k))
        if params.range_noise_m > 0.0:
            noise[0] = params.range_noise_m * rng.standard_normal(k)
        if params.bearing_noise_deg > 0.0:
            noise[1] = math.radians(params.bearing_noise_deg) * rng.standard_normal(k)
        if params.range_rate_noise_mps > 0.0:
            noise[2] = params.range_rate_noise_mps * rng.standard_normal(k)
        noise[3] = rng.random(k) if params.dropout > 0.0 else 1.0
    (ego, obj), (rho, theta, rate) = _scan_kernel(
        i, j, ego_x, ego_y, ego_heading_rad, ego_speed_mps, obj_x, obj_y, obj_heading_rad,
        obj_speed_mps, obj_length_m, obj_width_m, params.radar_range_m, *fov_of(params), noise,
        params.range_noise_m > 0.0, params.dropout,
    )  # fmt: skip
    return Detections((n, m), ego, obj, rho, theta, rate)


def fov_of(params: SensorParams) -> tuple[float, float, float]:
    """The scan's field of view: its half angle [rad], and the near zone's range [m] and half
    angle [rad]."""
    return (
        math.radians(params.radar_fov_deg) / 2.0,
        params.radar_near_range_m,
        math.radians(params.radar_near_fov_deg) / 2.0,
    )


# The noise-free scan's draws (range, bearing, rate, dropout) and yaw rate's: empty, so never
# written (and writable: a read-only array would compile the kernels a second time).
_NO_NOISE = np.zeros((4, 0))
_NO_YAW_NOISE = np.zeros(0)

# The kernels return few arrays: each one returned costs Numba about a microsecond.
_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _dense_pairs(ex, ey, ox, oy, length, width, radar_range, exclude):  # pragma: no cover
    """Every (ego, object) pair, row-major, whose front bumpers are within the object's reach
    (the dense branch of :func:`_gated_pairs`, less each ego's own column)."""
    n, m = ex.size, ox.size
    i = np.empty(n * m, dtype=np.intp)
    j = np.empty(n * m, dtype=np.intp)
    k = 0
    for e in range(n):
        for o in range(m):
            if o == exclude[e]:
                continue
            r = radar_range + length[o] + width[o] / 2.0
            if not (np.isfinite(ox[o]) and np.isfinite(oy[o]) and np.isfinite(r)):
                continue
            d2 = (ox[o] - ex[e]) ** 2
            d2 += (oy[o] - ey[e]) ** 2
            if d2 <= r * r:
                i[k] = e
                j[k] = o
                k += 1
    return np.stack((i[:k], j[:k]))


@_jit
def _scan_kernel(
    i, j, ex, ey, h_e, v_e, ox, oy, psi_o, v_o, len_o, width_o, radar_range, half_fov,
    near_range, half_near, noise, range_noise, dropout,
):  # pragma: no cover (compiled)  # fmt: skip
    """The geometry of :func:`_radar_numpy` pair by pair, the noise added, the seen kept."""
    k = i.size
    pairs = np.empty((2, k), dtype=np.intp)
    values = np.empty((3, k))
    noisy = noise.shape[1] > 0
    s = 0
    for p in range(k):
        e, o = i[p], j[p]
        px, py, h, v_ego = ex[e], ey[e], h_e[e], v_e[e]
        qx, qy, psi, length = ox[o], oy[o], psi_o[o], len_o[o]
        half_w = width_o[o] / 2.0
        ux, uy = np.cos(psi), np.sin(psi)
        dx, dy = px - qx, py - qy
        a = min(max(dx * ux + dy * uy, -length), 0.0)
        b = min(max(-dx * uy + dy * ux, -half_w), half_w)
        los_x = qx + a * ux - b * uy - px
        los_y = qy + a * uy + b * ux - py
        rho = np.hypot(los_x, los_y)
        if rho == 0.0:
            los_x = qx - 0.5 * length * np.cos(psi) - px
            los_y = qy - 0.5 * length * np.sin(psi) - py
        bearing = np.pi - np.mod(np.pi - (np.arctan2(los_y, los_x) - h), 2.0 * np.pi)
        los_norm = np.hypot(los_x, los_y)
        safe_norm = los_norm if los_norm > 0.0 else 1.0
        rel_vx = v_o[o] * np.cos(psi) - v_ego * np.cos(h)
        rel_vy = v_o[o] * np.sin(psi) - v_ego * np.sin(h)
        rate = (rel_vx * los_x + rel_vy * los_y) / safe_norm
        off = abs(bearing)
        seen = rho <= radar_range and np.isfinite(rate)
        seen = seen and (off <= half_fov or (rho <= near_range and off <= half_near))
        if noisy:
            if range_noise:
                rho = max(rho + noise[0, p], 0.0)
            bearing += noise[1, p]
            rate += noise[2, p]
            seen = seen and noise[3, p] >= dropout
        if seen:
            pairs[0, s], pairs[1, s] = e, o
            values[0, s], values[1, s], values[2, s] = rho, bearing, rate
            s += 1
    return pairs[:, :s].copy(), values[:, :s].copy()


def _radar_numpy(
    ego_xy: ArrayLike,
    ego_heading_rad: ArrayLike,
    ego_speed_mps: ArrayLike,
    obj_xy: ArrayLike,
    obj_heading_rad: ArrayLike,
    obj_speed_mps: ArrayLike,
    obj_length_m: ArrayLike,
    obj_width_m: ArrayLike,
    params: SensorParams,
    rng: np.random.Generator,
    exclude: ArrayLike | None = None,
) -> Detections:
    """The NumPy reference of :func:`radar` (tests/test_sensors_compiled.py)."""
    ego_xy = np.asarray(ego_xy, dtype=float).reshape(-1, 2)
    obj_xy = np.asarray(obj_xy, dtype=float).reshape(-1, 2)
    n, m = ego_xy.shape[0], obj_xy.shape[0]
    h_e = np.asarray(ego_heading_rad, dtype=float).reshape(n)
    v_e = np.asarray(ego_speed_mps, dtype=float).reshape(n)
    psi_o = np.asarray(obj_heading_rad, dtype=float).reshape(m)
    v_o = np.asarray(obj_speed_mps, dtype=float).reshape(m)
    len_o = np.asarray(obj_length_m, dtype=float).reshape(m)
    half_w_o = np.asarray(obj_width_m, dtype=float).reshape(m) / 2.0

    i, j = _gated_pairs(ego_xy, obj_xy, params.radar_range_m + len_o + half_w_o)
    if exclude is not None:
        ex_idx = np.asarray(exclude, dtype=int).reshape(n)
        keep = j != ex_idx[i]
        i, j = i[keep], j[keep]

    px, py, h, v_ego = ego_xy[i, 0], ego_xy[i, 1], h_e[i], v_e[i]
    qx, qy, psi, v_obj, length = obj_xy[j, 0], obj_xy[j, 1], psi_o[j], v_o[j], len_o[j]
    nx, ny = _nearest_point(px, py, qx, qy, psi, length, half_w_o[j])
    los_x, los_y = nx - px, ny - py
    rho = np.hypot(los_x, los_y)
    # Inside the body (rho = 0) the line of sight is undefined: look at the body's centre.
    inside = rho == 0.0
    los_x = np.where(inside, qx - 0.5 * length * np.cos(psi) - px, los_x)
    los_y = np.where(inside, qy - 0.5 * length * np.sin(psi) - py, los_y)
    bearing = _wrap(np.arctan2(los_y, los_x) - h)
    los_norm = np.hypot(los_x, los_y)
    safe_norm = np.where(los_norm > 0.0, los_norm, 1.0)
    rel_vx = v_obj * np.cos(psi) - v_ego * np.cos(h)
    rel_vy = v_obj * np.sin(psi) - v_ego * np.sin(h)
    range_rate = (rel_vx * los_x + rel_vy * los_y) / safe_norm  # 0 if the points coincide

    half_fov, near_range, half_near = fov_of(params)
    # NaN anywhere fails these comparisons, so a faulty input is simply not detected.
    off = np.abs(bearing)
    seen = (rho <= params.radar_range_m) & (
        (off <= half_fov) | ((rho <= near_range) & (off <= half_near))
    )
    seen &= np.isfinite(range_rate)

    k = i.size
    if params.range_noise_m > 0.0:
        rho = np.maximum(rho + params.range_noise_m * rng.standard_normal(k), 0.0)
    if params.bearing_noise_deg > 0.0:
        bearing = bearing + math.radians(params.bearing_noise_deg) * rng.standard_normal(k)
    if params.range_rate_noise_mps > 0.0:
        range_rate = range_rate + params.range_rate_noise_mps * rng.standard_normal(k)
    if params.dropout > 0.0:
        seen &= rng.random(k) >= params.dropout

    return Detections((n, m), i[seen], j[seen], rho[seen], bearing[seen], range_rate[seen])


DENSE_PAIRS = 4096  # below this many (ego, object) pairs the plain n x m test is cheaper


def _gated_pairs(
    ego_xy: NDArray[np.float64],
    obj_xy: NDArray[np.float64],
    reach_m: NDArray[np.float64],
    dense_below: int = DENSE_PAIRS,
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """The (ego, object) pairs, row-major, whose front bumpers are within ``reach_m[object]``.

    Below ``dense_below`` pairs every pair is tested; above, no ``n x m`` work: the objects
    are sorted along the axis they spread most along and each ego takes the run of them within
    the largest reach on that axis (a sorted search). The exact distance test then runs on the
    candidates only. NaN positions or reaches are never within reach. Same pairs, in the same
    order, either way.
    """
    n, m = ego_xy.shape[0], obj_xy.shape[0]
    fin = np.flatnonzero(np.isfinite(obj_xy).all(axis=1) & np.isfinite(reach_m))
    if n == 0 or fin.size == 0:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    if n * m < dense_below:  # every pair is a candidate
        i, j = np.divmod(np.arange(n * m), m)
    else:  # the objects within the largest reach along one axis
        axis = int(np.ptp(obj_xy[fin, 1]) > np.ptp(obj_xy[fin, 0]))
        order = fin[np.argsort(obj_xy[fin, axis], kind="stable")]
        u = obj_xy[order, axis]
        # a little wider than the largest reach, so that no rounding (or underflow) of the
        # exact squared-distance test below can pass a pair the window left out
        far = reach_m[fin].max() * (1.0 + 1e-12) + 1e-150
        first = np.searchsorted(u, ego_xy[:, axis] - far, "left")  # a NaN ego finds nothing
        count = np.searchsorted(u, ego_xy[:, axis] + far, "right") - first
        count = np.maximum(count, 0)
        i = np.repeat(np.arange(n), count)
        pos = np.repeat(first - (np.cumsum(count) - count), count) + np.arange(i.size)
        j = order[pos]
        row_major = np.argsort(i * m + j)
        i, j = i[row_major], j[row_major]
    d2 = (obj_xy[j, 0] - ego_xy[i, 0]) ** 2
    d2 += (obj_xy[j, 1] - ego_xy[i, 1]) ** 2
    near = d2 <= reach_m[j] ** 2
    return i[near], j[near]


@_jit
def _binned_pairs(ex, ey, ox, oy, reach, exclude):  # pragma: no cover (compiled)
    """The pairs of :func:`_gated_pairs`, compiled, less each ego's own column (``exclude``): the
    finite objects binned in square cells no narrower than the largest reach (a counting sort,
    at most about ``4 m`` cells), each ego's exact test run on the objects of the 3 x 3 cells
    its reach can touch, its pairs then put in column order. The same pairs in the same
    (row-major) order as the plain test."""
    n, m = ex.size, ox.size
    fin = np.empty(m, dtype=np.bool_)
    far = 0.0
    lo_x, hi_x, lo_y, hi_y = np.inf, -np.inf, np.inf, -np.inf
    for o in range(m):
        fin[o] = np.isfinite(ox[o]) and np.isfinite(oy[o]) and np.isfinite(reach[o])
        if fin[o]:
            far = max(far, abs(reach[o]))
            lo_x, hi_x = min(lo_x, ox[o]), max(hi_x, ox[o])
            lo_y, hi_y = min(lo_y, oy[o]), max(hi_y, oy[o])
    pairs = np.empty((2, max(4 * n, 16)), dtype=np.intp)
    if n == 0 or not fin.any():
        return pairs[:, :0].copy()
    # a little wider than the largest reach, so that no rounding (or underflow) of the exact
    # squared-distance test below can pass a pair the cells left out
    far = far * (1.0 + 1e-12) + 1e-150
    span_x, span_y = hi_x - lo_x, hi_y - lo_y
    nx = ny = 1  # one cell where a span or a reach's square overflows: every object tested
    width = far
    if np.isfinite(far * far) and np.isfinite(span_x) and np.isfinite(span_y):
        while (span_x / width + 1.0) * (span_y / width + 1.0) > 4.0 * m + 16.0:
            width *= 2.0
        nx, ny = int(span_x / width) + 1, int(span_y / width) + 1
    start = np.zeros(nx * ny + 1, dtype=np.intp)
    cell = np.full(m, -1, dtype=np.intp)
    for o in range(m):
        if fin[o]:
            cx = min(int((ox[o] - lo_x) / width), nx - 1) if nx > 1 else 0
            cy = min(int((oy[o] - lo_y) / width), ny - 1) if ny > 1 else 0
            cell[o] = cy * nx + cx
            start[cell[o] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    members = np.empty(start[nx * ny], dtype=np.intp)
    fill = start[: nx * ny].copy()
    for o in range(m):
        if cell[o] >= 0:
            members[fill[cell[o]]] = o
            fill[cell[o]] += 1
    near = np.empty(m, dtype=np.intp)
    k = 0
    for e in range(n):
        if not (np.isfinite(ex[e]) and np.isfinite(ey[e])):
            continue
        x0, x1, y0, y1 = 0, nx - 1, 0, ny - 1
        if nx > 1:
            x0 = int(max((ex[e] - far - lo_x) / width, -1.0))
            x1 = int(min((ex[e] + far - lo_x) / width, nx - 1.0))
        if ny > 1:
            y0 = int(max((ey[e] - far - lo_y) / width, -1.0))
            y1 = int(min((ey[e] + far - lo_y) / width, ny - 1.0))
        count = 0
        for cy in range(max(y0, 0), y1 + 1):
            for cx in range(max(x0, 0), x1 + 1):
                for t in range(start[cy * nx + cx], start[cy * nx + cx + 1]):
                    o = members[t]
                    if o == exclude[e]:
                        continue
                    d2 = (ox[o] - ex[e]) ** 2
                    d2 += (oy[o] - ey[e]) ** 2
                    if d2 <= reach[o] ** 2:
                        near[count] = o
                        count += 1
        found = np.sort(near[:count]) if count > 16 else near[:count]
        if count <= 16:  # few: an insertion sort
            for q in range(1, count):
                o, r = found[q], q
                while r > 0 and found[r - 1] > o:
                    found[r] = found[r - 1]
                    r -= 1
                found[r] = o
        if k + count > pairs.shape[1]:
            grown = np.empty((2, max(2 * pairs.shape[1], k + count)), dtype=np.intp)
            grown[:, :k] = pairs[:, :k]
            pairs = grown
        for q in range(count):
            pairs[0, k], pairs[1, k] = e, found[q]
            k += 1
    return pairs[:, :k].copy()


class YawRateSensor:
    """Yaw rate of ``n`` vehicles from their sampled headings, filtered like a real sensor.

    Each step the raw rate is the wrapped heading difference over the step,
    ``omega_raw = wrap(h_k - h_{k-1}) / dt`` (so crossing +-pi does not spike), plus optional
    white noise of standard deviation ``yaw_rate_noise_radps``. It then passes a low-pass of
    ``yaw_filter_order`` identical first-order sections in cascade, each
    ``tau_s d(y)/dt = u - y`` with ``tau_s = tau / order`` (``tau = yaw_filter_time_constant_s``;
    ``tau = 0`` passes the raw rate through), discretised exactly for an input held over the
    step: ``y_k = y_{k-1} + (1 - exp(-dt / tau_s)) (u_k - y_{k-1})``. Either order has DC gain 1
    (a steady curve reads its true rate) and mean lag ``tau``. Order 1 is the classic
    first-order sensor filter, settling to 2 % in ``3.9 tau``; order 2 (the default) settles in
    ``2.9 tau`` and rolls off the step-to-step heading jitter that SUMO produces (its heading is
    the back-to-front direction on a polyline lane whose vertices netconvert writes to 1 cm),
    which a first-order filter passes at about ``2 e / tau`` for a heading error ``e``: on an
    R = 250 m arc at 30 m/s with 1 cm vertices, 1.7 % (order 1) against 0.8 % (order 2).

    The first :meth:`update` only records the heading and returns 0; the second seeds the
    filter with its raw rate (a sensor that was running before the simulation started), so a
    vehicle inserted on a curve does not see a start-up transient. A NaN heading (a read fault)
    leaves that vehicle's state untouched and returns its last output.
    """

    VEHICLE_STATE = ("_heading", "_stages", "_seeded")  # per vehicle on the last axis

    def __init__(
        self,
        n: int,
        params: SensorParams,
        dt_s: float,
        rng: np.random.Generator | None = None,
    ) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.n = int(n)
        self.params = params
        self.dt_s = float(dt_s)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        order = params.yaw_filter_order
        tau_section = params.yaw_filter_time_constant_s / order
        self.alpha = 1.0 if tau_section == 0.0 else 1.0 - math.exp(-self.dt_s / tau_section)
        self._heading = np.full(self.n, np.nan)
        self._stages = np.zeros((order, self.n))  # the last stage is the output
        self._seeded = np.zeros(self.n, dtype=bool)

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Forget the history of the vehicles in ``mask`` (all if None), e.g. a reused slot."""
        sel = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self._heading[sel] = np.nan
        self._stages[:, sel] = 0.0
        self._seeded[sel] = False

    @property
    def yaw_rate_radps(self) -> NDArray[np.float64]:
        """The last filtered output (a copy)."""
        return self._stages[-1].copy()

    def update(self, heading_rad: ArrayLike) -> NDArray[np.float64]:
        """Take this step's headings ``(n,)`` [rad]; return the filtered yaw rate [rad/s]."""
        h = np.asarray(heading_rad, dtype=float).reshape(self.n)
        ok = np.isfinite(h)
        have_prev = ok & np.isfinite(self._heading)
        raw = np.where(have_prev, _wrap(h - np.where(have_prev, self._heading, 0.0)), 0.0)
        raw = raw / self.dt_s
        if self.params.yaw_rate_noise_radps > 0.0:
            raw = raw + self.params.yaw_rate_noise_radps * self.rng.standard_normal(self.n)
        seed_now = have_prev & ~self._seeded
        _cascade(self._stages, self.alpha, raw, have_prev, seed_now)
        self._seeded |= have_prev
        self._heading = np.where(ok, h, self._heading)
        return self._stages[-1].copy()


def _cascade(
    stages: NDArray[np.float64],
    alpha: float,
    u: NDArray[np.float64],
    take: NDArray[np.bool_],
    seed: NDArray[np.bool_],
) -> None:
    """One step of the sensor's low-pass cascade, in place: sections in ``stages`` (order, n)."""
    raw = u
    for k in range(stages.shape[0]):  # over filter sections (1 or 2), not vehicles
        y = stages[k]
        stages[k] = np.where(seed, raw, np.where(take, y + alpha * (u - y), y))
        u = stages[k]


class CurvatureEstimator:
    """Road curvature ``C = omega / v`` (paper eq. 5) from the yaw-rate sensor, for ``n`` egos.

    The filtered yaw rate lags the true one by about ``tau``; dividing it by the *current* speed
    overstates C while the ego brakes hard (by ``v(t - tau) / v(t)``: fourfold near a stop from
    a full brake), which bends the predicted path off the lane. The speed therefore passes
    through the same filter, so numerator and denominator carry the same lag. Below
    ``min_speed_for_curvature_mps`` the quotient is ill-conditioned and the last curvature is
    held: a car that stops on a curve is still on it.
    """

    VEHICLE_STATE = ("_speed", "_seeded", "_c")
    VEHICLE_PARTS = ("yaw",)

    def __init__(
        self, n: int, params: SensorParams, dt_s: float, rng: np.random.Generator | None = None
    ) -> None:
        self.params = params
        self.yaw = YawRateSensor(n, params, dt_s, rng)
        self._speed = np.zeros((params.yaw_filter_order, n))
        self._seeded = np.zeros(n, dtype=bool)
        self._c = np.zeros(n)

    def update(self, heading_rad: ArrayLike, speed_mps: ArrayLike) -> NDArray[np.float64]:
        """This step's headings and speeds ``(n,)``; returns the curvature [1/m], left positive.

        One call of a Numba kernel (the yaw-rate sensor's step included); :meth:`_update_numpy`
        is its NumPy reference."""
        yaw, n = self.yaw, self._c.size
        h = np.asarray(heading_rad, dtype=float).reshape(n)
        v = np.asarray(speed_mps, dtype=float).reshape(n)
        noise = _NO_YAW_NOISE
        if yaw.params.yaw_rate_noise_radps > 0.0:
            noise = yaw.params.yaw_rate_noise_radps * yaw.rng.standard_normal(n)
        _curvature_kernel(
            h, v, noise, yaw._heading, yaw._stages, yaw._seeded, self._speed, self._seeded,
            self._c, yaw.alpha, yaw.dt_s, self.params.min_speed_for_curvature_mps,
        )  # fmt: skip
        return self._c.copy()

    def _update_numpy(self, heading_rad: ArrayLike, speed_mps: ArrayLike) -> NDArray[np.float64]:
        """The NumPy reference of :meth:`update` (tests/test_sensors_compiled.py)."""
        omega = self.yaw.update(heading_rad)
        v = np.asarray(speed_mps, dtype=float).reshape(self._c.shape)
        ok = np.isfinite(v)
        _cascade(self._speed, self.yaw.alpha, np.where(ok, v, 0.0), ok, ok & ~self._seeded)
        self._seeded |= ok
        fresh = curvature(omega, self._speed[-1], self.params)
        moving = self._seeded & (np.abs(self._speed[-1]) >= self.params.min_speed_for_curvature_mps)
        self._c = np.where(moving, fresh, self._c)
        return self._c.copy()


def curvature(
    yaw_rate_radps: ArrayLike, speed_mps: ArrayLike, params: SensorParams
) -> NDArray[np.float64]:
    """Road curvature from yaw rate, ``C = omega / v = 1 / R`` (paper eq. 5), left positive [1/m].

    Guards: 0 (a straight road, the limit of the compensation) where ``|v|`` is below
    ``params.min_speed_for_curvature_mps`` or either input is not finite.
    """
    omega = np.asarray(yaw_rate_radps, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    ok = np.isfinite(omega) & np.isfinite(v) & (np.abs(v) >= params.min_speed_for_curvature_mps)
    ok &= np.abs(v) > 0.0
    safe_v = np.where(ok, v, 1.0)
    return np.where(ok, omega / safe_v, 0.0)


@_jit
def _cascade_one(stages, e, alpha, u, take, seed):  # pragma: no cover (compiled)
    """:func:`_cascade` for vehicle ``e``; returns the output section's new value."""
    raw = u
    for k in range(stages.shape[0]):
        y = stages[k, e]
        if seed:
            y = raw
        elif take:
            y = y + alpha * (u - y)
        stages[k, e] = y
        u = y
    return u


@_jit
def _curvature_kernel(
    h, v, noise, prev_h, stages, yaw_seeded, speed_stages, seeded, c, alpha, dt, min_speed
):  # pragma: no cover (compiled)
    """:meth:`CurvatureEstimator._update_numpy` vehicle by vehicle, the state updated in place."""
    for e in range(h.size):
        ok = np.isfinite(h[e])
        have_prev = ok and np.isfinite(prev_h[e])
        raw = 0.0
        if have_prev:
            raw = np.pi - np.mod(np.pi - (h[e] - prev_h[e]), 2.0 * np.pi)
        raw = raw / dt
        if noise.size:
            raw = raw + noise[e]
        omega = _cascade_one(stages, e, alpha, raw, have_prev, have_prev and not yaw_seeded[e])
        yaw_seeded[e] = yaw_seeded[e] or have_prev
        if ok:
            prev_h[e] = h[e]
        ok_v = np.isfinite(v[e])
        u = v[e] if ok_v else 0.0
        vs = _cascade_one(speed_stages, e, alpha, u, ok_v, ok_v and not seeded[e])
        seeded[e] = seeded[e] or ok_v
        if seeded[e] and abs(vs) >= min_speed:
            fine = np.isfinite(omega) and np.isfinite(vs) and abs(vs) > 0.0
            c[e] = omega / vs if fine else 0.0
