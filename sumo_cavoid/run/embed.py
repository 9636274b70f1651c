"""Driving vehicles with a controller from one's own libsumo or TraCI loop (docs/api.md section 1).

The caller starts SUMO and steps it. After each ``simulationStep`` one :meth:`Driver.step` reads
every vehicle's state (``sim.Simulation.world``), asks the controller for the acceleration
of each driven vehicle over the next step, and tells SUMO the speed each must have at its end.
Driven vehicles keep SUMO's lane changing and junction rules while the controller drives them
longitudinally, as a study's controlled vehicles do: the study loop drives its controlled vehicles
through this same class (docs/studies.md section 5).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from numbers import Real
from pathlib import Path
from types import ModuleType, SimpleNamespace

import numpy as np

from sumo_cavoid.control.cavoid import CavoidConfig, CavoidController
from sumo_cavoid.control.interface import (
    Controller,
    Observation,
    World,
    can_reindex,
    command_accel,
    rows_of,
)
from sumo_cavoid.control.lanemap import BoundLaneMap, LaneMap, merged
from sumo_cavoid.control.planner import MU_RANGE
from sumo_cavoid.sim import lanemap as sim_lanemap
from sumo_cavoid.sim.study import StudySimulation

LEADER_RANGE_M = 250.0  # how far ahead SUMO's own lane leader is read (the Observation's truth)
# SUMO delivered a speed this far from the commanded one, summed over the steps since the
# controller last restarted the vehicle (less: its junction model held it; more: a teleport put it
# back): the controller's own state of it (its plant's speed) no longer matches, so it restarts at
# SUMO's speed (docs/studies.md section 5)
HELD_SHORTFALL_MPS = 0.5


@dataclass(frozen=True)
class DriveStep:
    """What one :meth:`Driver.step` decided (arrays in the order of ``ids``)."""

    time_s: float
    ids: tuple[str, ...]  # the vehicles driven in this step
    accel_mps2: np.ndarray  # the controller's command over the next step
    speed_mps: np.ndarray  # the speed SUMO was told for the end of the next step
    log: Mapping[str, np.ndarray] = field(default_factory=dict)  # the controller's log columns
    observation: Observation | None = None  # what the controller was given (None: nobody)
    leaders: tuple[str | None, ...] = ()  # SUMO's lane leader of each (None: none in range)


@dataclass
class _Member:
    set_speed_mps: float | None  # None: the lane's limit times the vehicle's speed factor
    max_speed_mps: float | None = None  # None: read from its type when it is taken on


class Driver:
    """Drives a changing set of SUMO vehicles with one vectorised controller.

    ``controller`` must take ``reindex`` (docs/design.md section 5) when vehicles join or leave
    after its first step; the cavoid controller does. ``net_file`` gives the "map"
    compensation its lanes along each vehicle's route (without it, "map" works as "exact").
    """

    def __init__(
        self,
        simulation: StudySimulation,
        controller: Controller,
        mu: float = 0.9,
        leader_range_m: float = LEADER_RANGE_M,
        net_file: Path | None = None,
    ):
        mu = float(mu)
        if not MU_RANGE[0] <= mu <= MU_RANGE[1]:  # NaN fails too
            raise ValueError(f"mu must be within {MU_RANGE[0]:g}-{MU_RANGE[1]:g}, got {mu:g}")
        self.simulation = simulation
        self.controller = controller
        self.mu = mu
        self.leader_range_m = leader_range_m
        self._maps = _RouteMaps(simulation, net_file) if net_file is not None else None
        self._members: dict[str, _Member] = {}  # every vehicle to drive, present or not yet
        self._ids: tuple[str, ...] = ()  # those driven now, in the controller's order
        self._max_speed = np.zeros(0)  # of ``_ids``, in their order
        self._wanted = np.zeros(0)  # their set speeds (NaN: the lane's)
        self._sent: tuple[tuple[str, ...], np.ndarray] = ((), np.zeros(0))  # last step's speeds
        self._shortfall = np.zeros(0)  # of the ids sent, what SUMO held back since the restart
        self._last: DriveStep | None = None  # what step() decided at SUMO's last instant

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
        config = getattr(controller, "config", None)
        if config is not None and abs(getattr(config, "step_s", step_s) - step_s) > 1e-9:
            raise ValueError(
                f"the controller runs at step_s {config.step_s:g} s but SUMO steps "
                f"{step_s:g} s; build it with CavoidConfig(step_s={step_s:g})"
            )
        net = str(api.simulation.getOption("net-file"))
        net_file = Path(net) if net and Path(net).is_file() else None
        return cls(simulation, controller, mu, leader_range_m, net_file)

    @property
    def ids(self) -> tuple[str, ...]:
        """The vehicles driven now (added ones SUMO has not inserted yet are not among them)."""
        return self._ids

    def add(
        self,
        ids: str | Iterable[str],
        set_speed_mps: float | None = None,
        max_speed_mps: float | None = None,
    ) -> None:
        """Drive these vehicles from the step they are on the road until they leave it.

        ``set_speed_mps`` is the cruise speed (v_des); without it, the lane's speed limit times
        the vehicle's speed factor, up to its type's maximum, as SUMO's own drivers aim for.
        ``max_speed_mps`` (the vehicle's type's maximum) spares reading it from SUMO when the
        caller has it. Adding a vehicle again sets its set speed anew (as a driver changes
        it), from the next step on.
        """
        for name, speed in (("set_speed_mps", set_speed_mps), ("max_speed_mps", max_speed_mps)):
            if speed is not None and (isinstance(speed, bool) or not isinstance(speed, Real)):
                raise TypeError(f"{name} must be a number in m/s, got {speed!r}")
        if set_speed_mps is not None and not (math.isfinite(set_speed_mps) and set_speed_mps >= 0):
            raise ValueError(f"set_speed_mps must be a finite speed >= 0, got {set_speed_mps!r}")
        if max_speed_mps is not None and not (math.isfinite(max_speed_mps) and max_speed_mps > 0):
            raise ValueError(f"max_speed_mps must be a finite speed > 0, got {max_speed_mps!r}")
        # SUMO's ids are strings: any other id would wait, never inserted, forever
        if not isinstance(ids, str | Iterable):
            raise TypeError(f"ids must be a vehicle id or an iterable of them, got {ids!r}")
        ids = [ids] if isinstance(ids, str) else list(ids)
        for vid in ids:
            if not isinstance(vid, str):
                raise TypeError(f"ids must be SUMO vehicle ids (str), got {vid!r}")
        for vid in ids:
            member = self._members.setdefault(vid, _Member(set_speed_mps, max_speed_mps))
            member.set_speed_mps = set_speed_mps
            if max_speed_mps is not None:
                member.max_speed_mps = max_speed_mps
        self._speeds_of_members()  # a driven vehicle's new set speed holds from the next step

    def remove(self, ids: str | Iterable[str]) -> None:
        """Stop driving these vehicles: SUMO's own model drives them again from the next step."""
        for vid in [ids] if isinstance(ids, str) else ids:
            if self._members.pop(vid, None) is not None and vid in self._ids:
                self.simulation.let_go(vid, on_road=True)

    def step(self) -> DriveStep:
        """Read the state after the caller's ``simulationStep`` and command the next step (a
        second call before SUMO steps again returns the same decision: the controller steps
        once per SUMO step)."""
        simulation = self.simulation
        simulation.time_s = float(simulation.api.simulation.getTime())
        last = self._last
        if last is not None and simulation.time_s <= last.time_s:
            if simulation.time_s == last.time_s:
                return last  # SUMO has not stepped: this instant is decided already
            raise RuntimeError(
                f"SUMO went back from t = {last.time_s:g} s to {simulation.time_s:g} s: a "
                "driver follows one run"
            )
        world = simulation.world()
        self.update(world)
        self._last = self.drive(world)
        return self._last

    def update(self, world: World) -> None:
        """Take on the members SUMO has inserted; forget the ones that left the road."""
        present = world.id_set
        kept = tuple(v for v in self._ids if v in present and v in self._members)
        joined = [v for v in self._members if v in present and v not in kept]
        if kept == self._ids and not joined:
            return  # the usual step: nobody came or went (no per-vehicle work)
        sumo = self.simulation.api.simulation
        # a teleport can end the trip (at the route's end): then it arrived too
        teleporting = set(sumo.getStartingTeleportIDList()) - set(sumo.getArrivedIDList())
        for vid in self._ids:
            if vid not in present:  # arrived, or teleported: then driven again when it is back
                self.simulation.let_go(vid)
                if vid not in teleporting:
                    self._members.pop(vid, None)
        if self._ids and not can_reindex(self.controller):
            raise TypeError(
                f"{type(self.controller).__name__} has no reindex: it cannot take vehicles on "
                "or let them go after its first step"
            )
        joined.sort(key=world.row)  # in SUMO's order: deterministic
        for vid in joined:
            member = self._members[vid]
            if member.max_speed_mps is None:
                member.max_speed_mps = self.simulation.vehicle_type(vid)[1]
            self.simulation.take_on(vid)
            if self.simulation.watch_all_m is None:  # a study reads every vehicle's
                self.simulation.watch_leaders((vid,), self.leader_range_m)
        ids = kept + tuple(joined)
        if can_reindex(self.controller):
            self.controller.reindex(ids, world.speed_mps[world.index(ids)])
        self._ids = ids
        self._speeds_of_members()

    def _speeds_of_members(self) -> None:
        """The driven vehicles' type maxima and set speeds (NaN: the lane's), in their order."""
        members = [self._members[v] for v in self._ids]
        self._max_speed = np.array([m.max_speed_mps for m in members], float)
        self._wanted = np.array(
            [np.nan if m.set_speed_mps is None else m.set_speed_mps for m in members], float
        )

    def drive(
        self,
        world: World,
        leaders: list[str | None] | None = None,
        gaps_m: np.ndarray | None = None,
        lane_leaders: list[str | None] | None = None,
    ) -> DriveStep:
        """Command the driven vehicles, given this step's ``world`` (after :meth:`update`).

        ``leaders`` and ``gaps_m`` are SUMO's lane leaders ahead of every vehicle of ``world``
        and ``lane_leaders`` SUMO's own (``sim.Simulation.ahead``, ``lane_leaders``), when the
        caller has read them already; else they are read for the driven ones.
        """
        ids, sim, dt = self._ids, self.simulation, self.simulation.step_s
        if not ids:
            return DriveStep(world.time_s, (), np.zeros(0), np.zeros(0))
        index = world.index(ids)
        speed = world.speed_mps[index]
        if leaders is None or gaps_m is None or lane_leaders is None:
            own, raw_gaps = sim.lane_leaders(ids)  # what SUMO's car following sees
            mine, gaps = sim.ahead(ids, own, raw_gaps)  # the Observation's ground truth
        else:
            rows = index.tolist()
            mine, gaps = [leaders[k] for k in rows], gaps_m[index]
            # the same list unless a "leader" was dropped (behind, or beyond the range)
            own = mine if lane_leaders is leaders else [lane_leaders[k] for k in rows]
        held = self._held(ids, speed)
        if held.any():
            _restart(self.controller, ids, held, speed)
        lane_map = None if self._maps is None else self._maps.of(ids)
        # SUMO's car following leaves its own leader to us, but for a merge's right of way
        exits = None if self._maps is None else self._maps.exits
        sim.ignore_leaders(ids, _not_merging(own, index, world, lane_map, exits))
        lane_speed = sim.desired_speeds(ids, self._max_speed)
        obs = Observation(
            time_s=world.time_s, step_s=dt, mu=self.mu, ids=ids, index=index, world=world,
            set_speed_mps=np.where(np.isnan(self._wanted), lane_speed, self._wanted),
            leader_gap_m=gaps, leader_speed_mps=world.speeds(mine), lane_map=lane_map,
        )  # fmt: skip
        command = self.controller.step(obs)
        accel = command_accel(command, ids)
        speed_next = np.maximum(speed + accel * dt, 0.0)
        sim.set_speeds(ids, speed_next)
        self._sent = (ids, speed_next)
        return DriveStep(world.time_s, ids, accel, speed_next, dict(command.log), obs, tuple(mine))

    def _held(self, ids: tuple[str, ...], speed_mps: np.ndarray) -> np.ndarray:
        """Which vehicles SUMO has moved at other speeds than commanded, by more than
        :data:`HELD_SHORTFALL_MPS` in all since their last restart (their sum restarts)."""
        sent_ids, sent = self._sent
        before = self._shortfall
        if sent_ids is not ids:  # the group changed: align by id (newcomers were not sent any)
            rows = rows_of(sent_ids, ids)
            known = rows >= 0
            sent = np.where(known, sent[rows] if len(sent) else 0.0, speed_mps)
            before = np.where(known, before[rows] if len(before) else 0.0, 0.0)
        # SUMO delivers a command exactly unless its junction model cuts it short; a vehicle
        # faster than commanded was put back by a teleport, and starts afresh as well
        total = before + np.abs(sent - speed_mps)
        held = total > HELD_SHORTFALL_MPS
        self._shortfall = np.where(held, 0.0, total)
        return held


def _not_merging(
    leaders: list[str | None],
    index: np.ndarray,
    world: World,
    lane_map: BoundLaneMap | None,
    exits: Mapping[str, str] | None,
) -> list[str | None]:
    """SUMO's leaders of the driven vehicles (rows ``index`` of ``world``), less the merging
    ones: a vehicle on a junction's internal lane that is not on the vehicle's route but leads
    into a lane that is (a roundabout's ring at its entry, two approaches joining one exit) is
    SUMO's "leader" by right of way, which SUMO's junction model keeps (docs/studies.md
    section 5). Needs the lane map (``compensation = "map"``); without it every leader is the
    controller's."""
    lanes = world.lane_id
    if not lanes or lane_map is None or not exits:
        return leaders
    out = leaders
    rows = world.index(leaders)
    for k, (r, own) in enumerate(zip(rows.tolist(), index.tolist(), strict=True)):
        if r < 0 or lanes[r] == lanes[own]:
            continue  # no leader, or one in the same lane: the usual case
        beyond = exits.get(lanes[r])  # None: the leader is not inside a junction
        if (
            beyond is not None
            and not lane_map.on_route(k, lanes[r])
            and lane_map.on_route(k, beyond)
        ):
            if out is leaders:
                out = list(leaders)
            out[k] = None
    return out


def _restart(controller, ids: tuple[str, ...], held: np.ndarray, speed_mps: np.ndarray) -> None:
    """Vehicles whose command SUMO's junction model cut short start afresh at the speed they
    have: a controller's own state of them (a plant's speed, its filters) followed the command
    it gave, not the speed SUMO let them have (docs/studies.md section 5)."""
    if not can_reindex(controller):
        return
    keep = tuple(v for v, h in zip(ids, held.tolist(), strict=True) if not h)
    controller.reindex(keep, speed_mps[~held])
    controller.reindex(ids, speed_mps)


class _RouteMaps:
    """The lane map of the driven vehicles' routes ("map" compensation): one map of every route
    met so far, bound to the driven vehicles in their order (docs/studies.md section 5)."""

    def __init__(self, simulation: StudySimulation, net_file: Path) -> None:
        self.simulation, self.net = simulation, net_file
        self.exits = sim_lanemap.junction_exits(net_file)  # internal lane -> the lane beyond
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
