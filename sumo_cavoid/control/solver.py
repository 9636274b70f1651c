"""Compiled global minimiser of the planner's objective J (eqs. 15-22), vehicle by vehicle.

:class:`sumo_cavoid.control.planner.FollowProblem` states J in NumPy; this module evaluates the
same J and searches it with Numba-compiled loops, because the search is sequential per vehicle
(a grid, Newton steps, a branch and bound over kinks) and in NumPy the per-call overhead and
the passes over ``(vehicles, horizon)`` temporaries cost several times the arithmetic. The inputs
are the plain per-vehicle scalars of the prediction (eqs. 9-14, one row of ``x`` per vehicle)
and the :class:`Constants` they share, so nothing of size ``(vehicles, horizon)`` is built.

One evaluation of J is two loops over the horizon that LLVM runs in SIMD lanes: the first
predicts the ego's motion and ``exp(x_i)`` (eq. 17, ``x_i = n (s_i - c_i)``) without a
library call, the second sums the terms of eqs. 15 and 18 (and the derivatives for Newton).
The planner's NumPy code, the tests and the benchmark call :func:`solve`,
:func:`feasible_accel`, :func:`cost` and :func:`evaluate`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

_jit = njit(cache=True, nogil=True, error_model="numpy")
# reassociating J's sums lets LLVM run them in SIMD lanes (their rounding then differs from
# NumPy's at the 1e-16 level)
_jit_sums = njit(
    cache=True, nogil=True, error_model="numpy", fastmath={"nsz", "contract", "reassoc"}
)

EXP_CAP = 700.0  # as FollowProblem: exp(min(x, 700)) never overflows; exp(-700) is still normal
_INV_LN2 = 1.0 / math.log(2.0)
_LN2_HI = 6.93147180369123816490e-01  # ln 2 in two parts (fdlibm): k * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10
_E = tuple(1.0 / math.factorial(j) for j in range(13))  # Taylor coefficients of exp

# Solver (see _minimise): coarse points per cell, refinement levels, tolerances.
GRID_POINTS = 5
MAX_LEVELS = 40
NEWTON_ITERS = 80
X_TOL = 1e-11  # [m/s^2, relative to 1 + |a|]: Newton step or bracket below this is converged
GAIN_RTOL = 1e-12  # a Newton step that would lower J by less than this (relative) is not taken
CERT_RTOL = 1e-11  # a cell whose monotone lower bound is within this of J* needs no search
TIE_RTOL = 1e-13  # grid values this close are ties, resolved toward the smallest |a|
ENUM_KINKS = 8  # a cell with more kinks than this is halved first (branch and bound)
PEEL = 0.25  # ... at its outermost kink when the kink-free end beyond it is wider than this

# Columns of the per-vehicle state array ``x`` (one row per vehicle): ego speed, its cap, gap,
# leader speed and acceleration, the weight k_s d_des of J2, and S_j's centre c, gap deficit D
# and accepted closing speed rho (planner.distance_reference).
V1, VC, S0, V2, A2, W_S, CTR, DEF, RATE = range(9)
N_FIELDS = 9


class Constants(NamedTuple):
    """What J shares across vehicles; Numba passes it to the compiled functions as a typed
    namedtuple, so every use names its field. Build it with floats and an int ``n_steps``
    (another field type compiles another specialisation)."""

    dt_s: float  # prediction step (eq. 9)
    n_steps: int  # N, the prediction instants t_i = i dt, i = 1..N (eq. 9)
    slope_per_m: float  # the sigmoid's n (eq. 17)
    k_v: float  # speed-cost weight (eq. 15)
    v_eps_mps: float  # J1 uses 1 / max(v, v_eps)^2
    gap_recovery_s: float  # tau of S_j's centre c_i = c - D exp(-t_i / tau); 0: c_i = c


@_jit
def _acting_time(v0: float, a: float, v_limit: float) -> float:
    """How long a constant acceleration acts before ``v_limit`` (prediction.limited_motion)."""
    if a == 0.0:
        return math.inf
    return max((v_limit - v0) / a, 0.0)


@_jit
def work(n_steps):
    """Scratch for :func:`evaluate_into`: ``(t_i, g_i, exp bits, the same bits as floats,
    exp mantissa, v_i, tau_i)``."""
    bits = np.empty(n_steps, np.int64)
    return (
        np.empty(n_steps),
        np.empty(n_steps),
        bits,
        bits.view(np.float64),
        np.empty(n_steps),
        np.empty(n_steps),
        np.empty(n_steps),
    )


@_jit
def set_vehicle(x, c, w):
    """Fill ``w`` with the vehicle's prediction instants and its a-free part of ``x_i``.

    ``g_i = s0 + s2(t_i) - c_i`` (the gap minus S_j's centre before the ego moves, eqs. 12-14):
    the paper's constant-speed leader, or a measured acceleration until it stops; the centre
    ``c_i = c - max(0, e(t_i))``, ``e(t) = (D + (rho + D / tau) t) exp(-t / tau)``, is
    planner.distance_centre's.
    """
    t, g = w[0], w[1]
    v2, a2 = x[V2], x[A2]
    dt, tau_r = c.dt_s, c.gap_recovery_s
    d, rate = x[DEF], x[RATE]
    t_lim2 = _acting_time(v2, a2, math.inf if a2 > 0.0 else 0.0)
    # without a deficit (D = 0, so rho <= 0) e(t) <= 0 and the centre does not move
    shifted = tau_r > 0.0 and d > 0.0
    decay_step = math.exp(-dt / tau_r) if shifted else 1.0
    decay = 1.0  # exp(-t_i / tau) by recursion: one library call per vehicle, not per step
    for i in range(t.size):
        t[i] = (i + 1) * dt  # as prediction.horizon_times
        tau2 = min(t[i], t_lim2)
        ci = x[CTR]
        if shifted:
            decay *= decay_step
            ci -= max((d + (rate + d / tau_r) * t[i]) * decay, 0.0)
        g[i] = (x[S0] + ((v2 + a2 * tau2) * t[i] - 0.5 * a2 * tau2 * tau2)) - ci


# Round to nearest by adding 1.5 * 2^52: the sum's low mantissa bits are then the integer
# itself. Only without reassociation, which would cancel the addition: hence its own function.
_ROUND = 6755399441055744.0
_ROUND_BITS = 0x4338000000000000  # the bits of _ROUND


@njit(cache=True, nogil=True, error_model="numpy", fastmath={"nsz", "contract"})
def _exp_in_place(bits, scale, mant):
    """``exp(min(max(x, -700), 700))`` of every ``x`` in ``scale``, as ``scale * mant``.

    Without a library call or a float-to-integer conversion (AVX2 has none for 64 bits), so that
    both loops run in SIMD lanes: ``exp(x) = 2^k exp(r)`` with ``k`` the integer nearest
    ``x / ln 2``, written into ``scale`` (``bits`` is the same memory as integers) as the float
    ``2^k``, and a degree-12 Taylor polynomial of ``exp(r)`` on ``|r| <= ln 2 / 2`` into
    ``mant`` (within 4e-16 of NumPy's exp, relative, over the whole range).
    """
    for i in range(scale.size):
        xi = min(max(scale[i], -EXP_CAP), EXP_CAP)
        y = xi * _INV_LN2 + _ROUND
        k = y - _ROUND
        r = (xi - k * _LN2_HI) - k * _LN2_LO
        p = _E[12]
        for j in range(11, -1, -1):
            p = p * r + _E[j]
        scale[i] = y
        mant[i] = p
    for i in range(bits.size):
        bits[i] = (bits[i] - (_ROUND_BITS - 1023)) << 52


@_jit_sums
def evaluate_into(x, a, c, deriv, w):
    """``(J1, J2, J, dJ/da, d2J/da2)`` of one vehicle at one acceleration ``a``.

    ``x`` is the vehicle's row (``V1 .. DEF``), ``c`` the :class:`Constants`, ``w`` its
    :func:`work` after :func:`set_vehicle`. J1 and J2 are eqs. 15 and 18
    with their weights; the derivatives (only when ``deriv``; else 0) are
    FollowProblem.derivatives': one-sided at a kink, on the side the point lies on.
    """
    v1, vc, w_s = x[V1], x[VC], x[W_S]
    n, k_v, eps = c.slope_per_m, c.k_v, c.v_eps_mps
    t_lim = _acting_time(v1, a, vc if a > 0.0 else 0.0)  # the ego stops or reaches its cap
    t, g, bits, scale, mant, speed, tau_at = w
    for i in range(t.size):
        ti = t[i]
        tau = min(ti, t_lim)
        v = a * tau + v1
        s1 = (tau * tau) * (-0.5 * a) + v * ti  # eqs. 10-11 with the stop or cap
        scale[i] = n * (g[i] - s1)
        speed[i] = v
        tau_at[i] = tau
    _exp_in_place(bits, scale, mant)
    j1 = j2 = dj1 = d2j1 = dj2 = d2j2 = tail = 0.0
    if not deriv:
        for i in range(t.size):
            e = scale[i] * mant[i]
            v = speed[i]
            wv = v if v > eps else eps
            q = 1.0 + e
            rw = 1.0 / (wv * q)  # one division gives 1 / w and S_j = 1 / (1 + e)
            iw = rw * q
            j1 += iw * iw
            j2 += rw * wv
        j1 *= k_v
        j2 *= w_s
        return j1, j2, j1 + j2, 0.0, 0.0
    for i in range(t.size):
        ti = t[i]
        e = scale[i] * mant[i]
        v = speed[i]
        tau = tau_at[i]
        wv = v if v > eps else eps
        q = 1.0 + e
        rw = 1.0 / (wv * q)
        iw = rw * q
        s = rw * wv
        f1 = iw * iw
        j1 += f1
        j2 += s
        acting = tau >= ti  # the acceleration still acts at t_i
        w3dv = f1 * iw * ti if acting and v > eps else 0.0  # dv/da = t moves 1 / max(v, eps)^2
        dj1 += w3dv
        d2j1 += w3dv * iw * ti
        ds = 0.5 * tau * tau  # ds1/da
        qds = s * s * e * ds  # S (1 - S) ds1/da
        dj2 += qds
        d2j2 += (1.0 - 2.0 * s) * ds * qds
        tail += 0.0 if acting else qds  # d2s1/da2 = -2 ds1/da / a after a stop or cap
    j1 *= k_v
    j2 *= w_s
    d2j2 = n * n * d2j2
    if a != 0.0:
        d2j2 += tail * (-2.0 * n / a)
    dj = -2.0 * k_v * dj1 + w_s * n * dj2
    d2j = 6.0 * k_v * d2j1 + w_s * d2j2
    return j1, j2, j1 + j2, dj, d2j


@_jit
def evaluate(x, a, c, deriv):
    """:func:`evaluate_into` with its own scratch (for tests and one-off calls)."""
    w = work(c.n_steps)
    set_vehicle(x, c, w)
    return evaluate_into(x, a, c, deriv, w)


@_jit
def max_accel_within_reach(x, c, d_s):
    """Largest a keeping every predicted gap ``s_i >= min(d_s, s0)`` (eq. 20 and
    planner.safety_bound), one vehicle; inside ``d_s`` at most 0 (no speeding up until the gap
    is ``d_s`` again).

    prediction.max_accel_within_reach for the reach ``L_i = s0 + s2(t_i) - min(d_s, s0)``:
    ``-inf`` when some ``L_i < 0``, ``+inf`` when no ``L_i`` binds.
    """
    v1, vc, s0, v2, a2 = x[V1], x[VC], x[S0], x[V2], x[A2]
    inside = s0 < d_s
    d_s = min(d_s, s0)
    dt, n_steps = c.dt_s, c.n_steps
    t_lim2 = _acting_time(v2, a2, math.inf if a2 > 0.0 else 0.0)
    best = math.inf
    for i in range(1, n_steps + 1):
        t = i * dt
        tau2 = t if t <= t_lim2 else t_lim2
        reach = (s0 + ((v2 + a2 * tau2) * t - 0.5 * a2 * tau2 * tau2)) - d_s
        if reach < 0.0:
            return -math.inf
        if reach >= vc * t:
            continue
        if reach < 0.5 * v1 * t:  # stopped before t: s1 = v1^2 / (2 |a|)
            ai = -v1 * (v1 / (2.0 * reach))
        elif reach <= 0.5 * (v1 + vc) * t:  # still accelerating: s1 = v1 t + a t^2 / 2
            ai = 2.0 * (reach - v1 * t) / (t * t)
        else:  # capped before t: s1 = vc t - (vc - v1)^2 / (2 a)
            ai = (vc - v1) ** 2 / (2.0 * (vc * t - reach))
        best = min(best, ai)
    return min(best, 0.0) if inside else best


@_jit_sums
def _slope_bound(x, c, w, a, b):
    """An upper bound of dJ/da on ``[a, b]``, a piece without v_eps kinks.

    There J1 is convex (its terms are ``1 / v^2`` of a speed linear in a, or constant; the cap
    kinks are convex), so ``J1' <= J1'(b)``; and ``J2' = w n sum S'(x_i) ds1_i/da`` with
    ``ds1_i/da <= t_i^2 / 2`` and ``S'(x) = e^x / (1 + e^x)^2`` at most its value at the
    point of ``[x_i(b), x_i(a)]`` nearest 0 (``x_i`` falls as a rises). A negative bound
    proves J falls across the piece: its minimum is the right end.
    """
    v1, vc, w_s = x[V1], x[VC], x[W_S]
    n, k_v, eps = c.slope_per_m, c.k_v, c.v_eps_mps
    t_a = _acting_time(v1, a, vc if a > 0.0 else 0.0)
    t_b = _acting_time(v1, b, vc if b > 0.0 else 0.0)
    t, g, bits, scale, mant, speed, _ = w
    dj1 = 0.0
    for i in range(t.size):
        ti = t[i]
        tau = min(ti, t_a)
        xa = n * (g[i] - ((tau * tau) * (-0.5 * a) + (a * tau + v1) * ti))
        tau = min(ti, t_b)
        vb = b * tau + v1
        xb = n * (g[i] - ((tau * tau) * (-0.5 * b) + vb * ti))
        if tau >= ti and vb > eps:
            dj1 += ti / (vb * vb * vb)
        scale[i] = xb if xb > 0.0 else (xa if xa < 0.0 else 0.0)
        speed[i] = 0.5 * ti * ti
    _exp_in_place(bits, scale, mant)
    dj2 = 0.0
    for i in range(t.size):
        e = scale[i] * mant[i]
        q = 1.0 + e
        dj2 += e / (q * q) * speed[i]
    return -2.0 * k_v * dj1 + w_s * n * dj2


@_jit
def _refine(x, c, w, a, lo, hi):
    """Safeguarded Newton on dJ/da inside ``lo <= a <= hi``, a bracket holding one minimum.

    Tries the Newton point ``a - J'/J''`` when ``J'' > 0`` and it falls inside the bracket,
    else halves the bracket side J' points into; a trial that does not lower J shrinks the
    bracket and forces a halving next (so kinks, where Newton would oscillate, are bisected).
    A point at the bracket end with J' pointing out of it is a bound minimum.
    """
    _, _, fa, ga, ha = evaluate_into(x, a, c, True, w)
    failed = False
    for _ in range(NEWTON_ITERS):
        step = ga / ha if ha > 0.0 else 0.0
        newton = ha > 0.0 and not failed and lo < a - step < hi
        trial = a - step if newton else 0.5 * (a + (hi if ga < 0.0 else lo))
        # converged: the step is below tolerance, or a Newton step could lower J only by a
        # negligible g^2 / 2h (J(a) is then within GAIN_RTOL of the local minimum)
        gain = 0.5 * ga * (a - trial) if newton else math.inf
        tol = X_TOL * (1.0 + abs(a))
        if abs(trial - a) <= tol or hi - lo <= tol or ga == 0.0 or gain <= GAIN_RTOL * fa:
            break
        _, _, fc, gc, hc = evaluate_into(x, trial, c, True, w)
        better = fc <= fa  # equal: at rounding level, so no reason to stop trusting Newton
        if better:
            if trial > a:
                lo = a
            else:
                hi = a
            a, fa, ga, ha = trial, fc, gc, hc
        elif trial > a:
            hi = trial
        else:
            lo = trial
        failed = not better
    return a, fa


@_jit
def _hermite_min(a0, a1, f0, f1, g0, g1):
    """Minimiser of the cubic through ``(a0, f0)``, ``(a1, f1)`` with slopes ``g0 < 0 < g1``."""
    w = a1 - a0
    # p(s) = f0 + w g0 s + A s^2 + B s^3 on s in [0, 1]; p'(s) = w g0 + 2 A s + 3 B s^2
    A = 3.0 * (f1 - f0) - w * (2.0 * g0 + g1)
    B = 2.0 * (f0 - f1) + w * (g0 + g1)
    c0 = w * g0
    if abs(B) <= 1e-12 * (abs(A) + abs(c0)):
        s = -c0 / (2.0 * A) if A > 0.0 else 0.5
    else:
        disc = max(A * A - 3.0 * B * c0, 0.0)
        q = -(A + math.copysign(math.sqrt(disc), A))
        r1, r2 = q / (3.0 * B), (c0 / q if q != 0.0 else math.inf)
        s = r1 if 0.0 < r1 < 1.0 else r2
    if not 0.0 < s < 1.0:
        s = 0.5
    return a0 + s * w


@_jit
def _parabola_min(a0, a1, a2, f0, f1, f2):
    """Vertex of the parabola through three points (``a1`` if it is not a minimum between)."""
    d0, d2 = a1 - a0, a1 - a2
    num = d0 * d0 * (f1 - f2) - d2 * d2 * (f1 - f0)
    den = d0 * (f1 - f2) - d2 * (f1 - f0)
    if not den < 0.0:  # den < 0 for an upward parabola with a1 between a0 and a2
        return a1
    v = a1 - 0.5 * num / den
    return v if a0 < v < a2 else a1


@_jit
def _kink_range(cc, lo, hi, dt, n_steps):
    """Steps ``i_lo..i_hi`` whose kink ``a_i = cc / t_i`` may lie in ``[lo, hi]``.

    ``v_i = v1 + a t_i`` crosses ``v1 + cc`` at ``a_i``: ``cc = v_eps - v1`` (a concave kink of
    1 / max(v, v_eps)^2) or ``cc = v_cap - v1`` (the cap, convex); between two of them J is
    smooth. The range is widened by a step so rounding never hides a kink. ``cc = 0`` (the ego
    at its cap) puts every kink at ``a = 0``, which is a grid point or an end of the interval,
    never inside a cell: no kinks.
    """
    if cc == 0.0:
        return 0, 1
    t_lo = 0.0
    if lo < 0.0:
        t_lo = max(t_lo, cc / lo)
    if hi > 0.0:
        t_lo = max(t_lo, cc / hi)
    t_hi = math.inf
    if lo > 0.0:
        t_hi = min(t_hi, cc / lo)
    if hi < 0.0:
        t_hi = min(t_hi, cc / hi)
    empty = (lo == 0.0 and cc < 0.0) or (hi == 0.0 and cc > 0.0)
    i_lo = max(math.ceil(min(t_lo, 1e9) / dt) - 1, 1)
    i_hi = min(math.floor(min(t_hi, 1e9) / dt) + 1, n_steps)
    if empty or i_lo > i_hi:
        return 0, 1
    return i_hi - i_lo + 1, i_lo


@_jit
def _kink_span(kinks_c, n0, i0, n1, i1, lo, hi, dt):
    """The lowest and the highest kink strictly inside ``(lo, hi)`` of the two families'
    step ranges (:func:`_kink_range`); ``(hi, lo)`` when there is none."""
    k_lo, k_hi = hi, lo
    for fam in range(2):
        cnt, first = (n0, i0) if fam == 0 else (n1, i1)
        for idx in range(first, first + cnt):
            kv = kinks_c[fam] / (idx * dt)
            if lo < kv < hi:
                k_lo, k_hi = min(k_lo, kv), max(k_hi, kv)
    return k_lo, k_hi


@_jit
def scratch(n_steps):
    """Scratch for :func:`_minimise`, allocated once per call of many vehicles: a segment's
    points and their J1, J2 (the ends and every kink, ``2 N + 2``), the grid and its J1, J2,
    and the stack of segments."""
    size = 2 * n_steps + 2
    return (
        np.empty(size),
        np.empty(size),
        np.empty(size),
        np.empty(GRID_POINTS + 1),
        np.empty(GRID_POINTS + 1),
        np.empty(GRID_POINTS + 1),
        np.empty((64 + 4 * MAX_LEVELS, 7)),
    )


@_jit
def _minimise(x, c, w, s, lo, hi):
    """Global minimum ``(a, J)`` of J over ``[lo, hi]`` for one vehicle (branch and bound).

    J1 is non-increasing and J2 non-decreasing in a (a larger a never lowers a predicted speed
    and never widens a predicted gap), so on a cell ``[a_l, a_r]`` ``J >= J1(a_r) + J2(a_l)``:
    a monotone lower bound from two evaluations. J is smooth except at kinks where a predicted
    speed crosses v_eps (``a_i = (v_eps - v1) / t_i``, concave) or reaches the cap
    (``a_i = (v_c - v1) / t_i``, convex); when the ego stops or caps inside the horizon they
    make J rippled, with local minima between or at many of them.

    1. Evaluate J on a uniform grid (plus a = 0, so flat stretches such as a stopped ego
       resolve to 0) and take the best grid point (ties toward the smallest |a|). Where its
       two neighbouring cells hold no kink, refine it there with :func:`_refine`; otherwise
       the grid point is the incumbent and both cells are searched as in step 2.
    2. Every other cell whose lower bound is below the best J found (less a relative
       ``CERT_RTOL``) is searched, lowest bound first: a segment with more than ``ENUM_KINKS``
       kinks is split in two, at its outermost kink when the kink-free end beyond it is wider
       than ``PEEL`` of the segment, else at its middle kink, keeping a half only while its
       bound is below the best J; a segment with fewer is split at all of its kinks into
       smooth pieces. Every kink is a candidate, and a piece whose bound is still below the
       best J is refined if J' points inward at both of its ends (from the minimiser of its
       cubic Hermite interpolant). A piece whose end slopes both point right may still dip
       inside and fall again to its right end: it is skipped only if :func:`_slope_bound`
       proves J' < 0 across it, else refined from its left end's Newton point when that lies
       inside. Any other piece has its minimum at an end, already a candidate.

    The result is the global minimum provided no other smooth piece (between kinks, at most one
    coarse cell wide) holds a minimum that neither end's slope points to; everything else is
    excluded by bounds. ``s`` is the scratch of :func:`scratch`.
    """
    pts, q1, q2, grid, g1, g2, seg = s
    dt, n_steps = c.dt_s, c.n_steps
    eps = c.v_eps_mps
    kinks_c = (eps - x[V1], x[VC] - x[V1])
    # 1. the grid, with a = 0 in its sorted place
    with_zero = lo < 0.0 < hi  # else 0 is an end (or outside): no extra point
    m = 0
    for j in range(GRID_POINTS):
        p = hi if j == GRID_POINTS - 1 else lo + (hi - lo) * (j / (GRID_POINTS - 1))
        if with_zero and p >= 0.0:
            if p > 0.0:
                grid[m] = 0.0
                m += 1
            with_zero = False
        grid[m] = p
        m += 1
    for j in range(m):
        g1[j], g2[j], _, _, _ = evaluate_into(x, grid[j], c, False, w)
    jmin = math.inf
    for j in range(m):
        jmin = min(jmin, g1[j] + g2[j])
    kb = 0
    for j in range(m):
        if g1[j] + g2[j] <= jmin + TIE_RTOL * abs(jmin) and (
            abs(grid[j]) < abs(grid[kb]) or g1[kb] + g2[kb] > jmin + TIE_RTOL * abs(jmin)
        ):
            kb = j
    kl, kr = max(kb - 1, 0), min(kb + 1, m - 1)
    best_a, best_j = grid[kb], g1[kb] + g2[kb]
    smooth = True
    for j in range(kl, kr):
        if grid[j + 1] - grid[j] > X_TOL * (1.0 + abs(grid[j + 1])):
            for cc in kinks_c:
                if _kink_range(cc, grid[j], grid[j + 1], dt, n_steps)[0] > 0:
                    smooth = False
    if smooth:
        start = best_a
        if kl < kb < kr:  # from the vertex of the parabola through the three grid points
            start = _parabola_min(
                grid[kl], grid[kb], grid[kr], g1[kl] + g2[kl], best_j, g1[kr] + g2[kr]
            )
        ra, rj = _refine(x, c, w, start, grid[kl], grid[kr])
        # the parabola's vertex may start worse than the grid point; and a refine that ended
        # at its bracket's end (or no better) leaves the cells' insides unexplored
        tol = X_TOL * (1.0 + abs(ra))
        smooth = rj <= best_j and abs(ra - grid[kl]) > tol and abs(ra - grid[kr]) > tol
        if rj <= best_j:
            best_a, best_j = ra, rj
    # 2. the cells still in doubt, as a stack of segments (a, b, J1(a), J2(a), J1(b), J2(b),
    # depth), searched lowest bound first
    cap = seg.shape[0]
    top = 0
    for j in range(m - 1):
        covered = kl <= j < kr
        if covered and smooth:
            continue  # refined: a smooth neighbourhood of the best grid point
        seg[top, 0], seg[top, 1] = grid[j], grid[j + 1]
        seg[top, 2], seg[top, 3] = g1[j], g2[j]
        seg[top, 4], seg[top, 5] = g1[j + 1], g2[j + 1]
        seg[top, 6] = 0.0
        top += 1
    while top > 0:
        # the lowest bound first: it is the likeliest to lower best_j and prune the rest
        pick = 0
        for j in range(1, top):
            if seg[j, 4] + seg[j, 3] < seg[pick, 4] + seg[pick, 3]:
                pick = j
        A, B, ja1, ja2, jb1, jb2 = (
            seg[pick, 0],
            seg[pick, 1],
            seg[pick, 2],
            seg[pick, 3],
            seg[pick, 4],
            seg[pick, 5],
        )
        depth = seg[pick, 6]
        top -= 1
        seg[pick] = seg[top]
        thr = best_j - CERT_RTOL * abs(best_j)
        if not (jb1 + ja2 < thr) or not (B - A > X_TOL * (1.0 + abs(B))):
            continue
        n0, i0 = _kink_range(kinks_c[0], A, B, dt, n_steps)
        n1, i1 = _kink_range(kinks_c[1], A, B, dt, n_steps)
        if n0 + n1 > ENUM_KINKS and depth < MAX_LEVELS and top + 2 <= cap:
            # a kink-free end wider than PEEL of the segment is split off at the outermost
            # kink (a smooth piece, searched by its slopes); else halve at the middle kink
            # of the denser family
            k_lo, k_hi = _kink_span(kinks_c, n0, i0, n1, i1, A, B, dt)
            if k_lo <= k_hi and B - k_hi > PEEL * (B - A) and B - k_hi >= k_lo - A:
                kv = k_hi
            elif k_lo <= k_hi and k_lo - A > PEEL * (B - A):
                kv = k_lo
            elif n1 > n0:
                mid = (2 * i1 + n1 - 1) // 2
                kv = kinks_c[1] / (mid * dt)
            else:
                mid = (2 * i0 + n0 - 1) // 2
                kv = kinks_c[0] / (mid * dt)
            kv = min(max(kv, A), B)
            m1, m2, mj, _, _ = evaluate_into(x, kv, c, False, w)
            if mj < best_j:
                best_a, best_j = kv, mj
            for h in range(2):
                lo_h, hi_h = (A, kv) if h == 0 else (kv, B)
                seg[top, 0], seg[top, 1] = lo_h, hi_h
                seg[top, 2], seg[top, 3] = (ja1, ja2) if h == 0 else (m1, m2)
                seg[top, 4], seg[top, 5] = (m1, m2) if h == 0 else (jb1, jb2)
                seg[top, 6] = depth + 1
                top += 1
            continue
        # split at every kink: the ends and the kinks inside, sorted
        npt = 0
        pts[npt], q1[npt], q2[npt] = A, ja1, ja2
        npt += 1
        for fam in range(2):
            cnt, first = (n0, i0) if fam == 0 else (n1, i1)
            for idx in range(first, first + cnt):
                kv = kinks_c[fam] / (idx * dt)
                if not A < kv < B:
                    continue  # the kink ranges are a step wide on each side: an end's copy
                k1, k2, kj, _, _ = evaluate_into(x, kv, c, False, w)
                if kj < best_j:
                    best_a, best_j = kv, kj
                pts[npt], q1[npt], q2[npt] = kv, k1, k2
                npt += 1
        pts[npt], q1[npt], q2[npt] = B, jb1, jb2
        npt += 1
        # insertion sort by a
        for u in range(1, npt):
            pu, r1, r2 = pts[u], q1[u], q2[u]
            b = u - 1
            while b >= 0 and pts[b] > pu:
                pts[b + 1], q1[b + 1], q2[b + 1] = pts[b], q1[b], q2[b]
                b -= 1
            pts[b + 1], q1[b + 1], q2[b + 1] = pu, r1, r2
        for u in range(npt - 1):
            pl, pr = pts[u], pts[u + 1]
            thr = best_j - CERT_RTOL * abs(best_j)
            if not (q1[u + 1] + q2[u] < thr) or not (pr - pl > X_TOL * (1.0 + abs(pr))):
                continue
            # start just inside the piece: at a kink the one-sided derivative belongs to the
            # neighbour
            nudge = 1e-6 * (pr - pl)
            al, ar = pl + nudge, pr - nudge
            _, _, _, gl, hl = evaluate_into(x, al, c, True, w)
            if not gl < 0.0:
                continue
            gr = evaluate_into(x, ar, c, True, w)[3]
            if gr > 0.0:
                x0 = _hermite_min(pl, pr, q1[u] + q2[u], q1[u + 1] + q2[u + 1], gl, gr)
            elif _slope_bound(x, c, w, al, ar) < 0.0:
                continue  # J falls across the whole piece
            elif hl > 0.0 and al - gl / hl < ar:
                x0 = al - gl / hl  # J may dip inside and fall again to the right end
            else:
                continue
            ra, rj = _refine(x, c, w, min(max(x0, al), ar), pl, pr)
            if rj < best_j:
                best_a, best_j = ra, rj
    return best_a, best_j


@_jit
def solve(x, c, lo, hi):
    """Global minimum of J over ``[lo[k], hi[k]]`` for every vehicle ``k``: ``(a, J)`` arrays."""
    n = x.shape[0]
    a = np.empty(n)
    j = np.empty(n)
    w = work(c.n_steps)
    s = scratch(c.n_steps)
    for k in range(n):
        set_vehicle(x[k], c, w)
        a[k], j[k] = _minimise(x[k], c, w, s, lo[k], hi[k])
    return a, j


@_jit
def feasible_accel(x, c, d_s):
    """:func:`max_accel_within_reach` for every vehicle."""
    out = np.empty(x.shape[0])
    for k in range(x.shape[0]):
        out[k] = max_accel_within_reach(x[k], c, d_s)
    return out


@_jit
def cost(x, c, a):
    """``J`` (eq. 19) of every vehicle at its acceleration ``a[k]``."""
    out = np.empty(x.shape[0])
    w = work(c.n_steps)
    for k in range(x.shape[0]):
        set_vehicle(x[k], c, w)
        out[k] = evaluate_into(x[k], a[k], c, False, w)[2]
    return out
