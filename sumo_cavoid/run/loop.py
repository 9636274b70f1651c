"""The co-simulation loop: each step read SUMO, run the controller, write speeds back, log a row.

Timing: SUMO inserts the vehicles during its first step, so the state read after it is the state at
t = 0. From then on, step k reads the state at ``t = k dt``, the controller chooses the acceleration
``a`` over the next step, and SUMO is told the speed ``v + a dt`` it has at ``t + dt`` (``setSpeed``
with the safety guard off delivers it exactly, so SUMO's reported acceleration equals ``a``).
Profile-driven vehicles get their profile's speed at ``t + dt`` the same way.
"""

from __future__ import annotations

import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from numba import njit

from sumo_cavoid import sim
from sumo_cavoid.control import registry
from sumo_cavoid.control.interface import (
    Controller,
    Observation,
    World,
    can_reindex,
    command_accel,
)
from sumo_cavoid.run.stream import (
    BASE_COLUMNS,
    CONTROL_COLUMNS,
    EGO_ID,
    EXTRA_COLUMNS,
    FLOAT_ROWS,
    TEXT_ROWS,
    FrameSink,
    Sink,
    StepRows,
)
from sumo_cavoid.scenario import SUMO_MODELS, Scenario
from sumo_cavoid.sim.lanemap import lane_map

__all__ = ["BASE_COLUMNS", "CONTROL_COLUMNS", "EGO_ID", "EXTRA_COLUMNS", "RunResult", "run"]


@dataclass(frozen=True)
class RunResult:
    """Everything one run produced, before it is written anywhere."""

    scenario: Scenario
    timeseries: pd.DataFrame | None  # None: the steps went to the sinks given to run()
    collisions: tuple[sim.Collision, ...]
    ssm: dict[str, float]
    wall_s: float
    ended_early: bool  # the ego left the road (or the network) before duration_s
    driven: tuple[str, ...] = (EGO_ID,)  # every vehicle a controller or SUMO's model drove
    end_s: float = 0.0  # the time of the last step read


def run(
    scenario: Scenario,
    backend: sim.Backend = "libsumo",
    gui: bool = False,
    progress: Callable[[float], None] | None = None,
    sinks: Sequence[Sink] | None = None,
) -> RunResult:
    """Run ``scenario`` in SUMO to its end, handing every step to each of ``sinks``.

    Without ``sinks`` the time series the scenario's ``[output]`` logs is kept in memory and
    returned as ``timeseries`` (nothing is written to disk). Each sink is closed once the loop
    ends, also when it failed.
    """
    wall = time.perf_counter()
    memory = FrameSink(scenario) if sinks is None else None
    sinks = (memory,) if memory is not None else tuple(sinks)
    simulation = sim.start(scenario, backend=backend, gui=gui)
    try:
        done = False
        try:
            trace = _loop(simulation, scenario, progress, sinks)
            done = True
        finally:
            simulation.close()
            _close(sinks, done)
        ssm = read_ssm(simulation.ssm_file)
    finally:  # a failed run leaves no temporary files either
        simulation.cleanup()
    return RunResult(
        scenario=scenario,
        timeseries=memory.frame if memory is not None else None,
        collisions=trace.collisions,
        ssm=ssm,
        wall_s=time.perf_counter() - wall,
        ended_early=trace.ended_early,
        driven=trace.driven,
        end_s=trace.end_s,
    )


def _close(sinks: Sequence[Sink], ok: bool) -> None:
    """Close every sink, even when one fails to; after a run that went well (``ok``) the first
    error is raised, after a failed one the run's own error is the one that counts."""
    error = None
    for sink in sinks:
        try:
            sink.close(ok)
        except Exception as e:
            error = error or e
    if error is not None and ok:
        raise error


@dataclass(frozen=True)
class _Trace:
    """How the run went (its steps went to the sinks)."""

    collisions: tuple[sim.Collision, ...]
    ended_early: bool
    driven: tuple[str, ...]
    end_s: float


@dataclass(frozen=True)
class _GroupStep:
    """One group's step: what it observed, what its controller logged and commanded."""

    obs: Observation
    log: dict[str, np.ndarray]
    leaders: list[str | None]  # SUMO's lane leaders (None: none within radar range)
    accel_mps2: np.ndarray | None  # None: SUMO's own model drives the group


@dataclass(frozen=True, order=True)
class _LaneChange:
    """A scheduled lane change; ordered by time, then vehicle (deterministic)."""

    time_s: float
    vehicle: str
    lane: int


@dataclass
class _Group:
    """Vehicles driven by one controller (one vectorised instance), or by one SUMO model.

    ``members`` are all the vehicles the group will ever drive, with their v_des; ``ids`` those
    it drives now. A vehicle joins once SUMO has inserted it and leaves when it has left the
    road (``[traffic] inflow``, or a ``[[vehicle]]`` with ``depart_s``).
    """

    members: dict[str, float]
    controller: Controller | None  # None: SUMO's own model drives them
    ids: tuple[str, ...]
    take_on: Callable[[str], None] | None = None  # how a vehicle joins (None: as a scenario's)

    _rows_of = ((), (), None, None)  # world ids, ids, their rows and v_des (see rows)

    @property
    def set_speed_mps(self) -> np.ndarray:
        return np.array([self.members[v] for v in self.ids])

    def rows(self, world: World) -> tuple[np.ndarray, np.ndarray]:
        """The rows of ``ids`` in ``world`` and their v_des: the last step's while neither the
        world's vehicles nor the group's changed (a controller must not write into them)."""
        world_ids, ids, index, v_des = self._rows_of
        if ids is not self.ids or world_ids != world.ids:
            index = world.index(self.ids)
            if ids is not self.ids:
                v_des = self.set_speed_mps
            self._rows_of = (world.ids, self.ids, index, v_des)
        return index, v_des

    def update(self, simulation: sim.Simulation, world: World, arrivals: set[str]) -> bool:
        """Take on the members among this step's ``arrivals`` and let go of those that left.

        Returns False when the run must end: the ego left, or a vehicle of a controller that
        cannot change its set of vehicles (no ``reindex``) did.
        """
        present = world.id_set
        new = (arrivals & self.members.keys()).difference(self.ids)
        if not new and present.issuperset(self.ids):
            return True  # the usual step: nobody came or went (no per-vehicle work)
        kept = tuple(vid for vid in self.ids if vid in present)
        joined = tuple(sorted(new, key=world.row))  # in SUMO's order: deterministic
        if EGO_ID in self.ids and EGO_ID not in present:
            return False
        for vid in joined:
            if self.take_on is not None:
                self.take_on(vid)
            elif self.controller is None:
                simulation.hold_lane(vid)
            else:
                simulation.take_control(vid)
        ids = kept + joined
        if self.controller is not None:
            if not can_reindex(self.controller):
                return False
            self.controller.reindex(ids, world.speed_mps[world.index(ids)])
        self.ids = ids
        return True


def _groups(simulation: sim.Simulation, scenario: Scenario) -> list[_Group]:
    """The ego's group first, then the other driven vehicles, grouped by controller name.

    Called after SUMO's first step: the vehicles departing at t = 0 are on the road.
    """
    drivers: dict[str, dict[str, float]] = {
        scenario.ego.controller: {EGO_ID: scenario.ego.set_speed_mps}
    }
    for v in scenario.vehicles:
        if v.controller:
            drivers.setdefault(v.controller, {})[v.id] = v.set_speed_mps
    starting = {EGO_ID} | {v.id for v in scenario.vehicles if v.depart_s == 0.0}
    groups = []
    for name, members in drivers.items():
        ids = tuple(vid for vid in members if vid in starting)
        for vid in ids:
            if name in SUMO_MODELS:
                simulation.hold_lane(vid)
            else:
                simulation.take_control(vid)
        # the ground truth the selection is scored against: SUMO's lane leader within radar
        # range (later arrivals included)
        simulation.watch_leaders(tuple(members), scenario.sensors.radar_range_m)
        factory = None if name in SUMO_MODELS else registry.resolve(name)
        groups.append(_Group(members, factory(scenario, ids) if factory else None, ids))
    return groups


def _loop(simulation: sim.Simulation, scenario: Scenario, progress, sinks) -> _Trace:
    clock = [0.0]  # the run's time, for the note on an error
    try:
        return _steps(simulation, scenario, progress, clock, sinks)
    except Exception as e:  # SUMO, or a controller, failed: say when (docs/outputs.md section 5)
        e.add_note(f"at t = {clock[0]:g} s")
        raise


def _steps(
    simulation: sim.Simulation, scenario: Scenario, progress, clock: list[float], sinks
) -> _Trace:
    simulation.step()  # SUMO inserts every vehicle departing at t = 0: this state is t = 0
    t0 = simulation.time_s
    profiled = {v.id: v for v in scenario.vehicles if not v.controller}
    groups = _groups(simulation, scenario)
    lanes = lane_map(simulation.net_path, scenario.road.route_edges)  # read once per network
    pending = sorted(
        _LaneChange(t, v.id, int(lane)) for v in scenario.vehicles for t, lane in v.lane_changes
    )
    collisions: dict[tuple[str, str], sim.Collision] = {}
    dt = scenario.step_s
    ended_early = False
    end_s = 0.0
    seen: set[str] = set()
    for k in range(scenario.steps + 1):
        t = clock[0] = k * dt
        world = simulation.world()
        arrivals = world.id_set - seen
        for vid in arrivals & profiled.keys():  # this package drives the profiled ones
            simulation.take_control(vid)
        if not all(g.update(simulation, world, arrivals) for g in groups):
            ended_early = True
            break
        seen |= arrivals
        parts: list[_GroupStep] = []
        for g in groups:
            if not g.ids:
                continue
            leaders, leader_gaps = simulation.leaders(g.ids)
            index, v_des = g.rows(world)
            obs = Observation(
                time_s=t, step_s=dt, mu=scenario.mu, ids=g.ids, index=index, world=world,
                set_speed_mps=v_des, leader_gap_m=leader_gaps,
                leader_speed_mps=world.speeds(leaders), lane_map=lanes,
            )  # fmt: skip
            if g.controller is not None:
                command = g.controller.step(obs)
                accel, log = command_accel(command, g.ids), dict(command.log)
            else:
                accel, log = None, {"target": np.array(leaders, dtype=object)}
            parts.append(_GroupStep(obs, log, leaders, accel))
        rows = _rows(k, t, world, parts)
        end_s = rows.time_s
        for sink in sinks:
            sink.step(rows)
        if progress is not None:
            progress(t / scenario.duration_s)
        if k == scenario.steps:
            break
        # a change due before its vehicle entered waits for it; one whose vehicle left is dropped
        for change in [c for c in pending if c.time_s <= t + 1e-9]:
            if change.vehicle in world.id_set:
                simulation.change_lane(change.vehicle, change.lane)
            if change.vehicle in seen:
                pending.remove(change)
        present = [vid for vid in profiled if vid in world.id_set]
        simulation.set_speeds(present, [profiled[v].speed_mps_at(t + dt) for v in present])
        for part in parts:
            if part.accel_mps2 is not None:
                simulation.set_speeds(part.obs.ids, _next_speeds(part, dt))
        simulation.step()
        for c in simulation.collisions():
            key = (c.collider, c.victim)
            if key not in collisions:
                collisions[key] = sim.Collision(c.time_s - t0, c.collider, c.victim, c.kind)
    driven = tuple(vid for g in groups for vid in g.members if vid in seen)
    return _Trace(tuple(collisions.values()), ended_early, driven, end_s)


@njit(cache=True, nogil=True)
def _ttc_s(gap_m: np.ndarray, rate_mps: np.ndarray) -> np.ndarray:
    """max(gap, 0) / closing speed while closing in (a gap <= 0 is contact); infinite otherwise
    (no target, or not closing). One compiled pass: NumPy's masked divide costs some 10 us."""
    out = np.empty(gap_m.size)
    if rate_mps.size != gap_m.size:
        raise ValueError("gap and range rate differ in length")
    for k in range(gap_m.size):
        closing = -rate_mps[k]
        gap = gap_m[k] if gap_m[k] > 0.0 else 0.0  # as np.maximum(gap, 0.0) where not NaN
        out[k] = gap / closing if (closing > 0.0 and gap_m[k] == gap_m[k]) else np.inf
    return out


def _next_speeds(part: _GroupStep, dt: float) -> list[float]:
    """The speed each of the group's vehicles has after its acceleration over the next step
    (never below 0), in one pass."""
    speed, accel = part.obs.speed_mps, part.accel_mps2
    if accel.shape != speed.shape:  # broadcast_to costs some 5 us even with nothing to do
        accel = np.broadcast_to(accel, speed.shape)
    # as np.maximum(v, 0.0): NaN stays, -0.0 is 0.0
    return [
        v if (v := s + a * dt) > 0.0 or v != v else 0.0
        for s, a in zip(speed.tolist(), accel.tolist(), strict=True)
    ]


_LOGGED = ("d_des_m", "a_des_mps2", "throttle_pct", "brake_mpa")  # FLOAT_ROWS[3:7]
_layout: tuple = ((), None)  # the last step's layout and what follows from it (see _layout_of)


def _rows(k: int, t: float, world: World, parts: list[_GroupStep]) -> StepRows:
    """One step's rows: every vehicle, and the control columns of each driven group.

    Whole-array work only: this runs every step, over every vehicle on the road. The control
    columns are the rows of two blocks (:class:`StepRows`), filled a group at a time; what only
    changes when vehicles come or go (the ids, which rows are driven) is shared between steps.
    """
    n_all = len(world.ids)
    time_s = round(t, 9)
    floats = np.empty((len(FLOAT_ROWS), n_all))
    floats.fill(np.nan)
    floats[0] = time_s
    texts = np.empty((len(TEXT_ROWS), n_all), dtype=object)  # None
    vehicle, driven, controlled, wheres = _layout_of(world, parts)
    for part, where in zip(parts, wheres, strict=True):
        obs, log, n = part.obs, part.log, len(part.obs.ids)
        # Perceived gap and range rate where the controller logged them; ground truth otherwise.
        gap = log["gap_m"] if "gap_m" in log else obs.leader_gap_m
        rate = log.get("range_rate_mps")
        if rate is None:
            rate = obs.leader_speed_mps - obs.speed_mps
        logged = [log.get(c) for c in (*_LOGGED, "target_lateral_m")]
        if any(v is None for v in logged):  # (`None in` would compare arrays)
            nan = np.full(n, np.nan)
            logged = [nan if v is None else v for v in logged]
        # the TTC row (6) is filled from the gap and rate rows once they are the group's
        values = [gap, rate, *logged[:4], gap, logged[4], obs.leader_gap_m, obs.leader_speed_mps]
        try:
            block = np.array(values, dtype=float)
        except ValueError:  # a scalar among the logged values: it holds for the whole group
            block = np.array([np.broadcast_to(np.asarray(v, float), (n,)) for v in values])
        block[6] = _ttc_s(block[0], block[1])
        floats[1:, where] = block
        truth = np.array(part.leaders, dtype=object)
        target, mode = log.get("target"), log.get("mode")
        texts[0, where] = truth if target is None else target  # TEXT_ROWS: target, mode, leader
        if mode is not None:
            texts[1, where] = mode
        texts[2, where] = truth
    base = (vehicle, world.lane, world.x_m, world.y_m, world.speed_mps, world.accel_mps2)
    return StepRows(k, time_s, base, floats, texts, driven, controlled, world.row(EGO_ID))


def _layout_of(world: World, parts: list[_GroupStep]) -> tuple:
    """The vehicle column, the driven and controlled masks and each group's rows (a slice where
    they are consecutive): the last step's while nobody came or went (shared, read-only)."""
    global _layout
    key = (world.ids, tuple((p.obs.ids, p.accel_mps2 is not None) for p in parts))
    last, layout = _layout
    if last == key:
        return layout
    n_all = len(world.ids)
    driven = np.zeros(n_all, dtype=bool)
    controlled = np.zeros(n_all, dtype=bool)
    wheres = []
    for part in parts:
        index = part.obs.index
        driven[index] = True
        controlled[index] = part.accel_mps2 is not None
        consecutive = index.size and np.array_equal(
            index, np.arange(index[0], index[0] + index.size)
        )
        wheres.append(slice(int(index[0]), int(index[0]) + index.size) if consecutive else index)
    ego = world.row(EGO_ID)
    if ego >= 0:
        controlled[ego] = True
    vehicle = np.array(world.ids, dtype=object)
    for a in (vehicle, driven, controlled):
        a.flags.writeable = False
    layout = (vehicle, driven, controlled, wheres)
    _layout = (key, layout)
    return layout


def read_ssm(path: Path) -> dict[str, float]:
    """The SSM device's extremes over the run: minimum TTC, maximum DRAC, minimum PET, conflicts."""
    out = {"ssm_min_ttc_s": np.inf, "ssm_max_drac_mps2": 0.0, "ssm_min_pet_s": np.inf,
           "ssm_conflicts": 0}  # fmt: skip
    if not path.exists():
        return out
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError:
        return out
    for conflict in root.iter("conflict"):
        out["ssm_conflicts"] += 1
        for tag, key, better in (
            ("minTTC", "ssm_min_ttc_s", min),
            ("maxDRAC", "ssm_max_drac_mps2", max),
            ("PET", "ssm_min_pet_s", min),
        ):
            el = conflict.find(tag)
            if el is not None and el.get("value") not in (None, "NA"):
                out[key] = better(out[key], float(el.get("value")))
    return out
