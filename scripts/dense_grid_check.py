"""The solver against a brute-force dense grid on many random states (too slow for the tests).

    python scripts/dense_grid_check.py --states 10000 --step 1e-4 --workers 2

For every FOLLOW state, J at plan()'s command must be <= (1 + 1e-9) times the minimum of J on the
grid ``lo, lo + step, ..., hi`` over the solver's feasible interval. The states are those of
``sumo_cavoid.bench.solver.broad_states`` (as tests/test_planner.py), and the
planner runs without the standstill hold, which overrides the objective on purpose.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import time

import numpy as np

from sumo_cavoid.bench.solver import broad_states, grid_minimum, search_interval
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.planner import PlannerParams, plan

P = PlannerParams(standstill_hold=False)


def check(args: tuple[int, int, int, float]) -> tuple[int, int, float]:
    """(FOLLOW states checked, states worse than the grid, largest relative excess)."""
    n, seed, chunk, step = args
    st = {k: v[chunk::8] for k, v in broad_states(n, seed).items()}  # one eighth of the states
    r = plan(params=P, **st)
    prob, lo, hi = search_interval(st, P)
    follow = np.flatnonzero(r.mode == Mode.FOLLOW)
    worse, excess = 0, -np.inf
    for i in follow:
        jg = grid_minimum(prob.take(np.array([i])), lo[i], hi[i], step)
        excess = max(excess, (r.cost[i] - jg) / jg)
        worse += r.cost[i] > jg * (1 + 1e-9)
    return follow.size, worse, excess


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=10_000)
    parser.add_argument("--step", type=float, default=1e-4)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    a = parser.parse_args()
    start = time.perf_counter()
    with cf.ProcessPoolExecutor(a.workers) as pool:
        parts = list(pool.map(check, [(a.states, a.seed, c, a.step) for c in range(8)]))
    checked = sum(p[0] for p in parts)
    worse = sum(p[1] for p in parts)
    excess = max(p[2] for p in parts)
    print(
        f"{checked} FOLLOW states of {a.states}, grid step {a.step:g} m/s^2: {worse} worse than "
        f"the grid beyond 1e-9 relative (largest relative excess {excess:.2e}); "
        f"{time.perf_counter() - start:.0f} s"
    )


if __name__ == "__main__":
    main()
