"""The compiled solver: its J is the NumPy objective's, global minima among cap kinks, threads."""

from dataclasses import replace

import numpy as np
import pytest

from sumo_cavoid.bench.solver import (
    broad_states,
    grid_minimum,
    random_following_states,
    search_interval,
)
from sumo_cavoid.control import planner as pl
from sumo_cavoid.control import solver
from sumo_cavoid.control.modes import Mode
from tests.conftest import S_MIN_PLANNER

# search_interval's interval is comfort-free, so these compare plan() without the comfort profile
P = pl.PlannerParams(comfort="none")
# the objective the named adversarial states below were found on: S_j centred at s_min = 15 m,
# v_max = 1.1 v_des (cap kinks need v_max above the set speed)
S_MIN = S_MIN_PLANNER


def _problem(n, seed):
    st = random_following_states(n, np.random.default_rng(seed))
    prob, lo, hi = search_interval(st, P)
    ok = np.flatnonzero(hi >= lo)
    return prob.take(ok), lo[ok], hi[ok]


def _rows(st, params, a2=None):
    """The compiled solver's rows and the NumPy reference objective for the same states."""
    v1, v2 = st["ego_speed_mps"], st["leader_speed_mps"]
    a2 = np.zeros_like(v1) if a2 is None else a2
    x, c, _ = pl.solver_inputs(v1, st["set_speed_mps"], st["gap_m"], v2, a2, params)
    prob, _, a_feas = pl.follow_problem(v1, st["set_speed_mps"], st["gap_m"], v2, params, a2)
    return x, c, prob, a_feas


@pytest.mark.parametrize(
    "params",
    [
        pl.PlannerParams(),
        pl.PlannerParams(leader_model="constant_accel"),
        # every constant of solver.Constants away from the defaults and from each other
        pl.PlannerParams(
            horizon_s=6.0, dt_s=0.2, k_v=3.0, k_s=0.4, v_eps_mps=0.7, gap_recovery_s=2.5
        ),
        pl.PlannerParams(sigmoid_centre="s_min", s_min_m=10.0, gap_recovery_s=0.0),
    ],
    ids=["constant_speed", "constant_accel", "other_constants", "s_min"],
)
def test_compiled_objective_is_the_numpy_objective(params):
    """solver.evaluate gives FollowProblem's J1, J2, J, J' and J'' (eqs. 15-19) on broad states,
    at accelerations that stop the ego, cap it, or neither inside the horizon."""
    st = broad_states(3000, 11)
    rng = np.random.default_rng(12)
    a2 = rng.uniform(-4, 2, 3000)
    x, c, prob, _ = _rows(st, params, a2)
    for a in (np.zeros(3000), rng.uniform(-12, 6, 3000), rng.uniform(-0.3, 0.3, 3000)):
        got = np.array([solver.evaluate(x[k], a[k], c, True) for k in range(a.size)])
        j1, j2 = prob.terms(a)
        jj, dj, d2j = prob.derivatives(a)
        np.testing.assert_allclose(got[:, 0], j1, rtol=1e-13)
        np.testing.assert_allclose(got[:, 1], j2, rtol=1e-12, atol=1e-13 * jj.max())
        np.testing.assert_allclose(got[:, 2], jj, rtol=1e-12)
        np.testing.assert_allclose(got[:, 3], dj, rtol=1e-10, atol=1e-10 * np.abs(dj).max())
        np.testing.assert_allclose(got[:, 4], d2j, rtol=1e-10, atol=1e-10 * np.abs(d2j).max())
        np.testing.assert_allclose(solver.cost(x, c, a), jj, rtol=1e-12)


def test_compiled_objective_where_the_sigmoid_saturates():
    """Gaps far above and predicted gaps far below s_min (|x_i| up to ~5000, where exp
    overflows or underflows and is capped at +-700): S_j is 0 or 1 there, as in NumPy."""
    st = {
        "ego_speed_mps": np.array([60.0, 0.0, 45.0, 30.0]),
        "set_speed_mps": np.array([60.0, 10.0, 45.0, 30.0]),
        "gap_m": np.array([5000.0, 3.0, 1.0, 800.0]),
        "leader_speed_mps": np.array([0.0, 45.0, 0.0, 30.0]),
    }
    x, c, prob, _ = _rows(st, P)
    for a in (-9.0, 0.0, 3.0):
        got = np.array([solver.evaluate(x[k], a, c, True) for k in range(4)])
        np.testing.assert_allclose(
            got[:, :3],
            np.column_stack((*prob.terms(np.full(4, a)), prob.cost(np.full(4, a)))),
            rtol=1e-12,
        )
        np.testing.assert_allclose(
            got[:, 3], prob.derivatives(np.full(4, a))[1], rtol=1e-10, atol=1e-12
        )


def test_compiled_exp_is_numpys_exp():
    """The solver's own exp (a rounding by 1.5 * 2^52, the float 2^k written as bits, a Taylor
    polynomial) is NumPy's to a few ulps: across its range, at the ties of x / ln 2 where the
    rounding turns, at and beyond the +-700 cap and at the float extremes."""
    rng = np.random.default_rng(3)
    ties = (np.arange(-1010, 1010) + 0.5) * np.log(2.0)
    ends = [-700.0, 700.0, -700.5, 700.5, -1e308, 1e308, 0.0, -0.0, 1e-300]
    x = np.concatenate([rng.uniform(-60, 60, 20000), rng.uniform(-700, 700, 20000), ties, ends])
    bits = np.empty(x.size, np.int64)
    scale, mant = bits.view(np.float64), np.empty(x.size)
    scale[:] = x
    solver._exp_in_place(bits, scale, mant)
    np.testing.assert_allclose(scale * mant, np.exp(np.clip(x, -700, 700)), rtol=2e-15, atol=0)


@pytest.mark.parametrize("leader_model", ["constant_speed", "constant_accel"])
def test_compiled_feasible_bound_is_the_closed_form(leader_model):
    """solver.feasible_accel is prediction.max_accel_within_reach (eq. 20) to the last bit."""
    params = pl.PlannerParams(leader_model=leader_model)
    st = broad_states(3000, 13)
    x, c, _, a_feas = _rows(st, params, np.random.default_rng(14).uniform(-4, 2, 3000))
    np.testing.assert_array_equal(solver.feasible_accel(x, c, params.d_s_m), a_feas)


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
    r = pl.plan(params=S_MIN, **st)
    prob, lo, hi = search_interval(st, S_MIN)
    assert r.mode[0] == Mode.FOLLOW
    kink = (prob.v_cap_mps[0] - prob.v1_mps[0]) / prob.t_s[6]
    assert r.accel_mps2[0] == pytest.approx(kink, abs=1e-7)
    assert r.cost[0] <= grid_minimum(prob, lo[0], hi[0], 1e-4) * (1 + 1e-12)


def test_kink_span_is_the_outermost_kinks_inside_the_cell():
    """solver._kink_span (where a kink-crowded cell is split when one end of it is smooth)
    against every kink a_i = c / t_i of both families listed by hand, for cells that hold
    both families, one, or none."""
    dt, n_steps = 0.1, 100
    t = dt * np.arange(1, n_steps + 1)
    for c_eps, c_cap, lo, hi in ((-18.9, 2.6, -4.4, 4.4), (-18.9, 2.6, 0.0, 4.4),
                                 (-0.3, 0.4, -0.2, 0.3), (-18.9, 2.6, -1.0, 0.2)):  # fmt: skip
        n0, i0 = solver._kink_range(c_eps, lo, hi, dt, n_steps)
        n1, i1 = solver._kink_range(c_cap, lo, hi, dt, n_steps)
        got = solver._kink_span((c_eps, c_cap), n0, i0, n1, i1, lo, hi, dt)
        kinks = np.concatenate((c_eps / t, c_cap / t))
        inside = kinks[(kinks > lo) & (kinks < hi)]
        expected = (inside.min(), inside.max()) if inside.size else (hi, lo)
        assert got == pytest.approx(expected, rel=1e-12)


def test_global_minimum_in_traffic_a_little_below_the_cap():
    """The states that cost the search most in steady traffic: egos 0.1-1 m/s below their cap
    behind a leader gently accelerating, with a jerk-limited interval around 0, where J ripples
    between cap kinks 0.003 m/s^2 apart and the cells are split at their outermost kink: no
    worse than a 1e-5 m/s^2 grid."""
    rng = np.random.default_rng(17)
    n = 24
    params = pl.PlannerParams(comfort="none", leader_model="constant_accel")
    v_des = np.full(n, 30.0)
    v1 = params.v_max_factor * v_des - rng.uniform(0.1, 1.0, n)
    st = {
        "ego_speed_mps": v1,
        "set_speed_mps": v_des,
        "gap_m": rng.uniform(50.0, 75.0, n),
        "leader_speed_mps": v1 + rng.uniform(-0.3, 0.3, n),
    }
    x, c, prob, a_feas = _rows(st, params, rng.uniform(0.0, 0.25, n))
    lo, hi = np.full(n, -0.25), np.minimum(a_feas, 0.3)
    a, j = solver.solve(x, c, lo, hi)
    dvc = prob.v_cap_mps - prob.v1_mps
    among_kinks = (a > dvc / prob.t_s[-1]) & (a < dvc / prob.t_s[0]) & (a < hi - 1e-9)
    assert np.count_nonzero(among_kinks) >= 4, a  # the regime this test is for (8 of 24)
    for k in range(n):
        assert j[k] <= grid_minimum(prob.take(np.array([k])), lo[k], hi[k], 1e-5) * (1 + 1e-12)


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
    r = pl.plan(params=S_MIN, **st)
    prob, lo, hi = search_interval(st, S_MIN)
    dvc = prob.v_cap_mps - prob.v1_mps
    a = r.accel_mps2
    among_kinks = (a > dvc / prob.t_s[-1]) & (a < dvc / prob.t_s[0]) & (a < hi - 1e-9)
    assert np.count_nonzero(among_kinks) >= 2
    for i in np.flatnonzero(r.mode == Mode.FOLLOW):
        jg = grid_minimum(prob.take(np.array([i])), lo[i], hi[i], 1e-4)
        assert r.cost[i] <= jg * (1 + 1e-9), i


def test_threads_plan_independently():
    """Two threads planning at once (as Dask's threaded workers may; the compiled solver
    releases the GIL) get exactly what each gets alone."""
    from concurrent.futures import ThreadPoolExecutor

    states = [random_following_states(300, np.random.default_rng(s)) for s in (7, 8)]
    alone = [pl.plan(params=P, **st).accel_mps2 for st in states]
    with ThreadPoolExecutor(2) as pool:
        for _ in range(3):
            both = list(pool.map(lambda st: pl.plan(params=P, **st).accel_mps2, states))
            for got, want in zip(both, alone, strict=True):
                np.testing.assert_array_equal(got, want)


NAMES = ("ego_speed_mps", "set_speed_mps", "gap_m", "leader_speed_mps", "mu")


def _closing_states(n, rng):
    """Slow or closing states, where J has a local minimum right of many v_eps kinks."""
    v1 = rng.uniform(0.2, 20, n)
    return {
        "ego_speed_mps": v1,
        "set_speed_mps": v1 * rng.uniform(0.9, 1.3, n),
        "gap_m": rng.uniform(2, 40, n),
        "leader_speed_mps": np.clip(v1 - rng.uniform(-1, 8, n), 0, None),
        "mu": rng.uniform(0.3, 1.0, n),
    }


@pytest.mark.parametrize(
    "params",
    [
        replace(S_MIN, k_s=0.3, standstill_hold=False),
        replace(S_MIN, k_v=3.0, standstill_hold=False),
        replace(S_MIN, v_eps_mps=1e-3, standstill_hold=False),
        replace(P, k_s=0.3, standstill_hold=False),
        replace(P, k_v=3.0, v_max_factor=1.1, standstill_hold=False),
    ],
    ids=["s_min,k_s=0.3", "s_min,k_v=3", "s_min,v_eps=1e-3", "d_des,k_s=0.3", "d_des,k_v=3"],
)
def test_global_minimum_with_other_weights(params):
    """Right of the last v_eps kink J can fall into a minimum near the kink, rise, and fall
    again to the cell's end, so the slopes at the piece's ends do not both point inward; each
    of these sets had such misses before such pieces were searched further. Dense grid
    of 1e-3 m/s^2 of the compiled J (itself held to the NumPy J above)."""
    st = _closing_states(500, np.random.default_rng(21))
    r = pl.plan(params=params, **st)
    _, lo, hi = search_interval(st, params)
    v1 = st["ego_speed_mps"]
    x, c, _ = pl.solver_inputs(
        v1, st["set_speed_mps"], st["gap_m"], st["leader_speed_mps"], 0 * v1, params
    )
    for i in np.flatnonzero(r.mode == Mode.FOLLOW):
        g = np.append(np.arange(lo[i], hi[i], 1e-3), hi[i])
        jg = solver.cost(np.repeat(x[i : i + 1], g.size, axis=0), c, g).min()
        assert r.cost[i] <= jg * (1 + 1e-9), (i, {k: v[i] for k, v in st.items()})


def test_ego_at_its_cap_has_no_kinks_to_search():
    """v1 = v_cap puts every cap kink at a = 0, a grid point or an end, never inside a cell:
    no kinks (the search used to halve down to a = 0 forty times, then evaluate every v_eps
    kink of a 1000 s horizon). The answer is still the dense-grid minimum."""
    assert solver._kink_range(0.0, -1.25, 0.0, 0.1, 10_000) == (0, 1)
    assert solver._kink_range(2.0, -1.25, 0.0, 0.1, 10_000)[0] == 0  # cap above: none below 0
    params = replace(S_MIN, horizon_s=100.0)
    st = {k: np.array([v]) for k, v in zip(NAMES, (11.0, 10.0, 40.0, 11.0, 0.8), strict=True)}
    r = pl.plan(params=params, **st)
    prob, lo, hi = search_interval(st, params)
    assert r.mode[0] == Mode.FOLLOW and hi[0] == 0.0  # at v_max = 1.1 v_des: no acceleration
    assert r.cost[0] <= grid_minimum(prob, lo[0], hi[0], 1e-3) * (1 + 1e-9)


@pytest.mark.parametrize(
    "state",
    [  # (v1, v_des, gap, v2, mu): a slow ego, a small gap, the leader pulling away
        (0.5018175054484392, 20.258185097641995, 6.193727596841704, 2.565044566086459, 0.5088),
        (0.5728897613692366, 10.842768133090114, 8.541535144532993, 2.047467808911062, 0.4538),
    ],
)
def test_global_minimum_where_j_dips_inside_a_smooth_cell(state):
    """With the default weights J can fall, dip and fall again inside one kink-free cell, so
    both of the cell's end slopes point right (an adversarial review found these; plan() gave
    a 47 % and 34 % higher J at the interval's end or at 0)."""
    st = {k: np.array([v]) for k, v in zip(NAMES, state, strict=True)}
    params = replace(S_MIN, standstill_hold=False)
    r = pl.plan(params=params, **st)
    prob, lo, hi = search_interval(st, params)
    assert r.mode[0] == Mode.FOLLOW and 0.0 < r.accel_mps2[0] < hi[0] - 0.1
    assert r.cost[0] <= grid_minimum(prob, lo[0], hi[0], 1e-4) * (1 + 1e-9)
