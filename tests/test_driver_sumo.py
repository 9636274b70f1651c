"""The driver's cases in real SUMO (issue 13): full braking when a crash cannot be avoided,
braking in proportion and early behind a hard-braking leader, a smooth end to a stop, and a
string-stable platoon. Plant actuation throughout (the product default): PID, calibration
tables and the vehicle model with its brake lag and dead times (docs/method.md sections 4, 6).
"""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from sumo_cavoid import scenario
from sumo_cavoid.control.vehicle import G_MPS2
from sumo_cavoid.run import loop
from sumo_cavoid.study import metrics

pytestmark = pytest.mark.sumo

MU = 0.9
STEP_S = 0.1
REACTION_S = 0.5  # the reference brake of the mitigation cases starts this late
D_S_M = 5.0  # smallest predicted gap, PlannerParams.d_s_m (eq. 20)
COMFORT_DECEL_MPS2 = 5.0  # ISO 15622's deceleration limit below 5 m/s (docs/method.md section 9)
COMFORT_JERK_MPS3 = 5.0  # its jerk limit at low speed


def straight(tmp_path, name: str, ego_kmh: float, duration_s: float, body: str, ctl: str = ""):
    text = f"""
        duration_s = {duration_s}
        step_s = {STEP_S}
        mu = {MU}
        [road]
        kind = "straight"
        lanes = 2
        lane_width_m = 3.5
        length_m = 6000.0
        [ego]
        speed_kmh = {ego_kmh}
        set_speed_kmh = {ego_kmh}
        lane = 0
        start_m = 200.0
        controller = "cavoid"
        actuation = "plant"
        [controller]
        {ctl}
    """
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(text) + textwrap.dedent(body))
    return loop.run(scenario.load(path))


def series(result, vid: str = "ego"):
    ts = result.timeseries
    return ts[ts["vehicle"] == vid].reset_index(drop=True)


# ----------------------------------------------------------------------------------------------
# 1. A stopped car revealed by a cut-out: full braking at once, held until the risk is gone

V0_MPS = 130.0 / 3.6
REVEAL_S = 2.0
CUT_OUT_T_H_S = 1.2  # the leader drives at this headway's d_des, so the stopped car can be beyond


@pytest.fixture(scope="module")
def cut_out(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cut_out")
    cache = {}

    def run(ttc_s: float):
        if ttc_s not in cache:
            lead_gap = CUT_OUT_T_H_S * V0_MPS + 5.0  # d_des at 130 km/h (eq. 1): steady following
            # the ego covers V0 REVEAL_S before the leader leaves: then the stopped car is
            # ttc_s V0 ahead of it
            stopped_gap = ttc_s * V0_MPS + V0_MPS * REVEAL_S
            body = f"""
                [[vehicle]]
                id = "lead"
                gap_m = {lead_gap:.3f}
                speed_kmh = 130.0
                lane_changes = [[{REVEAL_S}, 1]]
                [[vehicle]]
                id = "stopped"
                gap_m = {stopped_gap:.3f}
                speed_kmh = 0.0
            """
            cache[ttc_s] = straight(
                folder, f"ttc{ttc_s:g}", 130.0, 10.0, body, f"t_h_s = {CUT_OUT_T_H_S}"
            )
        return cache[ttc_s]

    return run


def reference_impact_mps(ttc_s: float) -> float:
    """An ideal brake at mu g from REACTION_S after the reveal, by hand."""
    d = ttc_s * V0_MPS
    return math.sqrt(max(0.0, V0_MPS**2 - 2.0 * MU * G_MPS2 * (d - REACTION_S * V0_MPS)))


def impact_speed_mps(result) -> float:
    """The ego's speed at its first contact with the stopped car (0 without one)."""
    hits = [c for c in result.collisions if {c.collider, c.victim} == {"ego", "stopped"}]
    if not hits:
        return 0.0
    ego = series(result)
    return float(np.interp(hits[0].time_s, ego["time_s"], ego["speed_mps"]))


@pytest.mark.parametrize("ttc_s", [2.5, 2.0])
def test_a_revealed_stopped_car_is_hit_no_faster_than_by_a_brake_at_mu_g_after_half_a_second(
    cut_out, ttc_s
):
    result = cut_out(ttc_s)
    ego = series(result)
    t = ego["time_s"].to_numpy()
    before = t <= REVEAL_S
    assert (ego.loc[before, "speed_mps"] > V0_MPS - 0.3).all()  # at 130 km/h until the reveal
    impact = impact_speed_mps(result)
    print(f"TTC {ttc_s} s: impact {impact:.2f} m/s, reference {reference_impact_mps(ttc_s):.2f}")
    assert impact <= reference_impact_mps(ttc_s) + 1.0
    # full braking: at the road's limit from 1 s after the reveal while RISK holds
    risk = ego["mode"].to_numpy() == "risk"
    settled = risk & (t >= REVEAL_S + 1.0)
    assert settled.any()
    assert ego.loc[settled, "accel_mps2"].max() < -0.95 * MU * G_MPS2


def test_the_ttc_2_s_collision_is_certain_and_the_2_5_s_one_avoidable():
    # stopping distance at mu g from 130 km/h, by hand: 73.8 m, between 2.0 V0 and 2.5 V0
    stop_m = V0_MPS**2 / (2.0 * MU * G_MPS2)
    assert 2.0 * V0_MPS < stop_m < 2.5 * V0_MPS


@pytest.mark.parametrize("ttc_s", [2.5, 2.0])
def test_the_collision_risk_branch_holds_until_a_comfortable_stop_would_do(cut_out, ttc_s):
    """The latch: RISK fires once and holds as one stretch, until a constant deceleration
    within the comfort limit stops the ego d_s short of the car."""
    ego = series(cut_out(ttc_s))
    t = ego["time_s"].to_numpy()
    risk = ego["mode"].to_numpy() == "risk"
    fired = np.flatnonzero(risk)
    assert fired.size and t[fired[0]] <= REVEAL_S + 1.0
    end = fired[-1]
    assert risk[fired[0] : end + 1].all()  # one stretch: no return to FOLLOW and back
    if end + 1 < len(ego):
        v, gap = ego.loc[end + 1, "speed_mps"], ego.loc[end + 1, "gap_m"]
        if math.isnan(gap):  # the car is no longer seen (after contact): held to standstill
            assert v <= 0.2
            return
        # released: the stop that remains is a comfortable one, by hand
        assert v**2 / (2.0 * (gap - D_S_M)) <= COMFORT_DECEL_MPS2 + 0.2
        v, gap = ego.loc[end, "speed_mps"], ego.loc[end, "gap_m"]
        assert v < 0.2 or gap <= D_S_M or v**2 / (2.0 * (gap - D_S_M)) > 3.5  # still needed


# ----------------------------------------------------------------------------------------------
# 2. A leader braking at 8 m/s^2 at a 1.2 s gap; a stop behind a leader braking to standstill

LEADER_DECEL_MPS2 = 8.0
ONSET_S = 2.0


@pytest.fixture(scope="module")
def braking_leader(tmp_path_factory):
    folder = tmp_path_factory.mktemp("braking")
    cache = {}

    def run(sensors: str = ""):
        if sensors not in cache:
            v = 100.0 / 3.6
            stop_s = ONSET_S + v / LEADER_DECEL_MPS2
            body = f"""
                [[vehicle]]
                id = "lead"
                gap_m = {1.2 * v:.3f}
                speed_kmh = 100.0
                speed_profile = [[0, 100], [{ONSET_S}, 100], [{stop_s:.4f}, 0]]
            """
            cache[sensors] = straight(
                folder, f"brake{len(cache)}", 100.0, 12.0, body + sensors, "t_h_s = 1.2"
            )
        return cache[sensors]

    return run


def test_the_ego_brakes_at_half_the_leaders_deceleration_within_half_a_second(braking_leader):
    result = braking_leader()
    ego = series(result)
    t, a = ego["time_s"].to_numpy(), ego["accel_mps2"].to_numpy()
    reached = t[(t > ONSET_S) & (a <= -LEADER_DECEL_MPS2 / 2.0)]
    assert reached.size and reached[0] - ONSET_S <= 0.5 + 1e-9
    assert result.collisions == ()
    assert metrics.summary(result)["min_gap_m"] >= 3.0


def test_noisy_range_rate_and_dropouts_behind_the_braking_leader(braking_leader):
    result = braking_leader("\n[sensors]\nrange_rate_noise_mps = 0.1\ndropout = 0.1\n")
    assert result.collisions == ()
    assert metrics.summary(result)["min_gap_m"] >= 3.0


def test_a_stop_behind_a_leader_braking_to_standstill_ends_smoothly(tmp_path):
    v = 100.0 / 3.6
    body = f"""
        [[vehicle]]
        id = "lead"
        gap_m = {2.0 * v + 5.0:.3f}
        speed_kmh = 100.0
        speed_profile = [[0, 100], [2, 100], [{2 + v / 3.0:.4f}, 0]]
    """
    result = straight(tmp_path, "stop", 100.0, 30.0, body)
    assert result.collisions == ()
    ego = series(result)
    t, v_e, a = (ego[c].to_numpy() for c in ("time_s", "speed_mps", "accel_mps2"))
    stopped = np.flatnonzero((v_e <= 0.01) & (t > 3.0))
    assert stopped.size
    t_stop = t[stopped[0]]
    last = (t > t_stop - 1.0) & (t <= t_stop)
    assert -a[last].min() < COMFORT_DECEL_MPS2
    assert -a[(v_e < 5.0) & (t <= t_stop)].min() < COMFORT_DECEL_MPS2
    # jerk over the last second, the step onto standstill included
    window = (t > t_stop - 1.0) & (t <= t_stop + STEP_S)
    jerk = np.diff(a[window]) / STEP_S
    assert np.abs(jerk).max() <= 1.5 * COMFORT_JERK_MPS3
    assert (v_e[t >= t_stop] <= 0.01).all()  # and it stays stopped


# ----------------------------------------------------------------------------------------------
# 3. String stability: five cavoid cars behind a leader slowing from 90 to 30 km/h at 6 m/s^2

PLATOON = ("ego", "f1", "f2", "f3", "f4")


@pytest.mark.parametrize("t_h_s", [1.2, 1.5])
def test_a_five_car_platoon_attenuates_the_leaders_braking(tmp_path, t_h_s):
    v = 90.0 / 3.6
    d_des = t_h_s * v + 5.0  # eq. 1 at the common speed: the platoon starts in equilibrium
    body = f"""
        [[vehicle]]
        id = "lead"
        gap_m = {d_des:.3f}
        speed_kmh = 90.0
        speed_profile = [[0, 90], [5, 90], [{5 + (60 / 3.6) / 6.0:.4f}, 30]]
    """
    for k, vid in enumerate(PLATOON[1:], start=1):
        body += f"""
        [[vehicle]]
        id = "{vid}"
        gap_m = {-k * (d_des + 4.5):.3f}
        speed_kmh = 90.0
        controller = "cavoid"
        set_speed_kmh = 100.0
        """
    result = straight(tmp_path, "platoon", 90.0, 35.0, body, f"t_h_s = {t_h_s}")
    assert result.collisions == ()
    ts = result.timeseries
    peak, dip = [], []
    for vid in ("lead", *PLATOON):
        car = ts[ts["vehicle"] == vid]
        peak.append(-car["accel_mps2"].min())
        dip.append(v - car["speed_mps"].min())
    assert dip[0] == pytest.approx(v - 30.0 / 3.6, abs=0.05)  # the leader's own 60 km/h
    for k in range(1, len(peak)):
        assert peak[k] <= 1.05 * peak[k - 1], (PLATOON[k - 1], peak)
        assert dip[k] <= 1.05 * dip[k - 1], (PLATOON[k - 1], dip)
