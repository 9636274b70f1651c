"""The cavoid controller in real SUMO on the straight road (issue 3; paper section 5.1, Fig. 12).

Leader at a constant 36 km/h 65 m ahead, mu = 0.9, ego from 72 and 108 km/h. Ideal actuation
throughout: these tests are about prediction, optimisation and target selection, not the
powertrain (``tests/test_actuation_sumo.py`` runs the plant), and ideal keeps them fast.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_cavoid import scenario
from sumo_cavoid.control.vehicle import G_MPS2
from sumo_cavoid.run import loop
from sumo_cavoid.study import metrics
from tests.conftest import straight_scenario, write

pytestmark = pytest.mark.sumo

MU = 0.9
LEADER_MPS = 36.0 / 3.6
D_S_M = 5.0  # smallest predicted gap, PlannerParams.d_s_m (docs/method.md section 4, eq. 20)
NOISY_SENSORS = "\n[sensors]\ndropout = 0.2\nrange_noise_m = 0.5\n"


@pytest.fixture(scope="module")
def straight_run(tmp_path_factory):
    """``straight_run(ego_kmh, controller, sensors)``: one SUMO run per case, shared by tests."""
    folder = tmp_path_factory.mktemp("straight")
    cache = {}

    def run(ego_kmh: float, controller: str = "cavoid", sensors: str = "") -> loop.RunResult:
        key = (ego_kmh, controller, sensors)
        if key not in cache:
            name = f"ego{ego_kmh:g}_{controller}_{len(cache)}"
            path = straight_scenario(
                folder, name, ego_kmh=ego_kmh, controller=controller, actuation="ideal", mu=MU
            )
            path.write_text(path.read_text() + sensors)
            cache[key] = loop.run(scenario.load(path))
        return cache[key]

    return run


@pytest.mark.parametrize("ego_kmh", [72.0, 108.0])
def test_cavoid_settles_behind_a_36_kmh_leader_without_collision(straight_run, ego_kmh):
    result = straight_run(ego_kmh)
    s = metrics.summary(result)
    ego = metrics.ego_series(result.timeseries)
    assert not result.ended_early
    assert s["collisions"] == 0
    assert abs(s["final_speed_diff_mps"]) < 0.5
    # |a| <= mu g as SUMO reports the ego's acceleration (not what the controller intended)
    assert np.abs(ego["accel_mps2"].to_numpy()).max() <= MU * G_MPS2 + 1e-9
    # the predicted-gap constraint (eq. 20) held in the real closed loop too
    assert s["min_gap_m"] > D_S_M
    assert (ego["target"] == "lead").all()


def test_cavoid_reaches_the_leader_speed_sooner_from_108_than_from_72(straight_run):
    # Paper Fig. 12: the faster ego closes the 65 m sooner, so its optimum brakes harder and
    # earlier (4.4 against 1.3 m/s^2 peak) and it is down to 36 km/h first.
    t72 = metrics.time_to_speed(metrics.ego_series(straight_run(72.0).timeseries), LEADER_MPS)
    t108 = metrics.time_to_speed(metrics.ego_series(straight_run(108.0).timeseries), LEADER_MPS)
    assert math.isfinite(t72) and math.isfinite(t108)
    assert t108 < t72


def test_a_controller_that_never_brakes_collides_from_108(straight_run):
    # The contrast that makes "no collision" above meaningful: SUMO's guard is really off.
    result = straight_run(108.0, controller="never_brake")
    s = metrics.summary(result)
    assert s["collisions"] >= 1
    first = result.collisions[0]
    assert (first.collider, first.victim) == ("ego", "lead")
    # 65 m closed at 30 - 10 = 20 m/s: contact 3.25 s in
    assert first.time_s == pytest.approx(65.0 / 20.0, abs=0.15)


@pytest.mark.parametrize("ego_kmh", [72.0, 108.0])
def test_cavoid_avoids_collision_with_dropouts_and_range_noise(straight_run, ego_kmh):
    result = straight_run(ego_kmh, sensors=NOISY_SENSORS)
    s = metrics.summary(result)
    ego = metrics.ego_series(result.timeseries)
    assert s["collisions"] == 0
    assert s["min_gap_m"] > D_S_M
    assert abs(s["final_speed_diff_mps"]) < 0.5
    # The faults reached the controller: its perceived gap scatters about SUMO's true gap
    # (0.5 m noise on measured steps, predictions on the 20 % held ones).
    error = (ego["gap_m"] - ego["leader_gap_m"]).to_numpy(dtype=float)
    assert np.isfinite(error).all()  # the tracker held the leader through every dropout
    assert 0.25 < np.std(error) < 1.0


CUT_IN = """\
duration_s = 15.0
mu = 0.9
[road]
kind = "straight"
lanes = 2
length_m = 3000.0
[ego]
speed_kmh = 72.0
controller = "{controller}"
actuation = "ideal"
[[vehicle]]
id = "cut"
lane = 1
gap_m = 30.0
speed_kmh = 54.0
lane_changes = [[2.0, 0]]
"""


@pytest.mark.parametrize("controller", ["cavoid", "never_brake"])
def test_a_close_cut_in_is_avoided_where_a_naive_controller_crashes(tmp_path, controller):
    """A car 30 m ahead in the next lane, 5 m/s slower, cuts in at t = 2 s, 20 m ahead.

    Keeping 72 km/h, the ego hits it 20 / 5 = 4 s later; the cavoid controller takes it as its
    target once it is in the lane, brakes and keeps the predicted gap above d_s.
    """
    path = tmp_path / f"cut_{controller}.toml"
    path.write_text(CUT_IN.format(controller=controller))
    result = loop.run(scenario.load(path))
    s = metrics.summary(result)
    if controller == "never_brake":
        assert s["collisions"] == 1
        assert result.collisions[0].time_s == pytest.approx(2.0 + 20.0 / 5.0, abs=0.5)
        return
    ego = metrics.ego_series(result.timeseries)
    assert s["collisions"] == 0 and s["min_gap_m"] > D_S_M
    before, after = ego[ego["time_s"] < 1.9], ego[ego["time_s"] > 2.5]
    assert before["target"].isna().all()  # the car in the next lane is not a target
    assert (after["target"] == "cut").all()
    assert after["a_des_mps2"].min() < -1.0  # it braked for the cut-in


def test_a_car_changing_lanes_close_ahead_and_pulling_away_is_no_emergency(tmp_path):
    """A car overtaking at 126 km/h changes into the ego's lane 3.5 m ahead of it (inside
    d_s = 5 m) while the ego drives 90 km/h: the gap opens at 10 m/s, so no braking is needed
    (docs/method.md section 4, eq. 20 inside d_s). The ego does not brake hard, never takes the
    collision-risk branch, and does not speed up before the gap is d_s again."""
    path = write(tmp_path, "cut", """
        duration_s = 6.0
        [road]
        kind = "straight"
        lanes = 2
        [ego]
        speed_kmh = 90.0
        start_m = 100.0
        actuation = "plant"
        [[vehicle]]
        id = "cut"
        lane = 1
        gap_m = -12.0
        speed_kmh = 126.0
        lane_changes = [[2.0, 0]]
    """)  # fmt: skip
    result = loop.run(scenario.load(path))
    ts = result.timeseries
    ego = ts[ts["vehicle"] == "ego"]
    after = ego[ego["time_s"] >= 2.0]
    cut = ts[(ts["vehicle"] == "cut") & (ts["time_s"] >= 2.0)]
    assert (cut["lane"] == 0).any()  # SUMO made the change
    assert not result.collisions
    assert (after["mode"] != "risk").all()
    assert -after["accel_mps2"].min() < 2.0  # nowhere near mu g = 8.8 m/s^2
    inside = after[after["gap_m"] < 5.0]
    assert len(inside) >= 1 and (inside["a_des_mps2"] <= 1e-9).all()
