"""The study loop: a SUMO scenario of the user's run to its end, a share of its vehicles driven by
one vectorised controller (docs/studies.md section 5).

Each vehicle SUMO inserts is chosen or not (``Study.chosen``: its type and a seeded hash of its
id); a chosen one joins the controller's group (``loop._Group``) when it appears and leaves when
it arrives. Every step the group's vehicles get one controller call, their commanded speeds are
capped where SUMO's junction model holds them (``StudySimulation.junction_caps``), and the observer
is handed the step's state of every vehicle, so measures are reduced as the run goes.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sumo_cavoid import sim
from sumo_cavoid.control import registry
from sumo_cavoid.control.interface import Observation, World
from sumo_cavoid.control.lanemap import BoundLaneMap, LaneMap, merged
from sumo_cavoid.run.loop import _close, _Group, _GroupStep, _rows, _speeds
from sumo_cavoid.run.stream import Sink
from sumo_cavoid.scenario.model import SUMO_MODELS
from sumo_cavoid.scenario.study import Study
from sumo_cavoid.sim import lanemap as sim_lanemap
from sumo_cavoid.sim import study as sim_study


@dataclass(frozen=True)
class StudyStep:
    """One step's state, for the measures (arrays in the order of ``world.ids``)."""

    time_s: float
    world: World
    controlled: np.ndarray  # bool: the vehicle is driven by the study's controller
    leaders: list[str | None]  # SUMO's lane leader within the measures' range (None: none)
    leader_gap_m: np.ndarray  # bumper to bumper (NaN: no leader)
    leader_speed_mps: np.ndarray
    departed: tuple[str, ...]  # inserted in the step that led here
    arrived: tuple[str, ...]
    teleports: int  # teleports SUMO began in that step
    collisions: tuple[sim.Collision, ...]  # contacts first reported in that step


@dataclass(frozen=True)
class StudyRun:
    """How a study run went (the measures are the observer's)."""

    study: Study
    controlled: tuple[str, ...]  # every vehicle the controller drove, in the order they entered
    end_s: float  # SUMO's time at the end
    wall_s: float


def run(
    study: Study,
    work_dir: Path,
    observe: Callable[[StudyStep], None],
    backend: sim.Backend = "libsumo",
    progress: Callable[[float], None] | None = None,
    on_step: Callable[[], None] | None = None,
    sinks: Sequence[Sink] = (),
) -> StudyRun:
    """Run ``study`` to its end; SUMO writes its tripinfo and log into ``work_dir``.

    ``on_step`` is called after every SUMO step (a test's own checks on the live simulation);
    every step's rows go to each of ``sinks`` (the time series, docs/outputs.md section 1), which
    are closed when the loop ends, also when it failed.
    """
    wall = time.perf_counter()
    simulation = sim_study.start(study, work_dir, backend)
    done = False
    try:
        controlled, end_s = _loop(simulation, study, observe, progress, on_step, sinks)
        done = True
    finally:
        simulation.close()
        simulation.cleanup()
        _close(sinks, done)
    return StudyRun(study, controlled, end_s, time.perf_counter() - wall)


def _loop(simulation: sim_study.StudySimulation, study: Study, observe, progress, on_step, sinks):
    name, dt = study.control.controller, study.step_s
    simulation.watch_all_m = study.measures.leader_range_m
    if name in SUMO_MODELS:
        api = simulation.api

        def take_on(vid: str) -> None:  # SUMO's model drives it, with the type's other values
            api.vehicle.setType(vid, sim_study.model_type_id(api.vehicle.getTypeID(vid), name))

        group = _Group({}, None, (), take_on)
    else:
        group = _Group({}, registry.resolve(name)(study, ()), (), simulation.take_on)
    body: dict[str, tuple[float, float, float]] = {}  # max speed, decel, emergency decel
    order: list[str] = []
    collided: set[frozenset[str]] = set()
    end_s = study.end_s
    simulation.step()
    new_collisions: tuple[sim.Collision, ...] = ()
    teleports = simulation.teleports()
    held: set[str] = set()  # vehicles SUMO's junction model held back in the last step
    limits_of: tuple[str, ...] | None = None  # the group's ids that ``limits`` is for
    limits = np.zeros((0, 3))
    lanes = _RouteMaps(simulation, study) if study.control.compensation == "map" else None
    while True:
        world = simulation.world()
        departed, arrived = simulation.departed(), simulation.arrived()
        joining = set()
        for vid in departed:
            if vid not in world.id_set:  # came and went within one step
                continue
            if study.control.share == 0:
                break
            vtype, vmax, decel, emergency = simulation.vehicle_type(vid)
            if study.chosen(vid, vtype):
                group.members[vid] = vmax
                body[vid] = (vmax, decel, emergency)
                joining.add(vid)
                order.append(vid)
        group.update(simulation, world, joining & world.id_set)
        for vid in arrived:
            if group.members.pop(vid, None) is not None:
                body.pop(vid, None)
                simulation.let_go(vid)
        index = world.index(group.ids) if group.ids else np.zeros(0, dtype=int)
        controlled = np.zeros(len(world.ids), dtype=bool)
        controlled[index] = True
        leaders, gaps = simulation.leaders(world.ids)
        leader_speed = _speeds(world, leaders)
        observe(StudyStep(
            simulation.time_s, world, controlled, leaders, gaps, leader_speed,
            departed, arrived, teleports, new_collisions,
        ))  # fmt: skip
        done = simulation.time_s >= end_s - 1e-9 if end_s is not None else False
        last = done or simulation.expected() == 0
        if progress is not None and end_s and not last:
            progress(min(simulation.time_s / end_s, 1.0))
        parts: list[_GroupStep] = []
        if group.ids and group.controller is not None and not last:
            ids = group.ids
            speed = world.speed_mps[index]
            if held:
                _restart(group.controller, ids, np.array([v in held for v in ids]), speed)
            if limits_of is not ids:  # the group changed: its types' limits, in its order
                limits = np.array([body[v] for v in ids], dtype=float).reshape(-1, 3)
                limits_of = ids
            obs = Observation(
                time_s=simulation.time_s, step_s=dt, mu=study.mu, ids=ids, index=index,
                world=world, set_speed_mps=simulation.desired_speeds(ids, limits[:, 0]),
                leader_gap_m=gaps[index], leader_speed_mps=leader_speed[index],
                lane_map=None if lanes is None else lanes.of(ids),
            )  # fmt: skip
            command = group.controller.step(obs)
            accel = np.asarray(command.accel_mps2, dtype=float)
            v_next = np.maximum(speed + accel * dt, 0.0)
            caps = simulation.junction_caps(ids, world, index, limits[:, 1], limits[:, 2])
            simulation.set_speeds(ids, np.minimum(v_next, caps))
            held = {ids[k] for k in np.flatnonzero(caps < v_next).tolist()}
            if sinks:
                truth = [leaders[k] for k in index.tolist()]
                parts.append(_GroupStep(obs, dict(command.log), truth, accel))
        if sinks:  # the chosen vehicles are the controlled ones, whoever drives them
            step = round(simulation.time_s / dt)  # logged at SUMO times period_s apart
            rows = _rows(step, simulation.time_s, world, parts)
            rows = dataclasses.replace(rows, driven=controlled, controlled=controlled, ego_row=-1)
            for sink in sinks:
                sink.step(rows)
        if last:
            break
        simulation.step()
        if on_step is not None:
            on_step()
        teleports = simulation.teleports()
        fresh = []
        for c in simulation.collisions():
            pair = frozenset((c.collider, c.victim))
            if pair not in collided:  # SUMO reports a contact every step the bodies overlap
                collided.add(pair)
                fresh.append(c)
        new_collisions = tuple(fresh)
    return tuple(order), simulation.time_s


class _RouteMaps:
    """The lane map of the controlled vehicles' routes ("map" compensation): one map of every
    route met so far, bound to the group's vehicles in their order (docs/studies.md section 5)."""

    def __init__(self, simulation: sim_study.StudySimulation, study: Study) -> None:
        self.simulation, self.net = simulation, study.net_file
        self.routes: dict[tuple[str, ...], int] = {}
        self.map: LaneMap | None = None
        self.mapped = 0  # routes on ``map``
        self.bound: BoundLaneMap | None = None
        self.bound_of: tuple[str, ...] | None = None

    def of(self, ids: tuple[str, ...]) -> BoundLaneMap:
        if self.bound is None or self.bound_of is not ids:  # the group changed
            keys = []
            for vid in ids:
                route = self.simulation.route_of(vid)
                keys.append(self.routes.setdefault(route, len(self.routes)))
            if self.map is None or len(self.routes) > self.mapped:  # a route not met before
                new = tuple(self.routes)[self.mapped :]
                part = sim_lanemap.routes_lane_map(self.net, new, self.mapped)
                self.map = part if self.map is None else merged(self.map, part)
                self.mapped = len(self.routes)
            self.bound, self.bound_of = BoundLaneMap(self.map, tuple(keys)), ids
        return self.bound


def _restart(controller, ids: tuple[str, ...], held: np.ndarray, speed_mps: np.ndarray) -> None:
    """Vehicles whose command SUMO's junction model cut short start afresh at the speed they
    have: a controller's own state of them (a plant's speed, its filters) followed the command
    it gave, not the speed SUMO let them have (docs/studies.md section 5)."""
    keep = tuple(v for v, h in zip(ids, held.tolist(), strict=True) if not h)
    controller.reindex(keep, speed_mps[~held])
    controller.reindex(ids, speed_mps)
