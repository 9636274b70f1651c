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
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sumo_cavoid.run import study as run
from sumo_cavoid.run.study import StudyRun, StudyStep
from sumo_cavoid.scenario.study import Study

CLASSES = ("controlled", "other")
COLLISIONS_LISTED = 1000  # the summary lists at most this many collisions (all are counted)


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
    hard_brakes: int = 0
    lane_changes: int = 0
    trips: int = 0
    travel_time_s: float = 0.0
    delay_s: float = 0.0


@dataclass
class Measures:
    """Fed one :class:`StudyStep` per step (``__call__``); :meth:`summary` at the end."""

    study: Study
    sums: dict[str, _Sums] = field(default_factory=lambda: {c: _Sums() for c in CLASSES})
    controlled_ids: set[str] = field(default_factory=set)  # to class the tripinfo's vehicles
    collision_list: list[dict[str, Any]] = field(default_factory=list)
    collisions: int = 0
    teleports: int = 0
    _braking: set[str] = field(default_factory=set)  # on the road and braking hard now
    _lane: dict[str, str] = field(default_factory=dict)  # lane of every vehicle on the road

    def __call__(self, step: StudyStep) -> None:
        m, world, dt = self.study.measures, step.world, self.study.step_s
        is_ctl = step.controlled
        ids = world.ids
        for vid in step.departed:
            if vid in world.id_set:
                self.sums["controlled" if is_ctl[world.row(vid)] else "other"].vehicles += 1
        self.controlled_ids.update(np.asarray(ids, dtype=object)[is_ctl].tolist())
        for vid in step.arrived:
            self.sums["controlled" if vid in self.controlled_ids else "other"].arrived += 1
            self._braking.discard(vid)
            self._lane.pop(vid, None)
        self.teleports += step.teleports
        for c in step.collisions:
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
        closing = world.speed_mps - step.leader_speed_mps
        with np.errstate(divide="ignore", invalid="ignore"):
            ttc = np.where(closing > 0, np.maximum(step.leader_gap_m, 0.0) / closing, np.inf)
        ttc = np.where(np.isnan(ttc), np.inf, ttc)
        hard = world.accel_mps2 < -m.hard_brake_mps2
        lanes = world.lane_id
        changed = np.zeros(len(ids), dtype=bool)
        for k, vid in enumerate(ids):  # a change of lane within one edge is a lane change
            before = self._lane.get(vid)
            if before is not None and before != lanes[k]:
                changed[k] = before.rpartition("_")[0] == lanes[k].rpartition("_")[0]
            self._lane[vid] = lanes[k]
        was = np.array([vid in self._braking for vid in ids], dtype=bool)
        began_mask = hard & ~was
        self._braking = {vid for vid, h in zip(ids, hard.tolist(), strict=True) if h}
        for name, mask in (("controlled", is_ctl), ("other", ~is_ctl)):
            s = self.sums[name]
            s.distance_m += float(world.speed_mps[mask].sum()) * dt
            s.time_s += float(np.count_nonzero(mask)) * dt
            below = ttc[mask][ttc[mask] < m.ttc_threshold_s]
            s.tet_s += below.size * dt
            s.tit_s2 += float((m.ttc_threshold_s - below).sum()) * dt
            if np.isfinite(ttc[mask]).any():
                s.min_ttc_s = min(s.min_ttc_s, float(ttc[mask].min()))
            s.hard_brakes += int(np.count_nonzero(began_mask & mask))
            s.lane_changes += int(np.count_nonzero(changed & mask))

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

    def summary(self) -> dict[str, Any]:
        """The ``summary.json`` figures (docs/studies.md section 5)."""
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
            "vkm": round(total["vkm"], 6),
            "lane_changes": total["lane_changes"],
            "ttc_threshold_s": self.study.measures.ttc_threshold_s,
            "by_class": by_class,
            "collision_list": self.collision_list,
        }


def _class_summary(s: _Sums) -> dict[str, Any]:
    vkm = s.distance_m / 1000.0
    return {
        "vehicles": s.vehicles,
        "arrived": s.arrived,
        "vkm": round(vkm, 6),
        "collisions_as_follower": s.collisions_as_follower,
        "collisions_as_leader": s.collisions_as_leader,
        "tet_s": round(s.tet_s, 6),
        "tit_s2": round(s.tit_s2, 6),
        "ssm_conflicts": None,  # SUMO's SSM device is not on
        "min_ttc_s": round(s.min_ttc_s, 6) if math.isfinite(s.min_ttc_s) else None,
        "hard_brakes": s.hard_brakes,
        "hard_brakes_per_1000_vkm": round(s.hard_brakes / vkm * 1000.0, 6) if vkm > 0 else None,
        "lane_changes": s.lane_changes,
        "mean_speed_mps": round(s.distance_m / s.time_s, 6) if s.time_s > 0 else None,
        "mean_travel_time_s": round(s.travel_time_s / s.trips, 6) if s.trips else None,
        "mean_delay_s": round(s.delay_s / s.trips, 6) if s.trips else None,
    }


def run_study(
    study: Study,
    out_dir: Path,
    backend: str = "libsumo",
    progress=None,
    on_step=None,
) -> tuple[dict[str, Any], StudyRun]:
    """Run a study and publish ``out_dir/NAME/``: ``summary.json``, ``study.json`` (the study
    with every default filled in, and the tool's version), SUMO's ``tripinfo.xml`` and
    ``sumo.log``. Returns the summary and how the run went."""
    from sumo_cavoid.sim.study import TRIPINFO_FILE
    from sumo_cavoid.study.results import publish_dir, write_json

    done: dict[str, Any] = {}

    def fill(tmp: Path) -> None:
        measures = Measures(study)
        outcome = run.run(study, tmp, measures, backend=backend, progress=progress,
                          on_step=on_step)  # fmt: skip
        measures.read_tripinfo(tmp / TRIPINFO_FILE)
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
