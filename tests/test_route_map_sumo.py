"""A study's lane map follows each vehicle's own route (docs/studies.md section 5): on a
junction netconvert builds, one lane leads on by a turn for one route and straight on for
another, and a car just past the junction is on the path of the route that turns."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from sumo_cavoid.control.lanemap import BoundLaneMap
from sumo_cavoid.sim.lanemap import _read, routes_lane_map

pytestmark = pytest.mark.sumo

sys.path.insert(0, str(Path(__file__).parent))
from test_study_sumo import _build  # noqa: E402

# A 200 m approach to junction B, then a left turn north (BN) or straight on east (BE).
TURN = {
    "t.nod.xml": """
        <nodes><node id="A" x="0" y="0"/><node id="B" x="200" y="0" type="priority"/>
          <node id="N" x="200" y="200"/><node id="E" x="400" y="0"/></nodes>""",
    "t.edg.xml": """
        <edges><edge id="AB" from="A" to="B" numLanes="1" speed="15"/>
          <edge id="BN" from="B" to="N" numLanes="1" speed="15"/>
          <edge id="BE" from="B" to="E" numLanes="1" speed="15"/></edges>""",
}
TURNING, STRAIGHT = ("AB", "BN"), ("AB", "BE")


@pytest.fixture(scope="module")
def turn(tmp_path_factory) -> Path:
    return _build(tmp_path_factory.mktemp("turn"), TURN, "t") / "t.net.xml"


def _point(net, lane_id: str, pos_m: float) -> np.ndarray:
    """The point ``pos_m`` along a lane's centre line (by its shape's arc)."""
    shape = np.asarray(net.getLane(lane_id).getShape(), dtype=float)
    seg = np.hypot(*np.diff(shape, axis=0).T)
    arc = np.concatenate(([0.0], np.cumsum(seg)))
    return np.array([np.interp(pos_m, arc, shape[:, d]) for d in (0, 1)])


def test_a_car_past_the_junction_is_on_the_turning_routes_path(turn):
    net = _read(str(turn), turn.stat().st_mtime_ns)
    lane_map = routes_lane_map(turn, (TURNING, STRAIGHT))
    approach = net.getLane("AB_0")
    ego_pos = approach.getLength() - 20.0  # 20 m before the stop line
    front = _point(net, "AB_0", ego_pos)
    car = _point(net, "BN_0", 10.0)  # 10 m into the road north
    conn = next(c for c in approach.getOutgoing() if c.getTo().getID() == "BN")
    internal = net.getLane(conn.getViaLaneID())
    shape = np.asarray(internal.getShape(), dtype=float)
    turn_arc = float(np.hypot(*np.diff(shape, axis=0).T).sum())
    rho = np.hypot(*(car - front))
    for routes, on_path in (((0,), True), ((1,), False)):
        bound = BoundLaneMap(lane_map, routes)
        lane = bound.lookup(["AB_0"])
        assert lane[0] >= 0
        along, lateral, _, _ = bound.place(lane, [ego_pos], [0], [car[0]], [car[1]], [rho])
        if on_path:  # by hand: the rest of the approach, the turn's arc, 10 m of the road north
            assert along[0] == pytest.approx(20.0 + turn_arc + 10.0, abs=0.5)
            assert abs(lateral[0]) < 0.5
        else:  # straight on, the car is far off the path (or beside none of it)
            assert not abs(lateral[0]) < 5.0
    # the straight line ahead (what the yaw-rate modes see at zero curvature) misses it
    assert abs(car[1] - front[1]) > 5.0


class Recorder:
    """Holds its speed and records, for each of its vehicles, whether the observation's lane
    map knows the lane it is on (a lane of its route, or a junction lane between them)."""

    seen: ClassVar[list[tuple[str, str, bool]]] = []

    def __init__(self, scenario, ids) -> None:
        self.n = len(ids)

    def step(self, obs):
        from sumo_cavoid.control.interface import Command

        lanes = [obs.world.lane_id[r] for r in obs.index]
        found = obs.lane_map.lookup(lanes) >= 0
        Recorder.seen += list(zip(obs.ids, lanes, found.tolist(), strict=True))
        return Command(np.zeros(self.n))

    def reindex(self, ids, speed_mps) -> None:
        self.n = len(ids)


def test_a_study_hands_each_vehicle_its_own_routes_map(turn, tmp_path):
    root = turn.parent
    (root / "t.rou.xml").write_text(
        '<routes><vType id="car" length="4.5"/>'
        '<route id="tn" edges="AB BN"/><route id="te" edges="AB BE"/>'
        '<flow id="n" type="car" begin="0" end="30" period="6" route="tn" departSpeed="max"/>'
        '<flow id="e" type="car" begin="3" end="30" period="6" route="te" departSpeed="max"/>'
        "</routes>"
    )
    (root / "turn.toml").write_text(
        'name = "turn"\n[sumo]\nnet_file = "t.net.xml"\nroute_files = ["t.rou.xml"]\n'
        'end_s = 60.0\nstep_s = 0.1\n[control]\ncontroller = "test_route_map_sumo:Recorder"\n'
        "share = 1.0\n"
    )
    from sumo_cavoid.scenario import study as st
    from sumo_cavoid.study import traffic

    Recorder.seen = []
    study = st.load(root / "turn.toml")
    assert study.control.compensation == "map"  # the default
    traffic.run_study(study, tmp_path)
    lanes = {(vid[0], lane) for vid, lane, _ in Recorder.seen}
    assert {("n", "BN_0"), ("e", "BE_0"), ("n", "AB_0"), ("e", "AB_0")} <= lanes
    assert any(lane.startswith(":B_") for _, lane in lanes)  # through the junction
    assert all(found for _, _, found in Recorder.seen)
    # and no vehicle's lane is looked up on the other route's chain
    for route, other in (("n", "BE_0"), ("e", "BN_0")):
        assert (route, other) not in lanes


def test_a_route_added_to_the_map_places_as_a_map_built_at_once(turn):
    from sumo_cavoid.control.lanemap import merged

    net = _read(str(turn), turn.stat().st_mtime_ns)
    whole = routes_lane_map(turn, (TURNING, STRAIGHT))
    grown = merged(routes_lane_map(turn, (TURNING,)), routes_lane_map(turn, (STRAIGHT,), 1))
    front = _point(net, "AB_0", net.getLane("AB_0").getLength() - 20.0)
    points = np.array([_point(net, lane, 10.0) for lane in ("BN_0", "BE_0", "AB_0")])
    rho = np.hypot(*(points - front).T)
    for route in (0, 1):
        placed = []
        for m in (whole, grown):
            bound = BoundLaneMap(m, (route,))
            lane = bound.lookup(["AB_0"])
            ego_pos = [net.getLane("AB_0").getLength() - 20.0]
            placed.append(np.array(bound.place(lane, ego_pos, [0, 0, 0], *points.T, rho)))
        np.testing.assert_array_equal(placed[0], placed[1])
        assert np.isfinite(placed[0][0]).sum() >= 1


def _stop_behind_turn(turn: Path, tmp_path: Path, sensors: str) -> tuple[float, float, int]:
    """A car stands 12 m into the road north beyond the left turn; a cavoid car follows it
    there at 12 m/s. Its smallest gap to SUMO's leader, peak deceleration, collisions."""
    import pandas as pd

    root = turn.parent
    (root / "stop.rou.xml").write_text(
        '<routes><vType id="lead" length="4.5" sigma="0"/>'
        '<vType id="follow" length="4.5" sigma="0"/><route id="tn" edges="AB BN"/>'
        '<vehicle id="lead" type="lead" route="tn" depart="0" departSpeed="12">'
        '<stop lane="BN_0" endPos="12" duration="30"/></vehicle>'
        '<vehicle id="f" type="follow" route="tn" depart="2.5" departSpeed="12"/></routes>'
    )
    name = f"stop{len(sensors)}"
    (root / f"{name}.toml").write_text(
        f'name = "{name}"\n[sumo]\nnet_file = "t.net.xml"\nroute_files = ["stop.rou.xml"]\n'
        'end_s = 40.0\nstep_s = 0.1\n[control]\ncontroller = "cavoid"\nshare = 1.0\n'
        f'vtypes = ["follow"]\n[sensors]\n{sensors}\n'
    )
    from sumo_cavoid.scenario import study as st
    from sumo_cavoid.study import traffic

    summary, _ = traffic.run_study(st.load(root / f"{name}.toml"), tmp_path / name)
    ts = pd.read_parquet(tmp_path / name / name / "timeseries.parquet")
    f = ts[ts.vehicle == "f"]
    return float(f.leader_gap_m.min()), float(-f.accel_mps2.min()), summary["collisions"]


def test_the_near_zone_keeps_a_car_standing_beyond_a_turn_in_view(turn, tmp_path):
    """The radar's near zone (docs/method.md section 8) sees a car standing just beyond a
    90-degree turn that the 20-degree beam alone loses in the turn: the follower stops at its
    standstill gap (d0 = 5 m) braking as for any stop; with the beam alone it finds the car
    only a few metres ahead and has to brake far harder, and stops closer."""
    gap, decel, hits = _stop_behind_turn(turn, tmp_path, "")
    assert hits == 0
    assert gap > 4.5  # d0 less half a metre
    assert decel < 5.0  # the comfort profile's stop, not the tyre limit (0.9 g = 8.8)
    beam_gap, beam_decel, _ = _stop_behind_turn(turn, tmp_path, "radar_near_range_m = 0.0")
    assert beam_decel > 7.0
    assert beam_gap < gap - 0.5


# A one-lane roundabout of 25 m radius with four arms (netconvert's <roundabout>), and flows
# entering it from three arms: every entry merges into the ring ahead of ring traffic.
ROUNDABOUT = {
    "ra.nod.xml": """
        <nodes><node id="rE" x="25" y="0" type="priority"/>
          <node id="rN" x="0" y="25" type="priority"/>
          <node id="rW" x="-25" y="0" type="priority"/>
          <node id="rS" x="0" y="-25" type="priority"/>
          <node id="aE" x="300" y="0"/><node id="aN" x="0" y="300"/>
          <node id="aW" x="-300" y="0"/><node id="aS" x="0" y="-300"/></nodes>""",
    "ra.edg.xml": """
        <edges>
          <edge id="rEN" from="rE" to="rN" speed="8.33" shape="25,0 17.7,17.7 0,25"/>
          <edge id="rNW" from="rN" to="rW" speed="8.33" shape="0,25 -17.7,17.7 -25,0"/>
          <edge id="rWS" from="rW" to="rS" speed="8.33" shape="-25,0 -17.7,-17.7 0,-25"/>
          <edge id="rSE" from="rS" to="rE" speed="8.33" shape="0,-25 17.7,-17.7 25,0"/>
          <edge id="inE" from="aE" to="rE" numLanes="1" speed="13.89"/>
          <edge id="outE" from="rE" to="aE" numLanes="1" speed="13.89"/>
          <edge id="inN" from="aN" to="rN" numLanes="1" speed="13.89"/>
          <edge id="outN" from="rN" to="aN" numLanes="1" speed="13.89"/>
          <edge id="inW" from="aW" to="rW" numLanes="1" speed="13.89"/>
          <edge id="outW" from="rW" to="aW" numLanes="1" speed="13.89"/>
          <edge id="inS" from="aS" to="rS" numLanes="1" speed="13.89"/>
          <edge id="outS" from="rS" to="aS" numLanes="1" speed="13.89"/>
          <roundabout nodes="rE rN rW rS" edges="rEN rNW rWS rSE"/>
        </edges>""",
    "ra.rou.xml": """
        <routes><vType id="car" vClass="passenger" length="4.5" maxSpeed="14" sigma="0.5"/>
        """
    + "".join(
        f'<flow id="{a}{b}" type="car" begin="0" end="240" probability="0.12" from="in{a}" '
        f'to="out{b}" departSpeed="max"/>'
        for a, b in ("SW", "SE", "WN", "WE", "NS", "EW")
    )
    + "</routes>",
}


def test_an_entry_merging_into_a_roundabout_yields_to_the_ring(tmp_path_factory, tmp_path):
    """A vehicle on the ring crossing an entry is SUMO's "leader" of the entering car from
    another internal lane, by right of way, before the controller's path holds it: SUMO's
    junction model keeps that one (run/embed.py, ``_not_merging``; docs/studies.md section 5). Every
    vehicle driven by cavoid, four minutes of flows from three arms: no collision (with SUMO's
    car following ignoring every lane leader, these runs had one junction collision in each of
    two seeds)."""
    from sumo_cavoid.scenario import study as st
    from sumo_cavoid.study import traffic

    root = _build(tmp_path_factory.mktemp("roundabout"), ROUNDABOUT, "ra")
    (root / "ra.toml").write_text(
        'name = "ra"\n[sumo]\nnet_file = "ra.net.xml"\nroute_files = ["ra.rou.xml"]\n'
        'end_s = 400.0\nstep_s = 0.2\noptions = ["--seed", "3"]\n'
        '[control]\ncontroller = "cavoid"\nshare = 1.0\n'
    )
    summary, _ = traffic.run_study(st.load(root / "ra.toml"), tmp_path)
    assert summary["vehicles"] > 100  # the flows entered
    assert summary["controlled"] == summary["vehicles"]
    assert summary["collisions"] == 0, summary["collision_list"]
