"""Solver internals: blocked evaluation, the one-item refine, global minima among cap kinks."""

import numpy as np
import pytest

from sumo_cavoid import planner as pl
from sumo_cavoid.bench_solver import grid_minimum, random_following_states, search_interval
from sumo_cavoid.modes import Mode

P = pl.PlannerParams()


def _problem(n, seed):
    st = random_following_states(n, np.random.default_rng(seed))
    prob, lo, hi = search_interval(st, P)
    ok = np.flatnonzero(hi >= lo)
    return prob.take(ok), lo[ok], hi[ok]


def test_blocked_evaluation_matches_one_call():
    prob, lo, hi = _problem(700, 1)  # several blocks of _BLOCK_ELEMS
    a = lo + (hi - lo) * np.random.default_rng(2).uniform(0, 1, lo.size)
    grid = lo[:, None] + (hi - lo)[:, None] * np.linspace(0, 1, 5)
    for fn, x in (("terms", grid), ("derivatives", a)):
        whole = getattr(prob, fn)(x)
        parts = pl._blocked(prob, None, x, fn)
        rows = np.arange(lo.size)[::-1]
        gathered = pl._blocked(prob, rows, x[rows], fn)
        for w, p, g in zip(whole, parts, gathered, strict=True):
            np.testing.assert_allclose(p, w, rtol=1e-13)
            np.testing.assert_allclose(g, w[rows], rtol=1e-13)
    assert all(r.size == 0 for r in pl._blocked(prob, np.arange(0), a[:0], "derivatives"))


def test_one_item_refine_takes_the_batched_steps():
    prob, lo, hi = _problem(60, 3)
    x0 = lo + (hi - lo) * np.random.default_rng(4).uniform(0, 1, lo.size)
    for i in range(lo.size):
        one = pl._refine_one(prob.take(np.array([i])), x0[i], lo[i], hi[i])
        two = pl._refine(prob.take(np.array([i, i])), x0[[i, i]], lo[[i, i]], hi[[i, i]])
        assert one[0][0] == two[0][0] and one[1][0] == two[1][0]


def test_global_minimum_among_cap_kinks():
    """Set speed just below the ego speed: J is rippled with V-shaped local minima at the
    cap kinks a_i = (v_cap - v1) / t_i (here 1.63 and 1.90, 3e-6 apart in relative J); the
    global one is at a = dv_cap / t_7 (dense-grid confirmed)."""
    st = {
        "ego_speed_mps": np.array([12.309102539293221]),
        "set_speed_mps": np.array([12.227706613982143]),
        "gap_m": np.array([22.779942277745896]),
        "leader_speed_mps": np.array([16.10716760302319]),
        "mu": np.array([0.8783327752236956]),
    }
    r = pl.plan(params=P, **st)
    prob, lo, hi = search_interval(st, P)
    assert r.mode[0] == Mode.FOLLOW
    kink = (prob.v_cap_mps[0] - prob.v1_mps[0]) / prob.t_s[6]
    assert r.accel_mps2[0] == pytest.approx(kink, abs=1e-7)
    assert r.cost[0] <= grid_minimum(prob, lo[0], hi[0], 1e-4) * (1 + 1e-12)


def test_near_cap_states_against_dense_grid():
    """Set speed a little below the ego speed and a faster leader close ahead: a share of
    these minima sit among the cap kinks, where the branch and bound over kinks does the
    work (2 of the first 12 here, the others at an end or below 0): no worse than a 1e-4 grid.
    """
    rng = np.random.default_rng(5)
    n = 12
    v1 = rng.uniform(5, 30, n)
    st = {
        "ego_speed_mps": v1,
        "set_speed_mps": v1 * rng.uniform(0.93, 1.0, n),
        "gap_m": rng.uniform(15, 35, n),
        "leader_speed_mps": v1 + rng.uniform(1, 5, n),
        "mu": rng.uniform(0.5, 1.0, n),
    }
    r = pl.plan(params=P, **st)
    prob, lo, hi = search_interval(st, P)
    dvc = prob.v_cap_mps - prob.v1_mps
    a = r.accel_mps2
    among_kinks = (a > dvc / prob.t_s[-1]) & (a < dvc / prob.t_s[0]) & (a < hi - 1e-9)
    assert np.count_nonzero(among_kinks) >= 2
    for i in np.flatnonzero(r.mode == Mode.FOLLOW):
        jg = grid_minimum(prob.take(np.array([i])), lo[i], hi[i], 1e-4)
        assert r.cost[i] <= jg * (1 + 1e-9), i


def test_threads_do_not_share_scratch_buffers():
    """plan() reuses per-thread evaluation buffers: two threads planning at once (as Dask's
    threaded workers may) get exactly what each gets alone."""
    from concurrent.futures import ThreadPoolExecutor

    states = [random_following_states(300, np.random.default_rng(s)) for s in (7, 8)]
    alone = [pl.plan(params=P, **st).accel_mps2 for st in states]
    with ThreadPoolExecutor(2) as pool:
        for _ in range(3):
            both = list(pool.map(lambda st: pl.plan(params=P, **st).accel_mps2, states))
            for got, want in zip(both, alone, strict=True):
                np.testing.assert_array_equal(got, want)
