"""Driving vehicles with a controller from one's own libsumo or TraCI loop (docs/api.md section 1).

The caller starts SUMO and steps it. After each ``simulationStep`` one :meth:`Driver.step` reads
every vehicle's state (one bulk subscription read), asks the controller for the acceleration of
each driven vehicle over the next step, and tells SUMO the speed each must have at its end. Driven
vehicles keep SUMO's lane changing and junction rules while the controller drives them
longitudinally, as a study's controlled vehicles do (docs/studies.md section 5); the study loop
drives its controlled vehicles through this same class.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType, SimpleNamespace

import numpy as np

from sumo_cavoid.control.cavoid import CavoidConfig, CavoidController
from sumo_cavoid.control.interface import Controller, Observation, World, can_reindex
from sumo_cavoid.sim.study import StudySimulation

LEADER_RANGE_M = 250.0  # how far ahead SUMO's own lane leader is read (the Observation's truth)


@dataclass(frozen=True)
class DriveStep:
    """What one :meth:`Driver.step` decided (arrays in the order of ``ids``)."""

    time_s: float
    ids: tuple[str, ...]  # the vehicles driven in this step
    accel_mps2: np.ndarray  # the controller's command over the next step
    speed_mps: np.ndarray  # the speed SUMO was told for the end of the next step
    log: Mapping[str, np.ndarray] = field(default_factory=dict)  # the controller's log columns


@dataclass
class _Member:
    set_speed_mps: float | None  # None: the lane's limit times the vehicle's speed factor
    max_speed_mps: float = np.inf
    decel_mps2: float = 4.5
    emergency_mps2: float = 9.0


class Driver:
    """Drives a changing set of SUMO vehicles with one vectorised controller.

    ``controller`` must take ``reindex`` (docs/design.md section 3) when vehicles join or leave
    after its first step; the cavoid controller does.
    """

    def __init__(
        self,
        simulation: StudySimulation,
        controller: Controller,
        mu: float = 0.9,
        leader_range_m: float = LEADER_RANGE_M,
    ):
        self.simulation = simulation
        self.controller = controller
        self.mu = mu
        self.leader_range_m = leader_range_m
        self._members: dict[str, _Member] = {}  # every vehicle to drive, present or not yet
        self._ids: tuple[str, ...] = ()  # those driven now, in the controller's order

    @classmethod
    def attach(
        cls,
        api: ModuleType,
        controller: Controller | None = None,
        mu: float = 0.9,
        leader_range_m: float = LEADER_RANGE_M,
    ) -> Driver:
        """A driver for a simulation the caller started with ``api`` (``libsumo`` or ``traci``).

        ``controller`` defaults to the cavoid controller with its default parameters at SUMO's
        step length.
        """
        step_s = float(api.simulation.getDeltaT())
        # The caller owns SUMO's files and ends it: nothing for the driver to clean up.
        simulation = StudySimulation(api, step_s, Path(), SimpleNamespace(cleanup=lambda: None))
        if controller is None:
            controller = CavoidController(CavoidConfig(step_s=step_s), ())
        return cls(simulation, controller, mu, leader_range_m)

    @property
    def ids(self) -> tuple[str, ...]:
        """The vehicles driven now (added ones SUMO has not inserted yet are not among them)."""
        return self._ids

    def add(self, ids: str | Iterable[str], set_speed_mps: float | None = None) -> None:
        """Drive these vehicles from the step they are on the road until they leave it.

        ``set_speed_mps`` is the cruise speed (v_des); without it, the lane's speed limit times
        the vehicle's speed factor, up to its type's maximum, as SUMO's own drivers aim for.
        """
        for vid in [ids] if isinstance(ids, str) else ids:
            self._members.setdefault(vid, _Member(set_speed_mps))

    def remove(self, ids: str | Iterable[str]) -> None:
        """Stop driving these vehicles: SUMO's own model drives them again from the next step."""
        for vid in [ids] if isinstance(ids, str) else ids:
            if self._members.pop(vid, None) is not None and vid in self._ids:
                self.simulation.let_go(vid)

    def step(self) -> DriveStep:
        """Read the state after the caller's ``simulationStep`` and command the next step."""
        simulation = self.simulation
        simulation.time_s = float(simulation.api.simulation.getTime())
        return self.drive(simulation.world())

    def drive(self, world: World) -> DriveStep:
        """Command the driven vehicles, given this step's ``world``."""
        self._update(world)
        ids, sim = self._ids, self.simulation
        if not ids:
            return DriveStep(world.time_s, (), np.zeros(0), np.zeros(0))
        index = world.index(ids)
        leaders, gaps = sim.leaders(ids)  # SUMO's own: the Observation's ground truth
        members = [self._members[v] for v in ids]
        vmax = np.array([m.max_speed_mps for m in members])
        wanted = np.array([np.nan if m.set_speed_mps is None else m.set_speed_mps for m in members])
        lane_speed = sim.desired_speeds(ids, vmax)
        rows = world.index([v or "" for v in leaders])
        leader_speed = np.where(rows >= 0, world.speed_mps[rows], np.nan)
        obs = Observation(
            time_s=world.time_s, step_s=sim.step_s, mu=self.mu, ids=ids, index=index,
            world=world, set_speed_mps=np.where(np.isnan(wanted), lane_speed, wanted),
            leader_gap_m=gaps, leader_speed_mps=leader_speed,
        )  # fmt: skip
        command = self.controller.step(obs)
        accel = np.asarray(command.accel_mps2, dtype=float)
        v_next = np.maximum(world.speed_mps[index] + accel * sim.step_s, 0.0)
        decel = np.array([m.decel_mps2 for m in members])
        emergency = np.array([m.emergency_mps2 for m in members])
        v_next = np.minimum(v_next, sim.junction_caps(ids, world, index, decel, emergency))
        sim.set_speeds(ids, v_next)
        return DriveStep(world.time_s, ids, accel, v_next, dict(command.log))

    def _update(self, world: World) -> None:
        """Take on the members SUMO has inserted; forget the ones that left the road."""
        present = world.id_set
        for vid in [v for v in self._ids if v not in present]:  # arrived or teleported away
            self.simulation.let_go(vid)
            self._members.pop(vid, None)
        kept = tuple(v for v in self._ids if v in present and v in self._members)
        joined = tuple(v for v in world.ids if v in self._members and v not in kept)
        if kept == self._ids and not joined:
            return
        if self._ids and not can_reindex(self.controller):
            raise TypeError(
                f"{type(self.controller).__name__} has no reindex: it cannot take vehicles on "
                "or let them go after its first step"
            )
        for vid in joined:
            _vtype, vmax, decel, emergency = self.simulation.vehicle_type(vid)
            member = self._members[vid]
            member.max_speed_mps, member.decel_mps2, member.emergency_mps2 = vmax, decel, emergency
            self.simulation.take_on(vid)
            self.simulation.api.vehicle.subscribeLeader(vid, self.leader_range_m)  # merges
        ids = kept + joined
        if can_reindex(self.controller):
            self.controller.reindex(ids, world.speed_mps[world.index(ids)])
        self._ids = ids
