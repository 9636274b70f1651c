"""Solver benchmark: plan() per vehicle vs SciPy SLSQP per solve vs a dense-grid reference."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from sumo_cavoid.control import solver
from sumo_cavoid.control.comfort import comfort_limits
from sumo_cavoid.control.planner import (
    G_MPS2,
    FollowProblem,
    PlannerParams,
    follow_interval,
    follow_problem,
    plan,
    solver_inputs,
)


def random_following_states(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Realistic following states: ego 5-35 m/s, leader within ~3 m/s of it, gap 10-120 m."""
    v1 = rng.uniform(5.0, 35.0, n)
    v2 = np.clip(v1 + rng.normal(0.0, 3.0, n), 0.0, None)
    return {
        "ego_speed_mps": v1,
        "set_speed_mps": np.clip(v1 * rng.uniform(0.95, 1.2, n), 1.0, None),
        "gap_m": rng.uniform(10.0, 120.0, n),
        "leader_speed_mps": v2,
        "mu": rng.uniform(0.5, 1.0, n),
    }


def broad_states(n: int, seed: int) -> dict[str, np.ndarray]:
    """Harder states for correctness checks: stops, standing leaders, gaps from 2 to 150 m."""
    rng = np.random.default_rng(seed)
    v1 = rng.uniform(0, 40, n)
    return {
        "ego_speed_mps": v1,
        "set_speed_mps": np.clip(v1 * rng.uniform(0.8, 1.3, n), 1, None),
        "gap_m": rng.uniform(2, 150, n),
        "leader_speed_mps": np.clip(v1 + rng.normal(0, 6, n), 0, None),
        "mu": rng.uniform(0.3, 1.0, n),
    }


def search_interval(
    st: dict[str, np.ndarray], params: PlannerParams
) -> tuple[FollowProblem, np.ndarray, np.ndarray]:
    """The objective and plan()'s search interval ``[lo, hi]`` for ``comfort = "none"``."""
    prob, _, a_feas = follow_problem(
        st["ego_speed_mps"], st["set_speed_mps"], st["gap_m"], st["leader_speed_mps"], params
    )
    mg = np.asarray(st["mu"], dtype=float) * G_MPS2
    v1 = np.asarray(st["ego_speed_mps"], dtype=float)
    lo, hi = follow_interval(
        v1, np.asarray(st["set_speed_mps"], dtype=float), mg, mg, -mg,
        comfort_limits(v1).decel_mps2, a_feas, params,
    )  # fmt: skip
    return prob, lo, hi


def grid_minimum(prob: FollowProblem, lo: float, hi: float, step: float) -> float:
    """min J over ``lo, lo + step, ..., hi`` (one vehicle), in chunks to bound memory."""
    g = np.append(np.arange(lo, hi, step), hi)
    return min(float(prob.cost(c[None, :]).min()) for c in np.array_split(g, 1 + g.size // 20000))


def _best_us(fn: Any, repeats: int) -> float:
    """Best wall time of ``fn()`` over ``repeats`` calls after one warm-up call, in µs."""
    fn()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e6


def solver_benchmark(
    sizes: tuple[int, ...] = (1, 100, 1000),
    seed: int = 0,
    repeats: int = 5,
    slsqp_states: int = 50,
    grid_step_mps2: float = 1e-3,
) -> dict[str, Any]:
    """Time plan() per vehicle, SciPy SLSQP per solve, and compare the J they reach.

    SLSQP starts from a = 0 with the same objective (plan()'s compiled J), the bounds
    ``[lo, hi]`` and the gap constraint of eq. 20 as ``min_i s_i - d_s >= 0``; an SLSQP answer
    violating it by more than 1e-6 m counts as J = inf. The dense-grid reference evaluates J
    every ``grid_step_mps2`` over the feasible interval. SciPy is imported here only.

    Returns
    -------
    dict
        ``plan_us_per_vehicle`` (size -> best of ``repeats``, µs), ``eval_us_per_vehicle`` (one
        evaluation of J over the horizon per vehicle at the largest size, µs),
        ``plan_in_evaluations`` (their ratio), ``slsqp_us_per_solve``,
        ``speedup`` (SLSQP per solve / plan per vehicle at the largest size), ``j_plan``,
        ``j_slsqp``, ``j_grid`` (per FOLLOW state), ``slsqp_worse_share`` (SLSQP's J above ours
        by more than 1e-9 relative), ``plan_worse_than_grid_share``, ``grid_step_mps2``.
    """
    from scipy.optimize import minimize

    # the comfort-free interval: the one search_interval, the grid and SLSQP search too
    params = PlannerParams(comfort="none")
    rng = np.random.default_rng(seed)
    per_vehicle: dict[int, float] = {}
    for n in sizes:
        st = random_following_states(n, rng)
        per_vehicle[n] = _best_us(lambda st=st: plan(params=params, **st), repeats) / n
        if n == max(sizes):
            big = st
    # the unit of the solver's work: J over the whole horizon once per vehicle, as the
    # compiled solver evaluates it; plan() / this = evaluations' worth per vehicle
    _, lo, hi = search_interval(big, params)
    v1, v2 = big["ego_speed_mps"], big["leader_speed_mps"]
    x, c, _ = solver_inputs(v1, big["set_speed_mps"], big["gap_m"], v2, 0.0 * v1, params)
    a = 0.5 * (lo + hi)
    eval_us = _best_us(lambda: solver.cost(x, c, a), repeats) / max(sizes)

    st = random_following_states(slsqp_states, rng)
    res = plan(params=params, **st)
    prob, lo, hi = search_interval(st, params)
    v1 = st["ego_speed_mps"]
    x, c, _ = solver_inputs(
        v1, st["set_speed_mps"], st["gap_m"], st["leader_speed_mps"], 0.0 * v1, params
    )
    follow = np.flatnonzero(res.mode == 1)
    solver.evaluate(x[0], 0.0, c, False)  # compiled for a call from Python before the clock runs
    j_slsqp, j_grid = [], []
    t_total = 0.0
    for i in follow:
        sub = prob.take(np.array([i]))

        def fun(a: np.ndarray, row: np.ndarray = x[i]) -> float:
            return solver.evaluate(row, float(a[0]), c, False)[2]  # plan()'s own compiled J

        def gap(a: np.ndarray, sub: FollowProblem = sub) -> float:
            return float(sub.min_gap(a)[0] - params.d_s_m)

        t0 = time.perf_counter()
        out = minimize(
            fun,
            np.array([np.clip(0.0, lo[i], hi[i])]),
            method="SLSQP",
            bounds=[(lo[i], hi[i])],
            constraints=[{"type": "ineq", "fun": gap}],
        )
        t_total += time.perf_counter() - t0
        a = np.array([float(np.clip(out.x[0], lo[i], hi[i]))])
        j_slsqp.append(fun(a) if gap(a) >= -1e-6 else np.inf)
        j_grid.append(grid_minimum(sub, lo[i], hi[i], grid_step_mps2))
    j_plan = res.cost[follow]
    js, jg = np.array(j_slsqp), np.array(j_grid)
    slsqp_us = t_total / max(follow.size, 1) * 1e6
    return {
        "plan_us_per_vehicle": per_vehicle,
        "eval_us_per_vehicle": eval_us,
        "plan_in_evaluations": per_vehicle[max(sizes)] / eval_us,
        "slsqp_us_per_solve": slsqp_us,
        "speedup": slsqp_us / per_vehicle[max(sizes)],
        "j_plan": j_plan.tolist(),
        "j_slsqp": js.tolist(),
        "j_grid": jg.tolist(),
        "slsqp_worse_share": float(np.mean(js > j_plan * (1 + 1e-9))) if js.size else 0.0,
        "plan_worse_than_grid_share": float(np.mean(j_plan > jg * (1 + 1e-9))) if jg.size else 0.0,
        "grid_step_mps2": grid_step_mps2,
    }
