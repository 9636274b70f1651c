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

from sumo_cavoid import sim
from sumo_cavoid.control.actuation import Pedal
from sumo_cavoid.control.comfort import _EXCEED_MARGIN, comfort_limits
from sumo_cavoid.control.targeting import _no_target, count_target_switches, target_agreement
from sumo_cavoid.run.loop import EGO_ID, RunResult
from sumo_cavoid.run.stream import (
    COLUMNS,
    FLOAT_ROWS,
    TEXT_COLUMNS,
    TEXT_ROWS,
    WORLD_COLUMNS,
    StepRows,
)
from sumo_cavoid.scenario import Scenario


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
CHUNK_STEPS = 2048  # steps gathered before they are reduced (memory: a chunk, not a run)


def _ttc(gap_m: np.ndarray, closing_mps: np.ndarray) -> np.ndarray:
    """Time to collision while closing; a gap at or below 0 is contact (SUMO lets bodies
    overlap after a collision): 0. Infinite while not closing or without a leader."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing_mps > 0, np.maximum(gap_m, 0.0) / closing_mps, np.inf)
    return np.where(np.isnan(ttc), np.inf, ttc)


def _min(current: float, values: np.ndarray) -> float:
    """``current`` lowered to the least finite value of ``values``."""
    values = values[np.isfinite(values)]
    return min(current, float(values.min())) if values.size else current


def _engaged(throttle_pct: ArrayLike, brake_mpa: ArrayLike) -> np.ndarray:
    """The pedal engaged at each step where one is (brake over throttle), see pedal_switches."""
    throttle_on = np.nan_to_num(np.asarray(throttle_pct, dtype=float), nan=0.0) > 0
    brake_on = np.nan_to_num(np.asarray(brake_mpa, dtype=float), nan=0.0) > 0
    engaged = np.where(brake_on, Pedal.BRAKE, np.where(throttle_on, Pedal.THROTTLE, -1))
    return engaged[engaged >= 0]


def _squares(a_des_mps2: ArrayLike, a_real_mps2: ArrayLike) -> tuple[float, int]:
    """Sum of ``(a_des - a_real)**2`` over the steps where both are finite, and their count."""
    diff = np.asarray(a_des_mps2, dtype=float) - np.asarray(a_real_mps2, dtype=float)
    diff = diff[np.isfinite(diff)]
    return float(np.sum(diff**2)), int(diff.size)


# The ego's summary inputs: rows of StepRows.floats, and columns of StepRows.world.
_EGO_FLOATS = tuple(FLOAT_ROWS.index(c) for c in (
    "leader_gap_m", "throttle_pct", "brake_mpa", "a_des_mps2", "leader_speed_mps"))  # fmt: skip
_SPEED, _ACCEL = WORLD_COLUMNS.index("speed_mps"), WORLD_COLUMNS.index("accel_mps2")
_TARGET, _LEADER = TEXT_ROWS.index("target"), TEXT_ROWS.index("leader")
_LEADER_GAP = FLOAT_ROWS.index("leader_gap_m")


class RunSummary:
    """The summary.json figures of a run (docs/outputs.md section 2), from running reductions.

    A sink of the loop (``run.stream.Sink``): each step is fed in as it happens, gathered for
    at most ``CHUNK_STEPS`` steps and reduced, so memory is bounded by the vehicles on the road,
    not by the run's duration. Every step of every vehicle counts, whatever ``[output]`` logs.
    A step costs a few scalar reads of the ego's row and references to its arrays; the work is
    done a chunk at a time, on whole arrays.
    """

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.dt = scenario.step_s
        self._ego: list[tuple[float, float, np.ndarray, np.ndarray]] = []
        self._fleet: list[StepRows] = []
        self._fleet_rows = 0
        self.steps = 0  # of the ego
        self.min_gap, self.min_ttc = math.inf, math.inf
        self.min_accel, self.max_accel, self.max_jerk = math.inf, -math.inf, 0.0
        self.switches, self.agree = 0, 0
        self.beyond, self.valid = 0, 0  # comfort samples
        self.pedals_logged, self.pedal_switches, self.pedal = False, 0, None
        self.a_des_logged, self.square_sum, self.squares = False, 0.0, 0
        self.prev_accel = self.prev_a_des = math.nan
        self.last_target: str | None = None
        self.final: tuple[float, float, float] | None = None  # gap, leader speed, speed
        self.fleet_min_gap, self.fleet_min_ttc = math.inf, math.inf
        self.fleet_tet_steps, self.fleet_min_accel, self.fleet_any = 0, math.inf, False

    def step(self, rows: StepRows) -> None:
        e = rows.ego_row
        if e >= 0:
            world = rows.world
            self._ego.append((world[_SPEED][e], world[_ACCEL][e], rows.floats[:, e],
                              rows.texts[:, e]))  # fmt: skip
            if len(self._ego) >= CHUNK_STEPS:
                self._reduce_ego()
        self._fleet.append(rows)
        self._fleet_rows += len(rows.driven)
        if self._fleet_rows >= CHUNK_STEPS * 8 or len(self._fleet) >= CHUNK_STEPS:
            self._reduce_fleet()

    def close(self, ok: bool = True) -> None:
        self._reduce_ego()
        self._reduce_fleet()

    def _reduce_ego(self) -> None:
        ego = self._ego
        if not ego:
            return
        self._ego = []
        speed, accel, floats, texts = zip(*ego, strict=True)
        v, a = np.array(speed, dtype=float), np.array(accel, dtype=float)
        gap, throttle, brake, a_des, lead_v = np.array(floats, dtype=float).T[list(_EGO_FLOATS)]
        texts = np.array(texts, dtype=object).reshape(-1, len(TEXT_ROWS)).T
        targets, leaders = texts[_TARGET].tolist(), texts[_LEADER].tolist()
        n = len(v)
        self.steps += n
        self.min_gap = _min(self.min_gap, gap)
        self.min_ttc = _min(self.min_ttc, _ttc(gap, v - lead_v))
        self.min_accel = min(self.min_accel, float(a.min()))
        self.max_accel = max(self.max_accel, float(a.max()))
        a_ext = np.concatenate(([self.prev_accel], a))  # the chunk and the step before it
        jerk = np.abs(np.diff(a_ext)) / self.dt
        if np.isfinite(jerk).any():
            self.max_jerk = max(self.max_jerk, float(np.nanmax(jerk)))
        # targets: the last target before the chunk carries a switch across its start
        self.switches += count_target_switches([self.last_target, *targets])
        self.last_target = next((t for t in reversed(targets) if not _no_target(t)),
                                self.last_target)  # fmt: skip
        # a share of n steps times n: the exact count of agreeing steps
        self.agree += round(target_agreement(targets, leaders) * n)
        # ISO 15622 (comfort_exceed_share): acceleration, deceleration, and jerk from the step
        # before (none before the first step)
        lim = comfort_limits(v)
        with np.errstate(invalid="ignore"):
            beyond = (a > lim.accel_mps2 + _EXCEED_MARGIN) | (-a > lim.decel_mps2 + _EXCEED_MARGIN)
            beyond |= jerk > lim.jerk_mps3 + _EXCEED_MARGIN
        valid = np.isfinite(v) & np.isfinite(a)
        self.beyond += int(np.count_nonzero(beyond & valid))
        self.valid += int(np.count_nonzero(valid))
        # pedals: the pedal engaged before the chunk carries a switch across its start
        if np.isfinite(throttle).any():
            self.pedals_logged = True
        engaged = _engaged(throttle, brake)
        if engaged.size:
            before = [] if self.pedal is None else [self.pedal]
            self.pedal_switches += int(np.count_nonzero(np.diff([*before, *engaged])))
            self.pedal = int(engaged[-1])
        # a_des at step k is realised over step k, which SUMO reports at step k + 1
        if np.isfinite(a_des).any():
            self.a_des_logged = True
        total, count = _squares(np.concatenate(([self.prev_a_des], a_des[:-1])), a)
        self.square_sum += total
        self.squares += count
        self.prev_accel, self.prev_a_des = float(a[-1]), float(a_des[-1])
        self.final = (float(gap[-1]), float(lead_v[-1]), float(v[-1]))

    def _reduce_fleet(self) -> None:
        steps, self._fleet, self._fleet_rows = self._fleet, [], 0
        if not steps:
            return
        driven = np.concatenate([r.driven for r in steps])
        if not driven.any():
            return
        floats = np.concatenate([r.floats for r in steps], axis=1)
        gap, lead_v = floats[_LEADER_GAP][driven], floats[-1][driven]
        speed, accel = (
            np.concatenate([r.world[c] for r in steps])[driven] for c in (_SPEED, _ACCEL)
        )
        closing = speed - lead_v
        self.fleet_any = True
        self.fleet_min_gap = _min(self.fleet_min_gap, gap)
        ttc = _ttc(gap, closing)
        self.fleet_min_ttc = _min(self.fleet_min_ttc, ttc)
        self.fleet_tet_steps += int(np.count_nonzero(ttc < TET_TTC_S))
        self.fleet_min_accel = _min(self.fleet_min_accel, accel)

    def figures(
        self,
        collisions: tuple[sim.Collision, ...],
        ssm: dict[str, float],
        wall_s: float,
        ended_early: bool,
        driven: tuple[str, ...],
    ) -> dict[str, Any]:
        """The summary.json object, once the run has ended (after :meth:`close`)."""
        sc = self.scenario
        cavoid = sc.ego.controller == "cavoid"
        gap, lead_v, speed = self.final if self.final else (math.nan, math.nan, math.nan)
        n = self.steps
        out: dict[str, Any] = {
            "scenario": sc.name,
            "controller": sc.ego.controller,
            "compensation": sc.ego.compensation if cavoid else None,
            "actuation": sc.ego.actuation if cavoid else None,
            "mu": sc.mu,
            "collisions": len(collisions),
            "min_gap_m": _finite_or_none(self.min_gap),
            "min_ttc_s": _finite_or_none(self.min_ttc),
            "max_decel_mps2": max(0.0, -self.min_accel) if n else 0.0,
            "max_accel_mps2": max(0.0, self.max_accel) if n else 0.0,
            "max_jerk_mps3": self.max_jerk,
            "target_switches": self.switches,
            "target_agreement": self.agree / n if n else math.nan,
            "final_gap_m": _finite_or_none(gap) if n else None,
            # leader minus ego, negative while the ego is faster (docs/outputs.md section 2)
            "final_speed_diff_mps": _finite_or_none(lead_v - speed) if n else None,
            "final_speed_mps": speed if n else None,
            "comfort_exceed_share": self.beyond / self.valid if self.valid else 0.0,
            "pedal_switches": self.pedal_switches if self.pedals_logged else None,
            "rms_accel_error_mps2": None,
            **{k: _finite_or_none(v) for k, v in ssm.items()},
            "first_collision_s": collisions[0].time_s if collisions else None,
            "ended_early": ended_early,
            "wall_s": round(wall_s, 3),
        }
        out["ssm_conflicts"] = int(ssm.get("ssm_conflicts", 0))
        out |= {
            "fleet_vehicles": len(driven) if self.fleet_any else 0,
            "fleet_min_gap_m": _finite_or_none(self.fleet_min_gap),
            "fleet_min_ttc_s": _finite_or_none(self.fleet_min_ttc),
            "fleet_tet_s": float(self.fleet_tet_steps * self.dt),
            "fleet_max_decel_mps2": max(0.0, -self.fleet_min_accel) if self.fleet_any else 0.0,
        }
        if self.a_des_logged and n > 1:
            rms = math.sqrt(self.square_sum / self.squares) if self.squares else math.nan
            out["rms_accel_error_mps2"] = rms
        return out


def summary(result: RunResult) -> dict[str, Any]:
    """The summary.json figures of a run kept in memory: its time series fed to
    :class:`RunSummary` step by step (the figures of the vehicles and steps it logged)."""
    ts = result.timeseries
    if ts is None:
        raise ValueError("this run's steps went to its sinks; a RunSummary among them has them")
    reducer = RunSummary(result.scenario)
    lead_v = _leader_speed(ts)
    vehicles = ts["vehicle"].to_numpy(dtype=object)
    driven = np.isin(vehicles, np.array(result.driven, dtype=object))
    columns = {c: ts[c].to_numpy(dtype=object if c in TEXT_COLUMNS else None) for c in COLUMNS}
    for c in ("target", "leader"):
        columns[c] = np.where(pd.isna(columns[c]), None, columns[c])
    world = [columns[c] for c in WORLD_COLUMNS]
    floats = np.array([columns[c] for c in FLOAT_ROWS[:-1]] + [lead_v], dtype=float)
    texts = np.array([columns[c] for c in TEXT_ROWS], dtype=object)
    for k, (t, rows) in enumerate(sorted(ts.groupby("time_s").indices.items())):
        ego = np.flatnonzero(vehicles[rows] == EGO_ID)
        reducer.step(StepRows(
            k, float(t), tuple(w[rows] for w in world), floats[:, rows], texts[:, rows],
            driven[rows], driven[rows], int(ego[0]) if ego.size else -1,
        ))  # fmt: skip
    reducer.close()
    return reducer.figures(
        result.collisions, result.ssm, result.wall_s, result.ended_early, result.driven
    )


def _leader_speed(ts: pd.DataFrame) -> np.ndarray:
    """Speed of each row's ground-truth lane leader at the same instant (NaN: none)."""
    others = ts[["time_s", "vehicle", "speed_mps"]].rename(
        columns={"vehicle": "leader", "speed_mps": "lead_v"}
    )
    joined = ts[["time_s", "leader"]].merge(others, on=["time_s", "leader"], how="left")
    return joined["lead_v"].to_numpy(dtype=float)


def pedal_switches(throttle_pct: ArrayLike, brake_mpa: ArrayLike) -> int:
    """How often a time series changes between throttle and brake.

    A step with neither pedal applied (both 0 or NaN) keeps the last pedal, so coasting between
    two brake applications is not a switch. A step with both applied counts as brake (a brake
    override, as production cars implement it).
    """
    return int(np.count_nonzero(np.diff(_engaged(throttle_pct, brake_mpa))))


def rms_tracking_error(a_des_mps2: ArrayLike, a_real_mps2: ArrayLike) -> float:
    """Root mean square of ``a_des - a_real`` over the steps where both are finite (NaN if none)."""
    total, count = _squares(a_des_mps2, a_real_mps2)
    return math.sqrt(total / count) if count else math.nan
