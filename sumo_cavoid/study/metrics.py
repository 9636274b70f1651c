"""Run summaries (docs/outputs.md section 2): safety, comfort and target-selection figures of a run.

Safety figures use SUMO's ground truth (its lane leader), not what the controller perceived, so a
controller that misjudges the gap is scored on what really happened.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from sumo_cavoid.control.actuation import Pedal
from sumo_cavoid.control.comfort import comfort_exceed_share
from sumo_cavoid.control.targeting import count_target_switches, target_agreement
from sumo_cavoid.run.loop import EGO_ID, RunResult


def _finite_or_none(x: float) -> float | None:
    """JSON has no infinity: an absent figure (no conflict, no leader) is written as null."""
    x = float(x)
    return x if math.isfinite(x) else None


def ego_series(ts: pd.DataFrame, vehicle: str = EGO_ID) -> pd.DataFrame:
    return ts[ts["vehicle"] == vehicle].reset_index(drop=True)


def time_to_speed(ego: pd.DataFrame, target_mps: float, tol_mps: float = 0.5) -> float:
    """First time the ego's speed is within ``tol_mps`` of ``target_mps`` (NaN: never)."""
    hit = np.flatnonzero(np.abs(ego["speed_mps"].to_numpy() - target_mps) <= tol_mps)
    return float(ego["time_s"].iloc[hit[0]]) if hit.size else math.nan


TET_TTC_S = 3.0  # time-exposed TTC threshold, as the SSM device's TTC threshold


def _leader_speed(rows: pd.DataFrame, ts: pd.DataFrame) -> np.ndarray:
    """Speed of each row's ground-truth lane leader at the same instant (NaN: none)."""
    others = ts[["time_s", "vehicle", "speed_mps"]].rename(
        columns={"vehicle": "leader", "speed_mps": "lead_v"}
    )
    joined = rows[["time_s", "leader"]].merge(others, on=["time_s", "leader"], how="left")
    return joined["lead_v"].to_numpy(dtype=float)


def fleet_summary(ts: pd.DataFrame, driven: tuple[str, ...], dt_s: float) -> dict[str, Any]:
    """Traffic-level safety over every driven vehicle (the ego, the other controlled ones and
    those SUMO's models drive), from SUMO's ground truth.

    ``fleet_tet_s`` is the time-exposed TTC (Minderhoud and Bovy, 2001): vehicle-seconds spent
    with a time to collision below ``TET_TTC_S`` to the lane leader.
    """
    rows = ts[ts["vehicle"].isin(driven)]
    if rows.empty:
        return {"fleet_vehicles": 0, "fleet_min_gap_m": None, "fleet_min_ttc_s": None,
                "fleet_tet_s": 0.0, "fleet_max_decel_mps2": 0.0}  # fmt: skip
    gap = rows["leader_gap_m"].to_numpy(dtype=float)
    closing = rows["speed_mps"].to_numpy(dtype=float) - _leader_speed(rows, ts)
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing > 0, np.maximum(gap, 0.0) / closing, np.inf)
    ttc = ttc[np.isfinite(ttc)]
    accel = rows["accel_mps2"].to_numpy(dtype=float)
    return {
        "fleet_vehicles": int(rows["vehicle"].nunique()),
        "fleet_min_gap_m": _finite_or_none(np.nanmin(gap)) if np.isfinite(gap).any() else None,
        "fleet_min_ttc_s": _finite_or_none(ttc.min()) if ttc.size else None,
        "fleet_tet_s": float(np.count_nonzero(ttc < TET_TTC_S) * dt_s),
        "fleet_max_decel_mps2": float(max(0.0, -np.nanmin(accel))) if accel.size else 0.0,
    }


def summary(result: RunResult) -> dict[str, Any]:
    """The summary.json figures of one run."""
    sc = result.scenario
    ts = result.timeseries
    ego = ego_series(ts)
    dt = sc.step_s
    speed = ego["speed_mps"].to_numpy(dtype=float)
    accel = ego["accel_mps2"].to_numpy(dtype=float)
    truth_gap = ego["leader_gap_m"].to_numpy(dtype=float)
    leaders = ego["leader"].to_numpy(dtype=object)
    leader_speed = _leader_speed(ego, ts) if len(ego) else np.full(0, np.nan)
    closing = speed - leader_speed
    with np.errstate(divide="ignore", invalid="ignore"):
        # a gap at or below 0 is contact (after a collision SUMO lets bodies overlap): TTC 0
        ttc = np.where(closing > 0, np.maximum(truth_gap, 0.0) / closing, np.inf)
    ttc = ttc[np.isfinite(ttc)]
    jerk = np.abs(np.diff(accel)) / dt if accel.size > 1 else np.zeros(1)
    targets = [None if t is None or (isinstance(t, float) and math.isnan(t)) else t
               for t in ego["target"].tolist()]  # fmt: skip
    truth = [None if t is None else t for t in leaders.tolist()]
    out: dict[str, Any] = {
        "scenario": sc.name,
        "controller": sc.ego.controller,
        "compensation": sc.ego.compensation if sc.ego.controller == "cavoid" else None,
        "actuation": sc.ego.actuation if sc.ego.controller == "cavoid" else None,
        "mu": sc.mu,
        "collisions": len(result.collisions),
        "min_gap_m": _finite_or_none(np.nanmin(truth_gap))
        if np.isfinite(truth_gap).any()
        else None,
        "min_ttc_s": _finite_or_none(ttc.min()) if ttc.size else None,
        "max_decel_mps2": float(max(0.0, -accel.min())) if accel.size else 0.0,
        "max_accel_mps2": float(max(0.0, accel.max())) if accel.size else 0.0,
        "max_jerk_mps3": float(jerk.max()),
        "target_switches": count_target_switches(targets),
        "target_agreement": target_agreement(targets, truth),
        "final_gap_m": _finite_or_none(truth_gap[-1]) if len(ego) else None,
        # leader minus ego, negative while the ego is faster (docs/outputs.md section 2)
        "final_speed_diff_mps": _finite_or_none(leader_speed[-1] - speed[-1]) if len(ego) else None,
        "final_speed_mps": float(speed[-1]) if len(ego) else None,
        "comfort_exceed_share": comfort_exceed_share(speed, accel, dt),
        "pedal_switches": None,
        "rms_accel_error_mps2": None,
        **{k: _finite_or_none(v) for k, v in result.ssm.items()},
        "first_collision_s": result.collisions[0].time_s if result.collisions else None,
        "ended_early": result.ended_early,
        "wall_s": round(result.wall_s, 3),
    }
    out["ssm_conflicts"] = int(result.ssm.get("ssm_conflicts", 0))
    out |= fleet_summary(ts, result.driven, dt)
    if ego["throttle_pct"].notna().any():
        out["pedal_switches"] = pedal_switches(
            ego["throttle_pct"].fillna(0).to_numpy(), ego["brake_mpa"].fillna(0).to_numpy()
        )
    a_des = ego["a_des_mps2"].to_numpy(dtype=float)
    if np.isfinite(a_des).any() and len(a_des) > 1:
        # a_des at step k is realised over step k, which SUMO reports at step k + 1
        out["rms_accel_error_mps2"] = rms_tracking_error(a_des[:-1], accel[1:])
    return out


def pedal_switches(throttle_pct: ArrayLike, brake_mpa: ArrayLike) -> int:
    """How often a time series changes between throttle and brake.

    A step with neither pedal applied (both 0 or NaN) keeps the last pedal, so coasting between
    two brake applications is not a switch. A step with both applied counts as brake (a brake
    override, as production cars implement it).
    """
    throttle_on = np.nan_to_num(np.asarray(throttle_pct, dtype=float), nan=0.0) > 0
    brake_on = np.nan_to_num(np.asarray(brake_mpa, dtype=float), nan=0.0) > 0
    engaged = np.where(brake_on, Pedal.BRAKE, np.where(throttle_on, Pedal.THROTTLE, -1))
    engaged = engaged[engaged >= 0]
    return int(np.count_nonzero(np.diff(engaged)))


def rms_tracking_error(a_des_mps2: ArrayLike, a_real_mps2: ArrayLike) -> float:
    """Root mean square of ``a_des - a_real`` over the steps where both are finite (NaN if none)."""
    diff = np.asarray(a_des_mps2, dtype=float) - np.asarray(a_real_mps2, dtype=float)
    diff = diff[np.isfinite(diff)]
    return float(np.sqrt(np.mean(diff**2))) if diff.size else math.nan
