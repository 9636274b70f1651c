"""summary.json figures computed by hand from a small time series (no SUMO needed)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from sumo_cavoid import scenario, sim
from sumo_cavoid.run import loop
from sumo_cavoid.study import metrics
from tests.conftest import straight_scenario


def result_of(
    tmp_path, ego: dict, lead_speed: float, collisions=(), driven=("ego",)
) -> loop.RunResult:
    sc = scenario.load(straight_scenario(tmp_path, "m"))
    steps = len(ego["speed_mps"])
    columns = loop.BASE_COLUMNS + loop.CONTROL_COLUMNS + loop.EXTRA_COLUMNS
    rows = []
    for k in range(steps):
        base = {c: np.nan for c in columns}
        rows.append({**base, "time_s": round(0.1 * k, 9), "vehicle": "ego",
                     **{c: v[k] for c, v in ego.items()}})  # fmt: skip
        rows.append({**base, "time_s": round(0.1 * k, 9), "vehicle": "lead",
                     "speed_mps": lead_speed, "accel_mps2": 0.0})  # fmt: skip
    frame = pd.DataFrame(rows, columns=list(columns))
    for c in ("target", "mode", "leader"):  # as loop logs them: objects, None for none
        frame[c] = pd.Series([None if v is None or v != v else v for v in frame[c]], dtype=object)
    return loop.RunResult(sc, frame, tuple(collisions), {}, 0.0, False, tuple(driven))


EGO = {
    "speed_mps": [20.0, 20.0, 19.0, 18.0, 18.0],
    "accel_mps2": [0.0, 0.0, -10.0, -10.0, 0.0],
    "a_des_mps2": [0.0, -10.0, -10.0, 0.0, 0.0],
    "leader_gap_m": [30.0, 29.0, 28.0, 27.1, 26.3],
    "leader": ["lead"] * 5,
    "target": [None, "lead", "lead", "other", "other"],
}


def check_hand_figures(s: dict) -> None:
    assert s["min_gap_m"] == 26.3
    # closing 10, 10, 9, 8, 8 m/s: TTC 3.0, 2.9, 3.11, 3.39, 3.29 s
    assert s["min_ttc_s"] == pytest.approx(2.9)
    assert s["max_decel_mps2"] == 10.0 and s["max_accel_mps2"] == 0.0
    assert s["max_jerk_mps3"] == pytest.approx(10.0 / 0.1)
    # None -> lead is acquiring a target (no switch), lead -> other is one
    assert s["target_switches"] == 1
    assert s["target_agreement"] == pytest.approx(2 / 5)  # steps 1 and 2 pick SUMO's leader
    assert s["final_gap_m"] == 26.3
    assert s["final_speed_diff_mps"] == pytest.approx(10.0 - 18.0)  # leader minus ego
    assert s["final_speed_mps"] == 18.0
    # beyond ISO 15622: -10 m/s^2 at samples 2 and 3 (decel limit ~3.6), a jump of 100 m/s^3
    # into samples 2 and 4 (jerk limit 2.5): samples 2, 3, 4 of 5
    assert s["comfort_exceed_share"] == pytest.approx(3 / 5)
    # a_des at step k is realised over step k and reported at k + 1: here exactly
    assert s["rms_accel_error_mps2"] == pytest.approx(0.0)
    assert s["collisions"] == 0 and s["first_collision_s"] is None


def test_summary_figures_by_hand(tmp_path):
    s = metrics.summary(result_of(tmp_path, EGO, lead_speed=10.0))
    check_hand_figures(s)
    assert s["pedal_switches"] is None  # no pedals logged


@pytest.mark.parametrize("chunk", [1, 2, 3])
def test_figures_do_not_depend_on_how_the_steps_are_chunked(tmp_path, monkeypatch, chunk):
    """Reduced a few steps at a time, what crosses a chunk's start (the last target, the last
    pedal, the step before for jerk and for a_des) still counts."""
    monkeypatch.setattr(metrics, "CHUNK_STEPS", chunk)
    # throttle, brake, neither (keeps the brake), throttle, brake: 3 switches
    ego = {**EGO, "throttle_pct": [10.0, 0.0, 0.0, 5.0, np.nan],
           "brake_mpa": [0.0, 1.0, 0.0, 0.0, 2.0]}  # fmt: skip
    s = metrics.summary(result_of(tmp_path, ego, lead_speed=10.0, driven=("ego", "lead")))
    check_hand_figures(s)
    assert s["pedal_switches"] == 3
    assert s["fleet_vehicles"] == 2 and s["fleet_tet_s"] == pytest.approx(0.1)
    assert s["fleet_min_ttc_s"] == pytest.approx(2.9) and s["fleet_max_decel_mps2"] == 10.0


def test_contact_gives_zero_ttc_and_the_first_collision_time(tmp_path):
    ego = {**EGO, "leader_gap_m": [3.0, 1.0, -0.5, -1.5, -2.5]}
    hit = sim.Collision(0.2, "ego", "lead", "collision")
    s = metrics.summary(result_of(tmp_path, ego, lead_speed=10.0, collisions=[hit]))
    assert s["min_ttc_s"] == 0.0  # overlapping bodies are contact, not a negative TTC
    assert s["min_gap_m"] == -2.5
    assert s["collisions"] == 1 and s["first_collision_s"] == 0.2


def test_no_leader_gives_nulls(tmp_path):
    ego = {**EGO, "leader_gap_m": [np.nan] * 5, "leader": [None] * 5, "target": [None] * 5}
    s = metrics.summary(result_of(tmp_path, ego, lead_speed=10.0))
    assert s["min_gap_m"] is None and s["min_ttc_s"] is None and s["final_gap_m"] is None
    assert s["final_speed_diff_mps"] is None
    assert s["target_agreement"] == 1.0  # no leader and no target is right


def test_fleet_figures_over_every_driven_vehicle(tmp_path):
    """The lead is driven too (no leader of its own): the fleet's extremes are the ego's, and
    the time-exposed TTC counts the one step below 3 s (TTC 2.9 s at t = 0.1 s; 3.0 is not)."""
    s = metrics.summary(result_of(tmp_path, EGO, lead_speed=10.0, driven=("ego", "lead")))
    assert s["fleet_vehicles"] == 2
    assert s["fleet_min_gap_m"] == 26.3 and s["fleet_min_ttc_s"] == pytest.approx(2.9)
    assert s["fleet_tet_s"] == pytest.approx(0.1)
    assert s["fleet_max_decel_mps2"] == 10.0
    # profile-driven vehicles are not part of the fleet
    s = metrics.summary(result_of(tmp_path, EGO, lead_speed=10.0, driven=("ego",)))
    assert s["fleet_vehicles"] == 1
