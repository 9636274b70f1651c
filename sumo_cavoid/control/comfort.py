"""ISO 15622 comfort limits for ACC (docs/method.md section 9); the share of time beyond them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

# ISO 15622:2018 as reported by secondary sources (docs/method.md section 9): the limits hold below
# LOW_SPEED_MPS and above HIGH_SPEED_MPS and are interpolated linearly in between.
LOW_SPEED_MPS = 5.0  # [m/s]
HIGH_SPEED_MPS = 20.0  # [m/s]
ACCEL_LOW_MPS2, ACCEL_HIGH_MPS2 = 4.0, 2.0  # largest acceleration [m/s^2]
DECEL_LOW_MPS2, DECEL_HIGH_MPS2 = 5.0, 3.5  # largest deceleration (positive number) [m/s^2]
JERK_LOW_MPS3, JERK_HIGH_MPS3 = 5.0, 2.5  # largest |jerk| [m/s^3]

# A sample exactly at a limit is within it; this margin keeps rounding from counting it.
_EXCEED_MARGIN = 1e-9


@dataclass(frozen=True)
class ComfortLimits:
    """Speed-dependent comfort limits, arrays shaped like the speed they were computed for."""

    accel_mps2: NDArray[np.float64]  # largest acceleration, > 0
    decel_mps2: NDArray[np.float64]  # largest deceleration, as a positive number
    jerk_mps3: NDArray[np.float64]  # largest |da/dt|


def _interp(speed: NDArray[np.float64], low: float, high: float) -> NDArray[np.float64]:
    return np.interp(speed, [LOW_SPEED_MPS, HIGH_SPEED_MPS], [low, high])


def comfort_limits(speed_mps: ArrayLike) -> ComfortLimits:
    """ISO 15622 acceleration, deceleration and jerk limits at ``speed_mps``.

    Linear between 5 m/s and 20 m/s, constant outside (``np.interp`` holds the end values).
    A non-finite speed gets the strictest (high-speed) limits.
    """
    v = np.asarray(speed_mps, dtype=float)
    v = np.where(np.isfinite(v), v, HIGH_SPEED_MPS)
    return ComfortLimits(
        accel_mps2=_interp(v, ACCEL_LOW_MPS2, ACCEL_HIGH_MPS2),
        decel_mps2=_interp(v, DECEL_LOW_MPS2, DECEL_HIGH_MPS2),
        jerk_mps3=_interp(v, JERK_LOW_MPS3, JERK_HIGH_MPS3),
    )


def comfort_exceed_share(speed_mps: ArrayLike, accel_mps2: ArrayLike, dt_s: float) -> float:
    """Share of samples at which acceleration, deceleration or jerk exceeds the ISO 15622 limits.

    Parameters
    ----------
    speed_mps, accel_mps2 : array_like
        Time series of the same shape; axis 0 is time (further axes, e.g. vehicles, are pooled).
    dt_s : float
        Sample interval [s]; jerk is ``(a[k] - a[k-1]) / dt_s`` and is judged at sample ``k``
        against the limit at that sample's speed (the first sample has no jerk).

    Returns
    -------
    float
        In ``[0, 1]``; samples with a non-finite speed or acceleration are left out, and 0.0 is
        returned when no sample is left.
    """
    v = np.asarray(speed_mps, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    if v.shape != a.shape:
        raise ValueError(f"speed and accel shapes differ: {v.shape} vs {a.shape}")
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s must be a positive number, got {dt_s!r}")
    if a.size == 0:
        return 0.0
    valid = np.isfinite(v) & np.isfinite(a)
    lim = comfort_limits(v)
    with np.errstate(invalid="ignore"):
        beyond = (a > lim.accel_mps2 + _EXCEED_MARGIN) | (-a > lim.decel_mps2 + _EXCEED_MARGIN)
        if a.shape[0] > 1:
            jerk = np.abs(np.diff(a, axis=0)) / dt_s
            beyond[1:] |= jerk > lim.jerk_mps3[1:] + _EXCEED_MARGIN
    count = int(np.count_nonzero(valid))
    if count == 0:
        return 0.0
    return float(np.count_nonzero(beyond & valid)) / count
