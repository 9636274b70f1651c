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
from numpy.typing import ArrayLike, NDArray

from sumo_cavoid import config


@dataclasses.dataclass(frozen=True)
class SensorParams:
    """The scenario's ``[sensors]`` table: radar, yaw-rate sensor and target tracking.

    Attributes
    ----------
    radar_range_m : float
        Maximum detection range [m]; 200 m is typical of a 77 GHz long-range ACC radar.
    radar_fov_deg : float
        Full horizontal field of view [deg] (+-10 deg for 20), centred on the ego's heading.
    range_noise_m, range_rate_noise_mps, bearing_noise_deg : float
        Standard deviations of zero-mean Gaussian measurement noise [m, m/s, deg]; 0 = ideal.
    dropout : float
        Probability that a detection that would be made is missing this step (independent per
        ego, object and step).
    yaw_rate_noise_radps : float
        Standard deviation of white noise on the raw yaw-rate measurement [rad/s], before the
        sensor's low-pass filter.
    yaw_filter_time_constant_s : float
        Time constant ``tau`` [s] of the yaw-rate sensor's first-order low-pass filter; 0 = no
        filter. SUMO's heading is the direction from the vehicle's back to its front on a
        polyline lane, so its step-to-step difference is ripply at shape points; 1 s keeps the
        curvature within about 1 % on a densely sampled R = 250 m arc while letting a curve entry
        settle in a few seconds.
    target_hold_s : float
        How long a lost target is predicted forward before it is dropped [s].
    min_speed_for_curvature_mps : float
        Below this ego speed the curvature ``omega / v`` is reported as 0 (straight): the
        quotient is ill-conditioned near standstill, where the curve hardly matters anyway.
    """

    radar_range_m: float = 200.0
    radar_fov_deg: float = 20.0
    range_noise_m: float = 0.0
    range_rate_noise_mps: float = 0.0
    bearing_noise_deg: float = 0.0
    dropout: float = 0.0
    yaw_rate_noise_radps: float = 0.0
    yaw_filter_time_constant_s: float = 1.0
    target_hold_s: float = 0.5
    min_speed_for_curvature_mps: float = 2.0

    def problems(self) -> list[tuple[str, str]]:
        """Range checks, as ``(field, message)`` pairs (see :func:`sumo_cavoid.config.build`)."""
        return [
            *config.positive(self, "radar_range_m"),
            *config.within(self, "radar_fov_deg", 1e-9, 360.0),
            *config.non_negative(
                self,
                "range_noise_m",
                "range_rate_noise_mps",
                "bearing_noise_deg",
                "yaw_rate_noise_radps",
                "yaw_filter_time_constant_s",
                "target_hold_s",
                "min_speed_for_curvature_mps",
            ),
            *config.within(self, "dropout", 0.0, 1.0),
        ]

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None) -> SensorParams:
        """Build from the scenario's ``[sensors]`` table, with validation (``config.build``)."""
        return config.build(cls, table, "sensors")


@dataclasses.dataclass(frozen=True)
class Detections:
    """One radar scan: ``(n, m)`` arrays, row = ego, column = object.

    Entries where ``valid`` is False (out of range or field of view, the ego itself, a dropout,
    a NaN input) hold NaN in the three measurement arrays.

    Attributes
    ----------
    valid : bool array
    range_m : float array
        Straight-line distance from the ego's front bumper centre to the nearest point of the
        object's body [m] (bumper to bumper for a vehicle straight ahead).
    bearing_rad : float array
        Direction of that point relative to the ego's heading, left positive [rad].
    range_rate_mps : float array
        Relative velocity along the line of sight [m/s], negative while closing (paper's
        ``dv = v2 - v1`` for a leader straight ahead).
    """

    valid: NDArray[np.bool_]
    range_m: NDArray[np.float64]
    bearing_rad: NDArray[np.float64]
    range_rate_mps: NDArray[np.float64]

    @property
    def shape(self) -> tuple[int, int]:
        return self.valid.shape  # type: ignore[return-value]


def _wrap(angle_rad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Wrap to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - angle_rad, 2.0 * np.pi)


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
    p = np.asarray(point_xy, dtype=float)[:, None, :]  # (n, 1, 2)
    q = np.asarray(obj_xy, dtype=float)[None, :, :]  # (1, m, 2)
    psi = np.asarray(obj_heading_rad, dtype=float)[None, :]
    length = np.asarray(obj_length_m, dtype=float)[None, :]
    half_w = np.asarray(obj_width_m, dtype=float)[None, :] / 2.0
    ux, uy = np.cos(psi), np.sin(psi)  # along the object's heading
    dx = p[..., 0] - q[..., 0]
    dy = p[..., 1] - q[..., 1]
    # Object frame: a = along (0 at the front bumper, -length at the rear), b = left.
    a = np.clip(dx * ux + dy * uy, -length, 0.0)
    b = np.clip(-dx * uy + dy * ux, -half_w, half_w)
    return np.stack((q[..., 0] + a * ux - b * uy, q[..., 1] + a * uy + b * ux), axis=-1)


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
    within ``+-radar_fov_deg / 2`` of the ego's heading. (Choosing the nearest point rather than
    "any part of the body" keeps every reported bearing inside the field of view; a vehicle
    whose nearest corner is just outside it is missed, as a narrow-beam radar at the edge of its
    beam may.) An ego whose bumper is inside an object's body (a collision) measures range 0,
    with the bearing and line of sight taken toward the body's centre.

    The range rate is the relative velocity ``v_obj - v_ego`` projected on the line of sight;
    for a rigid translating body the nearest point's distance changes at exactly that rate.
    Vehicles are treated as moving along their headings (no side slip; SUMO has none).

    Noise (Gaussian, standard deviations in ``params``) and dropouts are drawn from ``rng``
    only for the terms that are switched on, as ``(n, m)`` arrays in a fixed order: range,
    bearing, range rate, dropout; the same seed and inputs give the same scan. A noisy range is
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
    h = np.asarray(ego_heading_rad, dtype=float).reshape(n)[:, None]
    v_ego = np.asarray(ego_speed_mps, dtype=float).reshape(n)[:, None]
    psi = np.asarray(obj_heading_rad, dtype=float).reshape(m)
    v_obj = np.asarray(obj_speed_mps, dtype=float).reshape(m)
    length = np.asarray(obj_length_m, dtype=float).reshape(m)
    width = np.asarray(obj_width_m, dtype=float).reshape(m)

    near = nearest_body_point(ego_xy, obj_xy, psi, length, width)
    los_x = near[..., 0] - ego_xy[:, None, 0]
    los_y = near[..., 1] - ego_xy[:, None, 1]
    rho = np.hypot(los_x, los_y)
    # Inside the body (rho = 0) the line of sight is undefined: look at the body's centre.
    inside = rho == 0.0
    if np.any(inside):
        cx = obj_xy[None, :, 0] - 0.5 * length * np.cos(psi) - ego_xy[:, None, 0]
        cy = obj_xy[None, :, 1] - 0.5 * length * np.sin(psi) - ego_xy[:, None, 1]
        los_x = np.where(inside, cx, los_x)
        los_y = np.where(inside, cy, los_y)
    bearing = _wrap(np.arctan2(los_y, los_x) - h)
    los_norm = np.hypot(los_x, los_y)
    with np.errstate(invalid="ignore", divide="ignore"):
        ex, ey = los_x / los_norm, los_y / los_norm
    rel_vx = v_obj * np.cos(psi) - v_ego * np.cos(h)
    rel_vy = v_obj * np.sin(psi) - v_ego * np.sin(h)
    range_rate = rel_vx * ex + rel_vy * ey
    range_rate = np.where(los_norm > 0.0, range_rate, 0.0)  # coincident centres: no direction

    half_fov = math.radians(params.radar_fov_deg) / 2.0
    # NaN anywhere fails these comparisons, so a faulty input is simply not detected.
    valid = (rho <= params.radar_range_m) & (np.abs(bearing) <= half_fov)
    valid &= np.isfinite(range_rate)
    if exclude is not None:
        ex_idx = np.asarray(exclude, dtype=int).reshape(n)
        rows = np.flatnonzero((ex_idx >= 0) & (ex_idx < m))
        valid[rows, ex_idx[rows]] = False

    if params.range_noise_m > 0.0:
        rho = np.maximum(rho + params.range_noise_m * rng.standard_normal((n, m)), 0.0)
    if params.bearing_noise_deg > 0.0:
        bearing = bearing + math.radians(params.bearing_noise_deg) * rng.standard_normal((n, m))
    if params.range_rate_noise_mps > 0.0:
        range_rate = range_rate + params.range_rate_noise_mps * rng.standard_normal((n, m))
    if params.dropout > 0.0:
        valid &= rng.random((n, m)) >= params.dropout

    nan = np.float64(np.nan)
    return Detections(
        valid=valid,
        range_m=np.where(valid, rho, nan),
        bearing_rad=np.where(valid, bearing, nan),
        range_rate_mps=np.where(valid, range_rate, nan),
    )


class YawRateSensor:
    """Yaw rate of ``n`` vehicles from their sampled headings, filtered like a real sensor.

    Each step the raw rate is the wrapped heading difference over the step,
    ``omega_raw = wrap(h_k - h_{k-1}) / dt`` (so crossing +-pi does not spike), plus optional
    white noise of standard deviation ``yaw_rate_noise_radps``. It then passes a first-order
    low-pass ``tau d(omega)/dt = omega_raw - omega``, discretised exactly for a raw rate held over
    the step: ``omega_k = omega_{k-1} + (1 - exp(-dt/tau)) (omega_raw - omega_{k-1})``
    (``tau = yaw_filter_time_constant_s``; ``tau = 0`` passes the raw rate through). Its DC gain
    is 1, so on a steady curve the output settles to the true rate; the settling time to 2 % is
    about ``4 tau``.

    The first :meth:`update` only records the heading and returns 0; the second seeds the
    filter with its raw rate (a sensor that was running before the simulation started), so a
    vehicle inserted on a curve does not see a start-up transient. A NaN heading (a read fault)
    leaves that vehicle's state untouched and returns its last output.
    """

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
        tau = params.yaw_filter_time_constant_s
        self.alpha = 1.0 if tau == 0.0 else 1.0 - math.exp(-self.dt_s / tau)
        self._heading = np.full(self.n, np.nan)
        self._rate = np.zeros(self.n)
        self._seeded = np.zeros(self.n, dtype=bool)

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Forget the history of the vehicles in ``mask`` (all if None), e.g. a reused slot."""
        sel = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self._heading[sel] = np.nan
        self._rate[sel] = 0.0
        self._seeded[sel] = False

    @property
    def yaw_rate_radps(self) -> NDArray[np.float64]:
        """The last filtered output (a copy)."""
        return self._rate.copy()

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
        filtered = self._rate + self.alpha * (raw - self._rate)
        self._rate = np.where(seed_now, raw, np.where(have_prev, filtered, self._rate))
        self._seeded |= have_prev
        self._heading = np.where(ok, h, self._heading)
        return self._rate.copy()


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
