"""Target selection on curves in real SUMO (issue 4; paper section 5.3, Figs. 14-15).

The ego and leader 1 (36 km/h, 65 m ahead) drive in the inner lane of a two-lane curve, a slower
vehicle (25 km/h) in the outer lane 100 m ahead, ego from 72 km/h; left (radius_m > 0, inner lane
= lane 1) and right (radius_m < 0, inner lane = lane 0) curves of R = 250, 500 and 1000 m. The
ego starts on the arc (lead_in_m = 0) and the arc is long enough for the whole run. Ideal
actuation: the subject is which vehicle the radar picks, not the powertrain; it keeps the runs
fast.

Geometry (measured on these runs, w = 4 m lanes, corridor +-w/2 = +-2 m). An object at arc
distance s on the ego's own lane lies s^2 / 2R to the inside of the ego's straight-ahead line.
Two more effects shift what the radar sees toward the curve's centre: it measures the nearest
point of the body, which on a curve is the leader's inner rear corner (+0.9 m: a circle lies on
its centre's side of every tangent, so the ego is inside the leader's heading line); and SUMO's
heading is the rear-to-front chord of the ego's body, turned outward by L / 2R (L = 4.5 m) from
the lane's tangent at the radar, which adds s L / 2R. With ``none`` (a straight corridor):

- leader 1 is a candidate only while s^2/2R + 0.9 + sL/2R <= 2: within about 21, 30 and 44 m
  for R = 250, 500 and 1000 m (the runs acquire it at 21.0, 30.2 and 44.0 m);
- the outer vehicle, at s^2/2R - 4 + 0.9 + sL/2R, is inside +-2 m for s between about 23 and 48,
  32 and 68, 46 and 99 m (it is first picked at 47.5, 68.5 and 98.6 m).

So leader 1 at 65 m is invisible to the naive corridor on every radius, and the outer vehicle
enters it first: ``none`` switches (outer vehicle -> leader 1) on all three radii at 72 km/h,
and no 108 km/h variant is needed to show it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_cavoid import scenario
from sumo_cavoid.run import loop
from sumo_cavoid.study import metrics
from tests.conftest import write

pytestmark = pytest.mark.sumo

RADII_M = [250.0, 500.0, 1000.0, -250.0, -500.0, -1000.0]
LANE_WIDTH_M = 4.0
EGO_LENGTH_M = 4.5
BODY_HALF_WIDTH_M = 0.9
D_S_M = 5.0  # the planner's smallest predicted gap (docs/method.md section 4, eq. 20)
ARC_M = 700.0  # along the centre line: more than any vehicle travels in a run
LEADER, OUTER, PARKED = "lead1", "lead2", "parked"

CURVE = """\
duration_s = {duration_s}
step_s = 0.1
mu = 0.9

[road]
kind = "curved"
lanes = 2
lane_width_m = {lane_width_m}
radius_m = {radius_m}
arc_deg = {arc_deg}
lead_in_m = 0.0
run_out_m = 100.0

[ego]
speed_kmh = {ego_kmh}
lane = {inner}
start_m = 20.0
controller = "cavoid"
compensation = "{mode}"
actuation = "ideal"
"""

VEHICLE = """
[[vehicle]]
id = "{id}"
lane = {lane}
gap_m = {gap_m}
speed_kmh = {speed_kmh}
"""


def inner_lane(radius_m: float) -> int:
    """Lane index of the inner lane of a two-lane curve: the leftmost on a left curve."""
    return 1 if radius_m > 0 else 0


@pytest.fixture(scope="module")
def curve_run(tmp_path_factory):
    """``curve_run(radius_m, mode, scene)``: one SUMO run per case, shared by the tests.

    ``scene`` is ``"two_leaders"`` (section 5.3: leader 1 in the inner lane at 36 km/h 65 m
    ahead, the outer vehicle at 25 km/h 100 m ahead) or ``"parked"`` (a stationary car in the
    inner lane 150 m ahead).
    """
    folder = tmp_path_factory.mktemp("curves")
    cache = {}

    def run(radius_m: float, mode: str, scene: str = "two_leaders") -> loop.RunResult:
        key = (radius_m, mode, scene)
        if key not in cache:
            inner = inner_lane(radius_m)
            text = CURVE.format(
                duration_s=24.0 if scene == "two_leaders" else 25.0,
                lane_width_m=LANE_WIDTH_M,
                radius_m=radius_m,
                arc_deg=min(350.0, math.degrees(ARC_M / abs(radius_m))),
                ego_kmh=72.0,
                inner=inner,
                mode=mode,
            )
            if scene == "two_leaders":
                text += VEHICLE.format(id=LEADER, lane=inner, gap_m=65.0, speed_kmh=36.0)
                text += VEHICLE.format(id=OUTER, lane=1 - inner, gap_m=100.0, speed_kmh=25.0)
            else:
                text += VEHICLE.format(id=PARKED, lane=inner, gap_m=150.0, speed_kmh=0.0)
            name = f"{scene}_r{radius_m:+g}_{mode}"
            cache[key] = loop.run(scenario.load(write(folder, name, text)))
        return cache[key]

    return run


def targets(result: loop.RunResult) -> list:
    return [
        t if isinstance(t, str) else None for t in metrics.ego_series(result.timeseries)["target"]
    ]


@pytest.mark.parametrize("mode", ["exact", "paper"])
@pytest.mark.parametrize("radius_m", RADII_M)
def test_compensated_selection_keeps_the_same_lane_leader(curve_run, radius_m, mode):
    result = curve_run(radius_m, mode)
    s = metrics.summary(result)
    assert not result.ended_early
    assert s["collisions"] == 0
    assert s["target_switches"] == 0
    assert OUTER not in targets(result)
    # 300 of 301 steps: at t = 0 the yaw-rate sensor has one heading and no rate yet, so the
    # first step sees C = 0 and leader 1 (s^2/2R + 0.9 m off the straight line) is no candidate.
    assert s["target_agreement"] >= 0.99


@pytest.mark.parametrize("radius_m", RADII_M)
def test_uncompensated_selection_switches_to_the_outer_lane_vehicle(curve_run, radius_m):
    # Paper Fig. 15; why every radius switches is in the module docstring.
    result = curve_run(radius_m, "none")
    s = metrics.summary(result)
    picked = targets(result)
    assert OUTER in picked
    assert s["target_switches"] >= 1
    assert s["target_agreement"] < 0.95


@pytest.mark.parametrize("mode", ["exact", "paper", "none"])
@pytest.mark.parametrize("radius_m", [250.0, 500.0, 1000.0])
def test_left_and_right_curves_select_alike(curve_run, radius_m, mode):
    # The two curves are mirror images: the signed geometry must give the same choices.
    assert targets(curve_run(radius_m, mode)) == targets(curve_run(-radius_m, mode))


@pytest.mark.parametrize("radius_m", [250.0, -250.0])
@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_stationary_car_on_a_curve_is_the_target_and_the_ego_stops(curve_run, radius_m, mode):
    result = curve_run(radius_m, mode, scene="parked")
    s = metrics.summary(result)
    ego = metrics.ego_series(result.timeseries)
    picked = targets(result)
    assert s["collisions"] == 0
    assert s["target_switches"] == 0
    # At 150 m the car's bearing (about s / 2R = 17 deg) is outside the radar's +-10 deg field of
    # view; it is picked up when it enters it (about 76 m) and never let go again, even after
    # the ego slows below 2 m/s, where the curvature estimate is taken as 0 (straight).
    first = picked.index(PARKED)
    assert all(t == PARKED for t in picked[first:])
    speed = ego["speed_mps"].to_numpy()
    assert speed[first] > 15.0  # seen in time, while the ego was still fast
    assert speed.min() == pytest.approx(0.0, abs=1e-6)  # it comes to a standstill
    assert s["min_gap_m"] > D_S_M
    assert s["final_gap_m"] > D_S_M


@pytest.mark.parametrize("mode", ["exact", "paper"])
def test_ego_stays_stopped_behind_a_stationary_car(curve_run, mode):
    # (Fixed: a_des alternated about +0.25 m/s^2 for ~8 steps and -mu g for one, creeping toward
    # the stationary car; the planner now holds a stopped ego behind a standing target.)
    result = curve_run(250.0, mode, scene="parked")
    speed = metrics.ego_series(result.timeseries)["speed_mps"].to_numpy()
    stopped = int(np.flatnonzero(speed <= 1e-6)[0])
    assert speed[stopped:].max() < 0.01


def test_stationary_car_on_a_tighter_curve_stays_the_target_while_braking_hard(curve_run):
    # Beyond the R = 250 m: detected at about 40 m (field of view), so the ego brakes
    # at mu g, the regime where a lagging curvature estimate hurts most.
    # (Fixed: the curvature estimate divided a 1 s-lagged yaw rate by the current speed and
    # read up to 4.2 / R, then 0 below 2 m/s; sensors.CurvatureEstimator filters both alike.)
    result = curve_run(150.0, "exact", scene="parked")
    picked = targets(result)
    first = picked.index(PARKED)
    assert metrics.summary(result)["collisions"] == 0
    assert all(t == PARKED for t in picked[first:])


def test_uncompensated_radar_sees_a_stationary_car_on_a_curve_too_late(curve_run):
    # With a straight corridor the car (s^2/2R + 0.9 + sL/2R off the ego's line) becomes a
    # candidate only at about 21 m on R = 250 m, where 20 m/s cannot be shed above d_s: it needs
    # 20^2 / (2 * 16) = 12.5 m/s^2 > mu g. The compensation is what makes the curve safe.
    result = curve_run(250.0, "none", scene="parked")
    ego = metrics.ego_series(result.timeseries)
    picked = targets(result)
    first = picked.index(PARKED)
    assert ego["leader_gap_m"][first] < 25.0
    assert metrics.summary(result)["collisions"] == 1


@pytest.mark.parametrize("radius_m", RADII_M)
def test_same_lane_leader_lateral_offset_is_near_zero_with_exact_compensation(curve_run, radius_m):
    # (Fixed: the radar frame followed SUMO's chord heading, adding s L / 2R; cavoid.py now turns
    # it to the front bumper's direction of motion. Left: the nearest body corner, <= 0.9 m.)
    ego = metrics.ego_series(curve_run(radius_m, "exact").timeseries)
    lateral = ego.loc[ego["target"] == LEADER, "target_lateral_m"].to_numpy(dtype=float)
    assert lateral.size > 200
    assert np.abs(lateral).max() < 1.0


@pytest.mark.parametrize("radius_m", RADII_M)
def test_same_lane_leader_lateral_offset_is_explained_by_the_geometry(curve_run, radius_m):
    # What the exact mode's offset of leader 1 is made of (module docstring): toward the curve's
    # centre, at most the body's half width (the nearest point is its inner rear corner), and
    # nothing else beyond the yaw-rate filter's error (< 0.1 m). Turning the radar frame from
    # SUMO's chord heading to the front bumper's motion removed a term gap L / 2R (0.55 m at
    # R = 250 m), which this bound would catch if it came back.
    ego = metrics.ego_series(curve_run(radius_m, "exact").timeseries)
    rows = ego["target"] == LEADER
    lateral = ego.loc[rows, "target_lateral_m"].to_numpy(dtype=float)
    inward = np.sign(radius_m) * lateral
    assert lateral.size > 200
    assert (inward > 0.0).all()
    assert (inward <= BODY_HALF_WIDTH_M + 0.1).all()
    assert np.abs(lateral).max() < LANE_WIDTH_M / 2.0  # well inside the corridor
