"""A study's measures against values derived by hand (docs/studies.md section 5): rear-end DRAC
behind a leader braking at a known rate, the time-headway distribution of a flow at a known
period, SUMO's SSM device as an option, and SUMO's own load errors as bad input."""

from __future__ import annotations

import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from sumo_cavoid.scenario import ScenarioError
from sumo_cavoid.scenario import study as st
from sumo_cavoid.study import traffic

pytestmark = pytest.mark.sumo

sys.path.insert(0, str(Path(__file__).parent))
from test_study_sumo import MERGE, _build, _study  # noqa: E402  (the same merge network)

ROAD = {
    "r.nod.xml": '<nodes><node id="A" x="0" y="0"/><node id="B" x="3000" y="0"/></nodes>',
    "r.edg.xml": '<edges><edge id="AB" from="A" to="B" numLanes="1" speed="30"/></edges>',
}
DT = 0.1
GAP0_M = 40.0  # leader's rear to follower's front at the start
V0 = 20.0
BRAKE_MPS2 = 2.0  # the leader brakes from 20 to 12 m/s in 4 s from t = 10 s, then speeds up again


def _leader_speed(t: float) -> float:
    tau = t - 10.0
    if tau <= 0.0 or tau >= 8.0:
        return V0
    return V0 - BRAKE_MPS2 * (tau if tau <= 4.0 else 8.0 - tau)


@pytest.fixture(scope="module")
def road(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("road"), ROAD, "r")


def test_drac_behind_a_leader_braking_at_a_known_rate(road, tmp_path):
    (road / "brake.rou.xml").write_text(textwrap.dedent(f"""
        <routes>
          <vType id="car" length="5" minGap="2.5" maxSpeed="40" sigma="0" speedFactor="1"/>
          <vehicle id="lead" type="car" depart="0" departPos="{100 + GAP0_M + 5}"
                   departSpeed="{V0}"><route edges="AB"/></vehicle>
          <vehicle id="follow" type="car" depart="0" departPos="100" departSpeed="{V0}">
            <route edges="AB"/></vehicle>
        </routes>"""))  # fmt: skip
    path = _study(road, "brake", """
        [sumo]
        net_file = "r.net.xml"
        route_files = ["brake.rou.xml"]
        end_s = 25.0
        step_s = 0.1
        [control]
        share = 0.0
        [measures]
        drac_threshold_mps2 = 0.8
    """)  # fmt: skip
    import libsumo

    v = libsumo.vehicle

    def script() -> None:  # both driven by the test: the leader's profile, the follower at 20
        t_next = libsumo.simulation.getTime() + DT
        for vid in v.getIDList():
            v.setSpeedMode(vid, 0)
            v.setSpeed(vid, _leader_speed(t_next) if vid == "lead" else V0)

    summary, _ = traffic.run_study(st.load(path), tmp_path, on_step=script)
    # by hand: SUMO's Euler update moves each vehicle by its new speed times the step
    t = 10.0 + DT * np.arange(1, 81)
    closing = V0 - np.array([_leader_speed(x) for x in t])
    gap = GAP0_M - DT * np.cumsum(closing)
    drac = closing**2 / (2.0 * gap)
    other = summary["by_class"]["other"]
    assert drac.max() == pytest.approx(8.0**2 / (2.0 * (GAP0_M - 16.4)))  # at the slowest
    assert other["max_drac_mps2"] == pytest.approx(drac.max(), rel=1e-3)
    exposure = np.count_nonzero(drac > 0.8) * DT
    assert 1.5 < exposure < 3.5  # the threshold cuts the peak well away from its top and ends
    assert other["drac_exposure_s"] == pytest.approx(exposure, abs=2 * DT)
    assert summary["drac_threshold_mps2"] == 0.8
    with np.errstate(divide="ignore"):
        ttc = np.where(closing > 0, gap / closing, np.inf)
    assert other["min_ttc_s"] == pytest.approx(ttc.min(), rel=1e-3)


@pytest.mark.parametrize(("share", "cls"), [(0.0, "other"), (1.0, "controlled")])
def test_headway_distribution_of_a_flow_at_a_known_period(road, tmp_path, share, cls):
    # every car at 20 m/s, one every 3 s: gap 20 * 3 - 5 m, headway 55 / 20 = 2.75 s (held by
    # SUMO's drivers, or by a controller that holds its speed)
    (road / "flow.rou.xml").write_text(textwrap.dedent("""
        <routes>
          <vType id="car" length="5" maxSpeed="20" sigma="0" speedFactor="1"/>
          <flow id="f" type="car" begin="0" end="60" period="3" departSpeed="20"
                departPos="0"><route edges="AB"/></flow>
        </routes>"""))  # fmt: skip
    path = _study(road, "flow", f"""
        [sumo]
        net_file = "r.net.xml"
        route_files = ["flow.rou.xml"]
        end_s = 90.0
        step_s = 0.1
        [control]
        controller = "never_brake"
        share = {share}
    """)  # fmt: skip
    summary, _ = traffic.run_study(st.load(path), tmp_path)
    hist = summary["headway_histogram"]
    counts = np.array(hist[cls])
    empty = "controlled" if cls == "other" else "other"
    assert hist["bin_s"] == 0.1 and len(counts) == 101 and sum(hist[empty]) == 0
    assert counts.sum() > 1000 and counts[27] == counts.sum()  # all in [2.7, 2.8) s
    by = summary["by_class"]
    for p in (10, 50, 90):
        assert by[cls][f"headway_p{p}_s"] == pytest.approx(2.75, abs=0.05)
    assert by[empty]["headway_p50_s"] is None


@pytest.fixture(scope="module")
def merge(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("merge"), MERGE, "m")


# a zipper merge: the ramp's and the main road's lanes meet in one lane inside the junction
ZIPPER = {
    "z.nod.xml": """
        <nodes><node id="A" x="0" y="0"/><node id="R" x="0" y="-100"/>
          <node id="M" x="300" y="0" type="priority"/><node id="B" x="800" y="0"/></nodes>""",
    "z.edg.xml": """
        <edges><edge id="main" from="A" to="M" numLanes="1" speed="20" priority="2"/>
          <edge id="ramp" from="R" to="M" numLanes="1" speed="20" priority="1"/>
          <edge id="out" from="M" to="B" numLanes="1" speed="20"/></edges>""",
    "z.rou.xml": """
        <routes><vType id="car" length="4.5"/>
          <flow id="m" type="car" begin="0" end="60" vehsPerHour="900" from="main" to="out"
                departSpeed="max"/>
          <flow id="r" type="car" begin="0" end="60" vehsPerHour="600" from="ramp" to="out"
                departSpeed="max"/></routes>""",
}


def _types(conflict: ET.Element) -> set[int]:
    return {int(e.get("type")) for e in conflict if e.get("type") not in (None, "NA")}


def test_ssm_device_on_every_vehicle_logs_the_merge_conflicts(tmp_path_factory, tmp_path):
    root = _build(tmp_path_factory.mktemp("zipper"), ZIPPER, "z")
    path = _study(root, "ssm", """
        [sumo]
        net_file = "z.net.xml"
        route_files = ["z.rou.xml"]
        end_s = 80.0
        step_s = 0.1
        [control]
        share = 0.3
        [measures]
        ssm = "all"
    """)  # fmt: skip
    summary, outcome = traffic.run_study(st.load(path), tmp_path)
    conflicts = list(ET.parse(tmp_path / "ssm" / "ssm.xml").getroot().iter("conflict"))
    by = summary["by_class"]
    assert by["controlled"]["ssm_conflicts"] + by["other"]["ssm_conflicts"] == len(conflicts) > 0
    controlled = set(outcome.controlled)
    assert by["controlled"]["ssm_conflicts"] == sum(c.get("ego") in controlled for c in conflicts)
    merging = sum(bool(_types(c) & {5, 6, 7, 8}) for c in conflicts)
    assert by["controlled"]["ssm_merging_conflicts"] + by["other"]["ssm_merging_conflicts"] == (
        merging
    )
    assert merging > 0  # the ramp's vehicles merge in front of the main road's


def test_the_default_study_has_no_ssm_device(merge, tmp_path):
    path = _study(merge, "nossm", """
        [sumo]
        config = "m.sumocfg"
        end_s = 5.0
        [control]
        share = 0.5
    """)  # fmt: skip
    import libsumo

    seen = {}

    def options() -> None:
        for key in ("device.ssm.probability", "device.ssm.file"):
            seen[key] = libsumo.simulation.getOption(key)

    summary, _ = traffic.run_study(st.load(path), tmp_path, on_step=options)
    assert float(seen["device.ssm.probability"]) <= 0 and seen["device.ssm.file"] == ""
    assert not (tmp_path / "nossm" / "ssm.xml").exists()
    assert summary["by_class"]["other"]["ssm_conflicts"] is None


@pytest.mark.parametrize("ssm", ['"some"', "1.5", "true"])
def test_a_bad_ssm_value_is_one_line(merge, tmp_path, ssm):
    table = f'[sumo]\nconfig = "m.sumocfg"\n[control]\n[measures]\nssm = {ssm}\n'
    path = _study(merge, "badssm", table)
    with pytest.raises(ScenarioError, match=r"measures\.ssm: must"):
        st.load(path)


SUMO_REFUSES = [
    # a vType attribute SUMO cannot parse
    ("route", '<routes><vType id="car" accel="fast"/><vehicle id="v" type="car" depart="0">'
              '<route edges="main accel out"/></vehicle></routes>',
     "Invalid Car-Following-Model Attribute accel"),
    # a configuration with an option SUMO does not know
    ("config", "", "No option with the name 'foo' exists"),
]  # fmt: skip


@pytest.mark.parametrize(("kind", "routes", "message"), SUMO_REFUSES)
def test_what_only_sumo_finds_is_the_files_error_with_sumos_message(merge, tmp_path, capfd, kind,
                                                                   routes, message):  # fmt: skip
    if kind == "route":
        (merge / "refused.rou.xml").write_text(routes)
        table = 'net_file = "m.net.xml"\nroute_files = ["refused.rou.xml"]'
        field = "sumo"
    else:
        (merge / "refused.sumocfg").write_text(
            '<configuration><input><net-file value="m.net.xml"/><route-files value="m.rou.xml"/>'
            '</input><time><foo value="1"/></time></configuration>'
        )
        table = 'config = "refused.sumocfg"'
        field = "sumo.config"
    path = merge / "refused.toml"
    path.write_text(f'name = "refused"\n[control]\n[sumo]\n{table}\n')
    study = st.load(path)  # what the tool checks itself passes
    with pytest.raises(ScenarioError) as caught:
        traffic.run_study(study, tmp_path)
    e = caught.value
    assert (e.file, e.field) == (str(path), field)
    assert message in e.message and "\n" not in str(e)
    captured = capfd.readouterr()
    assert captured.out == "" and "Error" not in captured.err  # SUMO's own lines are the error's
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_the_command_line_gives_sumos_refusal_as_one_line_and_exit_2(merge, tmp_path, capfd):
    from sumo_cavoid import cli

    (merge / "refused2.sumocfg").write_text(
        '<configuration><input><net-file value="m.net.xml"/><route-files value="m.rou.xml"/>'
        '</input><time><foo value="1"/></time></configuration>'
    )
    path = merge / "refused2.toml"
    path.write_text('name = "refused2"\n[control]\n[sumo]\nconfig = "refused2.sumocfg"\n')
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 2
    captured = capfd.readouterr()
    assert captured.out == ""
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}: sumo.config: ")
    assert "No option with the name 'foo' exists" in lines[0]
    assert not out.exists()  # nothing written, not even the folder
