"""Study files on SUMO scenarios of the user's own (docs/studies.md section 5), on networks built
here by netconvert from plain XML: a motorway merge with an acceleration lane and flows of cars
and trucks, a signalised crossing; and a signalised grid built by netgenerate, with randomTrips
demand."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sumo_cavoid import cli
from sumo_cavoid.scenario import study as st
from sumo_cavoid.sim.roads import sumo_binary, sumo_env, sumo_home
from sumo_cavoid.study import traffic

pytestmark = pytest.mark.sumo

MERGE = {
    "m.nod.xml": """
        <nodes>
          <node id="A" x="0" y="0"/> <node id="R" x="100" y="-60"/>
          <node id="M" x="400" y="0" type="priority"/> <node id="D" x="650" y="0" type="priority"/>
          <node id="B" x="1000" y="0"/>
        </nodes>""",
    "m.edg.xml": """
        <edges>
          <edge id="main" from="A" to="M" numLanes="2" speed="25"/>
          <edge id="ramp" from="R" to="M" numLanes="1" speed="20"/>
          <edge id="accel" from="M" to="D" numLanes="3" speed="25"/>
          <edge id="out" from="D" to="B" numLanes="2" speed="25"/>
        </edges>""",
    # the acceleration lane (accel_0) ends: ramp traffic must change lanes to go on
    "m.con.xml": """
        <connections>
          <connection from="main" to="accel" fromLane="0" toLane="1"/>
          <connection from="main" to="accel" fromLane="1" toLane="2"/>
          <connection from="ramp" to="accel" fromLane="0" toLane="0"/>
          <connection from="accel" to="out" fromLane="1" toLane="0"/>
          <connection from="accel" to="out" fromLane="2" toLane="1"/>
        </connections>""",
    "m.rou.xml": """
        <routes>
          <vType id="car" vClass="passenger" length="4.5"/>
          <vType id="truck" vClass="truck" length="12" maxSpeed="25"/>
          <flow id="m" type="car" begin="0" end="60" vehsPerHour="1800" from="main" to="out"
                departLane="best" departSpeed="max"/>
          <flow id="t" type="truck" begin="0" end="60" vehsPerHour="200" from="main" to="out"
                departLane="best" departSpeed="max"/>
          <flow id="r" type="car" begin="0" end="60" vehsPerHour="600" from="ramp" to="out"
                departLane="best" departSpeed="max"/>
        </routes>""",
    "m.sumocfg": """
        <configuration>
          <input><net-file value="m.net.xml"/><route-files value="m.rou.xml"/></input>
          <time><begin value="0"/><end value="90"/><step-length value="0.1"/></time>
        </configuration>""",
}
CROSSING = {
    "x.nod.xml": """
        <nodes>
          <node id="C" x="0" y="0" type="traffic_light"/> <node id="W" x="-300" y="0"/>
          <node id="E" x="300" y="0"/> <node id="N" x="0" y="300"/> <node id="S" x="0" y="-300"/>
        </nodes>""",
    "x.edg.xml": """
        <edges>
          <edge id="WC" from="W" to="C" numLanes="1" speed="15"/>
          <edge id="CE" from="C" to="E" numLanes="1" speed="15"/>
          <edge id="NC" from="N" to="C" numLanes="1" speed="15"/>
          <edge id="CS" from="C" to="S" numLanes="1" speed="15"/>
        </edges>""",
    "x.rou.xml": """
        <routes>
          <vType id="east" vClass="passenger"/> <vType id="south" vClass="passenger"/>
          <flow id="we" type="east" begin="0" end="100" period="6" from="WC" to="CE"
                departSpeed="max"/>
          <flow id="ns" type="south" begin="0" end="100" period="6" from="NC" to="CS"
                departSpeed="max"/>
        </routes>""",
}

# two lanes to one: the right lane (mid_0) ends at L, its traffic must change lanes to go on
LANE_DROP = {
    "d.nod.xml": """
        <nodes><node id="A" x="0" y="0"/><node id="L" x="600" y="0" type="priority"/>
          <node id="B" x="1000" y="0"/></nodes>""",
    "d.edg.xml": """
        <edges><edge id="mid" from="A" to="L" numLanes="2" speed="30"/>
          <edge id="drop" from="L" to="B" numLanes="1" speed="30"/></edges>""",
    "d.con.xml": """
        <connections><connection from="mid" to="drop" fromLane="1" toLane="0"/></connections>""",
    "d.rou.xml": """
        <routes>
          <vType id="car" vClass="passenger" length="4.5"/>
          <flow id="a" type="car" begin="0" end="60" vehsPerHour="1200" from="mid" to="drop"
                departLane="0" departSpeed="desired"/>
          <flow id="b" type="car" begin="0" end="60" vehsPerHour="1200" from="mid" to="drop"
                departLane="1" departSpeed="desired"/>
        </routes>""",
}


def _build(root: Path, files: dict[str, str], stem: str) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (root / name).write_text(textwrap.dedent(text).strip() + "\n")
    cmd = [sumo_binary("netconvert"), "-n", f"{stem}.nod.xml", "-e", f"{stem}.edg.xml",
           "-o", f"{stem}.net.xml", "--no-warnings", "true"]  # fmt: skip
    if (root / f"{stem}.con.xml").exists():
        cmd += ["-x", f"{stem}.con.xml"]
    subprocess.run(cmd, cwd=root, env=sumo_env(), check=True, capture_output=True)
    return root


@pytest.fixture(scope="module")
def merge(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("merge"), MERGE, "m")


@pytest.fixture(scope="module")
def lane_drop(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("lane_drop"), LANE_DROP, "d")


@pytest.fixture(scope="module")
def crossing(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("crossing"), CROSSING, "x")


def _study(root: Path, name: str, body: str) -> Path:
    path = root / f"{name}.toml"
    path.write_text(f'name = "{name}"\n' + textwrap.dedent(body))
    return path


def _trips(path: Path) -> dict[str, dict[str, str]]:
    return {t.get("id"): dict(t.attrib) for t in ET.parse(path).getroot().iter("tripinfo")}


class LaneWatch:
    """Counts lane changes (a new lane of the same edge) of the chosen vehicles, from libsumo."""

    def __init__(self, study: st.Study) -> None:
        import libsumo

        self.api, self.study, self.lane, self.changes = libsumo, study, {}, 0

    def __call__(self) -> None:
        v = self.api.vehicle
        for vid in v.getIDList():
            if not self.study.chosen(vid, v.getTypeID(vid)):
                continue
            lane = v.getLaneID(vid)
            before = self.lane.get(vid)
            if before and before != lane and before.rsplit("_", 1)[0] == lane.rsplit("_", 1)[0]:
                self.changes += 1
            self.lane[vid] = lane


@pytest.fixture(scope="module")
def cavoid30(merge, tmp_path_factory):
    path = _study(merge, "merge30", """
        [sumo]
        config = "m.sumocfg"
        [control]
        controller = "cavoid"
        share = 0.3
        actuation = "ideal"
        seed = 0
    """)  # fmt: skip
    study = st.load(path)
    watch = LaneWatch(study)
    out = tmp_path_factory.mktemp("out")
    summary, outcome = traffic.run_study(study, out, on_step=watch)
    return study, summary, outcome, watch, out


def test_share30_runs_to_its_end_with_vehicles_entering_leaving_and_changing_lanes(cavoid30):
    study, summary, outcome, watch, out = cavoid30
    assert outcome.end_s == pytest.approx(90.0)
    trips = _trips(out / "merge30" / "tripinfo.xml")
    ctl = summary["by_class"]["controlled"]
    assert summary["controlled"] == len(outcome.controlled) > 0
    # the controlled set is exactly the chosen vehicles among those that arrived
    chosen_arrived = {
        vid for vid in trips if study.chosen(vid, "truck" if vid[0] == "t" else "car")
    }
    assert chosen_arrived <= set(outcome.controlled)
    assert ctl["arrived"] == len(chosen_arrived) > 0
    assert summary["arrived"] == len(trips)
    assert watch.changes >= 1 and ctl["lane_changes"] >= 1  # SUMO changes their lanes
    assert summary["collisions"] == 0 and summary["teleports"] == 0
    durations = [float(trips[v]["duration"]) for v in chosen_arrived]
    assert ctl["mean_travel_time_s"] == pytest.approx(sum(durations) / len(durations))
    required = "vehicles vkm collisions_as_follower tet_s tit_s2 ssm_conflicts min_ttc_s"
    required += " hard_brakes_per_1000_vkm mean_speed_mps mean_travel_time_s"
    for name in ("controlled", "other"):
        assert set(required.split()) <= set(summary["by_class"][name])
    assert {p.name for p in (out / "merge30").iterdir()} == {
        "summary.json", "study.json", "tripinfo.xml", "sumo.log", "timeseries.parquet"
    }  # fmt: skip


def test_a_study_streams_the_controlled_vehicles_time_series(cavoid30):
    """[output]'s study default: the controlled vehicles, every step, as Parquet; each one from
    the step SUMO inserted it to the last before it arrived (tripinfo), with the controller's
    columns on the right rows (d_des by eqs. 1-4 from the row's own speed and range rate)."""
    study, _summary, outcome, _watch, out = cavoid30
    ts = pd.read_parquet(out / "merge30" / "timeseries.parquet")
    trips = _trips(out / "merge30" / "tripinfo.xml")
    chosen_arrived = {v for v in trips if study.chosen(v, "truck" if v[0] == "t" else "car")}
    assert chosen_arrived <= set(ts["vehicle"]) == set(outcome.controlled)
    dt = study.step_s
    for vid in sorted(chosen_arrived)[:10]:
        times = ts.loc[ts["vehicle"] == vid, "time_s"].to_numpy()
        depart, arrival = float(trips[vid]["depart"]), float(trips[vid]["arrival"])
        assert depart - 1e-6 <= times[0] <= depart + dt + 1e-6
        assert arrival - 2 * dt - 1e-6 <= times[-1] <= arrival + 1e-6
        assert len(times) == round((times[-1] - times[0]) / dt) + 1  # every step, once
    driven = ts[ts["time_s"] < outcome.end_s - 1e-6]  # the last state read commands nothing
    assert driven["mode"].isin(["cruise", "follow", "risk"]).all()
    follow = driven[driven["mode"] == "follow"]
    assert len(follow) > 100
    p = study.planner
    want = np.clip(p.t_h_s * follow["speed_mps"] + p.d0_m - p.k_buffer_s * follow["range_rate_mps"],
                   p.d_min_m, p.d_max_m)  # fmt: skip
    assert np.allclose(follow["d_des_m"], want, rtol=1e-9, atol=1e-9)


def test_a_studys_output_table_logs_what_it_names(merge, tmp_path):
    path = _study(merge, "all_csv", """
        [sumo]
        config = "m.sumocfg"
        [control]
        share = 0.0
        [output]
        vehicles = "all"
        period_s = 0.5
        format = "csv"
    """)  # fmt: skip
    _, outcome = traffic.run_study(st.load(path), tmp_path)
    ts = pd.read_csv(tmp_path / "all_csv" / "timeseries.csv")
    trips = _trips(tmp_path / "all_csv" / "tripinfo.xml")
    assert set(trips) <= set(ts["vehicle"])  # every vehicle SUMO drove, not only controlled ones
    steps = ts["time_s"].to_numpy() / 0.5
    assert np.allclose(steps, np.round(steps), atol=1e-9)  # every fifth 0.1 s step
    assert ts["time_s"].max() == pytest.approx(outcome.end_s)
    assert ts["mode"].isna().all()  # nobody under a controller at share 0


def _never_brake(merge: Path, tmp: Path, name: str, share: float, seed: int):
    path = _study(merge, name, f"""
        [sumo]
        config = "m.sumocfg"
        [control]
        controller = "never_brake"
        share = {share}
        seed = {seed}
    """)  # fmt: skip
    study = st.load(path)
    return (study, *traffic.run_study(study, tmp))


def test_the_controlled_set_is_fixed_by_the_seed(merge, tmp_path):
    _, _, a = _never_brake(merge, tmp_path, "seed0", 0.3, 0)
    _, _, b = _never_brake(merge, tmp_path, "seed0again", 0.3, 0)
    _, _, c = _never_brake(merge, tmp_path, "seed1", 0.3, 1)
    assert a.controlled == b.controlled
    assert set(a.controlled) != set(c.controlled)


def test_a_never_braking_controller_collides_and_is_counted_as_follower(merge, tmp_path):
    _, summary, outcome = _never_brake(merge, tmp_path, "nobrake20", 0.2, 0)
    events = summary["collision_list"]
    assert summary["collisions"] == len(events) > 0
    controlled = set(outcome.controlled)
    for e in events:
        assert e["follower_class"] == ("controlled" if e["follower"] in controlled else "other")
        assert e["leader_class"] == ("controlled" if e["leader"] in controlled else "other")
    for name in ("controlled", "other"):
        n = sum(e["follower_class"] == name for e in events)
        assert summary["by_class"][name]["collisions_as_follower"] == n
    assert summary["by_class"]["controlled"]["collisions_as_follower"] >= 1
    # each at the time SUMO's own log gives it
    log = (tmp_path / "nobrake20" / "sumo.log").read_text()
    logged = {}
    for m in re.finditer(
        r"Vehicle '([^']+)'; (?:\w+ )?collision with vehicle '([^']+)'.*?time=([\d.]+)", log
    ):
        logged.setdefault(frozenset(m.group(1, 2)), float(m.group(3)))
    for e in events:
        assert e["time_s"] == pytest.approx(logged[frozenset((e["follower"], e["leader"]))])


def test_share0_is_sumo_alone(merge, tmp_path):
    path = _study(merge, "share0", """
        [sumo]
        config = "m.sumocfg"
        [control]
        share = 0.0
    """)  # fmt: skip
    _, outcome = traffic.run_study(st.load(path), tmp_path)
    assert outcome.controlled == ()
    alone = tmp_path / "alone.xml"
    subprocess.run(
        [sumo_binary("sumo"), "-c", str(merge / "m.sumocfg"), "--tripinfo-output", str(alone),
         "--no-step-log", "true"],
        env=sumo_env(), check=True, capture_output=True,
    )  # fmt: skip
    ours, theirs = _trips(tmp_path / "share0" / "tripinfo.xml"), _trips(alone)
    assert len(theirs) > 30
    keys = ("depart", "departLane", "arrival", "arrivalLane", "duration", "routeLength",
            "timeLoss")  # fmt: skip
    assert {v: [t[k] for k in keys] for v, t in ours.items()} == {
        v: [t[k] for k in keys] for v, t in theirs.items()
    }


def test_a_study_drives_as_the_staged_controller_would(merge, tmp_path, monkeypatch):
    """The controller's fused step (the lane map's placement between its two compiled calls,
    vehicles taken on and let go) gives a study the time series and measures of its staged
    step, value for value."""
    from sumo_cavoid.control import cavoid

    path = _study(merge, "fused", """
        [sumo]
        config = "m.sumocfg"
        end_s = 40.0
        [control]
        controller = "cavoid"
        share = 0.5
        seed = 3
    """)  # fmt: skip
    fused_steps = []
    step_fused = cavoid.CavoidController._step_fused

    def counted(self, obs, index):
        fused_steps.append(len(obs.ids))
        return step_fused(self, obs, index)

    runs = []
    for name, dense_pairs in (("fused", cavoid.DENSE_PAIRS), ("staged", 0)):
        monkeypatch.setattr(cavoid, "DENSE_PAIRS", dense_pairs)  # 0: no step is fused
        monkeypatch.setattr(cavoid.CavoidController, "_step_fused", counted)
        summary, _ = traffic.run_study(st.load(path), tmp_path / name)
        runs.append((summary, pd.read_parquet(tmp_path / name / "fused" / "timeseries.parquet")))
        if name == "fused":
            assert len(fused_steps) > 300 and max(fused_steps) > 1
            fused_steps.clear()
    assert not fused_steps  # the staged run took no fused step
    (fused, fused_ts), (staged, staged_ts) = runs
    assert fused["controlled"] > 5 and len(fused_ts) > 1000
    pd.testing.assert_frame_equal(fused_ts, staged_ts)
    assert {k: v for k, v in fused.items() if k != "wall_s"} == {
        k: v for k, v in staged.items() if k != "wall_s"
    }


def test_no_controlled_vehicle_passes_a_red_light(crossing, tmp_path):
    path = _study(crossing, "red", """
        [sumo]
        net_file = "x.net.xml"
        route_files = ["x.rou.xml"]
        end_s = 100.0
        step_s = 0.1
        [control]
        controller = "never_brake"
        share = 1.0
        vtypes = ["east"]
    """)  # fmt: skip
    study = st.load(path)
    import libsumo

    v, seen = libsumo.vehicle, {"red_passes": 0, "stopped": set(), "prev": {}}

    def check() -> None:  # a chosen vehicle that left the approach while its light was red
        now = {}
        for vid in v.getIDList():
            if not vid.startswith("we"):
                continue
            lane = v.getLaneID(vid)
            if lane == "WC_0":
                tls = v.getNextTLS(vid)
                now[vid] = tls[0][3] if tls else ""
                if v.getSpeed(vid) < 0.1:
                    seen["stopped"].add(vid)
            elif seen["prev"].get(vid) in ("r", "R"):
                seen["red_passes"] += 1
        seen["prev"] = now

    summary, outcome = traffic.run_study(study, tmp_path, on_step=check)
    assert set(outcome.controlled) == {x for x in outcome.controlled if x.startswith("we")}
    assert len(outcome.controlled) >= 10
    assert seen["stopped"] and set(seen["stopped"]) <= set(outcome.controlled)  # held at red
    assert summary["by_class"]["controlled"]["arrived"] > 0  # and went on at green
    assert seen["red_passes"] == 0


BAD = [
    ('config = "missing.sumocfg"', "sumo.config: no such file: missing.sumocfg"),
    ('config = "m.rou.xml"', "sumo.config: m.rou.xml is not a SUMO configuration (root <routes>)"),
    ('config = "m.nod.xml"\n', "sumo.config: m.nod.xml is not a SUMO configuration"),
    ('net_file = "m.net.xml"\nroute_files = ["bad.rou.xml"]',
     "sumo.route_files[0]: bad.rou.xml: flow 'f' names edge 'nowhere', which is not in m.net.xml"),
    ('net_file = "m.rou.xml"\nroute_files = ["m.rou.xml"]',
     "sumo.net_file: m.rou.xml is not a SUMO network"),
    ('config = "zero.sumocfg"', "sumo.config: end '0' ends before any step"),
    ('config = "m.sumocfg"\noptions = ["--end", "5"]',
     "sumo.options[0]: '--end' is set by the tool"),
    ('config = "m.sumocfg"\n[control]\nvtypes = ["bicycle"]',
     "control.vtypes: selects no vehicle type the route files use (they use: car, truck)"),
    ('config = "m.sumocfg"\n[control]\nvtypes = []',
     "control.vtypes: is an empty list; leave it out to draw among every road motor vehicle"),
    # what SUMO finds only when it inserts a vehicle, after the run has started
    ('net_file = "m.net.xml"\nroute_files = ["gap.rou.xml"]',
     "sumo.route_files[0]: gap.rou.xml: flow 'f' has no valid route: no connection between "
     "edge 'main' and edge 'out' (route 'r') in m.net.xml; SUMO would stop the run"),
    ('net_file = "m.net.xml"\nroute_files = ["m.rou.xml"]\nadditional_files = ["gap.add.xml"]',
     "sumo.additional_files[0]: gap.add.xml: vehicle 'v' has no valid route: no connection "
     "between edge 'ramp' and edge 'main'"),
    # what SUMO would run silently otherwise
    ('net_file = "m.net.xml"\nroute_files = ["empty.rou.xml"]',
     "sumo.route_files: the route files hold no vehicle, trip or flow"),
    ('config = "m.sumocfg"\nend_s = 30.05\nstep_s = 0.1',
     "sumo.end_s: must be a whole number of steps of 0.1 s, got 30.05"),
    ('config = "odd_end.sumocfg"', "sumo.config: must be a whole number of steps of 0.1 s"),
    ('config = "m.sumocfg"\nadditional_files = ["nope.add.xml"]',
     "sumo.additional_files[0]: no such file: nope.add.xml"),
    # an option SUMO does not know: SUMO's reason, and the option it is in
    ('config = "m.sumocfg"\noptions = ["--no-such-option"]',
     "sumo.options[0]: SUMO cannot load it: On processing option '--no-such-option': No option "
     "with the name 'no-such-option' exists."),
    ('config = "m.sumocfg"\noptions = ["--lateral-resolution", "0.8", '
     '"--device.rerouting.probabilty", "0.5"]',
     "sumo.options[2]: SUMO cannot load it: On processing option '--device.rerouting.probabilty': "
     "No option with the name 'device.rerouting.probabilty' exists."),
]  # fmt: skip


@pytest.mark.parametrize(("table", "message"), BAD)
def test_bad_study_files_are_one_line_and_exit_2(merge, tmp_path, capsys, table, message):
    (merge / "bad.rou.xml").write_text('<routes><flow id="f" from="main" to="nowhere"/></routes>')
    # a route from main straight onto out, past the acceleration lane between them; the flow
    # departs late, so only SUMO's insertion at 50 s would find it; another route unused
    (merge / "gap.rou.xml").write_text(
        '<routes><route id="r" edges="main out"/><route id="unused" edges="ramp out"/>'
        '<flow id="f" route="r" begin="50" end="60" period="5"/></routes>'
    )
    (merge / "gap.add.xml").write_text(
        '<additional><vehicle id="v" depart="0"><route edges="ramp main"/></vehicle></additional>'
    )
    (merge / "empty.rou.xml").write_text("<routes/>\n")
    cfg = (merge / "m.sumocfg").read_text()
    (merge / "zero.sumocfg").write_text(cfg.replace('<end value="90"/>', '<end value="0"/>'))
    (merge / "odd_end.sumocfg").write_text(cfg.replace('<end value="90"/>', '<end value="9.05"/>'))
    path = merge / "bad_study.toml"
    control = "" if "[control]" in table else "[control]\nshare = 0.0\n"
    path.write_text(f'name = "bad"\n{control}[sumo]\n{table}\n')
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {path}: ")
    assert message in err
    assert not out.exists()


GOOD = [
    # SUMO is told to drop a vehicle with a broken route
    ('net_file = "m.net.xml"\nroute_files = ["gap.rou.xml"]\n'
     'options = ["--ignore-route-errors", "true"]'),
    # the broken flow begins at 50 s, after the run's end
    'net_file = "m.net.xml"\nroute_files = ["gap.rou.xml"]\nend_s = 40.0',
    # a distribution's broken member has probability 0: SUMO never draws it
    'net_file = "m.net.xml"\nroute_files = ["dist.rou.xml"]',
    # the config begins at 0.5 s: its end is a whole number of steps after that
    'config = "late.sumocfg"',
]  # fmt: skip


@pytest.mark.parametrize("table", GOOD)
def test_study_files_sumo_runs_are_not_refused(merge, tmp_path, table):
    """What SUMO runs to its end: a broken route SUMO is told to drop, or one no vehicle takes
    before the end, and an end counted from the config's begin (SUMO itself runs each)."""
    (merge / "gap.rou.xml").write_text(
        '<routes><route id="r" edges="main out"/><route id="fine" edges="main accel out"/>'
        '<flow id="g" route="fine" begin="0" end="30" period="10"/>'  # (sorted by departure)
        '<flow id="f" route="r" begin="50" end="60" period="5"/></routes>'
    )
    (merge / "dist.rou.xml").write_text(
        '<routes><routeDistribution id="d">'
        '<route id="ok" edges="main accel out" probability="1"/>'
        '<route id="broken" edges="ramp out" probability="0"/></routeDistribution>'
        '<flow id="f" route="d" begin="0" end="30" period="10"/></routes>'
    )
    cfg = (merge / "m.sumocfg").read_text()
    assert '<begin value="0"/><end value="90"/>' in cfg
    late = cfg.replace(
        '<begin value="0"/><end value="90"/>', '<begin value="0.5"/><end value="20.5"/>'
    )
    (merge / "late.sumocfg").write_text(late)
    path = merge / "good_study.toml"
    path.write_text(f'name = "good"\n[control]\nshare = 0.0\n[sumo]\n{table}\n')
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "good" / "summary.json").read_text())
    assert summary["vehicles"] > 0


def test_a_study_without_a_control_table_is_refused(merge, tmp_path, capsys):
    """Without [control] a study would run SUMO alone, unasked (share = 0 says so)."""
    path = _study(merge, "nocontrol", '[sumo]\nconfig = "m.sumocfg"\nend_s = 5.0\n')
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    assert capsys.readouterr().err == (
        f"error: {path}: control: the table is missing; a study needs [control] with controller "
        "and share (share = 0 runs SUMO alone)\n"
    )
    assert not out.exists()


def test_a_configs_study_adds_its_own_additional_files_after_the_configs(merge, tmp_path):
    """``additional_files`` beside ``config``: SUMO loads both the config's additional files and
    the study's (a vehicle type each), so route files may use the types of both."""
    (merge / "slow.add.xml").write_text('<additional><vType id="slow" maxSpeed="5"/></additional>')
    (merge / "slower.add.xml").write_text(
        '<additional><vType id="slower" maxSpeed="3"/></additional>'
    )
    (merge / "slow.rou.xml").write_text(
        '<routes><vehicle id="s" type="slow" depart="0"><route edges="main accel out"/>'
        '</vehicle><vehicle id="t" type="slower" depart="0"><route edges="ramp accel out"/>'
        '</vehicle><route id="unused" edges="ramp out"/></routes>'  # no vehicle drives it
    )
    cfg = (merge / "m.sumocfg").read_text().replace("m.rou.xml", "slow.rou.xml")
    cfg = cfg.replace("</input>", '<additional-files value="slow.add.xml"/></input>')
    (merge / "slow.sumocfg").write_text(cfg)
    path = _study(merge, "slow", """
        [sumo]
        config = "slow.sumocfg"
        additional_files = ["slower.add.xml"]
        end_s = 10.0
        [control]
    """)  # fmt: skip
    study = st.load(path)
    assert [p.name for p in study.additional_files] == ["slow.add.xml", "slower.add.xml"]
    speeds = {}

    def watch() -> None:
        import libsumo

        for vid in libsumo.vehicle.getIDList():
            speeds[vid] = libsumo.vehicle.getMaxSpeed(vid)

    traffic.run_study(study, tmp_path, on_step=watch)
    assert speeds == {"s": 5.0, "t": 3.0}
    resolved = json.loads((tmp_path / "slow" / "study.json").read_text())
    assert [Path(p).name for p in resolved["sumo"]["additional_files"]] == [
        "slow.add.xml", "slower.add.xml"
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("end", "end_s"), [("-1", None), ("0:01:30", 90.0), ("1:00:00", 3600.0), ("90", 90.0)]
)
def test_the_configs_end_reads_as_sumo_reads_it(merge, end, end_s):
    """SUMO's -1 (its default) is no end: the run goes on until every vehicle has arrived;
    SUMO's clock times are seconds."""
    cfg = (merge / "m.sumocfg").read_text().replace('<end value="90"/>', f'<end value="{end}"/>')
    (merge / "end.sumocfg").write_text(cfg)
    path = _study(merge, "end", '[sumo]\nconfig = "end.sumocfg"\n[control]\n')
    assert st.load(path).end_s == end_s


def test_the_configs_own_outputs_are_written_into_the_runs_folder(merge, tmp_path):
    """A config that writes fcd and summary outputs beside itself: each run writes them into
    its own folder (two runs of one config, as a batch's workers run them, would otherwise
    write over each other's), nothing lands where the config points, and a run writes over
    its earlier self."""
    cfg = (
        (merge / "m.sumocfg")
        .read_text()
        .replace(
            "</configuration>",
            '<output><fcd-output value="res/fcd.xml"/><summary value="res/sum.xml"/>'
            '<fcd-output.geo value="false"/></output></configuration>',
        )
    )
    (merge / "outs.sumocfg").write_text(cfg)
    path = _study(merge, "outs", '[sumo]\nconfig = "outs.sumocfg"\nend_s = 20.0\n[control]\n')
    study = st.load(path)
    assert dict(study.config_outputs) == {"fcd-output": "fcd.xml", "summary": "sum.xml"}
    for _ in range(2):
        traffic.run_study(study, tmp_path)
    run = tmp_path / "outs" / "sumo_outputs"
    assert sorted(p.name for p in run.iterdir()) == ["fcd.xml", "sum.xml"]
    # an output the study's options name (here by its other name) is written where they say;
    # one that is no file of its own stays as the config has it
    (merge / "outs2.sumocfg").write_text(cfg.replace("res/fcd.xml", "/dev/null"))
    mine = tmp_path / "mine.xml"
    path2 = _study(merge, "outs2", f"""
        [sumo]
        config = "outs2.sumocfg"
        end_s = 5.0
        options = ["--summary-output", "{mine}"]
        [control]
    """)  # fmt: skip
    assert st.load(path2).config_outputs == ()
    traffic.run_study(st.load(path2), tmp_path)
    assert mine.is_file() and not (tmp_path / "outs2" / "sumo_outputs").exists()
    fcd = ET.parse(run / "fcd.xml").getroot()
    times = [float(t.get("time")) for t in fcd.iter("timestep")]
    assert times[-1] == pytest.approx(20.0 - 0.1) or times[-1] == pytest.approx(20.0)
    assert not (merge / "res").exists()


def test_without_a_filter_bicycles_are_left_to_sumo_and_named_they_are_driven(merge, tmp_path):
    """A car controller drives road motor vehicles: bicycles in the same flows are SUMO's own
    unless ``vtypes`` names them (docs/studies.md section 5)."""
    (merge / "bike.rou.xml").write_text(
        '<routes><vType id="bike" vClass="bicycle"/><flow id="b" type="bike" begin="0" '
        'end="20" vehsPerHour="600" from="main" to="out" departLane="best"/></routes>'
    )
    files = '[sumo]\nnet_file = "m.net.xml"\nroute_files = ["m.rou.xml", "bike.rou.xml"]\n'
    files += "end_s = 25.0\n[control]\nshare = 1.0\n"
    plain = st.load(_study(merge, "bikes", files))
    assert plain.vtypes == {"car", "truck"}
    _, outcome = traffic.run_study(plain, tmp_path)
    assert outcome.controlled and not any(v.startswith("b.") for v in outcome.controlled)
    named = st.load(_study(merge, "bikes_named", files + 'vtypes = ["bicycle"]\n'))
    _, outcome = traffic.run_study(named, tmp_path)
    assert outcome.controlled and all(v.startswith("b.") for v in outcome.controlled)


def test_share1_lets_every_vehicle_through_a_lane_drop(lane_drop, tmp_path):
    # The dropped lane's vehicles stop at its end until SUMO finds them a gap; a controller's
    # own state of a vehicle held there (its plant's speed) must not outlive the hold.
    body = """
        [sumo]
        net_file = "d.net.xml"
        route_files = ["d.rou.xml"]
        end_s = 130.0
        step_s = 0.1
        [control]
        controller = "cavoid"
        share = {share}
    """
    runs = {}
    for share in (0.0, 1.0):
        path = _study(lane_drop, f"drop{share:g}", body.format(share=share))
        runs[share] = traffic.run_study(st.load(path), tmp_path)[0]
    # 2 x 1200 veh/h for 60 s: 40 vehicles, one every 1.5 s, more than the one lane after the
    # drop carries, so the right lane queues at its end. The last departs at 60 s and needs
    # 33 s for 1 km at 30 m/s: by 130 s SUMO alone has them all through, and a share-1 run
    # may lag it by two vehicles (3 s of the demand), not a queue's worth.
    alone, cavoid = runs[0.0], runs[1.0]
    assert alone["arrived"] == alone["vehicles"] == 40
    assert cavoid["controlled"] == cavoid["vehicles"] == 40
    assert cavoid["arrived"] >= alone["arrived"] - 2
    assert cavoid["collisions"] == 0 and cavoid["teleports"] == 0


def test_a_sumo_model_study_logs_its_vehicles_with_sumos_leader_as_target(merge, tmp_path):
    """Under SUMO's ACC the chosen vehicles' rows carry SUMO's lane leader as target, within the
    measures' leader range, and the TTC computed from it (docs/outputs.md section 1)."""
    path = _study(merge, "acc50", """
        [sumo]
        config = "m.sumocfg"
        [control]
        controller = "sumo:ACC"
        share = 0.5
        [measures]
        leader_range_m = 60.0
    """)  # fmt: skip
    _, outcome = traffic.run_study(st.load(path), tmp_path)
    ts = pd.read_parquet(tmp_path / "acc50" / "timeseries.parquet")
    assert set(ts["vehicle"]) == set(outcome.controlled) and len(outcome.controlled) > 5
    led = ts[ts["leader"].notna()]
    assert len(led) > 100
    assert (led["target"] == led["leader"]).all()
    assert (led["leader_gap_m"] <= 60.0).all() and (led["gap_m"] == led["leader_gap_m"]).all()
    assert ts.loc[ts["leader"].isna(), "leader_gap_m"].isna().all()
    closing = led[led["range_rate_mps"] < -0.1]
    want = closing["gap_m"].clip(lower=0.0) / -closing["range_rate_mps"]
    assert np.allclose(closing["ttc_s"], want, rtol=1e-9)


@pytest.fixture(scope="module")
def grid(tmp_path_factory) -> Path:
    """A 3 x 3 signalised grid (netgenerate) with random trips (SUMO's randomTrips.py)."""
    root = tmp_path_factory.mktemp("grid")
    subprocess.run(
        [sumo_binary("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "150",
         "-L", "2", "--default-junction-type", "traffic_light", "--no-turnarounds", "true",
         "-o", "g.net.xml"],
        cwd=root, env=sumo_env(), check=True, capture_output=True,
    )  # fmt: skip
    tool = Path(sumo_home()) / "tools" / "randomTrips.py"
    subprocess.run(
        [sys.executable, str(tool), "-n", "g.net.xml", "-o", "g.rou.xml", "-e", "150",
         "-p", "1.2", "--seed", "7", "--fringe-factor", "5", "--validate"],
        cwd=root, env=sumo_env(), check=True, capture_output=True,
    )  # fmt: skip
    return root


def test_controlled_vehicles_cross_signalised_junctions_as_sumos_drivers_do(grid, tmp_path):
    """SUMO's junction model holds every controlled vehicle (docs/studies.md section 5): on a
    signalised grid with turning traffic, half the vehicles controlled, none has a junction
    collision (crossing paths) and none is teleported, as with SUMO alone, and the trips end
    as SUMO's do: no queue is held at a junction."""
    body = """
        [sumo]
        net_file = "g.net.xml"
        route_files = ["g.rou.xml"]
        end_s = 260.0
        step_s = 0.1
        [control]
        controller = "cavoid"
        share = {share}
        [sensors]
        radar_fov_deg = 90.0  # the paper's 20 cannot see round a corner node's 90-degree turn
    """
    runs = {}
    for share in (0.0, 0.5):
        path = _study(grid, f"grid{share:g}", body.format(share=share))
        runs[share] = traffic.run_study(st.load(path), tmp_path)[0]
    alone, cavoid = runs[0.0], runs[0.5]
    assert alone["collisions"] == 0 and alone["vehicles"] >= 100
    assert cavoid["vehicles"] == alone["vehicles"] and cavoid["controlled"] >= 40
    crossing = [c for c in cavoid["collision_list"] if c["kind"] == "junction"]
    assert crossing == []
    assert cavoid["teleports"] == 0
    # 150 s of demand and 110 s more: SUMO alone has nearly all through, and longer gaps may
    # leave a few more on the road at the end; a queue held at a junction leaves dozens
    assert cavoid["arrived"] >= 0.9 * alone["arrived"]


def test_sumos_emergency_braking_and_the_hardest_braking_are_reported_by_class(merge, tmp_path):
    """A never-braking controller's vehicles are stopped by SUMO's junction model or run
    into others; SUMO logs its emergency braking. The summary counts SUMO's own warnings by
    the class of the vehicle named (read here from the log independently), and the largest
    deceleration of each class is at least the hard-braking threshold wherever a hard brake
    was counted."""
    study, summary, outcome = _never_brake(merge, tmp_path, "nobrake_em", 0.5, 0)
    log = (tmp_path / "nobrake_em" / "sumo.log").read_text()
    named = re.findall(r"Vehicle '([^']+)' performs emergency braking", log)
    controlled = set(outcome.controlled)
    by_class = summary["by_class"]
    assert named  # SUMO did brake in an emergency here
    assert summary["emergency_brakes"] == len(named)
    assert by_class["controlled"]["emergency_brakes"] == sum(v in controlled for v in named)
    assert by_class["other"]["emergency_brakes"] == sum(v not in controlled for v in named)
    for name in ("controlled", "other"):
        if by_class[name]["hard_brakes"]:
            assert by_class[name]["max_decel_mps2"] > study.measures.hard_brake_mps2


def test_with_sumos_warnings_silenced_the_emergency_count_is_unknown(merge, tmp_path):
    path = _study(merge, "quiet", """
        [sumo]
        config = "m.sumocfg"
        end_s = 20.0
        options = ["--no-warnings", "true"]
        [control]
        controller = "never_brake"
        share = 0.5
    """)  # fmt: skip
    summary, _ = traffic.run_study(st.load(path), tmp_path)
    assert summary["emergency_brakes"] is None
    assert summary["by_class"]["controlled"]["emergency_brakes"] is None
