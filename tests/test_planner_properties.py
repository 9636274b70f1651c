"""Hypothesis properties of plan(): range, feasibility, the risk branch, the speed cap, cruise.

The two monotonicity properties the issue asked for are false for the objective with S_j
centred at s_min (``sigmoid_centre = "s_min"``, docs/method.md section 4); they stay as strict
expected failures beside the counter-examples that show why.
"""

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from sumo_cavoid.bench.solver import search_interval
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.planner import G_MPS2, PlannerParams, follow_problem, plan
from tests.conftest import S_MIN_PLANNER

P = PlannerParams()
# the objective the monotonicity counter-examples were found on (S_j centred at s_min = 15 m)
S_MIN = S_MIN_PLANNER
speed = st.floats(0.0, 45.0)
gap = st.floats(0.5, 200.0)
mu = st.floats(0.1, 1.2)
anything = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(anything, anything, anything, anything, st.floats(0.05, 1.5), anything, anything)
def test_command_finite_and_in_range(v1, vd, s0, v2, m, a2, prev):
    for params in (P, S_MIN, PlannerParams(comfort="none", leader_model="constant_accel")):
        r = plan(v1, vd, s0, v2, m, params, leader_accel_mps2=a2, prev_accel_mps2=prev)
        a = r.accel_mps2[0]
        assert np.isfinite(a)
        assert -m * G_MPS2 - 1e-12 <= a <= m * G_MPS2 + 1e-12


@settings(max_examples=300, deadline=None)
@given(speed, speed, gap, speed, mu)
def test_follow_keeps_the_gap_and_risk_means_no_way(v1, vd, s0, v2, m):
    """FOLLOW's command keeps every predicted gap >= d_s (eq. 20), or, already inside d_s, >= the
    present gap; RISK iff no a >= -mu g does."""
    r = plan(v1, vd, s0, v2, m, P)
    prob, _, a_feas = follow_problem(v1, vd, s0, v2, P)
    bound = min(P.d_s_m, s0)
    assert r.mode[0] in (Mode.FOLLOW, Mode.RISK)
    assert (r.mode[0] == Mode.RISK) == (a_feas[0] < -m * G_MPS2)
    if r.mode[0] == Mode.FOLLOW:
        assert prob.min_gap(r.accel_mps2)[0] >= bound - 1e-7
    else:
        assert r.accel_mps2[0] == -m * G_MPS2
        # and braking at -mu g itself breaks eq. 20 somewhere in the horizon
        assert prob.min_gap(r.accel_mps2)[0] < bound + 1e-9


@settings(max_examples=300, deadline=None)
@given(speed, speed, st.one_of(gap, st.just(np.nan)), speed, mu)
def test_never_past_v_max_within_a_step(v1, vd, s0, v2, m):
    """eq. 21: from at most v_max, one step of the command stays at most v_max (v_des by
    default, 1.1 v_des as in the paper)."""
    for params, v_max in ((P, vd), (S_MIN, 1.1 * vd)):
        r = plan(v1, vd, s0, v2, m, params)
        if v1 <= v_max:
            assert v1 + r.accel_mps2[0] * params.dt_s <= v_max + 1e-9


def interval(v1, vd, s0, v2, m, params):
    """The objective and plan()'s search interval for one state."""
    names = ("ego_speed_mps", "set_speed_mps", "gap_m", "leader_speed_mps", "mu")
    values = (v1, vd, s0, v2, m)
    return search_interval({k: np.array([x]) for k, x in zip(names, values, strict=True)}, params)


@settings(max_examples=200, deadline=None)
@given(speed, speed, gap, speed, mu)
def test_command_is_in_the_search_interval(v1, vd, s0, v2, m):
    """A FOLLOW command lies in [-mu g, hi]; its reported cost is J there (eq. 19)."""
    r = plan(v1, vd, s0, v2, m, P)
    if r.mode[0] == Mode.FOLLOW:
        prob, lo, hi = interval(v1, vd, s0, v2, m, P)
        assert lo[0] - 1e-12 <= r.accel_mps2[0] <= hi[0] + 1e-12
        assert r.cost[0] == pytest.approx(prob.cost(r.accel_mps2)[0], rel=1e-12)


def grid_argmin(v1, vd, s0, v2, m, step=1e-3):
    """The global minimiser of J over plan()'s search interval, by brute force (one state)."""
    prob, lo, hi = interval(v1, vd, s0, v2, m, replace(S_MIN, standstill_hold=False))
    grid = np.append(np.arange(lo[0], hi[0], step), hi[0])
    return float(grid[np.argmin(prob.cost(grid[None, :])[0])])


# Also false for the objective (test_smaller_gap_counterexample), pinned the same way.
@pytest.mark.xfail(strict=True, reason="the objective switches basins near standstill")
@settings(max_examples=200, deadline=None)
@example(0.0, 1.0, 5.0, 12.0, 1.0, 1.0)
@given(speed, speed, gap, gap, speed, mu)
def test_smaller_gap_never_larger_accel(v1, vd, g1, g2, v2, m):
    lo, hi = sorted((g1, g2))
    r = plan([v1, v1], [vd, vd], [lo, hi], [v2, v2], m, S_MIN)
    assert r.accel_mps2[0] <= r.accel_mps2[1] + 1e-9


# Known false, because of the objective's shape (see test_faster_leader_counterexample): the
# explicit example makes this fail on every run, so it cannot pass by luck of the draw.
@pytest.mark.xfail(strict=True, reason="the objective switches basins: stop hard to reopen the gap")
@settings(max_examples=200, deadline=None)
@example(
    5.492390337007544,
    25.057621146957867,
    11.27883568856091,
    0.0929484495,
    0.7398580848,
    0.7191693675996028,
)
@given(speed, speed, gap, speed, speed, mu)
def test_faster_leader_never_smaller_accel(v1, vd, g, va, vb, m):
    lo, hi = sorted((va, vb))
    r = plan([v1, v1], [vd, vd], [g, g], [lo, hi], m, S_MIN)
    assert r.accel_mps2[1] >= r.accel_mps2[0] - 1e-9


@settings(max_examples=100, deadline=None)
@given(speed, speed, speed, mu, st.sampled_from([np.nan, np.inf]))
def test_no_target_is_cruise(v1, vd, v2, m, g):
    assert plan(v1, vd, g, v2, m, P).mode[0] == Mode.CRUISE


def test_faster_leader_counterexample():
    """A faster leader can yield harder braking, and it is the objective, not the solver.

    Ego 5.49 m/s, 11.28 m behind a leader creeping at 0.09 m/s: every a in the feasible
    interval [-7.06, -2.32] leaves the gap below s_min = 15 m at the horizon's end, so S_j ~ 1
    throughout and J1 (which punishes stopping) wins: a = -2.32 (the gap bound). With the
    leader at 0.74 m/s the leader gains 7.4 m in 10 s, and braking at -mu g (stop within
    2.1 m) lets the gap end at ~16.6 m, above s_min: J2 drops by more than J1 rises, and
    a = -7.06 is the global minimum (J 1562.4 vs 1836.9 at a = -1.5).
    """
    r = plan(
        [5.492390337007544] * 2,
        25.057621146957867,
        11.27883568856091,
        [0.0929484495, 0.7398580848],
        0.7191693675996028,
        S_MIN,
    )
    assert r.accel_mps2[0] > -2.33 and r.accel_mps2[1] < -7.0
    assert list(r.mode) == [Mode.FOLLOW, Mode.FOLLOW]
    # the brute-force optimum of the objective itself shows the same reversal
    slow, fast = (
        grid_argmin(
            5.492390337007544, 25.057621146957867, 11.27883568856091, v2, 0.7191693675996028
        )
        for v2 in (0.0929484495, 0.7398580848)
    )
    assert slow > -2.33 and fast < -7.0


def test_smaller_gap_counterexample():
    """A smaller gap can yield a larger acceleration, and it is the objective, not the solver.

    Ego stopped (v_des 1 m/s) behind a leader moving off at 1 m/s, mu 1: at a 12 m gap the
    optimum eases forward (0.12 m/s^2); at 5 m, already far below s_min = 15 m, S_j ~ 1 over
    much of the horizon whatever the ego does, so J1's reward for leaving standstill wins and
    the optimum pulls away harder (0.61 m/s^2). A dense grid over the objective agrees.
    """
    r = plan([0.0, 0.0], 1.0, [5.0, 12.0], 1.0, 1.0, S_MIN)
    assert r.accel_mps2[0] > r.accel_mps2[1] + 0.4
    assert list(r.mode) == [Mode.FOLLOW, Mode.FOLLOW]
    near, far = (grid_argmin(0.0, 1.0, g, 1.0, 1.0) for g in (5.0, 12.0))
    assert near > far + 0.4
