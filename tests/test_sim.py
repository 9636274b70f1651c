"""The co-simulation foundation in real SUMO (libsumo and TraCI) on networks built by netconvert."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sumo_cavoid import cli, scenario
from sumo_cavoid.run import loop
from sumo_cavoid.study import metrics
from tests.conftest import straight_scenario, write

pytestmark = pytest.mark.sumo


def run(path, **kw):
    return loop.run(scenario.load(path), **kw)


def test_sumo_acc_baseline_follows_a_36_kmh_leader(tmp_path):
    result = run(straight_scenario(tmp_path, controller="sumo:ACC", duration_s=60.0))
    s = metrics.summary(result)
    assert s["collisions"] == 0
    assert abs(s["final_speed_diff_mps"]) < 0.5
    assert s["min_gap_m"] > 5.0


def test_a_controller_that_never_brakes_really_crashes(tmp_path):
    result = run(straight_scenario(tmp_path, controller="never_brake", duration_s=20.0))
    s = metrics.summary(result)
    # 65 m closed at 10 m/s: contact after 6.5 s, which SUMO's disabled guard does not prevent
    assert s["collisions"] == 1
    assert s["first_collision_s"] == pytest.approx(6.5, abs=0.15)
    assert result.collisions[0].collider == "ego" and result.collisions[0].victim == "lead"
    # the summary's figures by hand: it never brakes, and at contact the time to collision is 0
    # (not negative, though SUMO lets the bodies overlap after a collision)
    assert s["max_decel_mps2"] == pytest.approx(0.0, abs=1e-9)
    assert s["min_ttc_s"] == 0.0
    assert s["min_gap_m"] <= 0.0
    # 13.5 s of passing through the leader at 10 m/s: once the ego's body is past the leader's
    # (more overlap than their lengths, 4.5 m each), the leader is behind it, and no leader
    ego = result.timeseries[result.timeseries["vehicle"] == "ego"]
    assert s["min_gap_m"] >= -(4.5 + 4.5)
    assert ego["leader"].iloc[-1] is None or ego["leader"].isna().iloc[-1]


def test_a_vehicle_that_leaves_the_road_ends_the_run_early(tmp_path):
    """A 300 m road: the ego (20 m/s from 20 m, no leader in reach) leaves it after ~14 s."""
    path = straight_scenario(tmp_path, controller="never_brake", duration_s=40.0, gap_m=150.0)
    path.write_text(path.read_text().replace("length_m = 3000.0", "length_m = 300.0"))
    result = run(path)
    assert result.ended_early and metrics.summary(result)["ended_early"]
    ego = metrics.ego_series(result.timeseries)
    # the last row is the last step the ego was on the road: front at x <= 300 m, ~14 s
    assert 12.0 < ego["time_s"].iloc[-1] < 14.5
    assert ego["x_m"].iloc[-1] <= 300.0


def test_the_command_line_says_when_a_run_ended_early(tmp_path, capsys):
    path = straight_scenario(tmp_path, "short", controller="never_brake", duration_s=40.0)
    path.write_text(path.read_text().replace("length_m = 3000.0", "length_m = 300.0"))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert "; ended early at 1" in printed  # ~14 s of the 40


@pytest.mark.parametrize("step_s", [0.1, 0.05])
def test_commanded_acceleration_is_what_sumo_delivers(tmp_path, step_s):
    path = straight_scenario(
        tmp_path, controller="tests.plugins:Sine", step_s=step_s, duration_s=10.0, gap_m=500.0
    )
    ego = metrics.ego_series(run(path).timeseries)
    commanded = ego["a_des_mps2"].to_numpy()[:-1]  # chosen at step k, realised over step k
    delivered = ego["accel_mps2"].to_numpy()[1:]  # SUMO reports it at step k + 1
    assert len(delivered) == round(10.0 / step_s)
    np.testing.assert_allclose(delivered, commanded, atol=1e-6)
    speed = ego["speed_mps"].to_numpy()
    np.testing.assert_allclose(np.diff(speed) / step_s, commanded, atol=1e-6)


def test_libsumo_and_traci_give_the_same_time_series(tmp_path):
    path = straight_scenario(tmp_path, controller="sumo:ACC", duration_s=15.0)
    a = run(path, backend="libsumo").timeseries
    b = run(path, backend="traci").timeseries
    assert a.shape == b.shape
    num = ["time_s", "x_m", "y_m", "speed_mps", "accel_mps2", "gap_m"]
    np.testing.assert_allclose(a[num].to_numpy(float), b[num].to_numpy(float), atol=1e-6)


def test_cli_run_writes_timeseries_and_summary(tmp_path, capsys):
    path = straight_scenario(tmp_path, "cli_case", controller="sumo:ACC", duration_s=5.0)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 0
    summary = json.loads((out / "cli_case" / "summary.json").read_text())
    assert summary["scenario"] == "cli_case" and summary["collisions"] == 0
    header = (out / "cli_case" / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["time_s", "vehicle", "lane", "x_m", "y_m", "speed_mps", "accel_mps2"]
    assert {"target", "gap_m", "d_des_m", "ttc_s", "mode"} <= set(header)
    assert (out / "cli_case" / "run.png").stat().st_size > 0
    assert not list(out.glob(".*"))  # no temporary leftovers
    assert "cli_case: collisions 0" in capsys.readouterr().out


def test_speed_profile_stopped_vehicle_and_lane_change_happen_in_sumo(tmp_path):
    path = write(
        tmp_path,
        "traffic",
        """
        duration_s = 12.0
        [road]
        kind = "straight"
        lanes = 3
        [ego]
        speed_kmh = 0.0
        controller = "never_brake"
        [[vehicle]]
        id = "profiled"
        lane = 0
        gap_m = 30.0
        speed_kmh = 36.0
        speed_profile = [[0, 36], [4, 36], [8, 72]]
        [[vehicle]]
        id = "parked"
        lane = 1
        gap_m = 10.0
        speed_kmh = 0.0
        [[vehicle]]
        id = "changer"
        lane = 2
        gap_m = 60.0
        speed_kmh = 50.0
        lane_changes = [[5.0, 0]]
        """,
    )
    ts = run(path).timeseries.set_index(["vehicle", "time_s"])
    profiled = ts.loc["profiled"]["speed_mps"]
    assert profiled.loc[2.0] == pytest.approx(10.0)
    assert profiled.loc[6.0] == pytest.approx(15.0)  # halfway from 36 to 72 km/h
    assert profiled.loc[10.0] == pytest.approx(20.0)
    parked = ts.loc["parked"]
    assert (parked["speed_mps"] == 0.0).all() and parked["x_m"].nunique() == 1
    lanes = ts.loc["changer"]["lane"]
    assert (lanes.loc[:5.0] == 2).all() and (lanes.loc[5.2:] == 0).all()
    assert (ts.loc["ego"]["speed_mps"] == 0.0).all()  # speed_kmh = 0 stays stopped


def test_vehicles_are_placed_by_gap_on_a_curve(tmp_path):
    path = write(
        tmp_path,
        "curve",
        """
        duration_s = 1.0
        [road]
        kind = "curved"
        radius_m = 250.0
        lead_in_m = 0.0
        [ego]
        speed_kmh = 36.0
        lane = 1
        controller = "sumo:ACC"
        [[vehicle]]
        id = "lead"
        lane = 1
        gap_m = 65.0
        speed_kmh = 36.0
        """,
    )
    ego = metrics.ego_series(run(path).timeseries)
    assert ego["leader"].iloc[0] == "lead"
    assert ego["leader_gap_m"].iloc[0] == pytest.approx(65.0, abs=1e-6)


def test_existing_network_and_route(tmp_path):
    net = Path(__file__).resolve().parents[1] / "networks" / "straight.net.xml"
    shutil.copy(net, tmp_path / "my.net.xml")
    path = write(
        tmp_path,
        "net",
        """
        duration_s = 5.0
        [road]
        kind = "net"
        net_file = "my.net.xml"
        route = ["road"]
        [ego]
        controller = "sumo:ACC"
        [[vehicle]]
        id = "lead"
        gap_m = 40.0
        """,
    )
    result = run(path)
    s = metrics.summary(result)
    assert s["collisions"] == 0 and s["final_gap_m"] is not None
    first = metrics.ego_series(result.timeseries).iloc[0]
    assert first["leader"] == "lead" and first["leader_gap_m"] == pytest.approx(40.0, abs=1e-6)


def test_ssm_device_reports_the_conflict_of_a_crash(tmp_path):
    s = metrics.summary(run(straight_scenario(tmp_path, controller="never_brake", duration_s=10.0)))
    # closing at 10 m/s: SUMO's SSM device sees TTC fall below its 3 s threshold before contact
    assert s["ssm_conflicts"] >= 1
    assert s["ssm_min_ttc_s"] is not None and s["ssm_min_ttc_s"] < 1.0
    assert s["ssm_max_drac_mps2"] > 0.0


def test_several_driven_vehicles_a_cavoid_platoon_behind_a_braking_leader(tmp_path):
    """Three cavoid cars and a SUMO IDM car in one run: each driven vehicle gets its columns."""
    path = write(
        tmp_path,
        "platoon",
        """
        duration_s = 50.0
        [road]
        kind = "straight"
        [ego]
        speed_kmh = 72.0
        actuation = "ideal"
        [[vehicle]]
        id = "lead"
        gap_m = 120.0
        speed_kmh = 72.0
        speed_profile = [[0, 72], [5, 72], [9, 36]]
        [[vehicle]]
        id = "cav1"
        gap_m = 40.0
        speed_kmh = 72.0
        controller = "cavoid"
        [[vehicle]]
        id = "cav2"
        gap_m = 80.0
        speed_kmh = 72.0
        controller = "cavoid"
        [[vehicle]]
        id = "human"
        lane = 1
        gap_m = 10.0
        speed_kmh = 80.0
        controller = "sumo:IDM"
        """,
    )
    result = run(path)
    assert result.collisions == ()
    ts = result.timeseries
    last = ts[ts["time_s"] == ts["time_s"].max()].set_index("vehicle")
    # the platoon ego -> cav1 -> cav2 -> lead: each follows the car ahead, all at 36 km/h
    assert last.loc[["ego", "cav1", "cav2"], "target"].tolist() == ["cav1", "cav2", "lead"]
    np.testing.assert_allclose(last.loc[["ego", "cav1", "cav2"], "speed_mps"], 10.0, atol=0.5)
    assert (last.loc[["ego", "cav1", "cav2"], "gap_m"] > 15.0).all()
    assert last.loc["human", "speed_mps"] == pytest.approx(80 / 3.6, abs=0.5)  # IDM, free lane
    assert np.isnan(last.loc["lead", "gap_m"])  # profile-driven: no control columns


def test_background_traffic_with_a_cavoid_share_runs_without_collision(tmp_path):
    path = write(
        tmp_path,
        "traffic",
        """
        duration_s = 20.0
        seed = 3
        [road]
        kind = "straight"
        [ego]
        speed_kmh = 72.0
        start_m = 600.0
        actuation = "ideal"
        [[vehicle]]
        id = "lead"
        gap_m = 65.0
        speed_kmh = 72.0
        speed_profile = [[0, 72], [5, 72], [10, 36]]
        [traffic]
        flow_veh_h = 1200.0
        cavoid_share = 0.5
        """,
    )
    sc = scenario.load(path)
    result = loop.run(sc)
    assert result.collisions == () and not result.ended_early
    ts = result.timeseries
    driven = {v.id for v in sc.vehicles if v.controller == "cavoid"} | {"ego"}
    assert len(driven) > 20
    assert ts[ts["vehicle"].isin(driven)]["mode"].notna().all()  # each logs its own decisions
    assert ts[~ts["vehicle"].isin(driven)]["mode"].isna().all()


def test_continuous_inflow_joins_and_leaves_the_controlled_set(tmp_path):
    """``[traffic] inflow``: vehicles keep entering at the road's start and leave at its end.

    2 lanes of 900 veh/h at 72 km/h (80 m apart, one per 4 s and lane), half of them cavoid-
    driven: the controller takes each on when SUMO inserts it and lets go when it leaves.
    """
    path = write(
        tmp_path,
        "inflow",
        """
        duration_s = 60.0
        seed = 5
        [road]
        kind = "straight"
        length_m = 2000.0
        [ego]
        speed_kmh = 72.0
        start_m = 300.0
        actuation = "ideal"
        [traffic]
        flow_veh_h = 900.0
        cavoid_share = 0.5
        inflow = true
        """,
    )
    sc = scenario.load(path)
    later = [v for v in sc.vehicles if v.depart_s > 0]
    # one per 4 s and lane, the second lane staggered by 2 s: 4, 8, ..., 56 s and 6, ..., 58 s
    assert len(later) == 28 and min(v.depart_s for v in later) == pytest.approx(4.0)
    result = loop.run(sc)
    assert result.collisions == () and not result.ended_early
    ts = result.timeseries
    first = set(ts.loc[ts["time_s"] == 0.0, "vehicle"])
    last = set(ts.loc[ts["time_s"] == ts["time_s"].max(), "vehicle"])
    entered = {v.id for v in later} & set(ts["vehicle"])
    assert len(entered) >= 26  # SUMO inserted (nearly) all of them, on time or soon after
    assert len(first - last) >= 10  # the front of the fill drove off the road's end
    cavoid_in = {v.id for v in later if v.controller == "cavoid"} & entered
    assert len(cavoid_in) >= 10
    rows = ts[ts["vehicle"].isin(cavoid_in)]
    assert rows["mode"].notna().all() and rows["a_des_mps2"].notna().all()
    # each has the car ahead in its lane as its target and drives within v_max = 1.1 v_des
    end = ts[ts["time_s"] == ts["time_s"].max()].set_index("vehicle")
    followers = [v for v in cavoid_in if v in end.index and isinstance(end.loc[v, "target"], str)]
    assert len(followers) >= 5
    assert (end.loc[followers, "target"] == end.loc[followers, "leader"]).all()
    assert (rows["speed_mps"] <= 1.1 * 20.0 + 1e-6).all()
    # the traffic-level figures cover every vehicle (all are driven here), the ego's only it
    s = metrics.summary(result)
    assert s["fleet_vehicles"] == ts["vehicle"].nunique() == len(result.driven)
    gaps = ts["leader_gap_m"].to_numpy(dtype=float)
    assert s["fleet_min_gap_m"] == pytest.approx(np.nanmin(gaps))
    assert s["min_gap_m"] is None or s["fleet_min_gap_m"] <= s["min_gap_m"]
    assert s["fleet_tet_s"] >= 0.0


def test_late_arrivals_enter_only_where_a_car_braking_at_4_5_fits(tmp_path):
    """SUMO's insertion checks judge a controlled car by its vType's decel: a queue behind a
    slow car must hold new cavoid cars back until one braking at 4.5 m/s^2 fits.

    (With the former decel of 20 m/s^2 a car entered at 20 m/s where it needed 5.9 m/s^2.)
    """
    path = write(
        tmp_path,
        "queue",
        """
        duration_s = 60.0
        [road]
        kind = "straight"
        lanes = 1
        length_m = 1500.0
        [ego]
        speed_kmh = 72.0
        start_m = 100.0
        actuation = "ideal"
        [[vehicle]]
        id = "slow"
        gap_m = 30.0
        speed_kmh = 72.0
        speed_profile = [[0, 72], [3, 72], [8, 8]]
        [traffic]
        flow_veh_h = 1800.0
        cavoid_share = 1.0
        inflow = true
        """,
    )
    sc = scenario.load(path)
    result = loop.run(sc)
    ts = result.timeseries
    speed = ts.set_index(["time_s", "vehicle"])["speed_mps"]
    late = {v.id for v in sc.vehicles if v.depart_s > 0} & set(ts["vehicle"])
    assert len(late) >= 5
    for vid in late:
        first = ts[ts["vehicle"] == vid].iloc[0]
        if not isinstance(first["leader"], str):
            continue
        closing = first["speed_mps"] - speed[(first["time_s"], first["leader"])]
        # the deceleration that just avoids contact with a leader holding its speed
        needed = max(closing, 0.0) ** 2 / (2.0 * first["leader_gap_m"])
        assert needed <= 4.5 + 1e-6, (vid, first["time_s"], needed)
    assert result.collisions == ()


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="needs xvfb-run for a display")
def test_gui_run_through_sumo_gui_gives_the_libsumo_result(tmp_path):
    path = straight_scenario(tmp_path, "gui", controller="sumo:ACC", duration_s=5.0)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "sumo_cavoid.cli", "run", str(path), "--out", str(out), "--gui"]
    done = subprocess.run(["xvfb-run", "-a", *cmd], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    gui = pd.read_csv(out / "gui" / "timeseries.csv")
    headless = run(path).timeseries
    np.testing.assert_allclose(gui["speed_mps"], headless["speed_mps"], atol=1e-5)


def test_importing_the_package_changes_no_environment_and_no_path():
    code = (
        "import os, sys; path, env = list(sys.path), dict(os.environ)\n"
        "import sumo_cavoid.cli, sumo_cavoid.run.loop, sumo_cavoid.study.batch\n"
        "import sumo_cavoid.bench.runner\n"
        "import sumo_cavoid.study.reproduce, sumo_cavoid.study.figures\n"
        "assert sys.path == path and dict(os.environ) == env\n"
        "assert 'libsumo' not in sys.modules and 'traci' not in sys.modules\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "SUMO_HOME"}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr


def test_protocol_ids_are_tracis():
    import traci.constants

    from sumo_cavoid.sim import protocol

    for name in dir(protocol):
        if name.startswith("VAR_"):
            assert getattr(protocol, name) == getattr(traci.constants, name), name


def test_the_world_names_each_vehicles_lane_and_the_map_has_the_roads_lanes(tmp_path):
    """SUMO names lanes ``<edge>_<index>``; the built-in road is the one edge ``road``."""
    from sumo_cavoid import sim
    from sumo_cavoid.sim.lanemap import lane_map

    sc = scenario.load(straight_scenario(tmp_path, "s"))
    sc = dataclasses.replace(
        sc, vehicles=(dataclasses.replace(sc.vehicles[0], lane=1),)
    )  # the leader in lane 1
    simulation = sim.start(sc)
    try:
        simulation.step()
        w = simulation.world()
    finally:
        simulation.close()
        simulation.cleanup()
    assert dict(zip(w.ids, w.lane_id, strict=True)) == {"ego": "road_0", "lead": "road_1"}
    m = lane_map(simulation.net_path, sc.road.route_edges)
    assert m.lane_ids == ("road_0", "road_1")
    # lane 0 (the right one) runs 2 m right of the centre line y = 0, lane 1 2 m left
    for k, y in ((0, -2.0), (1, 2.0)):
        span = slice(m.first[m.chain[k]], m.first[m.chain[k] + 1])
        assert m.y[span] == pytest.approx(np.full(m.y[span].size, y), abs=1e-4)
        assert m.s[span][-1] == pytest.approx(3000.0, abs=1e-3)


def test_libsumo_getters_read_what_tracis_subscriptions_read(tmp_path):
    """Through libsumo a step is read by getter calls, through TraCI by subscriptions
    (docs/performance.md section 1, "Reading SUMO"): stepped side by side on a signalised grid
    with turning traffic (internal lanes, lane changes, vehicles coming and going), both give
    the same world and the same lane leaders, and the lane index read from the lane's id is
    SUMO's own ``getLaneIndex``."""
    from sumo_cavoid import sim
    from sumo_cavoid.sim.roads import sumo_binary, sumo_env, sumo_home

    subprocess.run(
        [sumo_binary("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "120",
         "-L", "2", "--default-junction-type", "traffic_light", "-o", "g.net.xml"],
        cwd=tmp_path, env=sumo_env(), check=True, capture_output=True,
    )  # fmt: skip
    subprocess.run(
        [sys.executable, str(Path(sumo_home()) / "tools" / "randomTrips.py"), "-n", "g.net.xml",
         "-o", "g.rou.xml", "-e", "60", "-p", "1", "--seed", "3", "--validate"],
        cwd=tmp_path, env=sumo_env(), check=True, capture_output=True,
    )  # fmt: skip
    routes = (tmp_path / "g.rou.xml").read_text()
    runs = [sim.launch(tmp_path / "g.net.xml", lambda _ssm: routes, 0.1, backend=b)
            for b in ("libsumo", "traci")]  # fmt: skip
    fields = ("x_m", "y_m", "heading_rad", "speed_mps", "accel_mps2", "lane", "lane_pos_m",
              "length_m", "width_m")  # fmt: skip
    try:
        assert runs[0].by_call and not runs[1].by_call
        for s in runs:
            s.watch_all_m = 80.0
        internal = changed = 0
        lanes: dict[str, str] = {}
        for _ in range(600):
            worlds = []
            for s in runs:
                s.step()
                worlds.append(s.world())
            a, b = worlds
            assert a.ids == b.ids and a.lane_id == b.lane_id
            for name in fields:
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
            index = [runs[0].api.vehicle.getLaneIndex(v) for v in a.ids]
            assert a.lane.tolist() == index
            (la, ga), (lb, gb) = (s.leaders(a.ids) for s in runs)
            assert la == lb
            np.testing.assert_array_equal(ga, gb)
            internal += sum(lane.startswith(":") for lane in a.lane_id)
            changed += sum(
                lanes.get(v, lane) != lane
                and lanes[v].rpartition("_")[0] == lane.rpartition("_")[0]
                for v, lane in zip(a.ids, a.lane_id, strict=True)
            )
            lanes = dict(zip(a.ids, a.lane_id, strict=True))
        assert internal > 100 and changed > 0  # the grid's junctions and lane changes were read
    finally:
        for s in runs:
            s.close()
            s.cleanup()
