"""The study loop: a SUMO scenario of the user's run to its end, a share of its vehicles driven by
one vectorised controller (docs/studies.md section 5).

Each vehicle SUMO inserts is chosen or not (``Study.chosen``: its type and a seeded hash of its
id); a chosen one is handed to the controller's :class:`~sumo_cavoid.run.embed.Driver` (or
switched to SUMO's model) when it appears and let go when it arrives. Every step the driver's
vehicles get one controller call, and SUMO's junction model holds them where its drivers would
stop (``StudySimulation.ignore_leaders``: SUMO's car following ignores their leaders); the
observer is handed the step's state of every vehicle, so measures are reduced as the run goes,
and the sinks the rows of the time series.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sumo_cavoid import sim
from sumo_cavoid.control import registry
from sumo_cavoid.control.interface import Observation, World
from sumo_cavoid.run.embed import Driver
from sumo_cavoid.run.loop import _close, _GroupStep, _rows
from sumo_cavoid.run.stream import Sink, StepRows
from sumo_cavoid.scenario.model import SUMO_MODELS
from sumo_cavoid.scenario.study import Study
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
    name = study.control.controller
    simulation.watch_all_m = study.measures.leader_range_m
    driver = None  # None: SUMO's own model drives the chosen vehicles
    if name not in SUMO_MODELS:
        net = study.net_file if study.control.compensation == "map" else None
        controller = registry.resolve(name)(study, ())
        driver = Driver(simulation, controller, study.mu, study.measures.leader_range_m, net)
    vehicle = simulation.api.vehicle
    on_road: set[str] = set()  # the chosen vehicles on the road
    order: list[str] = []
    collided: set[frozenset[str]] = set()
    end_s = study.end_s
    simulation.step()
    new_collisions: tuple[sim.Collision, ...] = ()
    teleports = simulation.teleports()
    while True:
        world = simulation.world()
        departed, arrived = simulation.departed(), simulation.arrived()
        for vid in departed:
            if vid not in world.id_set:  # came and went within one step
                continue
            if study.control.share == 0:
                break
            vtype, vmax = simulation.vehicle_type(vid)
            if study.chosen(vid, vtype):
                order.append(vid)
                if driver is not None:
                    driver.add(vid, max_speed_mps=vmax)
                else:  # SUMO's model drives it, with the type's other values
                    vehicle.setType(vid, sim_study.model_type_id(vtype, name))
                    on_road.add(vid)
        if driver is not None:
            driver.update(world)
            index = world.index(driver.ids)
        else:
            on_road.difference_update(arrived)
            index = world.index(tuple(on_road))
        controlled = np.zeros(len(world.ids), dtype=bool)
        controlled[index[index >= 0]] = True
        lane_leaders = simulation.lane_leaders(world.ids)  # the driver's exemptions follow these
        leaders, gaps = simulation.ahead(world.ids, *lane_leaders)
        far = gaps > study.measures.leader_range_m  # SUMO looks at least that far, maybe further
        if far.any():
            gaps = np.where(far, np.nan, gaps)
            leaders = [None if f else v for v, f in zip(leaders, far.tolist(), strict=True)]
        observe(StudyStep(
            simulation.time_s, world, controlled, leaders, gaps, world.speeds(leaders),
            departed, arrived, teleports, new_collisions,
        ))  # fmt: skip
        done = simulation.time_s >= end_s - 1e-9 if end_s is not None else False
        last = done or simulation.expected() == 0
        if progress is not None and end_s and not last:
            progress(min(simulation.time_s / end_s, 1.0))
        parts: list[_GroupStep] = []
        if driver is not None and driver.ids and not last:
            drove = driver.drive(world, leaders, gaps, lane_leaders[0])
            if sinks:
                parts.append(_GroupStep(drove.observation, dict(drove.log), list(drove.leaders),
                                        drove.accel_mps2))  # fmt: skip
        elif driver is None and sinks and on_road:  # SUMO's model: its lane leader is the target
            rows = index[index >= 0]
            truth = [leaders[k] for k in rows.tolist()]
            obs = Observation(
                time_s=simulation.time_s, step_s=study.step_s, mu=study.mu,
                ids=tuple(world.ids[k] for k in rows.tolist()), index=rows, world=world,
                set_speed_mps=np.full(len(rows), np.nan), leader_gap_m=gaps[rows],
                leader_speed_mps=world.speeds(truth),
            )  # fmt: skip
            parts.append(_GroupStep(obs, {}, truth, None))
        # the chosen vehicles are the controlled ones, whoever drives them; a step with none of
        # them has no rows for the default [output] (vehicles = "controlled")
        if sinks and (controlled.any() or study.output.vehicles != "controlled"):
            step = round(simulation.time_s / study.step_s)  # logged at SUMO times period_s apart
            r = _rows(step, simulation.time_s, world, parts)  # a study's rows: no ego
            rows = StepRows(
                step=r.step, time_s=r.time_s, world=r.world, floats=r.floats, texts=r.texts,
                driven=controlled, controlled=controlled, ego_row=-1,
            )  # fmt: skip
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
