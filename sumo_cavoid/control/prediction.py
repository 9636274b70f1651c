"""Horizon prediction of ego and leader motion and of the gap between them (paper eqs. 9-14)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def horizon_times(horizon_s: float, dt_s: float) -> FloatArray:
    """Prediction instants ``t_i = i dt``, ``i = 1..N``, ``N = round(T / dt)`` (eq. 9)."""
    steps = round(horizon_s / dt_s)
    return np.arange(1, steps + 1, dtype=float) * dt_s


def limited_motion(
    v0_mps: ArrayLike, accel_mps2: ArrayLike, t_s: ArrayLike, v_limit_mps: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Closed-form motion under a constant acceleration until a speed limit, then at that speed.

    The plain formulas of eqs. 10-11 (``v = v0 + a t``, ``s = v0 t + a t^2 / 2``) would drive a
    braking vehicle backwards after it stops, and an accelerating one past its top speed. Here
    the acceleration acts only until ``t_lim = (v_lim - v0) / a`` and the speed is held after:
    ``tau = min(t, t_lim)``, ``v = v0 + a tau``, ``s = v t - a tau^2 / 2`` (which equals
    ``v0 tau + a tau^2 / 2 + v (t - tau)``). ``v_limit_mps`` is the speed the vehicle can reach
    in the direction of ``a``: 0 when braking, the cap when accelerating (ignored for a = 0).

    Parameters
    ----------
    v0_mps, accel_mps2, t_s, v_limit_mps : array_like
        Broadcast together; typically ``(n, 1)`` states against ``(N,)`` times.

    Returns
    -------
    v_mps, s_m, tau_s : ndarray
        Speed and distance travelled at ``t_s``, and the time ``tau`` the acceleration acted.
    """
    v0 = np.asarray(v0_mps, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    t = np.asarray(t_s, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_lim = (np.asarray(v_limit_mps, dtype=float) - v0) / a
    # a = 0 never reaches a limit; a limit already passed in a's direction acts at once.
    t_lim = np.where(a == 0, np.inf, np.maximum(t_lim, 0.0))
    tau = np.minimum(t, t_lim)
    v = v0 + a * tau
    s = v * t - 0.5 * a * tau * tau
    return v, s, tau


def ego_motion(
    v1_mps: ArrayLike, accel_mps2: ArrayLike, t_s: ArrayLike, v_cap_mps: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Ego speed ``v1(t_i)`` and distance ``s1(t_i)`` under a candidate acceleration (eqs. 10-11).

    Braking stops the ego at 0 and it stays stopped; accelerating stops at ``v_cap_mps``
    (``v_max = 1.1 v_des`` of eq. 21, or the current speed when that is already higher).
    """
    a = np.asarray(accel_mps2, dtype=float)
    v, s, _ = limited_motion(v1_mps, a, t_s, np.where(a > 0, v_cap_mps, 0.0))
    return v, s


def leader_displacement(
    v2_mps: ArrayLike, t_s: ArrayLike, a2_mps2: ArrayLike | None = None
) -> FloatArray:
    """Leader's distance ``s2(t_i)`` travelled (eq. 12).

    ``a2_mps2=None`` (or 0) is the paper's constant-speed leader, ``s2 = v2 t``; a measured
    constant acceleration is the switchable improvement of docs/method.md section 3: a braking
    leader stops and stays stopped, an accelerating one is not capped.
    """
    v2 = np.asarray(v2_mps, dtype=float)
    t = np.asarray(t_s, dtype=float)
    if a2_mps2 is None:
        return v2 * t
    a2 = np.asarray(a2_mps2, dtype=float)
    _, s, _ = limited_motion(v2, a2, t, np.where(a2 > 0, np.inf, 0.0))
    return s


def predicted_gap(s0_m: ArrayLike, s1_m: ArrayLike, s2_m: ArrayLike) -> FloatArray:
    """Predicted gap ``s_i = s0 - (s1(t_i) - s2(t_i))`` (eqs. 13-14)."""
    return np.asarray(s0_m, dtype=float) - (np.asarray(s1_m) - np.asarray(s2_m))


def max_accel_within_reach(
    v1_mps: ArrayLike, v_cap_mps: ArrayLike, t_s: ArrayLike, reach_m: ArrayLike
) -> FloatArray:
    """Largest constant acceleration whose ego distance stays within ``reach_m`` at each ``t_i``.

    Inverts :func:`ego_motion` in closed form. ``s1(t_i; a)`` is continuous and non-decreasing in
    ``a`` for every ``t_i``, so ``{a : s1(t_i; a) <= L_i for all i}`` is ``(-inf, a_max]`` with
    ``a_max = min_i A_i`` and ``A_i`` the root of ``s1(t_i; a) = L_i`` in the regime ``L_i``
    falls in: stopped before ``t_i`` (``s1 = v1^2 / (2 |a|)``), still accelerating
    (``s1 = v1 t + a t^2 / 2``), or capped before ``t_i``
    (``s1 = v_c t - (v_c - v1)^2 / (2 a)``). ``L_i < 0`` gives ``-inf`` (no acceleration fits),
    ``L_i >= v_c t_i`` gives ``+inf``. With ``L_i = s0 + s2(t_i) - d_s`` this is the feasible
    upper end of eq. 20.

    Parameters
    ----------
    v1_mps, v_cap_mps : array_like, shape (n,)
        Ego speed (>= 0) and speed cap (>= v1).
    t_s : array_like, shape (N,)
        Prediction instants (> 0).
    reach_m : array_like, shape (n, N)
        Allowed ego travel ``L_i``.

    Returns
    -------
    ndarray, shape (n,)
    """
    v1 = np.asarray(v1_mps, dtype=float)
    vc = np.asarray(v_cap_mps, dtype=float)
    t = np.asarray(t_s, dtype=float)
    L = np.asarray(reach_m, dtype=float)
    # rows in blocks: (n, N) temporaries above NumPy's 256 KiB elision threshold are slow
    rows = max(1, _BLOCK_ELEMS // max(1, t.size))
    if v1.shape[0] > rows:
        return np.concatenate(
            [
                _max_accel(v1[i : i + rows, None], vc[i : i + rows, None], t, L[i : i + rows])
                for i in range(0, v1.shape[0], rows)
            ]
        )
    return _max_accel(v1[:, None], vc[:, None], t, L)


_BLOCK_ELEMS = 16_384


def _max_accel(v1: FloatArray, vc: FloatArray, t: FloatArray, L: FloatArray) -> FloatArray:
    s_stop = 0.5 * v1 * t  # s1 at a = -v1 / t: stops exactly at t
    s_cap = 0.5 * (v1 + vc) * t  # s1 at a = (vc - v1) / t: reaches the cap exactly at t
    with np.errstate(divide="ignore", invalid="ignore"):
        a_stop = -v1 * (v1 / (2.0 * L))  # not v1^2 / 2L: v1^2 underflows to 0, and 0 / 0 at L = 0
        a_lin = 2.0 * (L - v1 * t) / (t * t)
        a_cap = (vc - v1) ** 2 / (2.0 * (vc * t - L))
    a = np.where(L < s_stop, a_stop, np.where(L <= s_cap, a_lin, a_cap))
    a = np.where(L >= vc * t, np.inf, a)
    a = np.where(L < 0, -np.inf, a)
    return a.min(axis=1)
