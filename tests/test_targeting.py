"""Tests of target selection, the target tracker and the switch / agreement summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sumo_cavoid.control.sensors import Detections, SensorParams, radar
from sumo_cavoid.control.targeting import (
    Bodies,
    Placement,
    TargetTracker,
    count_target_switches,
    select_targets,
    target_agreement,
)

DT = 0.1


def detections(ranges, bearings=None, rates=None, valid=None):
    """A hand-written ``(n, m)`` scan; entries with ``valid`` False are NaN, as from the radar."""
    rho = np.atleast_2d(np.asarray(ranges, dtype=float))
    theta = np.zeros_like(rho) if bearings is None else np.atleast_2d(np.asarray(bearings, float))
    rr = np.zeros_like(rho) if rates is None else np.atleast_2d(np.asarray(rates, dtype=float))
    ok = np.ones(rho.shape, bool) if valid is None else np.atleast_2d(np.asarray(valid, bool))
    return Detections.from_dense(ok, rho, theta, rr)


def _on_straight_map(points_xy, lane_width_m=3.2):
    """Detections of ``points_xy`` (the radar at the origin looking along +x) and their
    placement on a straight lane map path along +x: along = x, lateral = y."""
    x, y = np.asarray(points_xy, dtype=float).T
    det = detections([np.hypot(x, y)], bearings=[np.arctan2(y, x)])
    k = x.size
    return det, Placement(x, y, np.full(k, lane_width_m), np.ones(k, bool), np.zeros(k))


def _bodies(front_xy, heading_rad, length_m, width_m):
    x, y = np.asarray(front_xy, dtype=float).T
    zero = np.zeros(1)
    return Bodies(zero, zero, zero, np.full(1, 1.8), x, y, np.asarray(heading_rad, float),
                  np.asarray(length_m, float), np.asarray(width_m, float))  # fmt: skip


def test_a_body_turned_into_the_path_is_a_candidate_before_its_nearest_point_is():
    # A 10 m x 2.5 m truck merging at 20 degrees, front bumper centre at (12, -2): by hand its
    # corners are front-left (11.57, -0.83), front-right (12.43, -3.18), rear-left (2.18, -4.25)
    # and rear-right (3.03, -6.60); the nearest to the radar is the rear-left corner (the
    # nearest point of the left side lies before it), 4.25 m right of the path, while the
    # front-left corner is 0.83 m right of it, inside the +-1.6 m corridor.
    h = math.radians(20.0)
    rear_left = (12.0 - 10.0 * math.cos(h) - 1.25 * math.sin(h),
                 -2.0 - 10.0 * math.sin(h) + 1.25 * math.cos(h))  # fmt: skip
    det, placement = _on_straight_map([rear_left])
    bodies = _bodies([(12.0, -2.0)], [h], [10.0], [2.5])
    point_only = TargetTracker(1, SensorParams(), DT).update(det, 0.0, "exact", 3.2,
                                                             placement=placement)  # fmt: skip
    assert point_only.index.tolist() == [-1]
    for compiled in (True, False):
        sel = TargetTracker(1, SensorParams(), DT).update(
            det, 0.0, "exact", 3.2, placement=placement, bodies=bodies, compiled=compiled
        )
        assert sel.index.tolist() == [0]
        assert sel.gap_m[0] == pytest.approx(rear_left[0])  # the gap is still the nearest point's
        assert sel.lateral_m[0] == pytest.approx(rear_left[1])
    # mirrored, turned away from the path: every corner is 4.2 m or more right of it
    away = _bodies([(12.0, -2.0 - 2.0 * 10.0 * math.sin(h))], [-h], [10.0], [2.5])
    sel = TargetTracker(1, SensorParams(), DT).update(det, 0.0, "exact", 3.2, placement=placement,
                                                      bodies=away)  # fmt: skip
    assert sel.index.tolist() == [-1]


def test_an_object_moving_against_the_path_is_a_target_only_in_the_egos_way():
    # Two 1.8 m wide cars centred 2.4 m left of the lane map's path, their right sides 1.5 m
    # left of it: inside the +-1.6 m lane corridor, outside the ego's half width 0.9 m and the
    # 0.3 m clearance. The one facing the ego (its front bumper's right corner nearest, 30 m
    # ahead) passes alongside; the one driving away (its rear bumper's, 40 m ahead) is followed.
    # Straight in the ego's way, 20 m ahead, a car facing it is the target.
    det, placement = _on_straight_map([(30.0, 1.5), (40.0, 1.5)])
    passing = _bodies([(30.0, 2.4), (44.5, 2.4)], [math.pi, 0.0], [4.5, 4.5], [1.8, 1.8])
    for compiled in (True, False):
        plain = TargetTracker(1, SensorParams(), DT).update(
            det, 0.0, "exact", 3.2, placement=placement, compiled=compiled
        )
        assert plain.index.tolist() == [0]  # the nearest point alone: the oncoming car
        sel = TargetTracker(1, SensorParams(), DT).update(
            det, 0.0, "exact", 3.2, placement=placement, bodies=passing, compiled=compiled
        )
        assert sel.index.tolist() == [1]
        assert sel.gap_m[0] == pytest.approx(40.0)
    det, placement = _on_straight_map([(20.0, 0.0), (40.0, 1.5)])
    in_the_way = _bodies([(20.0, 0.0), (44.5, 2.4)], [math.pi, 0.0], [4.5, 4.5], [1.8, 1.8])
    for compiled in (True, False):
        sel = TargetTracker(1, SensorParams(), DT).update(
            det, 0.0, "exact", 3.2, placement=placement, bodies=in_the_way, compiled=compiled
        )
        assert sel.index.tolist() == [0]


@pytest.mark.parametrize("mode", ["none", "exact"])
def test_the_yaw_rate_modes_keep_the_papers_nearest_point_rule(mode):
    # A car turning across the path 20 m ahead (heading 100 degrees, its nearest point 1.5 m to
    # the side, inside the +-1.6 m corridor) stays the target with its box given, as without.
    det, _ = _on_straight_map([(20.0, 1.5)])
    crossing = _bodies([(20.0, 1.5)], [math.radians(100.0)], [4.5], [1.8])
    for compiled in (True, False):
        sel = TargetTracker(1, SensorParams(), DT).update(
            det, 0.0, mode, 3.2, bodies=crossing, compiled=compiled
        )
        assert sel.index.tolist() == [0]


# --- select_targets -----------------------------------------------------------------------------


def test_nearest_candidate_by_along_distance_wins():
    along = np.array([[80.0, 40.0, 60.0, 30.0, -5.0, 20.0]])
    lateral = np.array([[0.0, 1.9, -2.0, 2.1, 0.0, 0.5]])
    valid = np.array([[True, True, True, True, True, False]])
    # 30 m is outside the corridor (2.1 m), -5 m is behind, 20 m undetected: 40 m wins.
    assert select_targets(along, lateral, valid, 4.0).tolist() == [1]
    assert select_targets(along, lateral, valid, 3.0).tolist() == [0]  # +-1.5 m corridor


def test_no_candidate_and_no_objects_give_minus_one():
    along = np.array([[50.0], [np.nan]])
    lateral = np.array([[3.0], [0.0]])
    assert select_targets(along, lateral, np.ones((2, 1), bool), 4.0).tolist() == [-1, -1]
    assert select_targets(
        np.zeros((3, 0)), np.zeros((3, 0)), np.ones((3, 0), bool), 4.0
    ).tolist() == [
        -1,
        -1,
        -1,
    ]


def test_lane_width_per_ego():
    along = np.array([[50.0], [50.0]])
    lateral = np.array([[1.8], [1.8]])
    valid = np.ones((2, 1), bool)
    assert select_targets(along, lateral, valid, np.array([4.0, 3.0])).tolist() == [0, -1]


finite = st.floats(-300, 300, allow_nan=False)
maybe_nan = st.one_of(finite, st.just(math.nan))


@settings(max_examples=200, deadline=None)
@given(
    data=st.data(),
    n=st.integers(1, 4),
    m=st.integers(0, 7),
    lane_w=st.floats(2.5, 5.0),
)
def test_selection_never_picks_a_non_candidate(data, n, m, lane_w):
    along = data.draw(hnp.arrays(float, (n, m), elements=maybe_nan))
    lateral = data.draw(hnp.arrays(float, (n, m), elements=st.floats(-10, 10) | st.just(math.nan)))
    valid = data.draw(hnp.arrays(bool, (n, m)))
    idx = select_targets(along, lateral, valid, lane_w)
    cand = valid & (np.abs(lateral) <= lane_w / 2) & (along > 0)
    for i in range(n):
        if idx[i] < 0:
            assert not cand[i].any()
        else:
            j = idx[i]
            assert valid[i, j] and abs(lateral[i, j]) <= lane_w / 2 and along[i, j] > 0
            assert along[i, j] == np.min(along[i][cand[i]])


# --- TargetTracker ------------------------------------------------------------------------------


def test_target_held_through_a_short_dropout_then_dropped():
    params = SensorParams(target_hold_s=0.5)
    tracker = TargetTracker(1, params, DT)
    gap, rate = 40.0, -5.0
    for _ in range(3):
        sel = tracker.update(detections([[gap]], rates=[[rate]]), 0.0, "exact", 4.0)
        assert sel.index[0] == 0 and not sel.held[0]
        assert sel.gap_m[0] == pytest.approx(gap)
        gap += rate * DT
    last = sel.gap_m[0]
    # 0.3 s of dropout: held, index kept, gap predicted with the last range rate.
    for k in range(1, 4):
        sel = tracker.update(detections([[0.0]], valid=[[False]]), 0.0, "exact", 4.0)
        assert sel.index[0] == 0 and sel.held[0]
        assert sel.gap_m[0] == pytest.approx(last + rate * DT * k)
        assert sel.range_rate_mps[0] == pytest.approx(rate)
        assert sel.lateral_m[0] == pytest.approx(0.0)
    # It comes back: measured again.
    sel = tracker.update(detections([[last + 4 * rate * DT]], rates=[[rate]]), 0.0, "exact", 4.0)
    assert sel.index[0] == 0 and not sel.held[0]
    # Now a long dropout: held for target_hold_s (5 steps), dropped on the 6th.
    held = []
    for _ in range(7):
        sel = tracker.update(detections([[0.0]], valid=[[False]]), 0.0, "exact", 4.0)
        held.append(bool(sel.held[0]))
    assert held == [True] * 5 + [False] * 2
    assert sel.index[0] == -1 and math.isnan(sel.gap_m[0]) and math.isnan(sel.range_rate_mps[0])


def test_no_hold_when_target_hold_is_zero():
    tracker = TargetTracker(1, SensorParams(target_hold_s=0.0), DT)
    tracker.update(detections([[40.0]]), 0.0, "exact", 4.0)
    sel = tracker.update(detections([[0.0]], valid=[[False]]), 0.0, "exact", 4.0)
    assert sel.index[0] == -1 and not sel.held[0]


def test_held_target_is_not_stolen_by_a_farther_vehicle_but_a_cut_in_wins():
    tracker = TargetTracker(2, SensorParams(), DT)
    # Column 0: the target at 40 m; column 1: a vehicle at 90 m (ego 0) or 20 m (ego 1).
    tracker.update(detections([[40.0, 90.0], [40.0, 90.0]]), 0.0, "exact", 4.0)
    sel = tracker.update(
        detections([[0.0, 90.0], [0.0, 20.0]], valid=[[False, True], [False, True]]),
        0.0,
        "exact",
        4.0,
    )
    assert sel.index.tolist() == [0, 1]
    assert sel.held.tolist() == [True, False]


def test_a_target_that_leaves_the_corridor_is_let_go_at_once():
    tracker = TargetTracker(1, SensorParams(), DT)
    tracker.update(detections([[40.0]]), 0.0, "exact", 4.0)
    # Still detected, but 3 m to the left now (a cut-out): no hold.
    sel = tracker.update(detections([[40.0]], bearings=[[math.asin(3 / 40)]]), 0.0, "exact", 4.0)
    assert sel.index[0] == -1 and not sel.held[0]


def test_held_prediction_uses_the_ego_speed_when_given():
    tracker = TargetTracker(1, SensorParams(), DT)
    # Ego 20 m/s, target closing at -5 m/s: the target drives at 15 m/s.
    tracker.update(detections([[30.0]], rates=[[-5.0]]), 0.0, "exact", 4.0, ego_speed_mps=[20.0])
    # During the dropout the ego has braked to 15 m/s: the gap no longer closes.
    sel = tracker.update(
        detections([[0.0]], valid=[[False]]), 0.0, "exact", 4.0, ego_speed_mps=[15.0]
    )
    assert sel.held[0]
    assert sel.range_rate_mps[0] == pytest.approx(0.0)
    assert sel.gap_m[0] == pytest.approx(30.0)


def test_target_followed_by_id_when_columns_move():
    tracker = TargetTracker(1, SensorParams(), DT)
    sel = tracker.update(detections([[40.0, 90.0]]), 0.0, "exact", 4.0, object_ids=["a", "b"])
    assert sel.index[0] == 0
    # Next step the caller's arrays are reordered and grown; "a" drops out.
    sel = tracker.update(
        detections([[70.0, 0.0, 90.0]], valid=[[True, False, True]]),
        0.0,
        "exact",
        4.0,
        object_ids=["c", "a", "b"],
    )
    assert sel.held[0] and sel.index[0] == 1  # still "a", now column 1
    # "a" is gone from the arrays: it is dropped, and the nearest other vehicle is taken.
    sel = tracker.update(detections([[70.0, 90.0]]), 0.0, "exact", 4.0, object_ids=["c", "b"])
    assert not sel.held[0] and sel.index[0] == 0
    with pytest.raises(ValueError, match="object_ids"):
        tracker.update(detections([[70.0, 90.0]]), 0.0, "exact", 4.0, object_ids=["c"])


def test_faulty_inputs_never_give_a_non_finite_target():
    tracker = TargetTracker(3, SensorParams(), DT)
    det = detections([[40.0], [np.inf], [50.0]], valid=[[True], [True], [True]])
    sel = tracker.update(det, np.array([np.nan, 0.0, 1e30]), "paper", 4.0)
    for i in np.flatnonzero(sel.index >= 0):
        assert np.isfinite(sel.gap_m[i]) and np.isfinite(sel.range_rate_mps[i])
    assert sel.index[0] == 0  # a NaN curvature reads as a straight road
    assert sel.index[1] == -1  # an infinite range is not a target


def vehicles_on_arc(radius_m, arcs_m, offsets_m, length_m=5.0, width_m=1.8):
    """SUMO-like vehicles on a curve (the ego's path circle through the origin, heading +x).

    ``arcs_m`` is the arc length of each vehicle's *rear* bumper along the ego's path, so that a
    same-lane leader at arc ``s`` is ``s`` ahead bumper to bumper. Returns front-bumper
    positions and headings.
    """
    arcs = np.asarray(arcs_m, dtype=float) + length_m  # front bumper
    a = arcs / radius_m
    r = radius_m - np.asarray(offsets_m, dtype=float)
    xy = np.column_stack([r * np.sin(a), radius_m - r * np.cos(a)])
    return xy, a, np.full(len(arcs), length_m), np.full(len(arcs), width_m)


@pytest.mark.parametrize("radius_m", [250.0, -250.0])
def test_paper_curve_scene_through_radar_and_tracker(radius_m):
    """Paper 5.3 with the emulated radar and the tracker, in the mid-run configuration.

    Leader 1 is 60 m ahead in the ego's lane; the slower leader 2, overtaken by leader 1, is
    45 m ahead in the outer lane, where the outer lane crosses the straight-line corridor.
    """
    lane_w = 4.0
    outer = -math.copysign(lane_w, radius_m)
    xy, heading, length, width = vehicles_on_arc(radius_m, [60.0, 45.0], [0.0, outer])
    params = SensorParams()
    speed = np.array([10.0, 6.94])
    c = 1.0 / radius_m
    chosen = {}
    for mode in ("none", "paper", "exact"):
        tracker = TargetTracker(1, params, DT)
        det = radar(
            np.zeros((1, 2)), [0.0], [10.0], xy, heading, speed, length, width, params,
            np.random.default_rng(0),
        )  # fmt: skip
        assert det.valid.all()  # both are within range and field of view
        sel = tracker.update(det, [c], mode, lane_w, ego_speed_mps=[10.0], object_ids=["l1", "l2"])
        chosen[mode] = int(sel.index[0])
        if mode != "none":
            # The radar sees the nearest rear corner, up to half a width off the lane centre.
            assert abs(sel.lateral_m[0]) <= width[0] / 2 + 0.05
            assert sel.gap_m[0] == pytest.approx(60.0, abs=0.5)
    assert chosen == {"none": 1, "paper": 0, "exact": 0}


# --- summaries ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("ids", "switches"),
    [
        ([], 0),
        ([None, None], 0),
        (["a", "a", "a"], 0),
        ([None, "a", "a", None], 0),  # acquiring and losing are not switches
        (["a", None, None, "a"], 0),  # the same vehicle re-acquired
        (["a", "b"], 1),
        (["a", None, "b"], 1),  # lost, then a different one: counts
        (["a", "b", "a"], 2),
        (["a", "b", "b", None, "b", "c"], 2),
        (["a", float("nan"), "", "a"], 0),  # NaN and "" (a CSV round trip) mean no target
    ],
)
def test_count_target_switches(ids, switches):
    assert count_target_switches(ids) == switches


def test_target_agreement():
    truth = ["a", "a", None, None, "b", "b"]
    sel = ["a", None, None, "c", "b", "a"]
    # agree: a/a, None/None, b/b; disagree: None/a (missed), c/None (phantom), a/b (wrong).
    assert target_agreement(sel, truth) == pytest.approx(3 / 6)
    assert target_agreement(truth, truth) == 1.0
    assert target_agreement([float("nan"), ""], [None, None]) == 1.0
    assert math.isnan(target_agreement([], []))
    with pytest.raises(ValueError, match="truth"):
        target_agreement(["a"], ["a", "b"])
