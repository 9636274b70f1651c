"""Following with the product defaults in real SUMO (issue 13): the time headway sets the gap,
steady following starts smoothly, and a cut-in is braked for in proportion.

Ideal actuation (these are about the planner, not the powertrain). Several ego/leader pairs
share one run on separate lanes of a straight road: a cavoid-driven ``[[vehicle]]`` per lane
and its profile-driven leader ahead in the same lane (4 m lanes, so no pair sees another's
cars in its +-2 m corridor). The expected gaps are the spacing policy of docs/method.md
section 1 at equal speeds, ``d_des = min(t_h v + d0, d_max)``, computed here.
"""

from __future__ import annotations

import numpy as np
import pytest

from sumo_cavoid import scenario
from sumo_cavoid.run import loop
from sumo_cavoid.study import metrics

pytestmark = pytest.mark.sumo

D0_M = 5.0  # the default standstill distance (eq. 1)
D_MAX_M = 100.0  # the default saturation of d_des (eq. 4)
SPEEDS_KMH = (50.0, 100.0, 130.0)
SETTLE_S = 30.0  # from 1.25 d_des the gap is within 5 % of d_des after 15-19 s (kinematic loop)


def d_des_m(t_h_s: float, speed_kmh: float) -> float:
    """eqs. 1-4 with both cars at the same speed (no range-rate buffer)."""
    return min(t_h_s * speed_kmh / 3.6 + D0_M, D_MAX_M)


def _vehicle(vid, lane, gap_m, speed_kmh, driven=False, set_speed_kmh=None, extra=""):
    text = f'\n[[vehicle]]\nid = "{vid}"\nlane = {lane}\ngap_m = {gap_m}\nspeed_kmh = {speed_kmh}\n'
    if driven:
        text += f'controller = "cavoid"\nset_speed_kmh = {set_speed_kmh}\n'
    return text + extra


def _scenario(tmp_path, name, lanes, duration_s, ego_kmh, ego_set_kmh, controller, vehicles):
    """A straight road with the ego on lane 0 and ``vehicles`` (TOML tables) around it."""
    text = f"""duration_s = {duration_s}
step_s = 0.1
mu = 0.9

[road]
kind = "straight"
lanes = {lanes}
lane_width_m = 4.0
length_m = 3000.0

[ego]
speed_kmh = {ego_kmh}
set_speed_kmh = {ego_set_kmh}
lane = 0
start_m = 150.0
actuation = "ideal"
{controller}"""
    path = tmp_path / f"{name}.toml"
    path.write_text(text + "".join(vehicles))
    return path


def _series(result, vid):
    return metrics.ego_series(result.timeseries, vid)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """One run per time headway: a follower per speed on lanes 0-2, each starting at its
    leader's speed 1.25 d_des behind it with set speed 1.2 times that; and, for t_h = 2 s, on
    lane 3 a follower at its set speed exactly d_des behind a leader at the same speed."""
    folder = tmp_path_factory.mktemp("following")
    runs = {}
    for t_h in (1.2, 2.0, 3.0):
        # the ego (lane 0) has its own leader; lanes 1 and 2: a driven follower and its leader
        v0 = SPEEDS_KMH[0]
        vehicles = [_vehicle("lead0", 0, 1.25 * d_des_m(t_h, v0), v0)]
        for lane, v in enumerate(SPEEDS_KMH[1:], start=1):
            vehicles.append(_vehicle(f"f{lane}", lane, 0.0, v, True, 1.2 * v))
            vehicles.append(_vehicle(f"lead{lane}", lane, 1.25 * d_des_m(t_h, v), v))
        lanes = 3
        if t_h == 2.0:
            lanes = 4
            vehicles.append(_vehicle("steady", 3, 0.0, 100.0, True, 100.0))
            vehicles.append(_vehicle("lead3", 3, d_des_m(t_h, 100.0), 100.0))
        path = _scenario(
            folder,
            f"th{t_h:g}",
            lanes,
            SETTLE_S + 5.0,
            v0,
            1.2 * v0,
            f"\n[controller]\nt_h_s = {t_h}\n",
            vehicles,
        )
        runs[t_h] = loop.run(scenario.load(path))
    return runs


@pytest.mark.parametrize("t_h", [1.2, 2.0, 3.0])
def test_steady_gap_is_the_time_headway_gap(sweep, t_h):
    result = sweep[t_h]
    assert not result.ended_early
    assert metrics.summary(result)["collisions"] == 0
    for lane, (vid, v) in enumerate(zip(("ego", "f1", "f2"), SPEEDS_KMH, strict=True)):
        s = _series(result, vid)
        late = s[s["time_s"] >= SETTLE_S]
        gap = late["leader_gap_m"].to_numpy()
        assert (late["leader"] == f"lead{lane}").all()
        want = d_des_m(t_h, v)
        assert np.abs(gap - want).max() <= 0.10 * want, (vid, gap.mean(), want)
        assert np.abs(late["speed_mps"].to_numpy() - v / 3.6).max() < 0.2
        # the set speed (1.2 v) is a ceiling: never above it
        assert s["speed_mps"].max() <= 1.2 * v / 3.6 + 1e-6


def test_steady_following_from_the_start_is_smooth(sweep):
    """At its set speed, d_des behind a leader at the same speed from t = 0: nothing to do."""
    s = _series(sweep[2.0], "steady")
    first = s[s["time_s"] <= 2.0]
    assert np.abs(first["accel_mps2"].to_numpy()).max() <= 0.3
    assert s["speed_mps"].max() <= 100.0 / 3.6 + 1e-6
    assert abs(s["leader_gap_m"].iloc[-1] - d_des_m(2.0, 100.0)) <= 0.02 * d_des_m(2.0, 100.0)


def test_cut_in_is_braked_for_in_proportion(tmp_path):
    """A car 10 km/h slower cuts in 15 m ahead of the ego at 100 km/h (d_des 60.6 m).

    Closing at 2.78 m/s with 10 m to spare above d_s = 5 m, a constant deceleration of
    2.78^2 / (2 x 10) = 0.39 m/s^2 would stop the closing; the ego should brake about that
    hard, not at the comfort or adhesion limit, and let the gap grow back over seconds.
    """
    closing = 10.0 / 3.6
    t_cut = 1.0
    gap0 = 15.0 + closing * t_cut  # 15 m when the lane change happens
    cutter = _vehicle("cut", 1, gap0, 90.0, extra=f"lane_changes = [[{t_cut}, 0]]\n")
    path = _scenario(tmp_path, "cutin", 2, 30.0, 100.0, 100.0, "", [cutter])
    result = loop.run(scenario.load(path))
    s = metrics.summary(result)
    ego = _series(result, "ego")
    assert s["collisions"] == 0
    assert s["min_gap_m"] > 5.0  # eq. 20's d_s
    a = ego["accel_mps2"].to_numpy()
    assert a.min() >= -2.5
    assert a.min() <= -0.3  # it does brake
    assert ego["speed_mps"].max() <= 100.0 / 3.6 + 1e-6
    # the gap grows back toward d_des = 2 x 25 + 5 = 55 m at the end (ego near 90 km/h)
    assert ego["leader_gap_m"].iloc[-1] > 30.0
