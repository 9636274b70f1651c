"""Desired safety distance d_des of the paper's spacing policy (Yin et al. 2022, eqs. 1-4)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray


class SpacingParams(Protocol):
    """The fields of :class:`sumo_cavoid.control.params.PlannerParams` that the spacing policy
    reads."""

    t_h_s: float
    d0_m: float
    k_buffer_s: float
    d_min_m: float
    d_max_m: float


def desired_distance(
    v1_mps: ArrayLike, v2_mps: ArrayLike, params: SpacingParams
) -> NDArray[np.float64]:
    """Desired bumper-to-bumper distance to the leader, eqs. 1-4.

    ``d_des = sat(t_h v1 + d0 - k dv, d_min, d_max)`` with ``dv = v2 - v1`` (leader minus ego,
    the radar's range rate): while closing ``dv < 0``, so the buffer term ``-k dv`` enlarges the
    distance (eq. 3); eq. 4 saturates it to ``[d_min, d_max]``.

    Parameters
    ----------
    v1_mps, v2_mps : array_like
        Ego and leader speeds [m/s], broadcast against each other.
    params : SpacingParams
        ``t_h_s`` (time headway), ``d0_m`` (standstill distance), ``k_buffer_s`` (the paper's
        ``k``), ``d_min_m`` and ``d_max_m`` (saturation).

    Returns
    -------
    ndarray
        ``d_des`` [m]; NaN where an input is NaN.
    """
    v1 = np.asarray(v1_mps, dtype=float)
    v2 = np.asarray(v2_mps, dtype=float)
    dv = v2 - v1  # eq. 3: range rate, negative while closing
    d = params.t_h_s * v1 + params.d0_m - params.k_buffer_s * dv  # eqs. 1-3
    return np.clip(d, params.d_min_m, params.d_max_m)  # eq. 4: saturation (NaN stays NaN)
