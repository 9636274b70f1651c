"""Planner: J at hand-computed points, modes, fallbacks, global optimality, closed loop."""

from dataclasses import replace

import numpy as np
import pytest

from sumo_cavoid.bench.solver import broad_states, grid_minimum, search_interval
from sumo_cavoid.common.config import ConfigError, build
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.planner import (
    G_MPS2,
    PlannerParams,
    equilibrium_offset,
    follow_problem,
    plan,
)
from tests.conftest import S_MIN_PLANNER

P = PlannerParams()
# The paper's setting, as its scenario files name it (docs/reproduction.md section 1).
PAPER = PlannerParams(
    comfort="none", v_max_factor=1.1, gap_recovery_s=0.0, leader_model="constant_speed"
)
# S_j centred at a fixed s_min = 15 m, t_h 1.6 s: the reading the hand values below use.
S_MIN = S_MIN_PLANNER
# The objective alone, for comparisons with a dense grid over search_interval's comfort-free
# interval: without the standstill hold, which overrides the optimum on purpose.
P_OBJECTIVE = PlannerParams(comfort="none", standstill_hold=False)
# Horizon sums of the default prediction (t_i = 0.1 i, i = 1..100), by hand:
MU = 0.9
SUM_T = 0.1 * 5050  # sum t_i = 505 s
SUM_HALF_T2 = 0.5 * 0.01 * 338350  # sum t_i^2 / 2 = 1691.75 s^2 (sum i^2 = 100 101 201 / 6)


def test_cost_at_hand_computed_points():
    prob, d_des, _ = follow_problem([10.0], [10.0], [15.0], [10.0], S_MIN)
    # d_des = 1.6*10 + 5 = 21; a = 0: gap stays 15 = s_min so S_j = 1/(1+e^0) = 0.5
    # J1 = 100 * 1/10^2 = 1, J2 = 21 * 100 * 0.5 = 1050
    j1, j2 = prob.terms(np.array([0.0]))
    assert d_des[0] == pytest.approx(21.0)
    assert j1[0] == pytest.approx(1.0) and j2[0] == pytest.approx(1050.0)
    # a slow ego: all 100 speeds below v_eps = 0.5 -> J1 = 100 / 0.25 = 400
    prob, _, _ = follow_problem([0.3], [10.0], [1000.0], [10.0], P)
    assert prob.terms(np.array([0.0]))[0][0] == pytest.approx(400.0)


def _x0_by_hand(v, d_des):
    """The root x > 0 of e^x / (1 + e^x)^2 = R (docs/method.md section 4), by bisection."""
    r = 2.0 * SUM_T / (d_des * v**3 * SUM_HALF_T2)  # k_v = k_s = n = 1
    lo, hi = 0.0, 800.0
    for _ in range(200):  # q(x) falls on x > 0
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if np.exp(-mid) / (1 + np.exp(-mid)) ** 2 > r else (lo, mid)
    return 0.5 * (lo + hi), r


@pytest.mark.parametrize(("v", "d_des"), [(10.0, 25.0), (27.5, 60.0), (1.5, 8.0)])
def test_equilibrium_offset_is_the_root_by_hand(v, d_des):
    x0, r = _x0_by_hand(v, d_des)
    assert r < 0.25
    assert equilibrium_offset([v], [d_des], P)[0] == pytest.approx(x0, rel=1e-9)
    # 10 m/s behind 25 m: R = 1010 / (25 000 x 1691.75) = 2.388e-5, x0 = ln(1/R - 2) + ~R
    if v == 10.0:
        assert x0 == pytest.approx(np.log(1 / r - 2), abs=1e-4)
        assert x0 == pytest.approx(10.642, abs=1e-3)


def test_equilibrium_offset_without_a_root():
    """Crawling: R = 1010 / (5 x 0.5^3 x 1691.75) = 0.955 >= 1/4, no root: x0 = 0."""
    assert equilibrium_offset([0.0, 0.3], [5.0, 5.0], P) == pytest.approx([0.0, 0.0])


@pytest.mark.parametrize("v", [8.0, 20.0, 30.0])
@pytest.mark.parametrize("t_h", [1.2, 2.0, 3.0])
def test_steady_following_is_stationary_at_d_des(v, t_h):
    """Leader at the ego's speed, gap d_des = t_h v + d0: a = 0 keeps every s_i = d_des and
    v_i = v, and there dJ/da = 0 (S_j centred per vehicle), J'' > 0; plan() commands 0."""
    params = PlannerParams(t_h_s=t_h, comfort="none")
    d_des = t_h * v + 5.0
    prob, dd, _ = follow_problem([v], [1.2 * v], [d_des], [v], params)
    assert dd[0] == pytest.approx(d_des)
    _, dj, d2j = prob.derivatives(np.array([0.0]))
    # relative to J1's own slope 2 sum t_i / v^3 (the two terms that cancel)
    assert abs(dj[0]) <= 1e-9 * 2 * SUM_T / v**3 and d2j[0] > 0
    r = plan(v, 1.2 * v, d_des, v, 0.9, params)
    assert r.accel_mps2[0] == pytest.approx(0.0, abs=1e-6)


def test_derivatives_match_finite_differences():
    prob, _, _ = follow_problem([20.0, 8.0], [20.0, 10.0], [40.0, 30.0], [15.0, 9.0], P)
    a = np.array([-0.37, 0.21])
    _, d, h = prob.derivatives(a)
    e = 1e-6
    np.testing.assert_allclose(d, (prob.cost(a + e) - prob.cost(a - e)) / (2 * e), rtol=1e-5)
    _, dp, _ = prob.derivatives(a + e)
    _, dm, _ = prob.derivatives(a - e)
    np.testing.assert_allclose(h, (dp - dm) / (2 * e), rtol=1e-4)


def test_modes():
    r = plan([20.0, 20.0, 20.0], [20.0, 25.0, 20.0], [np.nan, 60.0, 3.0], [0.0, 20.0, 0.0], 0.9, P)
    assert list(r.mode) == [Mode.CRUISE, Mode.FOLLOW, Mode.RISK]
    assert r.accel_mps2[2] == pytest.approx(-0.9 * G_MPS2)
    assert r.constraint_active[2]
    assert np.isnan(r.d_des_m[0]) and r.d_des_m[1] == pytest.approx(2.0 * 20 + 5)
    assert r.accel_mps2[0] == 0.0  # at the set speed


def test_cruise_toward_set_speed_within_comfort():
    r = plan([10.0, 30.0], [30.0, 10.0], np.nan, 0.0, 0.9, P)
    # 0.5 * (30 - 10) = 10 m/s^2, held to the ISO limit at 10 m/s: 4 - 2 * (10 - 5) / 15
    assert r.accel_mps2[0] == pytest.approx(4 - 2 * 5 / 15)
    assert r.accel_mps2[1] == pytest.approx(-3.5)  # ISO decel limit above 20 m/s


@pytest.mark.parametrize(
    ("state", "mode", "accel"),
    [
        ((np.nan, 20.0, 50.0, 10.0, 0.9), Mode.RISK, -0.9 * G_MPS2),  # ego fault, target: brake
        ((np.inf, 20.0, np.nan, 10.0, 0.9), Mode.CRUISE, 0.0),  # ego fault, no target: hold
        ((20.0, np.nan, 50.0, np.nan, 0.9), Mode.FOLLOW, None),  # see the next test
        ((20.0, 20.0, -np.inf, 10.0, 0.9), Mode.RISK, -0.9 * G_MPS2),  # contact
        ((20.0, 20.0, 0.0, 10.0, np.nan), Mode.RISK, -0.5 * G_MPS2),  # contact, mu fault: 0.5
        ((20.0, 20.0, np.inf, 10.0, np.nan), Mode.CRUISE, 0.0),  # no target, at the set speed
        ((5.0, -3.0, 1e-300, -np.inf, 50.0), Mode.RISK, -1.5 * G_MPS2),  # mu held to 1.5
        # stopped (-5 clipped to 0) at a touching standing leader: the gap cannot shrink
        ((-5.0, -3.0, 1e-300, -np.inf, 50.0), Mode.FOLLOW, None),
    ],
)
def test_faults_give_the_documented_fallbacks(state, mode, accel):
    r = plan(*state, P, leader_accel_mps2=np.nan, prev_accel_mps2=np.inf)
    assert r.mode[0] == mode
    if accel is not None:
        assert r.accel_mps2[0] == pytest.approx(accel)


def test_set_and_leader_speed_faults_fall_back_to_hand_values():
    """NaN v_des is the current speed, NaN leader speed a standing leader (the worst case)."""
    faulty = plan(20.0, np.nan, 50.0, np.nan, 0.9, P)
    # 20 m/s behind a standing car 50 m ahead: s1 <= 50 - 5 needs a <= -400 / 90 = -4.444
    assert faulty.accel_mps2[0] <= -400.0 / 90.0 + 1e-9
    assert faulty.accel_mps2[0] == plan(20.0, 20.0, 50.0, 0.0, 0.9, P).accel_mps2[0]


def test_collision_risk_boundary_by_hand():
    """30 m/s toward a standing car, mu 0.9: the smallest gap that braking can keep >= d_s.

    Stopping from 30 m/s at -mu g = -8.829 m/s^2 takes 900 / 17.658 = 50.968 m, so eq. 20 can
    be met only with a gap of at least 50.968 + d_s = 55.968 m.
    """
    r = plan([30.0, 30.0], 30.0, [55.5, 56.5], 0.0, 0.9, P)
    assert list(r.mode) == [Mode.RISK, Mode.FOLLOW]
    assert r.accel_mps2[0] == pytest.approx(-0.9 * G_MPS2)
    # the feasible interval is [-8.829, -900 / (2 * 51.5)] = [-8.829, -8.738]
    assert -0.9 * G_MPS2 - 1e-12 <= r.accel_mps2[1] <= -900.0 / 103.0 + 1e-9


def test_speed_cap_by_hand():
    """eq. 21: above v_max = 1.1 v_des the ego backs off at cruise_gain (v_max - v)."""
    above = plan(30.0, 25.0, 200.0, 30.0, 0.9, PAPER)  # v_max = 27.5: 0.5 (27.5 - 30) = -1.25
    at = plan(27.5, 25.0, 200.0, 27.5, 0.9, PAPER)  # at v_max: no acceleration at all
    assert above.accel_mps2[0] == pytest.approx(-1.25) and above.constraint_active[0]
    assert at.accel_mps2[0] == pytest.approx(0.0, abs=1e-12) and at.constraint_active[0]
    # by default the set speed is the ceiling: v_max = v_des = 25, 0.5 (25 - 30) = -2.5
    assert plan(30.0, 25.0, 200.0, 30.0, 0.9, P).accel_mps2[0] == pytest.approx(-2.5)
    assert plan(25.0, 25.0, 200.0, 30.0, 0.9, P).accel_mps2[0] == pytest.approx(0.0, abs=1e-12)


def test_comfort_profile_by_hand():
    """ISO 15622 at 25 m/s: 2.0 m/s^2, 3.5 m/s^2, 2.5 m/s^3; safety beats comfort."""
    iso = PlannerParams(comfort="iso15622", v_max_factor=1.1)  # room above 25 m/s to speed up
    free = plan(25.0, 25.0, 80.0, 25.0, 0.9, iso, prev_accel_mps2=0.0, dt_s=0.1)
    assert free.accel_mps2[0] == pytest.approx(2.5 * 0.1)  # the jerk limit from a = 0
    # a standing car 80 m ahead: s1 <= 75 m needs a <= -625 / 150 = -4.167, beyond both the
    # comfort deceleration (3.5) and the jerk limit (-0.25): the gap constraint wins
    urgent = plan(25.0, 25.0, 80.0, 0.0, 0.9, iso, prev_accel_mps2=0.0, dt_s=0.1)
    assert urgent.mode[0] == Mode.FOLLOW
    assert -0.9 * G_MPS2 - 1e-12 <= urgent.accel_mps2[0] <= -625.0 / 150.0 + 1e-9


def test_constant_accel_leader_prediction_by_hand():
    """A leader at 15 m/s braking at 3 m/s^2 stops after 5 s and 37.5 m.

    Ego at 20 m/s, 40 m behind: under the constant-acceleration prediction it may travel at
    most 40 + 37.5 - 5 = 72.5 m, so eq. 20 needs a <= -400 / 145 = -2.759; the paper's
    constant-speed prediction sees a leader that keeps going and brakes far less.
    """
    args = (20.0, 20.0, 40.0, 15.0, 0.9)
    # with S_j centred at s_min, so that the gap (inside d_des) alone does not brake hard
    paper = plan(*args, S_MIN, leader_accel_mps2=-3.0)  # the measurement is ignored
    measured = plan(*args, replace(S_MIN, leader_model="constant_accel"), leader_accel_mps2=-3.0)
    assert measured.mode[0] == paper.mode[0] == Mode.FOLLOW
    assert measured.accel_mps2[0] <= -400.0 / 145.0 + 1e-9
    assert paper.accel_mps2[0] > -400.0 / 145.0 + 1.0


def test_params_build_and_problems():
    assert build(PlannerParams, {"t_h_s": 2.0}, "controller").t_h_s == 2.0
    with pytest.raises(ConfigError, match="t_h_s"):
        build(PlannerParams, {"t_h_s": 5.0}, "controller")
    with pytest.raises(ConfigError, match="did you mean"):
        build(PlannerParams, {"k_buffer": 0.3}, "controller")
    with pytest.raises(ConfigError):
        build(PlannerParams, {"leader_model": "psychic"}, "controller")


@pytest.mark.parametrize(
    ("count", "step", "seed", "objective"),
    [
        (10_000, None, 1, P_OBJECTIVE),
        (400, 1e-3, 2, P_OBJECTIVE),
        (25, 1e-4, 3, P_OBJECTIVE),
        (10_000, None, 5, replace(PAPER, standstill_hold=False)),  # cap kinks: v_max 1.1 v_des
        (10_000, None, 6, replace(S_MIN, standstill_hold=False)),
    ],
    ids=["default-200pts", "default-1e-3", "default-1e-4", "paper-200pts", "s_min-200pts"],
)
def test_global_minimum_against_dense_grid(count, step, seed, objective):
    """J_solver <= J_grid (1 + 1e-9) against a brute-force dense grid over the feasible interval.

    A brute-force 1e-4 grid is ~1e5 points x 100 horizon steps per state (~0.1 s), so it runs on
    25 states; a 1e-3 grid on 400; the 10,000-state run checks the solver's answer is feasible,
    in the interval and no worse than J at 200 evenly spaced points and at both ends.
    """
    st = broad_states(count, seed)
    r = plan(params=objective, **st)
    prob, lo, hi = search_interval(st, objective)
    f = np.flatnonzero(r.mode == Mode.FOLLOW)
    assert f.size > 0.8 * count
    a = r.accel_mps2[f]
    assert np.all((a >= lo[f] - 1e-12) & (a <= hi[f] + 1e-12))
    sub = prob.take(f)
    assert np.all(sub.min_gap(a) >= np.minimum(P.d_s_m, st["gap_m"][f]) - 1e-7)  # eq. 20
    np.testing.assert_allclose(r.cost[f], sub.cost(a), rtol=1e-12)
    if step is None:
        frac = np.linspace(0, 1, 200)
        worst = np.inf
        for chunk in np.array_split(np.arange(f.size), 40):
            g = lo[f][chunk, None] + (hi[f] - lo[f])[chunk, None] * frac
            jg = prob.take(f[chunk]).cost(g).min(axis=1)
            worst = min(worst, float(np.min(jg * (1 + 1e-9) - r.cost[f][chunk])))
        assert worst >= 0
    else:
        for i in f:
            jg = grid_minimum(prob.take(np.array([i])), lo[i], hi[i], step)
            assert r.cost[i] <= jg * (1 + 1e-9), (i, {k: v[i] for k, v in st.items()})


def test_never_worse_than_slsqp():
    scipy = pytest.importorskip("scipy.optimize")
    st = broad_states(300, 4)
    r = plan(params=P_OBJECTIVE, **st)
    prob, lo, hi = search_interval(st, P_OBJECTIVE)
    worse = 0
    for i in np.flatnonzero(r.mode == Mode.FOLLOW):
        sub = prob.take(np.array([i]))
        out = scipy.minimize(
            lambda x, s=sub: float(s.cost(x)[0]),
            np.array([np.clip(0.0, lo[i], hi[i])]),
            method="SLSQP",
            bounds=[(lo[i], hi[i])],
            constraints=[{"type": "ineq", "fun": lambda x, s=sub: float(s.min_gap(x)[0] - 5.0)}],
        )
        x = np.clip(out.x, lo[i], hi[i])
        if sub.min_gap(x)[0] >= 5.0 - 1e-9:
            assert r.cost[i] <= float(sub.cost(x)[0]) * (1 + 1e-9)
            worse += float(sub.cost(x)[0]) > r.cost[i] * (1 + 1e-9)
    assert worse > 0  # SLSQP from a = 0 does get stuck on this objective


def closed_loop(v0_kmh, leader_kmh=36.0, gap_m=65.0, mu=0.9, duration_s=40.0, dt=0.1):
    """Ideal actuation: v += a dt, x += v dt (ego) behind a constant-speed leader."""
    v, vl, gap = v0_kmh / 3.6, leader_kmh / 3.6, gap_m
    out = []
    for k in range(round(duration_s / dt)):
        r = plan(v, v0_kmh / 3.6, gap, vl, mu, PAPER)
        a = float(r.accel_mps2[0])
        v_new = max(v + a * dt, 0.0)
        gap -= 0.5 * (v + v_new) * dt - vl * dt
        v = v_new
        out.append((k * dt + dt, v, gap, a))
    return np.array(out)


@pytest.mark.parametrize("v0_kmh", [72.0, 108.0])
def test_closed_loop_paper_5_1(v0_kmh):
    run = closed_loop(v0_kmh)
    _, v, gap, a = run.T
    assert np.all(gap > 0)  # no collision
    assert np.all(np.abs(a) <= 0.9 * G_MPS2 + 1e-12)
    assert abs(v[-1] - 10.0) < 0.05  # settles at the leader's speed
    # the paper reports ~25 m; d_des = t_h v + d0 = 2 x 10 + 5 = 25 m
    assert gap[-1] == pytest.approx(25.0, abs=0.5)


def test_closed_loop_faster_ego_reaches_leader_speed_sooner():
    def reach(run):
        return run[np.argmax(run[:, 1] <= 10.0 + 0.1), 0]

    assert reach(closed_loop(108.0)) < reach(closed_loop(72.0))


def test_standstill_hold():
    """Stopped 18 m behind a standing car, J1 rewards creeping forward; the hold keeps a = 0."""
    free = plan(0.0, 20.0, 18.0, 0.0, 0.9, P_OBJECTIVE)
    held = plan(0.0, 20.0, 18.0, 0.0, 0.9, P)
    assert free.accel_mps2[0] > 0.1  # the objective's optimum creeps toward the car
    assert held.accel_mps2[0] == 0.0 and held.mode[0] == Mode.FOLLOW
    # the cost is J at the held command: J1 = 100 / 0.25 = 400 (stopped, v_eps = 0.5), d_des = 5
    # and a constant 18 m gap; stopped, R >= 1/4 (test_equilibrium_offset_without_a_root) puts
    # S_j's centre at d_des = 5 m: J2 = 5 * 100 / (1 + e^(18 - 5))
    assert held.cost[0] == pytest.approx(400.0 + 500.0 / (1.0 + np.exp(13.0)))
    assert held.constraint_active[0]
    moving_off = plan(0.0, 20.0, 18.0, 1.0, 0.9, P)  # the target drives off: follow it
    assert moving_off.accel_mps2[0] > 0.0


# A stopped car ahead of an ego at 30 m/s: the least braking that keeps the gap above d_s = 5 m
# is v^2 / (2 (s0 - 5)), by hand: 6 m/s^2 at s0 = 80 m (between ISO 15622's 3.5 m/s^2 above
# 20 m/s and mu g), 3 m/s^2 at s0 = 155 m (within it).
def test_risk_latch_holds_full_braking_until_the_comfort_deceleration_would_do():
    free = plan(30.0, 30.0, 80.0, 0.0, MU, P, leader_accel_mps2=0.0)
    assert free.mode[0] == Mode.FOLLOW and free.accel_mps2[0] == pytest.approx(-6.0, abs=0.01)
    held = plan(30.0, 30.0, 80.0, 0.0, MU, P, leader_accel_mps2=0.0, risk_latched=True)
    assert held.mode[0] == Mode.RISK and held.accel_mps2[0] == pytest.approx(-MU * G_MPS2)
    released = plan(30.0, 30.0, 155.0, 0.0, MU, P, leader_accel_mps2=0.0, risk_latched=True)
    assert released.mode[0] == Mode.FOLLOW
    assert released.accel_mps2[0] >= -3.5 - 1e-9  # ISO 15622's limit above 20 m/s


def test_risk_latch_without_a_target_brakes_on_until_standstill():
    moving = plan(10.0, 30.0, np.nan, 0.0, MU, P, risk_latched=True)
    assert moving.mode[0] == Mode.RISK and moving.accel_mps2[0] == pytest.approx(-MU * G_MPS2)
    stopped = plan(0.1, 30.0, np.nan, 0.0, MU, P, risk_latched=True)
    assert stopped.mode[0] == Mode.CRUISE and stopped.accel_mps2[0] > 0.0
    assert plan(10.0, 30.0, np.nan, 0.0, MU, P).mode[0] == Mode.CRUISE  # not latched


def test_a_stop_ends_without_a_braking_spike():
    """0.8 m/s, 8.85 m behind a stopped car (3.85 m to spare above d_s: 0.08 m/s^2 would do).

    J1's reward for moving has all but vanished (v < 1 m/s nears v_eps), so the objective alone
    stops at once at -mu g for a slightly larger stopped gap; the comfort profile's stopping
    taper allows 0.5 + 0.8 / 1 = 1.3 m/s^2."""
    spike = plan(0.8, 20.0, 8.85, 0.0, MU, P_OBJECTIVE, leader_accel_mps2=0.0)
    assert spike.accel_mps2[0] == pytest.approx(-MU * G_MPS2)
    smooth = plan(0.8, 20.0, 8.85, 0.0, MU, P, leader_accel_mps2=0.0)
    assert smooth.accel_mps2[0] == pytest.approx(-1.3)


def test_inside_the_safety_distance_an_opening_gap_is_followed_and_a_closing_one_is_risk():
    """A car that cut in 2.5 m ahead (inside d_s = 5 m) pulling away at 9.4 m/s: no braking
    lifts the next instants' gaps to d_s, but none is needed to keep the gap from shrinking, so
    eq. 20 holds at the present gap (docs/method.md section 4) and the ego follows, braking no
    harder than the comfort limit, rather than braking at mu g, and does not speed up until the
    gap is d_s again. Closing at 1 m/s instead, the
    first 0.1 s loses 0.1 m while braking at mu g wins back at most 0.9 g 0.1^2 / 2 = 0.044 m:
    no acceleration keeps even the present gap, so it is the collision-risk branch."""
    opening = plan(25.0, 30.0, 2.5, 34.4, 0.9, P)
    assert opening.mode[0] == Mode.FOLLOW
    assert -3.5 <= opening.accel_mps2[0] <= 0.0  # ISO 15622's limit; no speeding up inside d_s
    # a car standing 3 m behind one that moves off stays put until the gap is d_s again
    assert plan(0.0, 15.0, 3.0, 1.0, 0.9, P).accel_mps2[0] <= 0.0
    assert plan(0.0, 15.0, 6.0, 1.0, 0.9, P).accel_mps2[0] > 0.0
    closing = plan(25.0, 30.0, 2.5, 24.0, 0.9, P)
    assert closing.mode[0] == Mode.RISK
    assert closing.accel_mps2[0] == pytest.approx(-0.9 * G_MPS2)
