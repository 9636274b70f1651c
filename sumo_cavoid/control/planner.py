"""The paper's predictive planner: objective (eqs. 15-19), constraints (eqs. 20-22), modes.

The parts are written in NumPy (the reference statement, each tested on its own); :func:`plan`
runs the same decisions compiled with Numba (``_plan_kernel``), one call per step.
"""

from __future__ import annotations

import contextlib
import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike, NDArray

from sumo_cavoid.common import config
from sumo_cavoid.common.units import G_MPS2
from sumo_cavoid.control import solver
from sumo_cavoid.control.comfort import (
    ACCEL_HIGH_MPS2,
    ACCEL_LOW_MPS2,
    DECEL_HIGH_MPS2,
    DECEL_LOW_MPS2,
    HIGH_SPEED_MPS,
    JERK_HIGH_MPS3,
    JERK_LOW_MPS3,
    LOW_SPEED_MPS,
    ComfortLimits,
    comfort_limits,
)
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.control.prediction import (
    horizon_times,
    leader_displacement,
    max_accel_within_reach,
)
from sumo_cavoid.control.spacing import desired_distance

FloatArray = NDArray[np.float64]

SIGMOID_SLOPE_PER_M = 1.0  # the paper's n in eq. 17
R_FLOOR = 1e-300  # equilibrium_offset: k_v = 0 gives x0 ~ 690, S_j ~ e^-690, still ordering J2
# exp() overflows above ~709; S_j is 1 / (1 + e^x), so capping x at 700 changes it only from
# 0 to e^-700 (~1e-304), far below anything that counts in J.
_EXP_CAP = solver.EXP_CAP
# Sensor-fault fallbacks (see plan()): a non-finite adhesion reading becomes this conservative
# value, and any reading is held to a physically plausible range.
MU_FALLBACK = 0.5
MU_RANGE = (0.05, 1.5)
_MU_LO, _MU_HI = MU_RANGE
STANDSTILL_MPS = 0.2  # ego and target both slower than this: held at standstill (see follow_plan)
LEADER_ACCEL_LIMIT_MPS2 = 2.0 * G_MPS2  # a measured leader acceleration beyond this is noise
# The comfort profile's stopping taper (docs/method.md section 4): near standstill at most
# STOP_DECEL + v1 / STOP_TAPER of deceleration, so that a stop ends as a car's stop does.
STOP_DECEL_MPS2 = 0.5
STOP_TAPER_S = 1.0


@dataclass(frozen=True)
class PlanResult:
    """What :func:`plan` decided, one entry per vehicle.

    ``cost`` is J (eq. 19) at the command (NaN in cruise and in the ego-speed fallback),
    ``constraint_active`` is True where the command sits at an end of the feasible interval
    (the gap constraint eq. 20, the speed cap eq. 21, |a| <= mu g eq. 22 or a comfort limit)
    and always in RISK; ``d_des_m`` is NaN without a target.
    """

    accel_mps2: FloatArray
    cost: FloatArray
    mode: NDArray[np.int8]
    constraint_active: NDArray[np.bool_]
    d_des_m: FloatArray


@dataclass(frozen=True)
class FollowProblem:
    """The objective of eqs. 15-19 for n vehicles, with everything that does not depend on a.

    Build it with :func:`follow_problem`; ``terms``, ``cost`` and ``derivatives`` evaluate it
    for candidate accelerations. This is the reference statement of J in NumPy: plan()
    searches the same J with the compiled :mod:`sumo_cavoid.control.solver`, and the tests hold one
    to the other; the dense-grid references use it, and the benchmark's SLSQP its ``min_gap``.
    """

    t_s: FloatArray  # (N,) prediction instants
    half_t2: FloatArray  # (N,) t^2 / 2
    v1_mps: FloatArray  # (n,) ego speed
    v_cap_mps: FloatArray  # (n,) speed cap of the prediction: max(v_max, v1)
    gm_m: FloatArray  # (n, N) s0 + s2(t_i) - c_i: the gap minus S_j's centre before the ego moves
    centre_m: FloatArray  # (n, N) the centre c_i of S_j at every step (distance_centre)
    w_s: FloatArray  # (n,) k_s * d_des: the weight of every S_j term (eq. 18)
    k_v: float
    v_eps_mps: float
    slope_per_m: float

    def take(self, idx: NDArray[np.intp]) -> FollowProblem:
        """The sub-problem of the vehicles ``idx`` (repeats allowed)."""
        return FollowProblem(
            self.t_s,
            self.half_t2,
            self.v1_mps[idx],
            self.v_cap_mps[idx],
            self.gm_m[idx],
            self.centre_m[idx],
            self.w_s[idx],
            self.k_v,
            self.v_eps_mps,
            self.slope_per_m,
        )

    def _motion(
        self, a: FloatArray, buf: list[FloatArray] | None = None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Ego speed, distance and acting time, shape ``a.shape + (N,)`` (eqs. 10-11, clipped).

        Written into ``buf[:3]`` (``buf[3]`` is scratch) when given, else into new arrays.
        """
        v1 = self.v1_mps.reshape(self.v1_mps.shape + (1,) * (a.ndim - 1))
        vc = self.v_cap_mps.reshape(v1.shape)
        # time at which the ego stops (a < 0) or reaches its cap (a > 0); never for a = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lim = np.where(a > 0, vc - v1, -v1) / a
        t_lim = np.where(a == 0, np.inf, np.maximum(t_lim, 0.0))
        a3 = a[..., None]
        if buf is None:
            buf = [np.empty(a.shape + self.t_s.shape) for _ in range(4)]
        v, s1, tau, vt = buf[:4]
        np.minimum(self.t_s, t_lim[..., None], out=tau)
        np.multiply(a3, tau, out=v)
        v += v1[..., None]
        np.multiply(tau, tau, out=s1)
        s1 *= -0.5 * a3
        s1 += np.multiply(v, self.t_s, out=vt)  # s1 = v t - a tau^2 / 2
        return v, s1, tau

    def terms(self, accel_mps2: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(J1, J2)`` of eqs. 15 and 18 for accelerations of shape ``(n,)`` or ``(n, K)``.

        ``J1 = k_v sum_i 1 / max(v_i, v_eps)^2`` and ``J2 = k_s d_des sum_i S_j(s_i)`` with
        ``S_j(s) = 1 - 1 / (1 + exp(-n (s - c_i))) = 1 / (1 + exp(n (s - c_i)))``, ``c_i`` the
        centre of :func:`distance_centre`.
        """
        a = np.asarray(accel_mps2, dtype=float)
        buf = [np.empty(a.shape + self.t_s.shape) for _ in range(4)]
        v, s1, _ = self._motion(a, buf)
        np.maximum(v, self.v_eps_mps, out=v)
        v *= v
        np.divide(1.0, v, out=v)  # cheaper than np.reciprocal here
        ones = np.ones(v.shape[-1])  # sums over the horizon as matrix-vector products
        j1 = self.k_v * (v @ ones)
        gm = self.gm_m.reshape(self.gm_m.shape[:1] + (1,) * (a.ndim - 1) + self.gm_m.shape[1:])
        x = np.subtract(gm, s1, out=s1)  # s_i - c_i
        if self.slope_per_m != 1.0:
            x *= self.slope_per_m
        np.minimum(x, _EXP_CAP, out=x)
        np.exp(x, out=x)
        x += 1.0
        np.divide(1.0, x, out=x)
        w = self.w_s.reshape(self.w_s.shape + (1,) * (a.ndim - 1))
        return j1, w * (x @ ones)

    def cost(self, accel_mps2: ArrayLike) -> FloatArray:
        """``J = J1 + J2`` (eq. 19)."""
        j1, j2 = self.terms(accel_mps2)
        return j1 + j2

    def derivatives(self, accel_mps2: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``J, dJ/da, d2J/da2`` for one acceleration per vehicle, shape ``(n,)``.

        With ``tau = min(t, t_lim)``: ``dv/da = t`` while the acceleration acts (else 0),
        ``ds1/da = tau^2 / 2`` and ``d2s1/da2 = -tau^2 / a`` after a stop or cap (else 0). J is
        continuous with kinks where a v_i reaches the cap or v_eps; the one-sided derivative
        of the side the point lies on is returned.
        """
        a = np.asarray(accel_mps2, dtype=float)
        buf = [np.empty(a.shape + self.t_s.shape) for _ in range(5)]
        v, s1, tau = self._motion(a, buf)  # buf[0:3], buf[3] scratch
        b0, b3, b4 = buf[0], buf[3], buf[4]
        t = self.t_s
        eps = self.v_eps_mps
        k_v = self.k_v
        n = self.slope_per_m
        # row sums, not matrix products: a vehicle's result must not depend on its batch
        acting = tau >= t  # the acceleration still acts at t_i
        varies = acting & (v > eps)  # where dv/da = t moves 1 / max(v, v_eps)^2
        w = np.maximum(v, eps, out=v)
        np.divide(1.0, w, out=w)
        w2 = np.multiply(w, w, out=b3)
        j1 = k_v * w2.sum(axis=-1)
        w3dv = np.multiply(w2, w, out=b4)
        w3dv *= t
        w3dv *= varies
        dj1 = -2.0 * k_v * w3dv.sum(axis=-1)
        wdv = np.multiply(w, t, out=w)
        wdv *= varies
        d2j1 = 6.0 * k_v * np.einsum("ij,ij->i", w3dv, wdv)
        ds = np.multiply(tau, tau, out=tau)
        ds *= 0.5  # ds1/da
        x = np.subtract(self.gm_m, s1, out=s1)
        if n != 1.0:
            x *= n
        np.minimum(x, _EXP_CAP, out=x)
        e = np.exp(x, out=x)
        S = np.add(e, 1.0, out=b0)
        np.divide(1.0, S, out=S)
        q = np.multiply(S, S, out=b3)
        q *= e  # S (1 - S), without the cancellation of 1 - S when S ~ 1
        j2 = S.sum(axis=-1)
        qds = np.multiply(q, ds, out=b4)
        dj2 = n * qds.sum(axis=-1)
        # d2S = n^2 (1 - 2 S) q ds^2 + n q d2s, d2s = -2 ds / a after a stop or cap (else 0)
        one_2s = np.multiply(S, -2.0, out=S)
        one_2s += 1.0
        one_2s *= ds
        d2j2 = n * n * np.einsum("ij,ij->i", one_2s, qds)
        with np.errstate(divide="ignore"):
            per_a = np.where(a == 0, 0.0, -2.0 * n / a)  # a = 0 never stops or caps
        qds *= ~acting
        d2j2 += qds.sum(axis=-1) * per_a
        w_s = self.w_s
        return j1 + w_s * j2, dj1 + w_s * dj2, d2j1 + w_s * d2j2

    def min_gap(self, accel_mps2: ArrayLike) -> FloatArray:
        """Smallest predicted gap over the horizon, ``min_i s_i`` (eq. 20's left side)."""
        a = np.asarray(accel_mps2, dtype=float)
        _, s1, _ = self._motion(a)
        shape = self.gm_m.shape[:1] + (1,) * (a.ndim - 1) + self.gm_m.shape[1:]
        gap = (self.gm_m + self.centre_m).reshape(shape)  # s0 + s2(t_i)
        return (gap - s1).min(axis=-1)


@functools.lru_cache(maxsize=8)
def _horizon_sums(horizon_s: float, dt_s: float) -> tuple[float, float]:
    """``sum t_i`` and ``sum t_i^2 / 2`` over the horizon (computed once per horizon)."""
    t = horizon_times(horizon_s, dt_s)
    return t.sum(), (0.5 * t * t).sum()


def equilibrium_offset(v1_mps: ArrayLike, d_des_m: ArrayLike, params: PlannerParams) -> FloatArray:
    """``x0 = n (d_des - c)``: how far below d_des the centre c of S_j sits (docs/method.md
    section 4).

    Behind a leader at the ego's own speed v at the gap s0, ``a = 0`` keeps every ``s_i = s0``
    and ``v_i = v``, and there ``dJ/da = -2 k_v sum t_i / v^3 + k_s d_des n q(x0) sum t_i^2 / 2``
    with ``q(x) = e^x / (1 + e^x)^2`` and ``x0 = n (s0 - c)``. It vanishes at ``s0 = d_des``
    when ``q(x0) = R = 2 k_v sum t_i / (n k_s d_des v^3 sum t_i^2 / 2)``. Of the two roots the
    positive one, ``x0 = ln u`` with ``u = ((1 - 2R) + sqrt(1 - 4R)) / (2R)``, is a minimum of J
    (S_j is convex there); ``R >= 1/4`` (crawling, below about 1 m/s) has no root and gives
    ``x0 = 0``, the steepest S_j. ``v = max(v1, v_eps)``, as in J1; R is floored at R_FLOOR.
    """
    t_sum, half_t2_sum = _horizon_sums(params.horizon_s, params.dt_s)
    v = np.maximum(np.asarray(v1_mps, dtype=float), params.v_eps_mps)
    denom = SIGMOID_SLOPE_PER_M * params.k_s * np.asarray(d_des_m, dtype=float) * v**3
    with np.errstate(divide="ignore", invalid="ignore"):
        r = 2.0 * params.k_v * t_sum / (denom * half_t2_sum)
    r = np.clip(np.where(np.isnan(r), 0.25, r), R_FLOOR, 0.25)
    return np.log(((1.0 - 2.0 * r) + np.sqrt(1.0 - 4.0 * r)) / (2.0 * r))


def distance_reference(
    v1_mps: FloatArray,
    v2_mps: FloatArray,
    s0_m: FloatArray,
    d_des_m: FloatArray,
    params: PlannerParams,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The centre ``c`` of S_j (eq. 17), the gap deficit ``D`` and the accepted closing speed
    ``rho`` of every vehicle (:func:`distance_centre` uses them).

    ``c = d_des - x0 / n`` (:func:`equilibrium_offset`) with ``sigmoid_centre = "d_des"``, else
    ``s_min``; ``D = max(0, d_des - s0)``; ``rho = min(v1 - v2, D / tau)``: the closing speed
    the plan may carry on at, at most the rate at which D itself would recover (a fast
    approach toward a gap still near d_des is braked for, not accepted).
    """
    if params.sigmoid_centre == "s_min":
        c = np.full(d_des_m.shape, float(params.s_min_m))
    else:
        c = d_des_m - equilibrium_offset(v1_mps, d_des_m, params) / SIGMOID_SLOPE_PER_M
    deficit = np.maximum(d_des_m - s0_m, 0.0)
    tau = params.gap_recovery_s
    rho = np.minimum(v1_mps - v2_mps, deficit / tau) if tau > 0 else 0.0 * deficit
    return c, deficit, rho


def distance_centre(
    centre_m: FloatArray,
    deficit_m: FloatArray,
    closing_mps: FloatArray,
    t_s: FloatArray,
    gap_recovery_s: float,
) -> FloatArray:
    """S_j's centre at every step, ``c_i = c - max(0, e(t_i))``, shape ``(n, N)`` (eq. 17).

    ``e(t) = (D + (rho + D / tau) t) exp(-t / tau)`` is the gap's shortfall from d_des along a
    critically damped return from the present, ``e(0) = D``, ``e'(0) = rho``, with the time
    constant ``tau = gap_recovery_s`` (docs/method.md section 4; D and rho from
    :func:`distance_reference`). A gap short of d_des is thus planned back over a few tau,
    not at once, and never asked to exceed d_des (the clip at 0). At ``s0 >= d_des`` (so at
    the steady state) ``e = 0`` and ``c_i = c``; ``tau = 0`` gives ``c_i = c``.
    """
    c = centre_m[:, None] + 0.0 * t_s
    if gap_recovery_s > 0:
        d, r = deficit_m[:, None], closing_mps[:, None]
        e = (d + (r + d / gap_recovery_s) * t_s) * np.exp(-t_s / gap_recovery_s)
        c -= np.maximum(e, 0.0)
    return c


def follow_problem(
    ego_speed_mps: ArrayLike,
    set_speed_mps: ArrayLike,
    gap_m: ArrayLike,
    leader_speed_mps: ArrayLike,
    params: PlannerParams,
    leader_accel_mps2: ArrayLike | None = None,
) -> tuple[FollowProblem, FloatArray, FloatArray]:
    """Precompute the objective for finite, sanitised states.

    Returns
    -------
    problem : FollowProblem
    d_des_m : ndarray, shape (n,)
        Desired distance of eq. 4 at the current speeds (held over the horizon, as eq. 18
        writes a single d_des).
    a_feas_mps2 : ndarray, shape (n,)
        Largest acceleration with ``s_i >= min(d_s, s0)`` for all i (eq. 20,
        :func:`safety_bound`); ``-inf`` if none.
    """
    v1 = np.atleast_1d(np.asarray(ego_speed_mps, dtype=float))
    v_des = np.asarray(set_speed_mps, dtype=float)
    s0 = np.asarray(gap_m, dtype=float)
    v2 = np.asarray(leader_speed_mps, dtype=float)
    v1, v_des, s0, v2 = np.broadcast_arrays(v1, v_des, s0, v2)
    t = horizon_times(params.horizon_s, params.dt_s)
    if params.leader_model == "constant_accel" and leader_accel_mps2 is not None:
        a2 = np.broadcast_to(np.asarray(leader_accel_mps2, dtype=float), v1.shape)
        s2 = leader_displacement(v2[:, None], t, a2[:, None])
    else:
        s2 = leader_displacement(v2[:, None], t)
    g = s0[:, None] + s2  # gap before the ego's own travel
    v_cap = np.maximum(params.v_max_factor * v_des, v1)
    d_des = desired_distance(v1, v2, params)
    c, deficit, rate = distance_reference(v1, v2, s0, d_des, params)
    centre = distance_centre(c, deficit, rate, t, float(params.gap_recovery_s))
    problem = FollowProblem(
        t_s=t,
        half_t2=0.5 * t * t,
        v1_mps=v1.astype(float),
        v_cap_mps=v_cap,
        gm_m=g - centre,
        centre_m=centre,
        w_s=params.k_s * d_des,
        k_v=params.k_v,
        v_eps_mps=params.v_eps_mps,
        slope_per_m=SIGMOID_SLOPE_PER_M,
    )
    a_feas = max_accel_within_reach(v1, v_cap, t, g - safety_bound(s0, params.d_s_m)[:, None])
    a_feas = np.where(s0 < params.d_s_m, np.minimum(a_feas, 0.0), a_feas)  # inside d_s: no more
    return problem, d_des, a_feas


def held_mu(mu: float) -> float:
    """One adhesion reading as the planner reads every one (``sanitise_readings``): a
    non-finite one is ``MU_FALLBACK``, each held to ``MU_RANGE``; the plant brakes within the
    same (docs/method.md section 10)."""
    mu = float(mu)
    return min(max(mu, _MU_LO), _MU_HI) if math.isfinite(mu) else MU_FALLBACK


def safety_bound(gap_m: ArrayLike, d_s_m: float) -> FloatArray:
    """The least predicted gap eq. 20 asks for: ``d_s``, or, already inside it, the present gap
    (docs/method.md section 4): nothing the ego does now lifts the next instants' gaps to
    ``d_s``, so the constraint is that the gap does not shrink further (and, with it, the ego
    does not speed up until the gap is ``d_s`` again: ``follow_problem``'s ``a_feas <= 0``)."""
    return np.minimum(d_s_m, np.asarray(gap_m, dtype=float))


def solver_inputs(
    v1: FloatArray,
    v_des: FloatArray,
    s0: FloatArray,
    v2: FloatArray,
    a2: FloatArray,
    params: PlannerParams,
) -> tuple[FloatArray, solver.Constants, FloatArray]:
    """The rows ``x`` and :class:`~sumo_cavoid.control.solver.Constants` ``c`` of the solver, and
    ``d_des`` (eq. 4).

    For finite, sanitised states. The leader's acceleration is used only with
    ``leader_model = "constant_accel"`` (else the paper's constant-speed leader). d_des at the
    current speeds is held over the horizon, as eq. 18 writes a single d_des.
    """
    x = np.zeros((v1.size, solver.N_FIELDS))
    x[:, solver.V1] = v1
    x[:, solver.VC] = np.maximum(params.v_max_factor * v_des, v1)
    x[:, solver.S0] = s0
    x[:, solver.V2] = v2
    if params.leader_model == "constant_accel":
        x[:, solver.A2] = a2
    d_des = desired_distance(v1, v2, params)
    x[:, solver.W_S] = params.k_s * d_des
    x[:, solver.CTR], x[:, solver.DEF], x[:, solver.RATE] = distance_reference(
        v1, v2, s0, d_des, params
    )
    c = solver.Constants(
        dt_s=float(params.dt_s),
        n_steps=round(params.horizon_s / params.dt_s),  # as prediction.horizon_times
        slope_per_m=SIGMOID_SLOPE_PER_M,
        k_v=float(params.k_v),
        v_eps_mps=float(params.v_eps_mps),
        gap_recovery_s=float(params.gap_recovery_s),
    )
    return x, c, d_des


def _as_array(value: ArrayLike | None, shape: tuple[int, ...], fill: float) -> FloatArray:
    if value is None:
        return np.full(shape, fill)
    if type(value) is np.ndarray and value.shape == shape and value.dtype == np.float64:
        return value  # the common case: nothing to convert or broadcast (and never written)
    return np.broadcast_to(np.asarray(value, dtype=float), shape)  # read only, never written


class Readings(NamedTuple):
    """The sensor readings of n vehicles after :func:`sanitise_readings`, flat arrays (a
    NamedTuple, not a dataclass: plan() builds two per call, and this one is cheaper)."""

    v1_mps: FloatArray  # ego speed, >= 0 (0 where not ego_ok)
    v_des_mps: FloatArray  # set speed, >= 0
    gap_m: FloatArray  # as measured: see has_target and contact
    v2_mps: FloatArray  # leader speed, >= 0
    a2_mps2: FloatArray  # leader acceleration, finite and within LEADER_ACCEL_LIMIT_MPS2
    prev_mps2: FloatArray  # last command within +-mu g; NaN (was non-finite): no jerk limit
    mu_g_mps2: FloatArray  # mu g, mu within MU_RANGE
    ego_ok: NDArray[np.bool_]  # the ego speed was finite
    has_target: NDArray[np.bool_]  # the gap is neither NaN nor +inf
    contact: NDArray[np.bool_]  # a target at a gap <= 0 (or -inf)
    risk_latched: NDArray[np.bool_]  # the last step was Mode.RISK (the latch of follow_plan)

    def take(self, idx: NDArray[np.intp]) -> Readings:
        """The readings of the vehicles ``idx``."""
        return Readings(*(field[idx] for field in self))


def sanitise_readings(
    ego_speed_mps: ArrayLike,
    set_speed_mps: ArrayLike,
    gap_m: ArrayLike,
    leader_speed_mps: ArrayLike,
    mu: ArrayLike,
    leader_accel_mps2: ArrayLike | None = None,
    prev_accel_mps2: ArrayLike | None = None,
    risk_latched: ArrayLike | None = None,
) -> Readings:
    """Broadcast and flatten :func:`plan`'s inputs, with its sensor-fault fallbacks (its Notes).

    The prediction (eqs. 9-14) and the spacing policy (eqs. 1-4) need finite speeds, eq. 12's
    measured leader acceleration a plausible one, and the bound ``|a| <= mu g`` of eq. 22 a
    plausible mu; the gap is kept as measured, its faults decide the mode (``has_target``,
    ``contact``).
    """
    v1 = np.atleast_1d(np.asarray(ego_speed_mps, dtype=float))
    shape = np.broadcast_shapes(
        v1.shape,
        np.shape(set_speed_mps),
        np.shape(gap_m),
        np.shape(leader_speed_mps),
        np.shape(mu),
    )
    v1 = _as_array(v1, shape, 0.0).ravel()
    v_des = _as_array(set_speed_mps, shape, 0.0).ravel()
    s0 = _as_array(gap_m, shape, np.nan).ravel()
    v2 = _as_array(leader_speed_mps, shape, 0.0).ravel()
    mu_a = _as_array(mu, shape, MU_FALLBACK).ravel()
    a2 = _as_array(leader_accel_mps2, shape, 0.0).ravel()
    prev = _as_array(prev_accel_mps2, shape, np.nan).ravel()
    latched = _as_array(risk_latched, shape, 0.0).ravel() == 1.0

    ego_ok = np.isfinite(v1)
    v1 = np.where(ego_ok, np.maximum(v1, 0.0), 0.0)
    v_des = np.where(np.isfinite(v_des), np.maximum(v_des, 0.0), v1)
    mu_a = np.clip(np.where(np.isfinite(mu_a), mu_a, MU_FALLBACK), *MU_RANGE)
    mu_g = mu_a * G_MPS2
    has_target = ~np.isnan(s0) & (s0 != np.inf)
    v2 = np.where(np.isfinite(v2), np.maximum(v2, 0.0), 0.0)
    a2 = np.clip(
        np.where(np.isfinite(a2), a2, 0.0), -LEADER_ACCEL_LIMIT_MPS2, LEADER_ACCEL_LIMIT_MPS2
    )
    return Readings(
        v1_mps=v1,
        v_des_mps=v_des,
        gap_m=s0,
        v2_mps=v2,
        a2_mps2=a2,
        # non-finite (as documented in plan()): no jerk limit
        prev_mps2=np.where(np.isfinite(prev), np.clip(prev, -mu_g, mu_g), np.nan),
        mu_g_mps2=mu_g,
        ego_ok=ego_ok,
        has_target=has_target,
        contact=has_target & ~(s0 > 0),  # includes -inf
        risk_latched=latched,
    )


def _accel_limits(
    v1: FloatArray, mu_g: FloatArray, params: PlannerParams, prev: FloatArray, dt_s: float | None
):
    """Comfort limits at ``v1``, and the acceleration bounds ``(a_hi, c_lo)`` of every mode.

    ``a_hi`` is ``mu g`` (eq. 22) and, with ``comfort = "iso15622"``, the comfort acceleration
    and jerk limits; ``c_lo`` is ``-mu g`` or the comfort deceleration and jerk limits and the
    stopping taper ``STOP_DECEL + v1 / STOP_TAPER`` (which :func:`follow_interval` relaxes to
    its top where they would leave no feasible point).
    """
    lim = comfort_limits(v1)
    a_hi = mu_g.copy()
    c_lo = -mu_g.copy()
    if params.comfort == "iso15622":
        step = params.dt_s if dt_s is None else float(dt_s)
        jerk = lim.jerk_mps3 * step
        a_hi = np.minimum(a_hi, lim.accel_mps2)
        c_lo = np.maximum(c_lo, -np.minimum(lim.decel_mps2, STOP_DECEL_MPS2 + v1 / STOP_TAPER_S))
        jerk_ok = np.isfinite(prev)
        a_hi = np.where(jerk_ok, np.minimum(a_hi, prev + jerk), a_hi)
        c_lo = np.where(jerk_ok, np.maximum(c_lo, prev - jerk), c_lo)
        c_lo = np.minimum(c_lo, a_hi)  # the acceleration limit beats the jerk limit
    return lim, a_hi, c_lo


def follow_interval(
    v1: FloatArray,
    v_des: FloatArray,
    mu_g: FloatArray,
    a_hi: FloatArray,
    c_lo: FloatArray,
    decel_mps2: FloatArray,
    a_feas: FloatArray,
    params: PlannerParams,
) -> tuple[FloatArray, FloatArray]:
    """The interval ``[lo, top]`` the FOLLOW mode searches (empty, ``top < lo``, means RISK).

    ``top`` is the smallest of ``a_hi``, the speed cap (eq. 21: ``v1 + a dt <= v_max``; above
    ``v_max`` a comfortable deceleration ``decel_mps2`` back toward it) and ``a_feas`` (eq. 20);
    ``lo`` is ``c_lo`` where that still leaves a feasible point, else ``top``: comfort yields
    to eq. 20 only as far as eq. 20 needs (the least braking that keeps every ``s_i >= d_s``),
    never past ``-mu g`` (RISK is below that).
    """
    v_max = params.v_max_factor * v_des
    hi_v = np.where(
        v1 <= v_max,
        (v_max - v1) / params.dt_s,
        np.maximum(params.cruise_gain_per_s * (v_max - v1), -decel_mps2),
    )
    hi = np.maximum(np.minimum(a_hi, hi_v), -mu_g)
    top = np.minimum(hi, a_feas)
    lo = np.maximum(np.minimum(c_lo, top), -mu_g)
    return lo, top


def cruise_accel(
    r: Readings, lim: ComfortLimits, a_hi: FloatArray, c_lo: FloatArray, params: PlannerParams
) -> FloatArray:
    """The command without a target (Mode.CRUISE), for every vehicle of ``r``.

    The paper plans only with a target; without one J2 (eq. 18) has no gap to act on, so a
    proportional speed controller ``a = cruise_gain (v_des - v1)`` drives toward the set speed
    within the ISO 15622 acceleration and deceleration limits and the bounds ``[c_lo, a_hi]``
    (eq. 22's ``mu g``, and the comfort profile's limits). With no valid ego speed: ``a = 0``
    within the same bounds.
    """
    gain = params.cruise_gain_per_s * (r.v_des_mps - r.v1_mps)
    a_c = np.clip(np.clip(gain, -lim.decel_mps2, lim.accel_mps2), c_lo, a_hi)
    return np.where(r.ego_ok, a_c, np.clip(0.0, c_lo, a_hi))


def follow_plan(
    r: Readings, a_hi: FloatArray, c_lo: FloatArray, decel_mps2: FloatArray, params: PlannerParams
) -> PlanResult:
    """The command behind a target (Mode.FOLLOW, or Mode.RISK), for every vehicle of ``r``.

    For readings with a target at a positive gap and a valid ego speed. The feasible interval
    ``[lo, top]`` is :func:`follow_interval`'s (eqs. 20-22, with eq. 20's closed-form bound
    from the prediction of eqs. 9-14); the command is the global minimum of ``J = J1 + J2``
    (eqs. 15-19) over it, by :func:`sumo_cavoid.control.solver.solve`. When even ``-mu g``
    cannot keep ``s_i >= d_s`` (eq. 20) the collision-risk branch brakes with ``-mu g``
    (Mode.RISK, paper Fig. 11). RISK is latched: once it has fired (``r.risk_latched``) it
    holds until an acceleration no harsher than the comfort deceleration ``decel_mps2`` keeps
    every ``s_i >= d_s`` again, so full braking is not given up while it is still needed (and
    the plant's brake does not chatter between full pressure and its table). ``cost`` is J at
    the command, also where the command is not the solver's (RISK, the standstill hold).
    """
    v1, v2, mg = r.v1_mps, r.v2_mps, r.mu_g_mps2
    x, c, d_des = solver_inputs(v1, r.v_des_mps, r.gap_m, v2, r.a2_mps2, params)
    a_feas = solver.feasible_accel(x, c, params.d_s_m)
    lo, top = follow_interval(v1, r.v_des_mps, mg, a_hi, c_lo, decel_mps2, a_feas, params)
    ok = ~(a_feas < -mg) & ~(r.risk_latched & (a_feas < -decel_mps2))
    sol = np.full(v1.size, np.nan)
    jsol = np.full(v1.size, np.nan)
    if ok.all():
        sol, jsol = solver.solve(x, c, lo, top)
    elif ok.any():
        okk = np.flatnonzero(ok)
        sol[okk], jsol[okk] = solver.solve(x[okk], c, lo[okk], top[okk])
    sol = np.where(ok, sol, -mg)
    # Standstill hold, as every stop-and-go ACC has: J1's 1 / max(v, v_eps)^2 rewards a
    # stopped ego for moving at all, so behind a standing target the optimum creeps toward
    # it, brakes hard and creeps again (a limit cycle). A stopped ego stays stopped until its
    # target moves (a = 0 is feasible: a stopped ego that does not move keeps its gap).
    held = np.zeros(v1.size, dtype=bool)
    if params.standstill_hold:
        held = ok & (v1 <= STANDSTILL_MPS) & (v2 <= STANDSTILL_MPS) & (sol > 0.0)
        sol[held] = 0.0
    again = np.flatnonzero(~ok | held)  # J at a command that is not the solver's
    if again.size:
        jsol[again] = solver.cost(x[again], c, sol[again])
    tol = 1e-9 * (1.0 + np.abs(sol))
    at_end = (np.abs(sol - top) <= tol) | (np.abs(sol - lo) <= tol)
    return PlanResult(
        accel_mps2=sol,
        cost=jsol,
        mode=np.where(ok, Mode.FOLLOW.value, Mode.RISK.value).astype(np.int8),
        constraint_active=~ok | at_end | held,
        d_des_m=d_des,
    )


def plan(
    ego_speed_mps: ArrayLike,
    set_speed_mps: ArrayLike,
    gap_m: ArrayLike,
    leader_speed_mps: ArrayLike,
    mu: ArrayLike,
    params: PlannerParams,
    leader_accel_mps2: ArrayLike | None = None,
    prev_accel_mps2: ArrayLike | None = None,
    dt_s: float | None = None,
    risk_latched: ArrayLike | None = None,
) -> PlanResult:
    """Desired acceleration of every controlled vehicle (paper section 3, eqs. 9-22).

    With a target (finite ``gap_m``) the command minimises ``J = J1 + J2`` (eqs. 15-19) over
    the feasible interval ``[lo, hi]`` (Mode.FOLLOW): ``hi`` is the smallest of ``mu g``
    (eq. 22), the comfort acceleration limit, the speed cap (eq. 21: ``v1 + a dt <= v_max``;
    above ``v_max`` a comfortable deceleration back toward it) and the largest acceleration
    keeping ``s_i >= d_s`` for all i (eq. 20, closed form); ``lo`` is ``-mu g``, or the comfort
    deceleration/jerk limit, relaxed to ``hi`` where it leaves no feasible point (safety beats
    comfort, by as little as it must).
    When even ``-mu g`` cannot keep ``s_i >= d_s``, the collision-risk branch brakes with
    ``-mu g`` (Mode.RISK, paper Fig. 11), and keeps braking so (``risk_latched``, the caller's
    memory of the last step's mode) until the comfort deceleration would keep every
    ``s_i >= d_s`` again, or, with the target lost, until standstill. Without a target the ego
    cruises toward ``v_des`` with ``a = cruise_gain (v_des - v)`` held to the ISO 15622
    acceleration/deceleration limits (and the jerk limit when ``comfort = "iso15622"``),
    Mode.CRUISE. The parts are
    :func:`sanitise_readings`, :func:`cruise_accel` and :func:`follow_plan`; this function runs
    them compiled, element by element, in one call (with one vehicle NumPy's per-call cost was
    most of a step's), and ``_plan_numpy`` composes them in NumPy as the reference it is tested
    against (docs/performance.md section 1).

    Parameters
    ----------
    ego_speed_mps, set_speed_mps, gap_m, leader_speed_mps, mu : array_like, shape (n,) or scalar
        Ego speed v1, driver's set speed v_des, bumper-to-bumper gap s0 (NaN: no target),
        leader speed v2, road adhesion coefficient.
    params : PlannerParams
    leader_accel_mps2 : array_like, optional
        Measured leader acceleration, used when ``params.leader_model == "constant_accel"``.
    prev_accel_mps2 : array_like, optional
        Last command, for the jerk limit of the comfort profile.
    dt_s : float, optional
        Control step for the jerk limit; default ``params.dt_s``.
    risk_latched : array_like of bool, optional
        True where the last step's mode was RISK (default: nowhere); the planner itself keeps
        no state.

    Returns
    -------
    PlanResult

    Notes
    -----
    Sensor faults never yield a non-finite command or one outside ``[-mu g, a_max]``:

    - gap NaN or +inf: no target (cruise); gap <= 0 or -inf: RISK (already at contact);
    - leader speed non-finite with a finite gap: the leader is taken as standing still (the
      worst case for an object that is there); negative speeds are clipped to 0;
    - ego speed non-finite: RISK if a target is present (no prediction is possible, and the
      target is real), else a = 0 (CRUISE); cost is NaN;
    - set speed non-finite: the current ego speed is held as v_des;
    - mu non-finite: ``MU_FALLBACK``; every mu is held to ``MU_RANGE``;
    - leader or previous acceleration non-finite: 0, and no jerk limit, respectively.
    """
    values = (ego_speed_mps, set_speed_mps, gap_m, leader_speed_mps, mu, leader_accel_mps2,
              prev_accel_mps2, risk_latched)  # fmt: skip
    # the inputs as the rows of one array (one argument for the kernel, one allocation); the
    # usual call (arrays of the ego speed's one dimension, floats, Nones) fills them directly
    inputs = None
    if np.ndim(ego_speed_mps) == 1:
        inputs = np.empty((len(_PLAN_FILLS), np.shape(ego_speed_mps)[0]))
        try:
            for r, value in enumerate(values):
                inputs[r] = _PLAN_FILLS[r] if value is None else value
        except ValueError:  # another shape among them: broadcast below
            inputs = None
    if inputs is None:
        shape = np.broadcast_shapes(*(np.shape(v) for v in values if v is not None)) or (1,)
        inputs = np.empty((len(_PLAN_FILLS), math.prod(shape)))
        for r, value in enumerate(values):
            v = _PLAN_FILLS[r] if value is None else value
            inputs[r] = np.broadcast_to(np.asarray(v, dtype=float), shape).ravel()
    n = inputs.shape[1]
    k_ = _plan_constants(params, params.dt_s if dt_s is None else float(dt_s))
    floats = np.empty((3, n))  # one allocation for the three float outputs
    out = PlanResult(
        accel_mps2=floats[0],
        cost=floats[1],
        mode=np.empty(n, dtype=np.int8),
        constraint_active=np.empty(n, dtype=bool),
        d_des_m=floats[2],
    )
    threads = min(_THREADS[0], numba.config.NUMBA_NUM_THREADS)
    if threads > 1 and n >= PARALLEL_FROM:
        numba.set_num_threads(threads)
        _plan_kernel_parallel(inputs, k_, floats, out.mode, out.constraint_active, threads)
    else:
        _plan_kernel(0, n, inputs, k_, floats, out.mode, out.constraint_active)
    return out


# plan()'s inputs in the rows of the kernel's input array, and the value of an input not given
_PLAN_FILLS = (0.0, 0.0, np.nan, 0.0, MU_FALLBACK, 0.0, np.nan, 0.0)


# Threads of plan() (docs/performance.md, "Threads"): the library's default is one (`run` and
# the batch workers set their own); from PARALLEL_FROM vehicles on, where the start of a
# parallel region (tens of microseconds) is small against the work.
PARALLEL_FROM = 64


_THREADS = [config.threads_from_environment() or 1]


def set_threads(count: int) -> None:
    """Solve ``plan()``'s vehicles in ``count`` threads (at most Numba's ``NUMBA_NUM_THREADS``);
    the environment variable ``SUMO_CAVOID_THREADS`` sets it at import; 1 (the default):
    no threads."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count!r}")
    _THREADS[0] = int(count)


@contextlib.contextmanager
def using_threads(count: int):
    """:func:`set_threads` for the block; the count before comes back after it."""
    before = _THREADS[0]
    set_threads(count)
    try:
        yield
    finally:
        _THREADS[0] = before


def _plan_constants(params: PlannerParams, jerk_dt_s: float) -> FloatArray:
    """What :func:`_plan_kernel` reads: the parameters, then the solver's constants
    (:func:`_constants_of`); the last call's, while its arguments are the same (a frozen
    dataclass hashes all its fields, which cost more than the lookup saved)."""
    last = _CONSTANTS[0]
    if last[0] is params and last[1] == jerk_dt_s:
        return last[2]
    k_ = _constants_array(params, jerk_dt_s)
    _CONSTANTS[0] = (params, jerk_dt_s, k_)
    return k_


_CONSTANTS: list[tuple] = [(None, None, None)]
_K_SOLVER = 21  # where the solver's constants start in the kernel's parameter array


def _constants_array(params: PlannerParams, jerk_dt_s: float) -> FloatArray:
    t_sum, half_t2_sum = _horizon_sums(params.horizon_s, params.dt_s)
    p = params
    k_ = np.array([
        p.t_h_s, p.d0_m, p.k_buffer_s, p.d_min_m, p.d_max_m, p.k_s, p.v_eps_mps,
        p.v_max_factor, p.cruise_gain_per_s, p.dt_s, p.gap_recovery_s, p.d_s_m, p.s_min_m,
        jerk_dt_s, t_sum, half_t2_sum, p.k_v,
        p.leader_model == "constant_accel", p.comfort == "iso15622",
        p.sigmoid_centre == "s_min", p.standstill_hold,
        # solver.Constants, in its field order (_constants_of)
        p.dt_s, round(p.horizon_s / p.dt_s), SIGMOID_SLOPE_PER_M, p.k_v, p.v_eps_mps,
        p.gap_recovery_s,
    ], dtype=float)  # fmt: skip
    if k_.size != _K_SOLVER + len(solver.Constants._fields):  # a parameter added above them
        raise AssertionError(f"_K_SOLVER is {_K_SOLVER}; the solver's constants start elsewhere")
    k_.flags.writeable = False
    return k_


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _constants_of(k_):
    """The solver's constants from :func:`_constants_array` (built inside the kernel: a
    namedtuple argument costs Numba's dispatch more than the kernel's whole input array)."""
    b = _K_SOLVER
    return solver.Constants(k_[b], int(k_[b + 1]), k_[b + 2], k_[b + 3], k_[b + 4], k_[b + 5])


def _plan_numpy(
    ego_speed_mps: ArrayLike,
    set_speed_mps: ArrayLike,
    gap_m: ArrayLike,
    leader_speed_mps: ArrayLike,
    mu: ArrayLike,
    params: PlannerParams,
    leader_accel_mps2: ArrayLike | None = None,
    prev_accel_mps2: ArrayLike | None = None,
    dt_s: float | None = None,
    risk_latched: ArrayLike | None = None,
) -> PlanResult:
    """:func:`plan` written with NumPy from its parts (:func:`sanitise_readings`,
    :func:`cruise_accel`, :func:`follow_plan`): the reference the compiled plan() is tested
    against (tests/test_planner_compiled.py)."""
    # absurd but finite readings (1e308) overflow intermediate products to inf; the fallbacks
    # and the final clip below handle them, so the warnings would only be noise
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        r = sanitise_readings(
            ego_speed_mps,
            set_speed_mps,
            gap_m,
            leader_speed_mps,
            mu,
            leader_accel_mps2,
            prev_accel_mps2,
            risk_latched,
        )
        mu_g = r.mu_g_mps2
        lim, a_hi, c_lo = _accel_limits(r.v1_mps, mu_g, params, r.prev_mps2, dt_s)
        n = mu_g.size
        accel = np.zeros(n)
        cost = np.full(n, np.nan)
        # the modes' plain int values: NumPy converts an IntEnum member several times slower
        mode = np.full(n, Mode.CRUISE.value, dtype=np.int8)
        active = np.zeros(n, dtype=bool)
        d_des = np.full(n, np.nan)
        cruise = ~r.has_target
        if cruise.any():
            accel[cruise] = cruise_accel(r, lim, a_hi, c_lo, params)[cruise]
        risk = r.has_target & (r.contact | ~r.ego_ok)  # no prediction from these readings
        # a target lost while braking for it (a dropout, a car no longer seen after contact)
        # does not end full braking, standstill does
        risk |= r.risk_latched & ~r.has_target & (r.v1_mps > STANDSTILL_MPS)
        idx = np.flatnonzero(r.has_target & ~risk)
        if idx.size == n:  # every vehicle follows a target: no gather
            f = follow_plan(r, a_hi, c_lo, lim.decel_mps2, params)
        elif idx.size:
            f = follow_plan(r.take(idx), a_hi[idx], c_lo[idx], lim.decel_mps2[idx], params)
        if idx.size:
            accel[idx] = f.accel_mps2
            cost[idx] = f.cost
            mode[idx] = f.mode
            active[idx] = f.constraint_active
            d_des[idx] = f.d_des_m
        accel[risk] = -mu_g[risk]
        mode[risk] = Mode.RISK.value
        active[risk] = True
        # last line of defence: whatever happened above, the command is finite and in range
        accel = np.clip(np.where(np.isnan(accel), 0.0, accel), -mu_g, a_hi)
    return PlanResult(
        accel_mps2=accel, cost=cost, mode=mode, constraint_active=active, d_des_m=d_des
    )


# ----------------------------------------------------------------------------------------------
# plan() compiled: the same formulas as sanitise_readings, _accel_limits, cruise_accel and
# follow_plan (the NumPy reference, _plan_numpy), element by element, in one call per step.

_jit = njit(cache=True, nogil=True, error_model="numpy")
_CRUISE, _FOLLOW, _RISK = Mode.CRUISE.value, Mode.FOLLOW.value, Mode.RISK.value


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _lo(x, bound):
    """np.maximum(x, bound)."""
    return x if (x >= bound or x != x) else bound


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _hi(x, bound):
    """np.minimum(x, bound)."""
    return x if (x <= bound or x != x) else bound


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _clip(x, low, high):
    """np.clip(x, low, high)."""
    return _hi(_lo(x, low), high)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _comfort(v, low, high):
    """comfort._interp for one finite speed (np.interp between LOW and HIGH_SPEED_MPS)."""
    if v >= HIGH_SPEED_MPS:
        return high
    if v <= LOW_SPEED_MPS:
        return low
    slope = (high - low) / (HIGH_SPEED_MPS - LOW_SPEED_MPS)
    return slope * (v - LOW_SPEED_MPS) + low


@_jit
def _plan_kernel(start, end, inputs, k_, floats, mode, active):
    """plan() for vehicles ``start .. end - 1`` into the output arrays: ``inputs`` holds plan()'s
    inputs as rows (_PLAN_FILLS' order), ``k_`` the parameters (_plan_constants), ``floats``
    the command, cost and d_des as rows."""
    c = _constants_of(k_)
    s = solver.scratch(c.n_steps)
    w = solver.work(c.n_steps)
    x = np.zeros(solver.N_FIELDS)
    v1_in, vdes_in, s0_in, v2_in, mu_in, a2_in, prev_in, latched_in = inputs
    accel, cost, d_des = floats[0], floats[1], floats[2]
    for k in range(start, end):
        _plan_vehicle(k, v1_in, vdes_in, s0_in, v2_in, mu_in, a2_in, prev_in, latched_in, k_,
                      c, accel, cost, mode, active, d_des, s, w, x)  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy", parallel=True)
def _plan_kernel_parallel(inputs, k_, floats, mode, active, chunks):
    """:func:`_plan_kernel` on ``chunks`` blocks of vehicles in Numba's threads, each block
    with its own scratch (the same arithmetic per vehicle, so the same results; the serial
    kernel is called, not inlined, so this one compiles in seconds)."""
    n = inputs.shape[1]
    for b in prange(chunks):
        start, end = b * n // chunks, (b + 1) * n // chunks
        _plan_kernel(start, end, inputs, k_, floats, mode, active)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _plan_vehicle(k, v1_in, vdes_in, s0_in, v2_in, mu_in, a2_in, prev_in, latched_in, k_, c,
                  accel, cost, mode, active, d_des, s, w, x):  # fmt: skip
    """plan() for vehicle ``k`` (the body of :func:`_plan_kernel`'s loop)."""
    t_h, d0, k_buf, d_min, d_max, k_s, v_eps, v_max_f, gain, dt_p = k_[:10]
    tau_r, d_s, s_min, jerk_dt, t_sum, half_t2_sum, k_v = k_[10:17]
    const_accel, iso, centre_s_min, hold = k_[17] != 0, k_[18] != 0, k_[19] != 0, k_[20] != 0
    # sanitise_readings
    v1, v_des, s0, v2 = v1_in[k], vdes_in[k], s0_in[k], v2_in[k]
    ego_ok = math.isfinite(v1)
    v1 = _lo(v1, 0.0) if ego_ok else 0.0
    v_des = _lo(v_des, 0.0) if math.isfinite(v_des) else v1
    mu = mu_in[k] if math.isfinite(mu_in[k]) else MU_FALLBACK
    mu_g = _clip(mu, _MU_LO, _MU_HI) * G_MPS2
    has_target = not math.isnan(s0) and s0 != math.inf
    v2 = _lo(v2, 0.0) if math.isfinite(v2) else 0.0
    a2 = a2_in[k] if math.isfinite(a2_in[k]) else 0.0
    a2 = _clip(a2, -LEADER_ACCEL_LIMIT_MPS2, LEADER_ACCEL_LIMIT_MPS2)
    prev = _clip(prev_in[k], -mu_g, mu_g) if math.isfinite(prev_in[k]) else math.nan
    contact = has_target and not (s0 > 0)
    latched = latched_in[k] == 1.0
    # _accel_limits
    lim_accel = _comfort(v1, ACCEL_LOW_MPS2, ACCEL_HIGH_MPS2)
    lim_decel = _comfort(v1, DECEL_LOW_MPS2, DECEL_HIGH_MPS2)
    a_hi, c_lo = mu_g, -mu_g
    if iso:
        jerk = _comfort(v1, JERK_LOW_MPS3, JERK_HIGH_MPS3) * jerk_dt
        a_hi = _hi(a_hi, lim_accel)
        c_lo = _lo(c_lo, -_hi(lim_decel, STOP_DECEL_MPS2 + v1 / STOP_TAPER_S))
        if math.isfinite(prev):
            a_hi = _hi(a_hi, prev + jerk)
            c_lo = _lo(c_lo, prev - jerk)
        c_lo = _hi(c_lo, a_hi)
    a, j, m, act, dd = 0.0, math.nan, _CRUISE, False, math.nan
    if not has_target:  # cruise_accel
        if ego_ok:
            a = _clip(_clip(gain * (v_des - v1), -lim_decel, lim_accel), c_lo, a_hi)
        else:
            a = _clip(0.0, c_lo, a_hi)
    risk = has_target and (contact or not ego_ok)
    risk = risk or (latched and not has_target and v1 > STANDSTILL_MPS)
    if has_target and not risk:  # follow_plan, solver_inputs, distance_reference
        dd = _clip(t_h * v1 + d0 - k_buf * (v2 - v1), d_min, d_max)
        if centre_s_min:
            centre = s_min
        else:  # equilibrium_offset
            v = _lo(v1, v_eps)
            r = 2.0 * k_v * t_sum / (SIGMOID_SLOPE_PER_M * k_s * dd * v**3 * half_t2_sum)
            r = _clip(0.25 if math.isnan(r) else r, R_FLOOR, 0.25)
            x0 = math.log(((1.0 - 2.0 * r) + math.sqrt(1.0 - 4.0 * r)) / (2.0 * r))
            centre = dd - x0 / SIGMOID_SLOPE_PER_M
        deficit = _lo(dd - s0, 0.0)
        x[solver.V1], x[solver.VC], x[solver.S0] = v1, _lo(v_max_f * v_des, v1), s0
        x[solver.V2], x[solver.A2] = v2, a2 if const_accel else 0.0
        x[solver.W_S], x[solver.CTR], x[solver.DEF] = k_s * dd, centre, deficit
        x[solver.RATE] = _hi(v1 - v2, deficit / tau_r) if tau_r > 0 else 0.0 * deficit
        a_feas = solver.max_accel_within_reach(x, c, d_s)
        v_max = v_max_f * v_des  # follow_interval
        if v1 <= v_max:
            hi_v = (v_max - v1) / dt_p
        else:
            hi_v = _lo(gain * (v_max - v1), -lim_decel)
        top = _hi(_lo(_hi(a_hi, hi_v), -mu_g), a_feas)
        lo = _lo(_hi(c_lo, top), -mu_g)
        ok = not (a_feas < -mu_g) and not (latched and a_feas < -lim_decel)
        solver.set_vehicle(x, c, w)
        if ok:
            a, j = solver._minimise(x, c, w, s, lo, top)
        else:
            a = -mu_g
        held = hold and ok and v1 <= STANDSTILL_MPS and v2 <= STANDSTILL_MPS and a > 0.0
        if held:
            a = 0.0
        if not ok or held:
            j = solver.evaluate_into(x, a, c, False, w)[2]
        tol = 1e-9 * (1.0 + abs(a))
        at_end = abs(a - top) <= tol or abs(a - lo) <= tol
        m = _FOLLOW if ok else _RISK
        act = not ok or at_end or held
    if risk:
        a, m, act = -mu_g, _RISK, True
    # last line of defence: whatever happened above, the command is finite and in range
    accel[k] = _clip(0.0 if math.isnan(a) else a, -mu_g, a_hi)
    cost[k], mode[k], active[k], d_des[k] = j, m, act, dd
