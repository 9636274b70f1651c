"""A study's measures by class (controlled, other), reduced as the run goes (docs/studies.md
section 5): running sums and extremes, and per-vehicle state only for the vehicles on the road, so
memory does not grow with the run's length.

Rear-end figures use SUMO's lane leader (ground truth) within the study's leader range: the time
to collision ``gap / (v - v_leader)`` while closing in; TET (Minderhoud and Bovy, 2001) is the
vehicle-time spent below the threshold, TIT the integral of how far below. A hard-braking event is
a stretch of steps with a deceleration beyond the threshold, counted once when it begins.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit

from sumo_cavoid.run import stream
from sumo_cavoid.run import study as run
from sumo_cavoid.run.study import StudyRun, StudyStep
from sumo_cavoid.scenario.study import Study

CLASSES = ("controlled", "other")
COLLISIONS_LISTED = 1000  # the summary lists at most this many collisions (all are counted)


HEADWAY_BIN_S = 0.1  # the time-headway histogram's bins: fixed, so runs pool and compare
HEADWAY_MAX_S = 10.0  # longer headways fall into one overflow bin
HEADWAY_BINS = round(HEADWAY_MAX_S / HEADWAY_BIN_S)
HEADWAY_MIN_SPEED_MPS = 1.0  # a queue's crawling or stopped followers have no useful headway
HEADWAY_PERCENTILES = (10, 50, 90)
# SUMO's SSM encounter types (MSDevice_SSM::EncounterType)
SSM_MERGING = frozenset(range(5, 9))
SSM_CROSSING = frozenset(range(9, 12))


@dataclass
class _Sums:
    vehicles: int = 0
    arrived: int = 0
    distance_m: float = 0.0
    time_s: float = 0.0  # vehicle-seconds on the road
    collisions_as_follower: int = 0
    collisions_as_leader: int = 0
    tet_s: float = 0.0
    tit_s2: float = 0.0
    min_ttc_s: float = math.inf
    max_drac_mps2: float = 0.0
    drac_exposure_s: float = 0.0
    hard_brakes: int = 0
    max_decel_mps2: float = 0.0
    emergency_brakes: int | None = 0  # SUMO's own warnings ("performs emergency braking")
    lane_changes: int = 0
    trips: int = 0
    travel_time_s: float = 0.0
    delay_s: float = 0.0
    headway: np.ndarray = field(default_factory=lambda: np.zeros(HEADWAY_BINS + 1, dtype=np.int64))
    ssm: dict[str, Any] | None = None  # conflicts by kind, and the extremes (None: no device)


_EMERGENCY = re.compile(r"Warning: Vehicle '(.+?)' performs emergency braking")
_STEP_SUMS = ("distance_m", "time_s", "tet_s", "tit_s2", "drac_exposure_s")
_STEP_COUNTS = ("hard_brakes", "lane_changes")


@njit(cache=True, nogil=True)
def _step_sums(
    cls, v, accel, gap, v_leader, ttc_threshold, drac_threshold, dt,
    distance, time, tet, tit, drac_exposure, min_ttc, max_drac, max_decel, headway,
):  # pragma: no cover (compiled)  # fmt: skip
    """One step's rear-end and headway sums, by class ``cls`` (0 controlled, 1 other), in
    place: TTC ``gap / (v - v_leader)`` and DRAC ``(v - v_leader)^2 / (2 gap)`` while closing
    in (NaN: no leader), the headway ``gap / v`` of moving followers in its fixed bins, the
    largest deceleration."""
    for k in range(v.size):
        c = cls[k]
        distance[c] += v[k] * dt
        time[c] += dt
        max_decel[c] = max(max_decel[c], -accel[k])
        closing = v[k] - v_leader[k]
        if closing > 0.0:  # False for NaN: no leader
            g = max(gap[k], 0.0)
            ttc = g / closing
            if ttc < ttc_threshold:
                tet[c] += dt
                tit[c] += (ttc_threshold - ttc) * dt
            min_ttc[c] = min(min_ttc[c], ttc)
            if g > 0.0:  # in contact, DRAC has no value
                drac = closing * closing / (2.0 * g)
                max_drac[c] = max(max_drac[c], drac)
                if drac > drac_threshold:
                    drac_exposure[c] += dt
        if v[k] >= HEADWAY_MIN_SPEED_MPS and gap[k] >= 0.0:  # False for NaN
            headway[c, int(min(gap[k] / v[k] / HEADWAY_BIN_S, HEADWAY_BINS))] += 1


def _accumulators() -> dict[str, np.ndarray]:
    """Running sums and extremes of every step, per class (index 0 controlled, 1 other)."""
    acc = {k: np.zeros(2) for k in _STEP_SUMS}
    acc |= {k: np.zeros(2, dtype=np.int64) for k in _STEP_COUNTS}
    acc["min_ttc_s"] = np.full(2, np.inf)
    acc["max_drac_mps2"] = np.zeros(2)
    acc["max_decel_mps2"] = np.zeros(2)
    acc["headway"] = np.zeros((2, HEADWAY_BINS + 1), dtype=np.int64)
    return acc


@dataclass
class Measures:
    """Fed one :class:`StudyStep` per step (``__call__``); :meth:`summary` at the end."""

    study: Study
    sums: dict[str, _Sums] = field(default_factory=lambda: {c: _Sums() for c in CLASSES})
    controlled_ids: set[str] = field(default_factory=set)  # to class the tripinfo's vehicles
    collision_list: list[dict[str, Any]] = field(default_factory=list)
    collisions: int = 0
    teleports: int = 0
    _last: tuple[Any, np.ndarray, np.ndarray] | None = None  # world, lane ids, braking hard
    _acc: dict[str, np.ndarray] = field(default_factory=lambda: _accumulators())

    def __call__(self, step: StudyStep) -> None:
        m, world, dt = self.study.measures, step.world, self.study.step_s
        is_ctl = step.controlled
        for vid in step.departed:
            row = world.row(vid)
            if row >= 0:
                self.sums["controlled" if is_ctl[row] else "other"].vehicles += 1
                if is_ctl[row]:
                    self.controlled_ids.add(vid)
        for vid in step.arrived:
            self.sums["controlled" if vid in self.controlled_ids else "other"].arrived += 1
        self.teleports += step.teleports
        for c in step.collisions:
            self._collision(c)
        self._reduce(step, m, dt)

    def _reduce(self, step: StudyStep, m, dt: float) -> None:
        """The step's running sums, both classes at once (index 0 controlled, 1 other)."""
        world, acc = step.world, self._acc
        cls = (~step.controlled).astype(np.intp)
        _step_sums(
            cls, world.speed_mps, world.accel_mps2, step.leader_gap_m, step.leader_speed_mps,
            m.ttc_threshold_s, m.drac_threshold_mps2, dt, acc["distance_m"], acc["time_s"],
            acc["tet_s"], acc["tit_s2"], acc["drac_exposure_s"], acc["min_ttc_s"],
            acc["max_drac_mps2"], acc["max_decel_mps2"], acc["headway"],
        )  # fmt: skip
        hard = world.accel_mps2 < -m.hard_brake_mps2
        lanes = np.asarray(world.lane_id, dtype=object)
        began = hard
        if self._last is not None:  # compare with the same vehicles' previous step
            before, before_lanes, before_hard = self._last
            prev = np.arange(len(lanes)) if world.ids == before.ids else before.index(world.ids)
            seen = np.flatnonzero(prev >= 0)
            was = np.zeros(len(lanes), dtype=bool)
            was[seen] = before_hard[prev[seen]]
            began = hard & ~was
            for k in seen[lanes[seen] != before_lanes[prev[seen]]].tolist():
                # a change of lane within one edge is a lane change
                if before_lanes[prev[k]].rpartition("_")[0] == lanes[k].rpartition("_")[0]:
                    acc["lane_changes"][cls[k]] += 1
        self._last = (world, lanes, hard)
        if began.any():
            acc["hard_brakes"] += np.bincount(cls[began], minlength=2)

    def _collision(self, c) -> None:
        self.collisions += 1
        follower = "controlled" if c.collider in self.controlled_ids else "other"
        leader = "controlled" if c.victim in self.controlled_ids else "other"
        self.sums[follower].collisions_as_follower += 1
        self.sums[leader].collisions_as_leader += 1
        if len(self.collision_list) < COLLISIONS_LISTED:
            self.collision_list.append({
                "time_s": round(c.time_s, 6), "follower": c.collider, "leader": c.victim,
                "kind": c.kind, "follower_class": follower, "leader_class": leader,
            })  # fmt: skip

    def read_tripinfo(self, path: Path) -> None:
        """Travel times and delays of the vehicles that arrived (SUMO's tripinfo output)."""
        if not path.exists():
            return
        try:
            for _, el in ET.iterparse(path):
                if el.tag == "tripinfo":
                    s = self.sums["controlled" if el.get("id") in self.controlled_ids else "other"]
                    s.trips += 1
                    s.travel_time_s += float(el.get("duration", "nan"))
                    s.delay_s += float(el.get("timeLoss", "nan"))
                    el.clear()
        except ET.ParseError:  # a run cut short leaves the file unfinished
            pass

    def read_log(self, path: Path) -> None:
        """SUMO's emergency-braking warnings in its log, by the class of the vehicle braking
        (its own safe speed or a controller's command asked more than the type's decel)."""
        silenced = {"--no-warnings", "-W", "--aggregate-warnings"} & {
            o.split("=")[0] for o in self.study.options
        }
        if silenced or not path.exists():  # no count of SUMO's warnings: unknown, not 0
            for name in CLASSES:
                self.sums[name].emergency_brakes = None
            return
        with path.open(errors="replace") as log:
            for line in log:
                hit = _EMERGENCY.match(line)
                if hit:
                    cls = "controlled" if hit.group(1) in self.controlled_ids else "other"
                    self.sums[cls].emergency_brakes += 1

    def read_ssm(self, path: Path) -> None:
        """The conflicts SUMO's SSM device logged, by the class of the equipped vehicle (its
        ``ego``): all of them, the merging and the crossing ones, and their extremes."""
        for s in self.sums.values():
            s.ssm = {"conflicts": 0, "merging": 0, "crossing": 0, "min_ttc_s": math.inf,
                     "max_drac_mps2": 0.0, "min_pet_s": math.inf}  # fmt: skip
        if not path.exists():
            return
        try:
            for _, el in ET.iterparse(path):
                if el.tag != "conflict":
                    continue
                ssm = self.sums["controlled" if el.get("ego") in self.controlled_ids else "other"]
                ssm = ssm.ssm
                ssm["conflicts"] += 1
                kinds = _ssm_types(el)
                ssm["merging"] += bool(kinds & SSM_MERGING)
                ssm["crossing"] += bool(kinds & SSM_CROSSING)
                for tag, key, better in (("minTTC", "min_ttc_s", min),
                                         ("maxDRAC", "max_drac_mps2", max),
                                         ("PET", "min_pet_s", min)):  # fmt: skip
                    found = el.find(tag)
                    value = None if found is None else found.get("value")
                    if value not in (None, "NA", ""):
                        ssm[key] = better(ssm[key], float(value))
                el.clear()
        except ET.ParseError:  # a run cut short leaves the file unfinished
            pass

    def summary(self) -> dict[str, Any]:
        """The ``summary.json`` figures (docs/studies.md section 5)."""
        for k, name in enumerate(CLASSES):
            s = self.sums[name]
            for key in (*_STEP_SUMS, "min_ttc_s", "max_drac_mps2", "max_decel_mps2"):
                setattr(s, key, float(self._acc[key][k]))
            for key in _STEP_COUNTS:
                setattr(s, key, int(self._acc[key][k]))
            s.headway = self._acc["headway"][k].copy()
        by_class = {name: _class_summary(self.sums[name]) for name in CLASSES}
        total = {
            k: by_class["controlled"][k] + by_class["other"][k]
            for k in ("vehicles", "arrived", "vkm", "lane_changes")
        }
        return {
            "scenario": self.study.name,
            "controller": self.study.control.controller,
            "share": self.study.control.share,
            "seed": self.study.control.seed,
            "vehicles": total["vehicles"],
            "controlled": by_class["controlled"]["vehicles"],
            "arrived": total["arrived"],
            "collisions": self.collisions,
            "teleports": self.teleports,
            "emergency_brakes": None
            if self.sums["controlled"].emergency_brakes is None
            else sum(self.sums[name].emergency_brakes for name in CLASSES),
            "vkm": round(total["vkm"], 6),
            "lane_changes": total["lane_changes"],
            "ttc_threshold_s": self.study.measures.ttc_threshold_s,
            "drac_threshold_mps2": self.study.measures.drac_threshold_mps2,
            "by_class": by_class,
            "headway_histogram": {
                "bin_s": HEADWAY_BIN_S,
                "max_s": HEADWAY_MAX_S,
                "min_speed_mps": HEADWAY_MIN_SPEED_MPS,
                **{name: self.sums[name].headway.tolist() for name in CLASSES},
            },
            "collision_list": self.collision_list,
        }


def _ssm_types(conflict: ET.Element) -> set[int]:
    """The encounter types of an SSM conflict: at its extremes, and over its span if logged."""
    texts = [conflict.find(tag) for tag in ("minTTC", "maxDRAC", "PET")]
    values = [el.get("type", "") for el in texts if el is not None]
    span = conflict.find("typeSpan")
    values += (span.get("values", "") if span is not None else "").split()
    return {int(float(v)) for v in values if v not in ("", "NA")}


def headway_percentile(counts: np.ndarray, p: float) -> float | None:
    """The ``p``-th percentile of a headway histogram, linear within its bin (None: no sample,
    or it lies in the overflow bin beyond ``HEADWAY_MAX_S``)."""
    total = int(counts.sum())
    if total == 0:
        return None
    target = p / 100.0 * total
    cum = np.cumsum(counts)
    k = int(np.searchsorted(cum, target, side="left"))
    if k >= HEADWAY_BINS:
        return None
    below = cum[k] - counts[k]
    return (k + (target - below) / counts[k]) * HEADWAY_BIN_S


def _rounded(x: float, digits: int = 6) -> float | None:
    return round(x, digits) if math.isfinite(x) else None


def _class_summary(s: _Sums) -> dict[str, Any]:
    vkm = s.distance_m / 1000.0
    ssm = s.ssm
    out = {
        "vehicles": s.vehicles,
        "arrived": s.arrived,
        "vkm": round(vkm, 6),
        "collisions_as_follower": s.collisions_as_follower,
        "collisions_as_leader": s.collisions_as_leader,
        "tet_s": round(s.tet_s, 6),
        "tit_s2": round(s.tit_s2, 6),
        "min_ttc_s": _rounded(s.min_ttc_s),
        "max_drac_mps2": round(s.max_drac_mps2, 6),
        "drac_exposure_s": round(s.drac_exposure_s, 6),
        "ssm_conflicts": None if ssm is None else ssm["conflicts"],
        "ssm_merging_conflicts": None if ssm is None else ssm["merging"],
        "ssm_crossing_conflicts": None if ssm is None else ssm["crossing"],
        "ssm_min_ttc_s": None if ssm is None else _rounded(ssm["min_ttc_s"]),
        "ssm_max_drac_mps2": None if ssm is None else round(ssm["max_drac_mps2"], 6),
        "ssm_min_pet_s": None if ssm is None else _rounded(ssm["min_pet_s"]),
        "hard_brakes": s.hard_brakes,
        "hard_brakes_per_1000_vkm": round(s.hard_brakes / vkm * 1000.0, 6) if vkm > 0 else None,
        "max_decel_mps2": round(s.max_decel_mps2, 6),
        "emergency_brakes": s.emergency_brakes,
        "lane_changes": s.lane_changes,
        "mean_speed_mps": round(s.distance_m / s.time_s, 6) if s.time_s > 0 else None,
        "mean_travel_time_s": round(s.travel_time_s / s.trips, 6) if s.trips else None,
        "mean_delay_s": round(s.delay_s / s.trips, 6) if s.trips else None,
    }
    for p in HEADWAY_PERCENTILES:
        h = headway_percentile(s.headway, p)
        out[f"headway_p{p}_s"] = None if h is None else round(h, 6)
    return out


def run_study(
    study: Study,
    out_dir: Path,
    backend: str = "libsumo",
    progress=None,
    on_step=None,
) -> tuple[dict[str, Any], StudyRun]:
    """Run a study and publish ``out_dir/NAME/``: ``summary.json``, ``study.json`` (the study
    with every default filled in, and the tool's version), the time series its ``[output]``
    logs (``timeseries.parquet`` by default, the controlled vehicles), SUMO's ``tripinfo.xml``,
    ``sumo.log`` and, with the SSM device on, ``ssm.xml``. Returns the summary and how the run
    went."""
    from sumo_cavoid.sim.study import LOG_FILE, SSM_FILE, TRIPINFO_FILE
    from sumo_cavoid.study.results import publish_dir, write_json

    done: dict[str, Any] = {}

    def fill(tmp: Path) -> None:
        measures = Measures(study)
        writer = stream.file_sink(study, lambda: tmp)  # [output]: the controlled vehicles
        outcome = run.run(study, tmp, measures, backend=backend, progress=progress,
                          on_step=on_step, sinks=(writer,))  # fmt: skip
        measures.read_tripinfo(tmp / TRIPINFO_FILE)
        measures.read_log(tmp / LOG_FILE)
        if study.measures.ssm > 0:
            measures.read_ssm(tmp / SSM_FILE)
        summary = measures.summary() | {
            "end_s": round(outcome.end_s, 6), "wall_s": round(outcome.wall_s, 3),
        }  # fmt: skip
        write_json(tmp / "summary.json", summary)
        write_json(tmp / "study.json", {**study.resolved(), "version": _version()})
        done.update(summary=summary, outcome=outcome)

    publish_dir(out_dir / study.name, fill)
    return done["summary"], done["outcome"]


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sumo-cavoid")
    except PackageNotFoundError:
        return "unknown"
