"""Scenario files: valid ones load into frozen dataclasses, bad ones give one clear line and exit 2."""

from __future__ import annotations

import dataclasses
import shutil
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sumo_cavoid import cli, scenario
from sumo_cavoid.common.units import KMH_PER_MPS
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.scenario.model import Vehicle
from tests.conftest import BASE, DEFAULTS, straight_scenario

VALID = BASE.format(**DEFAULTS)
NETWORKS = Path(__file__).resolve().parents[1] / "networks"


def test_valid_file_loads_with_defaults(tmp_path):
    sc = scenario.load(straight_scenario(tmp_path, "s"))
    assert sc.name == "s"
    assert sc.steps == 400
    assert sc.ego.set_speed_mps == pytest.approx(20.0)  # defaults to the initial speed
    assert sc.vehicles[0].speed_mps_at(3.0) == pytest.approx(10.0)
    assert sc.planner == PlannerParams()  # no [controller] table: the planner's defaults
    assert sc.ego.compensation == "map"  # the lane map's path unless a file names another
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.ego.lane = 1  # type: ignore[misc]


def test_output_defaults_and_the_auto_format(tmp_path):
    sc = scenario.load(straight_scenario(tmp_path, "s"))
    assert sc.output == scenario.Output()  # every vehicle at every step
    assert (sc.log_every, sc.timeseries_format) == (1, "csv")  # 2 x 401 rows
    text = VALID.replace("duration_s = 40.0", "duration_s = 20000.0")
    big = scenario.from_mapping(tomllib.loads(text), tmp_path / "big.toml")
    assert big.timeseries_format == "parquet"  # 2 vehicles x 200 001 steps > 250 000 rows
    # logged every 2 s: 2 x 10 001 rows; only the ego: 200 001 rows
    for output, fmt, every in (
        ({"period_s": 2.0}, "csv", 20),
        ({"vehicles": ["ego"]}, "csv", 1),
        ({"vehicles": "controlled"}, "csv", 1),
        ({"vehicles": "none"}, "csv", 1),
        ({"format": "parquet"}, "parquet", 1),
        ({"format": "csv"}, "csv", 1),
    ):
        data = tomllib.loads(text) | {"output": output}
        sc = scenario.from_mapping(data, tmp_path / "big.toml")
        assert (sc.timeseries_format, sc.log_every) == (fmt, every), output


def test_front_positions_by_gap_ahead_and_behind():
    ego = scenario.Ego(start_m=100.0)  # front bumper at 100 m, rear at 95.5 m
    ahead = scenario.Vehicle(id="a", gap_m=10.0)  # its rear 10 m ahead of the ego's front
    behind = scenario.Vehicle(id="b", gap_m=-10.0)  # its front 10 m behind the ego's rear
    assert scenario.front_position_m(ego, ahead) == pytest.approx(100.0 + 10.0 + 4.5)
    assert scenario.front_position_m(ego, behind) == pytest.approx(100.0 - 4.5 - 10.0)


def test_speed_profile_is_linear_between_breakpoints(tmp_path):
    text = VALID + "speed_profile = [[0, 36], [10, 36], [14, 20]]\n"
    path = tmp_path / "p.toml"
    path.write_text(text)
    lead = scenario.load(path).vehicles[0]
    assert lead.speed_mps_at(12.0) * 3.6 == pytest.approx(28.0)  # halfway from 36 to 20
    assert lead.speed_mps_at(30.0) * 3.6 == pytest.approx(20.0)  # held after the last point


def _replace(old: str, new: str) -> str:
    assert old in VALID
    return VALID.replace(old, new, 1)


# (case, file text, the "FIELD: message" part of the one-line error)
BAD = [
    ("syntax", VALID + "[road\n", "toml: not valid TOML"),
    (
        "unknown_top",
        "durashun_s = 3\n" + VALID,
        "durashun_s: unknown key; did you mean 'duration_s'?",
    ),
    ("unknown_table", VALID + "[vehicles]\n", "vehicles: unknown key; did you mean 'vehicle'?"),
    (
        "unknown_ego_key",
        _replace("lane = 0\ncontroller", "lame = 0\ncontroller"),
        "ego.lame: unknown key; did you mean 'lane'?",
    ),
    (
        "negative_step",
        _replace("step_s = 0.1", "step_s = -0.1"),
        "step_s: must be between 0.001 and 1",
    ),
    (
        "fractional_steps",
        _replace("duration_s = 40.0", "duration_s = 40.05"),
        "duration_s: must be a whole number of steps",
    ),
    ("mu_string", _replace("mu = 0.9", 'mu = "high"'), "mu: must be a number, got 'high'"),
    ("mu_range", _replace("mu = 0.9", "mu = 3.0"), "mu: must be between 0.05 and 1.2"),
    (
        "road_kind",
        _replace('kind = "straight"', 'kind = "spiral"'),
        "road.kind: must be one of 'straight', 'curved', 'net'",
    ),
    ("lanes_zero", _replace("lanes = 2", "lanes = 0"), "road.lanes: must be > 0"),
    (
        "road_too_long",
        _replace("length_m = 3000.0", "length_m = 1e12"),
        "road.length_m: must be at most 1000000 m, got 1000000000000.0",
    ),
    (
        "curve_too_long",
        _replace('kind = "straight"', 'kind = "curved"\nlead_in_m = 2e6'),
        "road.lead_in_m: makes the road 2002071 m long (lead_in_m + arc + run_out_m); it must be",
    ),
    ("lanes_float", _replace("lanes = 2", "lanes = 2.5"), "road.lanes: must be an integer"),
    (
        "ego_lane",
        _replace("lane = 0\ncontroller", "lane = 5\ncontroller"),
        "ego.lane: must be below the road's 2 lanes",
    ),
    (
        "controller",
        _replace('controller = "cavoid"', 'controller = "cavoit"'),
        "ego.controller: unknown controller 'cavoit'",
    ),
    (
        "actuation",
        _replace('actuation = "ideal"', 'actuation = "magic"'),
        "ego.actuation: must be one of 'plant', 'lag', 'ideal'",
    ),
    (
        "compensation",
        _replace('actuation = "ideal"', 'actuation = "ideal"\ncompensation = "yaw"'),
        "ego.compensation: must be one of 'map', 'exact', 'paper', 'none', got 'yaw'",
    ),
    (
        "gap_beyond_road",
        _replace("gap_m = 65.0", "gap_m = 5000.0"),
        "vehicle[0].gap_m: places the vehicle beyond the end",
    ),
    ("missing_id", _replace('id = "lead"\n', ""), "vehicle[0].id: is required"),
    (
        "duplicate_id",
        VALID + '\n[[vehicle]]\nid = "lead"\ngap_m = 30.0\n',
        "vehicle[1].id: duplicate id 'lead'",
    ),
    (
        "profile_order",
        VALID + "speed_profile = [[0, 36], [10, 36], [5, 20]]\n",
        "vehicle[0].speed_profile[2]: times must increase strictly",
    ),
    (
        "profile_shape",
        VALID + "speed_profile = [[0, 36, 1]]\n",
        "vehicle[0].speed_profile[0]: must be a pair",
    ),
    (
        "lane_change_lane",
        VALID + "lane_changes = [[6.0, 4]]\n",
        "vehicle[0].lane_changes[0]: lane 4 does not exist",
    ),
    (
        "controller_key",
        VALID + "[controller]\nt_h = 1.6\n",
        "controller.t_h: unknown key; did you mean 't_h_s'?",
    ),
    ("controller_range", VALID + "[controller]\nt_h_s = -1.0\n", "controller.t_h_s: must be"),
    (
        "sensors_key",
        VALID + "[sensors]\nradar_rang_m = 100.0\n",
        "sensors.radar_rang_m: unknown key; did you mean 'radar_range_m'?",
    ),
    ("dropout_range", VALID + "[sensors]\ndropout = 1.5\n", "sensors.dropout: must be"),
    (
        "traffic_model",
        VALID.replace(
            "[[vehicle]]",
            '[traffic]\nflow_veh_h = 900.0\nother_controller = "sumo:IDN"\n\n[[vehicle]]',
        ),
        "traffic.other_controller: must be one of 'sumo:ACC'",
    ),
    (
        "driven_with_profile",
        VALID + 'controller = "cavoid"\nspeed_profile = [[0, 36]]\n',
        "vehicle[0].speed_profile: is for vehicles without a controller",
    ),
    (
        "profile_empty",
        VALID + "speed_profile = []\n",
        "vehicle[0].speed_profile: is an empty list; leave it out to drive at speed_kmh throughout",
    ),
    (
        "lane_changes_empty",
        VALID + "lane_changes = []\n",
        "vehicle[0].lane_changes: is an empty list; leave it out for no lane change",
    ),
    (
        "vehicle_controller",
        VALID + 'controller = "sumo:ACK"\n',
        "vehicle[0].controller: unknown controller 'sumo:ACK'",
    ),
    (
        "net_missing",
        _replace('kind = "straight"', 'kind = "net"\nnet_file = "nope.net.xml"\nroute = ["a"]'),
        "road.net_file: no such file: nope.net.xml",
    ),
    ("name_space", 'name = "my run"\n' + VALID, "name: must be 1-200 letters"),
    ("name_null", 'name = "a\\u0000b"\n' + VALID, "name: must be 1-200 letters"),
    ("name_long", f'name = "{"x" * 201}"\n' + VALID, "name: must be 1-200 letters"),
    ("name_reserved", 'name = "summary.csv"\n' + VALID, "name: 'summary.csv' is the name of"),
    ("seed_negative", "seed = -1\n" + VALID, "seed: must be between 0 and 2147483647"),
    ("seed_huge", "seed = 99999999999999\n" + VALID, "seed: must be between 0 and 2147483647"),
    ("vehicle_id_chars", _replace('id = "lead"', 'id = "le ad"'), "vehicle[0].id: must be 1-100"),
    (
        "overlap",
        VALID + '\n[[vehicle]]\nid = "b"\nlane = 0\ngap_m = 66.0\n',
        "vehicle[1].gap_m: places the vehicle on top of 'lead'",
    ),
    (
        "overlap_behind",
        VALID
        + "".join(f'\n[[vehicle]]\nid = "{i}"\ngap_m = {g}\n' for i, g in (("b", -2), ("c", -4))),
        "vehicle[2].gap_m: places the vehicle on top of 'b'",
    ),
    ("depart_negative", VALID + "depart_s = -1.0\n", "vehicle[0].depart_s: must be >= 0"),
    ("depart_after_end", VALID + "depart_s = 40.0\n", "vehicle[0].depart_s: must be before"),
    (
        "depart_fixed_set",
        VALID + 'depart_s = 5.0\ncontroller = "tests.plugins:Sine"\n',
        "vehicle[0].depart_s: controller 'tests.plugins:Sine' drives a fixed set of vehicles",
    ),
    (
        "inflow_without_flow",
        VALID + "\n[traffic]\ninflow = true\n",
        "traffic.inflow: needs flow_veh_h > 0",
    ),
    (
        "plugin_not_callable",
        _replace('controller = "cavoid"', 'controller = "os:path"'),
        "ego.controller: controller 'os:path' is a module, not a controller class or factory",
    ),
    ("output_not_table", "output = 1\n" + VALID, "output: must be a table"),
    (
        "output_unknown_key",
        VALID + "[output]\nperiod = 1\n",
        "output.period: unknown key; did you mean 'period_s'?",
    ),
    (
        "output_format",
        VALID + '[output]\nformat = "hdf5"\n',
        "output.format: must be one of 'auto', 'csv', 'parquet', got 'hdf5'",
    ),
    (
        "output_period_zero",
        VALID + "[output]\nperiod_s = 0\n",
        "output.period_s: must be a whole number of steps of 0.1 s, at most duration_s (40 s), got 0.0",
    ),
    (
        "output_period_fraction",
        VALID + "[output]\nperiod_s = 0.25\n",
        "output.period_s: must be a whole number of steps of 0.1 s",
    ),
    (
        "output_period_too_long",
        VALID + "[output]\nperiod_s = 50\n",
        "output.period_s: must be a whole number of steps of 0.1 s, at most duration_s (40 s), got 50.0",
    ),
    (
        "output_period_text",
        VALID + '[output]\nperiod_s = "1"\n',
        "output.period_s: must be a number, got '1'",
    ),
    (
        "output_vehicles_word",
        VALID + '[output]\nvehicles = "some"\n',
        "output.vehicles: must be 'all', 'controlled', 'none' or a list of ids, got some",
    ),
    (
        "output_vehicles_empty",
        VALID + "[output]\nvehicles = []\n",
        'output.vehicles: is an empty list; write "none" to log nothing',
    ),
    (
        "output_vehicles_number",
        VALID + "[output]\nvehicles = 3\n",
        "output.vehicles: must be a list, got 3",
    ),
    (
        "output_vehicles_unknown",
        VALID + '[output]\nvehicles = ["ego", "nobody"]\n',
        "output.vehicles[1]: no vehicle 'nobody' in the scenario",
    ),
    (
        "output_vehicles_twice",
        VALID + '[output]\nvehicles = ["lead", "lead"]\n',
        "output.vehicles[1]: duplicate id 'lead'",
    ),
    (
        "output_vehicles_not_str",
        VALID + '[output]\nvehicles = ["ego", 2]\n',
        "output.vehicles[1]: must be a string, got 2",
    ),
]


@pytest.mark.parametrize(("case", "text", "expected"), BAD, ids=[b[0] for b in BAD])
def test_bad_file_gives_one_line_exit_2_and_no_output(tmp_path, capsys, case, text, expected):
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    out = tmp_path / "out"
    status = cli.main(["run", str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert status == 2
    assert err.count("\n") == 1, err
    assert err.startswith(f"error: {path}: {expected}"), err
    assert not out.exists()


def test_one_bad_file_stops_the_whole_run_before_sumo(tmp_path, capsys):
    good = straight_scenario(tmp_path, "good")
    bad = tmp_path / "bad.toml"
    bad.write_text(_replace("mu = 0.9", "mu = -1.0"))
    out = tmp_path / "out"
    assert cli.main(["run", str(good), str(bad), "--out", str(out)]) == 2
    assert not out.exists()


def test_traffic_keeps_clear_of_a_long_vehicle(tmp_path):
    """The fill keeps 10 m clear of every listed body, however long (here an 18 m truck)."""
    text = VALID.replace("gap_m = 65.0", "gap_m = 221.0") + "length_m = 18.0\n"
    path = tmp_path / "truck.toml"
    path.write_text(text + "\n[traffic]\nflow_veh_h = 1200.0\n")
    sc = scenario.load(path)
    truck_front = scenario.front_position_m(sc.ego, sc.vehicles[0])
    for v in sc.vehicles[1:]:
        if v.lane == 0:
            front = scenario.front_position_m(sc.ego, v)
            assert front + 10.0 <= truck_front - 18.0 or front - 4.5 >= truck_front + 10.0, v


def test_not_utf8(tmp_path, capsys):
    path = tmp_path / "latin1.toml"
    path.write_bytes(('name = "caf\u00e9"\n' + VALID).encode("latin-1"))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == f"error: {path}: file: not UTF-8 text (byte 11)\n"
    assert not (tmp_path / "out").exists()


NET_BASE = """\
duration_s = 5.0
[road]
kind = "net"
net_file = "{net}"
route = {route}
[ego]
lane = {lane}
[[vehicle]]
id = "lead"
gap_m = {gap}
"""


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({"route": '["nosuchedge"]'}, "road.route[0]: no edge 'nosuchedge' in my.net.xml"),
        ({"route": '["road", "road"]'}, "road.route[1]: edge 'road' does not follow 'road'"),
        ({"net": "bad.toml"}, "road.net_file: not a SUMO network"),
        ({"lane": 2}, "ego.lane: must be below the road's 2 lanes, got 2"),
        ({"gap": 99999.0}, "vehicle[0].gap_m: places the vehicle beyond the end of the 3000 m"),
    ],
)
def test_net_roads_are_checked_against_the_network(tmp_path, capsys, fields, expected):
    """A ``kind = "net"`` route is read with sumolib: edges, their order, lanes and length."""
    shutil.copy(NETWORKS / "straight.net.xml", tmp_path / "my.net.xml")
    values = {"net": "my.net.xml", "route": '["road"]', "lane": 0, "gap": 40.0, **fields}
    path = tmp_path / "bad.toml"
    path.write_text(NET_BASE.format(**values))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: {expected}") and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


def test_missing_file(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert cli.main(["run", str(missing), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == f"error: {missing}: file: not found\n"


def test_traffic_fills_every_lane_at_the_flow_spacing(tmp_path):
    text = VALID.replace(
        "[[vehicle]]", "[traffic]\nflow_veh_h = 1200.0\ncavoid_share = 0.25\n\n[[vehicle]]"
    )
    path = tmp_path / "t.toml"
    path.write_text(text)
    sc = scenario.load(path)
    traffic = [v for v in sc.vehicles if v.id.startswith("traffic")]
    # 20 m/s * 3600 s/h / 1200 veh/h = 60 m apart, up to 3000 - 1.1 * 20 * 40 - 50 = 2070 m
    fronts = sorted(scenario.front_position_m(sc.ego, v) for v in traffic if v.lane == 1)
    assert np.allclose(np.diff(fronts), 60.0)
    assert 2070.0 - 60.0 < fronts[-1] < 2070.0
    assert {v.lane for v in traffic} == {0, 1}
    cavoid = sum(v.controller == "cavoid" for v in traffic)
    assert cavoid == round(0.25 * len(traffic))
    assert {v.controller for v in traffic} == {"cavoid", "sumo:Krauss"}
    # nobody within 10 m of the ego's or the leader's lane slot, nor alongside the ego
    lead_front = scenario.front_position_m(sc.ego, sc.vehicles[0])
    for v in traffic:
        front = scenario.front_position_m(sc.ego, v)
        assert not (
            sc.ego.start_m - sc.ego.length_m - 10 < front < sc.ego.start_m + v.length_m + 10
        )
        if v.lane == 0:
            assert abs(front - lead_front) >= v.length_m + 10


@pytest.mark.parametrize("mode", ["map", "exact", "paper", "none"])
def test_every_compensation_mode_loads(tmp_path, mode):
    path = tmp_path / f"{mode}.toml"
    path.write_text(
        _replace('actuation = "ideal"', f'actuation = "ideal"\ncompensation = "{mode}"')
    )
    assert scenario.load(path).ego.compensation == mode


def test_the_paper_scenarios_name_their_compensation():
    """The paper's runs use its yaw-rate modes: a shipped file must not fall to the default."""
    folder = resources.files("sumo_cavoid") / "data" / "scenarios"
    files = [f for f in folder.iterdir() if f.name.endswith(".toml")]
    assert len(files) >= 12  # the paper's twelve runs (docs/reproduction.md section 1)
    for f in files:
        ego = tomllib.loads(f.read_text())["ego"]
        assert ego.get("compensation") in ("exact", "paper", "none"), f.name


@settings(max_examples=300, deadline=None)
@given(
    times=st.lists(st.integers(0, 400), min_size=1, max_size=8, unique=True),
    data=st.data(),
)
def test_a_speed_profile_reads_as_numpys_interp_bit_for_bit(times, data):
    """The profile's speed at any time is np.interp's (held outside the breakpoints), to the
    last bit: whole and fractional breakpoints, times on them, between them and outside."""
    times = sorted(t / data.draw(st.sampled_from([1, 4, 10])) for t in times)
    kmh = data.draw(st.lists(st.floats(0, 200) | st.integers(0, 200), min_size=len(times),
                             max_size=len(times)))  # fmt: skip
    vehicle = Vehicle(id="v", speed_profile=tuple(zip(times, kmh, strict=True)))
    probes = [*times, times[0] - 1.0, times[-1] + 1.0]
    probes += data.draw(st.lists(st.floats(-10, 500, allow_nan=False), max_size=10))
    for t in probes:
        want = float(np.interp(t, times, kmh)) / KMH_PER_MPS
        assert vehicle.speed_mps_at(t) == want
