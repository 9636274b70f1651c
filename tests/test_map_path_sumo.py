"""The lane map's path (compensation "map", docs/method.md section 2) against the yaw-rate modes.

The yaw-rate path is the circle of the curvature the ego drives now, so it knows of no curve
before the ego is in it. Entering a curve from a straight, the straight-ahead path runs across
the adjacent outer lane, and a stopped car there 80-120 m into the arc is in it. Measured on the
runs of :func:`test_curve_entry_brakes_for_no_car_in_the_next_lane` (2 lanes of 4 m, 250 m of
straight, ego in the inner lane from 20 m, ideal actuation, no leader; peak deceleration in
m/s^2, left and right curves alike to the hundredth):

=======  =========  =======  =====  =====  =====  ====
R [m]    ego km/h   car at   map    exact  paper  none
=======  =========  =======  =====  =====  =====  ====
250      80         80 m     0.00   4.49   4.47   8.83
250      80         120 m    0.00   6.71   6.72   8.83
250      100        80 m     0.00   8.68   8.68   8.83
250      100        120 m    0.00   4.96   4.94   8.83
400      80         80 m     0.00   8.83   8.83   8.83
400      80         120 m    0.00   5.80   5.80   8.83
400      100        80 m     0.00   6.43   6.43   8.83
400      100        120 m    0.00   8.83   8.83   8.83
=======  =========  =======  =====  =====  =====  ====

(8.83 = mu g: full braking.) The yaw-rate modes take the stopped car as their target for 7-9
steps (none: 11-20) while the ego's curvature estimate catches up; the map never does.

On a road of changing curvature (:func:`s_curve`: clothoids into and out of R = 150 m arcs of
either hand, two edges joined at a junction with a side road, so the ego crosses junction
internal lanes at the S's inflection) with a leader in the ego's lane and a slower car in the
other, the share of steps whose target is SUMO's own lane leader was, lane 0 / lane 1: map
1.000 / 1.000, exact 0.801 / 0.734, paper 0.801 / 0.731, none 0.611 / 0.339.
"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from sumo_cavoid import scenario
from sumo_cavoid.control.lanemap import Lane, LaneMap
from sumo_cavoid.run import loop
from sumo_cavoid.sim.lanemap import lane_map
from sumo_cavoid.sim.roads import sumo_binary, sumo_env
from sumo_cavoid.study import metrics
from tests.conftest import write

STOPPED = "stopped"
LEAD_IN_M = 250.0


def _place(lanes, lane_id, lane_pos_m, front_xy, points):
    """One ego on ``lane_id`` at ``lane_pos_m`` (front bumper at ``front_xy``): ``points``
    (k, 2) placed on its path."""
    m = LaneMap.from_lanes(lanes)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    rho = np.hypot(*(pts - np.asarray(front_xy, dtype=float)).T)
    ego = np.zeros(len(pts), dtype=int)
    return m.place(m.lookup([lane_id]), [lane_pos_m], ego, pts[:, 0], pts[:, 1], rho)


def _arc(radius_m: float, x0: float, angle_rad: float, points: int) -> np.ndarray:
    """A left arc of ``radius_m`` from ``(x0, 0)`` heading +x, centre ``(x0, radius_m)``."""
    a = np.linspace(0.0, angle_rad, points)
    return np.column_stack((x0 + radius_m * np.sin(a), radius_m * (1.0 - np.cos(a))))


# --- the projection, against hand-computed values -------------------------------------------


def test_a_point_beside_a_straight_lane():
    lane = Lane("a_0", np.array([[0.0, 0.0], [100.0, 0.0]]), 3.5, 100.0)
    along, lateral, width, heading = _place(
        [lane], "a_0", 10.0, (10.0, 0.0), [(60.0, 1.5), (60.0, -1.5), (5.0, 0.0)]
    )
    assert heading[:2] == pytest.approx([0.0, 0.0], abs=1e-12)  # the lane runs along +x
    assert along[:2] == pytest.approx([50.0, 50.0], abs=1e-12)  # from the front bumper at x=10
    assert lateral[:2] == pytest.approx([1.5, -1.5], abs=1e-12)  # left positive
    assert width[:2] == pytest.approx([3.5, 3.5])
    assert math.isnan(along[2])  # behind the front bumper: not searched, never a candidate


def test_offsets_on_an_arc_are_radial_distances():
    """On a left arc of R = 250 m, a point at angle a from the centre at radius R - d is d to the
    left of the lane at arc R a. The path is a polyline of 1 m chords: a point off it lands at
    most d ds / 2R (3 mm) along from the vertex, and the chords lie 0.5 mm inside the arc."""
    r = 250.0
    shape = _arc(r, 0.0, math.pi / 2, 700)
    lane = Lane("c_0", shape, 4.0, r * math.pi / 2)
    angles = np.array([0.2, 0.4, 0.6])
    offsets = np.array([1.5, -4.0, 0.0])
    pts = np.column_stack(((r - offsets) * np.sin(angles), r - (r - offsets) * np.cos(angles)))
    front = (r * math.sin(20.0 / r), r * (1.0 - math.cos(20.0 / r)))
    along, lateral, _, heading = _place([lane], "c_0", 20.0, front, pts)
    assert along == pytest.approx(r * angles - 20.0, abs=4.0 * 1.0 / (2 * r) + 1e-3)
    assert lateral == pytest.approx(offsets, abs=1e-3)
    # the tangent at arc R a heads a (left arc from +x); the 1 m chord the foot lies on (at
    # either of its ends, at worst) heads within 1 / R of it
    assert heading == pytest.approx(angles, abs=1.0 / r)


def test_the_path_runs_on_through_the_successor_lanes():
    """A 100 m straight lane, a 10 m junction lane, then a left arc of R = 250 m of another
    width: a point on the arc is along the remaining straight, the junction lane and the arc."""
    r = 250.0
    a = Lane("a_0", np.array([[0.0, 0.0], [100.0, 0.0]]), 3.5, 100.0, ":j_0")
    j = Lane(":j_0", np.array([[100.0, 0.0], [110.0, 0.0]]), 3.5, 10.0, "b_0")
    b = Lane("b_0", _arc(r, 110.0, 1.0, 400), 4.0, r)
    angle, offset = 0.3, -1.9  # 75 m into the arc, 1.9 m to its right (the outside)
    p = (110.0 + (r - offset) * math.sin(angle), r - (r - offset) * math.cos(angle))
    along, lateral, width, _ = _place([a, j, b], "a_0", 60.0, (60.0, 0.0), [p])
    assert along[0] == pytest.approx(40.0 + 10.0 + r * angle, abs=2e-3)
    assert lateral[0] == pytest.approx(offset, abs=2e-3)
    assert width[0] == 4.0  # the width of the lane the point is beside
    # from the junction lane the same point is 5 m + the arc ahead
    along, _, _, _ = _place([a, j, b], ":j_0", 5.0, (105.0, 0.0), [p])
    assert along[0] == pytest.approx(5.0 + r * angle, abs=2e-3)


def test_lane_positions_are_in_sumos_length_not_the_shapes():
    """SUMO measures positions in a lane's length, which on a curved edge differs from its
    shape's; position 50 of a 100 m lane whose shape is 101 m long is 50.5 m along the shape."""
    lane = Lane("a_0", np.array([[0.0, 0.0], [101.0, 0.0]]), 3.5, 100.0)
    along, _, _, _ = _place([lane], "a_0", 50.0, (50.5, 0.0), [(80.0, 0.0)])
    assert along[0] == pytest.approx(80.0 - 50.5, abs=1e-9)


def test_points_off_the_map_or_past_the_routes_end_are_not_placed():
    lane = Lane("a_0", np.array([[0.0, 0.0], [100.0, 0.0]]), 3.5, 100.0)
    m = LaneMap.from_lanes([lane])
    along, lateral, _, _ = m.place(
        m.lookup(["a_0", "elsewhere_0"]),
        [10.0, 10.0],
        np.array([0, 0, 1]),
        np.array([150.0, 50.0, 50.0]),
        np.array([0.0, 0.0, 0.0]),
        np.array([140.0, 40.0, 40.0]),
    )
    assert math.isnan(along[0]) and math.isnan(lateral[0])  # beyond the lane's end
    assert along[1] == pytest.approx(40.0)
    assert math.isnan(along[2])  # an ego on a lane the map does not have


def test_merging_lanes_share_the_lane_they_merge_into():
    """Two lanes leading onto one (a lane drop): either ego's path runs on along the third."""
    bend = math.hypot(50.0, 3.0)
    left = Lane("a_1", np.array([[0.0, 3.0], [50.0, 3.0], [100.0, 0.0]]), 3.0, 50.0 + bend, "b_0")
    right = Lane("a_0", np.array([[0.0, 0.0], [100.0, 0.0]]), 3.0, 100.0, "b_0")
    after = Lane("b_0", np.array([[100.0, 0.0], [300.0, 0.0]]), 3.0, 200.0)
    for lane_id, front, own in (("a_1", (0.0, 3.0), 50.0 + bend), ("a_0", (0.0, 0.0), 100.0)):
        along, lateral, _, _ = _place([left, right, after], lane_id, 0.0, front, [(200.0, 1.0)])
        assert along[0] == pytest.approx(own + 100.0, abs=1e-9)
        assert lateral[0] == pytest.approx(1.0, abs=1e-9)


# --- curve entry: a stopped car in the next lane ---------------------------------------------

ENTRY = """\
duration_s = {duration_s}
step_s = 0.1

[road]
kind = "curved"
lanes = 2
lane_width_m = 4.0
radius_m = {radius_m}
arc_deg = 60.0
lead_in_m = {lead_in_m}
run_out_m = 100.0

[ego]
speed_kmh = {ego_kmh}
lane = {inner}
start_m = 20.0
compensation = "{mode}"
actuation = "ideal"

[[vehicle]]
id = "{stopped}"
lane = {outer}
gap_m = {gap_m}
speed_kmh = 0.0
"""


def entry_run(tmp_path: Path, radius_m: float, ego_kmh: float, ahead_m: float, mode: str):
    """The ego from 20 m on the straight; the stopped car ``ahead_m`` into the arc, outer lane;
    the run ends as the ego reaches it."""
    inner, outer = (1, 0) if radius_m > 0 else (0, 1)  # lane 0 is the rightmost
    gap_m = LEAD_IN_M + ahead_m - 20.0 - 4.5  # its rear bumper ahead_m along the arc
    duration_s = round((LEAD_IN_M + ahead_m) / (ego_kmh / 3.6) + 1.0)
    path = tmp_path / f"entry_{mode}.toml"
    path.write_text(
        ENTRY.format(
            duration_s=duration_s, radius_m=radius_m, lead_in_m=LEAD_IN_M, ego_kmh=ego_kmh,
            inner=inner, mode=mode, stopped=STOPPED, outer=outer, gap_m=gap_m,
        )
    )  # fmt: skip
    return metrics.ego_series(loop.run(scenario.load(path)).timeseries)


@pytest.mark.sumo
@pytest.mark.parametrize(
    ("radius_m", "ego_kmh", "ahead_m"),
    [(250.0, 80.0, 80.0), (-250.0, 100.0, 120.0), (400.0, 100.0, 80.0), (-400.0, 80.0, 120.0)],
)
def test_curve_entry_brakes_for_no_car_in_the_next_lane(tmp_path, radius_m, ego_kmh, ahead_m):
    ego = entry_run(tmp_path, radius_m, ego_kmh, ahead_m, "map")
    assert (ego["target"] != STOPPED).all()
    assert -ego["accel_mps2"].min() < 1.0
    # the ego did reach the curve and pass beside the car (the run is long enough to matter)
    assert ego["speed_mps"].iloc[-1] == pytest.approx(ego_kmh / 3.6, abs=0.5)


@pytest.mark.sumo
def test_the_yaw_rate_path_takes_the_stopped_car_at_curve_entry(tmp_path):
    """What the map mode is measured against: the paper's exact circle does take the car (the
    module docstring has the decelerations)."""
    ego = entry_run(tmp_path, 250.0, 80.0, 80.0, "exact")
    assert (ego["target"] == STOPPED).any()


# --- a road of changing curvature, across a junction -----------------------------------------


def _trace(pieces, x=0.0, y=0.0, heading=0.0, ds=1.0):
    """Points every ``ds`` of a path of ``(length, k0, k1)`` pieces, each of curvature varying
    linearly from k0 to k1 (a clothoid; constant: an arc), from ``(x, y)`` at ``heading``."""
    pts = [(x, y)]
    for length, k0, k1 in pieces:
        n = max(1, round(length / ds))
        h = length / n
        for i in range(n):
            k = k0 + (k1 - k0) * (i + 0.5) / n
            heading += k * h / 2.0  # the midpoint rule: the chord's direction
            x, y = x + h * math.cos(heading), y + h * math.sin(heading)
            heading += k * h / 2.0
            pts.append((x, y))
    return pts, heading


@pytest.fixture(scope="module")
def s_curve(tmp_path_factory) -> Path:
    """An S: straight, clothoid into a left R = 150 m arc, clothoid out to the inflection (node
    J), then the same to the right and a straight; two lanes of 3.5 m. A side road leaves J so
    that netconvert gives it a junction, whose internal lanes the ego crosses."""
    k = 1.0 / 150.0
    first, heading = _trace([(60, 0, 0), (100, 0, k), (80, k, k), (80, k, 0)])
    second, _ = _trace([(80, 0, -k), (80, -k, -k), (100, -k, 0), (200, 0, 0)], *first[-1], heading)
    (jx, jy), (bx, by) = first[-1], second[-1]

    def shape(pts):
        return " ".join(f"{x:.4f},{y:.4f}" for x, y in pts)

    folder = tmp_path_factory.mktemp("s_curve")
    (folder / "s.nod.xml").write_text(
        "<nodes>\n"
        '  <node id="A" x="0" y="0"/>\n'
        f'  <node id="J" x="{jx:.4f}" y="{jy:.4f}"/>\n'
        f'  <node id="B" x="{bx:.4f}" y="{by:.4f}"/>\n'
        f'  <node id="C" x="{jx + 60:.4f}" y="{jy - 100:.4f}"/>\n'
        "</nodes>\n"
    )
    (folder / "s.edg.xml").write_text(
        "<edges>\n"
        f'  <edge id="e1" from="A" to="J" numLanes="2" width="3.5" speed="40" '
        f'shape="{shape(first)}"/>\n'
        f'  <edge id="e2" from="J" to="B" numLanes="2" width="3.5" speed="40" '
        f'shape="{shape(second)}"/>\n'
        '  <edge id="e3" from="J" to="C" numLanes="1" width="3.5" speed="40"/>\n'
        "</edges>\n"
    )
    return netconvert(folder, "s")


def netconvert(folder: Path, stem: str) -> Path:
    """Build ``stem.net.xml`` from ``stem.nod.xml`` and ``stem.edg.xml`` in ``folder``."""
    net = folder / f"{stem}.net.xml"
    subprocess.run(
        [
            sumo_binary("netconvert"), "--node-files", str(folder / f"{stem}.nod.xml"),
            "--edge-files", str(folder / f"{stem}.edg.xml"), "--output-file", str(net),
            "--offset.disable-normalization", "true", "--no-turnarounds", "true",
            "--precision", "4", "--no-warnings", "true",
        ],
        check=True, capture_output=True, env=sumo_env(),
    )  # fmt: skip
    return net


def test_the_route_runs_through_the_junctions_internal_lanes_keeping_the_lane(s_curve):
    m = lane_map(s_curve, ("e1", "e2"))
    for index in (0, 1):
        lanes = [lane for lane in m.lane_ids if lane.endswith(f"_{index}")]
        inner = [lane for lane in lanes if lane.startswith(":")]
        assert {f"e1_{index}", f"e2_{index}"} < set(lanes) and inner
        chain = {m.chain[m.lookup([lane])[0]] for lane in lanes}
        assert len(chain) == 1  # e1_i, J's internal lane and e2_i are one path
    assert not any(lane.startswith("e3") for lane in m.lane_ids)  # off the route
    assert lane_map(s_curve, ("e1", "e2")) is m  # read once


def test_where_a_lane_connects_to_two_the_path_keeps_its_index(tmp_path):
    """One lane widening to two at J: lane 0 goes on to lane 0; the internal lane to lane 1
    (SUMO may drive it) is on the map too, leading to lane 1."""
    (tmp_path / "w.nod.xml").write_text(
        '<nodes><node id="A" x="0" y="0"/><node id="J" x="200" y="0"/>'
        '<node id="B" x="400" y="0"/></nodes>'
    )
    (tmp_path / "w.edg.xml").write_text(
        '<edges><edge id="e1" from="A" to="J" numLanes="1" width="3.5"/>'
        '<edge id="e2" from="J" to="B" numLanes="2" width="3.5"/></edges>'
    )
    m = lane_map(netconvert(tmp_path, "w"), ("e1", "e2"))
    chain = dict(zip(m.lane_ids, m.chain.tolist(), strict=True))
    inner = sorted(lane for lane in m.lane_ids if lane.startswith(":"))
    assert len(inner) == 2 and set(m.lane_ids) == {"e1_0", "e2_0", "e2_1", *inner}
    assert chain["e1_0"] == chain[inner[0]] == chain["e2_0"] != chain["e2_1"]
    assert chain[inner[1]] == chain["e2_1"]


S_CURVE = """\
duration_s = 30.0
step_s = 0.1

[road]
kind = "net"
net_file = "{net}"
route = ["e1", "e2"]
lane_width_m = 3.5

[ego]
speed_kmh = 72.0
lane = {lane}
start_m = 20.0
compensation = "{mode}"
actuation = "ideal"

[[vehicle]]
id = "lead"
lane = {lane}
gap_m = 40.0
speed_kmh = 64.0

[[vehicle]]
id = "side"
lane = {other}
gap_m = 90.0
speed_kmh = 50.0
"""


def s_curve_agreement(tmp_path: Path, net: Path, lane: int, mode: str) -> float:
    text = S_CURVE.format(net=net, lane=lane, other=1 - lane, mode=mode)
    result = loop.run(scenario.load(write(tmp_path, f"s_{lane}_{mode}", text)))
    summary = metrics.summary(result)
    assert summary["collisions"] == 0
    return summary["target_agreement"]


@pytest.mark.sumo
@pytest.mark.parametrize("lane", [0, 1])
def test_the_target_is_the_lane_leader_through_changing_curvature(tmp_path, s_curve, lane):
    assert s_curve_agreement(tmp_path, s_curve, lane, "map") >= 0.98


@pytest.mark.sumo
def test_the_yaw_rate_path_loses_the_leader_where_curvature_changes(tmp_path, s_curve):
    """The premise: this road does tell the modes apart (module docstring: 0.73 in lane 1)."""
    assert s_curve_agreement(tmp_path, s_curve, 1, "exact") < 0.9
