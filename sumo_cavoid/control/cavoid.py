"""The cavoid controller: the paper's method, step by step, for every controlled vehicle at once.

radar and yaw-rate sensor (``sensors``) -> target selection with the curved-road distance
compensation (``targeting``; the lane map's path, ``lanemap``, or the yaw-rate circle,
``geometry``) -> safety distance, 10 s prediction and the global
optimum of the objective (``planner``) -> PID, calibration tables and switching onto the
longitudinal vehicle model (``actuation``, ``vehicle``) -> the acceleration SUMO is told.

It sees the world only as its sensors do: SUMO's ground truth goes in, detections come out, and
SUMO's own lane leader is never consulted (the loop reads it only to score the selection).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from numba import njit

from sumo_cavoid.control.actuation import ActuationParams, make_actuator
from sumo_cavoid.control.interface import Command, Observation, World, reindex_state, rows_of
from sumo_cavoid.control.lanemap import LaneMap
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.control.planner import plan
from sumo_cavoid.control.sensors import CurvatureEstimator, Detections, SensorParams, radar_arrays
from sumo_cavoid.control.targeting import Placement, TargetTracker

MODE_NAMES = np.array([m.name.lower() for m in Mode], dtype=object)
# The leader estimator's alpha-beta filter has a double pole at exp(-dt / this): an 8 m/s^2
# braking onset is read as 5 m/s^2 after two steps of 0.1 s (docs/method.md section 3).
LEADER_FILTER_TIME_CONSTANT_S = 0.1
_RISK = Mode.RISK.value
STAGES = ("radar", "tracking", "planner", "actuation")  # what a StageTimer is told, besides "other"


class StageTimer(Protocol):
    """Told where :meth:`CavoidController.step` spends its time (the benchmark's breakdown).

    ``start`` is called as a step begins, then ``lap(stage)`` as each stretch of it ends, with one
    of :data:`STAGES` or ``"other"`` (the yaw-rate sensor, the leader-acceleration filter, the
    log columns); the stretches follow each other, so together they cover the whole step.
    """

    def start(self) -> None: ...

    def lap(self, stage: str) -> None: ...


@dataclass(frozen=True)
class CavoidConfig:
    """Everything the cavoid controller is built from (the scenario's parameter tables)."""

    step_s: float  # SUMO's step: the controller runs once per step
    planner: PlannerParams = field(default_factory=PlannerParams)
    actuation_params: ActuationParams = field(default_factory=ActuationParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    compensation: Literal["map", "exact", "paper", "none"] = "map"
    actuation: Literal["plant", "lag", "ideal"] = "plant"
    lane_width_m: float = 4.0  # the target corridor is half a lane width either side of the path
    seed: int = 0  # sensor noise and dropout


def config_of(scenario: Any) -> CavoidConfig:
    """The controller's configuration from a scenario's tables (read by attribute, so the core
    needs no import of the scenario layer)."""
    return CavoidConfig(
        step_s=scenario.step_s,
        planner=scenario.planner,
        actuation_params=scenario.actuation,
        sensors=scenario.sensors,
        compensation=scenario.ego.compensation,
        actuation=scenario.ego.actuation,
        lane_width_m=scenario.road.lane_width_m,
        seed=scenario.seed,
    )


def from_scenario(scenario: Any, ids: tuple[str, ...]) -> CavoidController:
    """The registry's ``"cavoid"`` factory: a controller from a scenario's parameter tables."""
    return CavoidController(config_of(scenario), ids)


class CavoidController:
    """The paper's controller for the vehicles ``ids`` (``controller = "cavoid"``)."""

    VEHICLE_STATE = ("prev_a_des", "risk_latched", "leader_speed", "leader_accel")
    VEHICLE_PARTS = ("curvature", "tracker", "actuator")

    def __init__(
        self, config: CavoidConfig, ids: tuple[str, ...], timer: StageTimer | None = None
    ) -> None:
        self.config = config
        self.timer = timer  # None: not timed, and nothing is spent on timing
        self.ids = ids
        n = len(ids)
        self.n = n
        dt = config.step_s
        self.rng = np.random.default_rng(config.seed)
        self.curvature = CurvatureEstimator(n, config.sensors, dt, self.rng)
        self.tracker = TargetTracker(n, config.sensors, dt)
        self.actuator = None  # built at the first step, from the speed SUMO reports
        self.prev_a_des = np.zeros(n)
        self.risk_latched = np.zeros(n, dtype=bool)  # the last step was Mode.RISK
        self.leader_speed = np.full(n, np.nan)
        self.leader_accel = np.zeros(n)
        self._ids_of: tuple[str, ...] | None = None
        self._ids_none = np.array((None,), dtype=object)
        self._kept: dict[str, tuple[float, np.ndarray]] = {}  # _full's arrays
        self._gains: tuple[float, float, float] = (math.nan, 0.0, 0.0)  # dt, alpha, beta

    def reindex(self, ids: tuple[str, ...], speed_mps: np.ndarray) -> None:
        """Drive ``ids`` from now on: kept vehicles keep their state (filters, targets, PID,
        pedals, powertrain), new ones start as at a run's start, at ``speed_mps``."""
        rows = rows_of(self.ids, ids)
        added = rows < 0
        fresh = CavoidController(self.config, tuple(np.array(ids, dtype=object)[added]))
        if self.actuator is not None:
            speed = np.asarray(speed_mps, dtype=float)[added]
            fresh.actuator = fresh._make_actuator(speed)
        reindex_state(self, rows, fresh)
        self.ids = tuple(ids)

    def step(self, obs: Observation) -> Command:
        cfg, world, i, timer = self.config, obs.world, obs.index, self.timer
        if timer is not None:
            timer.start()
        speed = world.speed_mps[i]
        if self.actuator is None:
            self.actuator = self._make_actuator(speed)
        heading = world.heading_rad[i]
        c = self.curvature.update(heading, speed)
        # SUMO's heading is the back-to-front chord; on a curve the front bumper, where the radar
        # sits, moves C L / 2 further round. The predicted path (eqs. 6-8) is tangent to that
        # motion, so the compensating modes turn the radar frame with it (else a leader at s
        # looks s L / 2R off the path); "none" is the naive radar along the body axis.
        if cfg.compensation != "none":
            heading = heading + c * world.length_m[i] / 2.0
        if timer is not None:
            timer.lap("other")
        detections = radar_arrays(
            world.x_m[i], world.y_m[i], heading, speed, world.x_m, world.y_m, world.heading_rad,
            world.speed_mps, world.length_m, world.width_m, cfg.sensors, self.rng,
            np.asarray(i, dtype=np.intp),
        )  # fmt: skip
        if timer is not None:
            timer.lap("radar")
        placement = None
        if cfg.compensation == "map" and obs.lane_map is not None and world.lane_id:
            placement = self._placement(obs.lane_map, world, i, heading, detections)
        yaw_mode = "exact" if cfg.compensation == "map" else cfg.compensation  # off the map
        width = self._full("lane_width", cfg.lane_width_m)
        sel = self.tracker.update(detections, c, yaw_mode, width, speed, world.ids, placement)
        if timer is not None:
            timer.lap("tracking")
        leader_speed = np.maximum(speed + sel.range_rate_mps, 0.0)
        target = self._target_ids(world.ids)[sel.index]
        leader_accel = None  # the paper's constant-speed leader needs no acceleration estimate
        if cfg.planner.leader_model == "constant_accel":
            leader_accel = self._leader_accel(
                sel.same, speed + sel.range_rate_mps, sel.held, obs.step_s
            )
        if timer is not None:
            timer.lap("other")
        mu = self._full("mu", obs.mu)
        result = plan(
            speed, obs.set_speed_mps, sel.gap_m, leader_speed, mu,
            cfg.planner, leader_accel_mps2=leader_accel, prev_accel_mps2=self.prev_a_des,
            dt_s=obs.step_s, risk_latched=self.risk_latched,
        )  # fmt: skip
        if timer is not None:
            timer.lap("planner")
        self.prev_a_des = result.accel_mps2
        self.risk_latched = result.mode == _RISK
        act = self.actuator.step(result.accel_mps2, result.mode, mu)
        if timer is not None:
            timer.lap("actuation")
        command = Command(
            accel_mps2=act.accel_mps2,
            log={
                "target": target,
                "gap_m": sel.gap_m,
                "range_rate_mps": sel.range_rate_mps,
                "d_des_m": result.d_des_m,
                "a_des_mps2": result.accel_mps2,
                "throttle_pct": act.throttle_pct,
                "brake_mpa": act.brake_mpa,
                "mode": MODE_NAMES[result.mode],
                "target_lateral_m": sel.lateral_m,
            },
        )
        if timer is not None:
            timer.lap("other")
        return command

    def _full(self, name: str, value: float) -> np.ndarray:
        """``value`` for every vehicle, kept while it and the vehicles are the same (the
        stages only read it; writable, as a read-only array compiles a kernel again)."""
        kept = self._kept.get(name)
        if kept is None or kept[0] != value or kept[1].size != self.n:
            kept = self._kept[name] = (value, np.full(self.n, value))
        return kept[1]

    def _target_ids(self, ids: tuple[str, ...]) -> np.ndarray:
        """The object ids and a trailing None (index -1: no target), kept while ``ids`` is."""
        if self._ids_of is not ids and self._ids_of != ids:
            self._ids_of, self._ids_none = ids, np.array((*ids, None), dtype=object)
        return self._ids_none

    def _placement(
        self,
        lane_map: LaneMap,
        world: World,
        i: np.ndarray,
        heading_rad: np.ndarray,
        det: Detections,
    ) -> Placement:
        """The detections placed on each ego's lane path ahead (compensation ``"map"``).

        A detection goes back to the network frame through the radar's own pose; the ego's
        place on its path is SUMO's lane and lane position (its front bumper's).
        """
        lane_ids = world.lane_id
        lane = lane_map.lookup([lane_ids[r] for r in i.tolist()])
        e = det.ego
        bearing = heading_rad[e] + det.theta_rad
        px = world.x_m[i][e] + det.rho_m * np.cos(bearing)
        py = world.y_m[i][e] + det.rho_m * np.sin(bearing)
        along, lateral, width = lane_map.place(lane, world.lane_pos_m[i], e, px, py, det.rho_m)
        return Placement(along, lateral, width, lane[e] >= 0)

    def _make_actuator(self, speed_mps: np.ndarray):
        cfg = self.config
        return make_actuator(cfg.actuation, cfg.actuation_params, self.n, cfg.step_s, speed_mps)

    def _leader_accel(
        self, same_target: np.ndarray, speed_mps: np.ndarray, held: np.ndarray, dt: float
    ) -> np.ndarray:
        """The target's acceleration: an alpha-beta filter on its measured speed (ego speed +
        range rate), docs/method.md section 3.

        Critically damped (double pole ``p = exp(-dt / LEADER_FILTER_TIME_CONSTANT_S)``:
        ``alpha = 1 - p^2``, ``beta = (1 - p)^2``). A held target (a dropout) is predicted, not
        measured; a new target (``same_target`` False: the tracker's) starts at its measured
        speed with acceleration 0, so a target switch (a cut-in, a cut-out) never reads as a
        jump of the range rate.
        """
        if self._gains[0] != dt:
            p = np.exp(-dt / LEADER_FILTER_TIME_CONSTANT_S)
            self._gains = (dt, 1.0 - p * p, (1.0 - p) ** 2)
        _, alpha, beta = self._gains
        self.leader_speed, self.leader_accel = _alpha_beta(
            same_target, speed_mps, held, self.leader_speed, self.leader_accel, dt, alpha, beta
        )
        return self.leader_accel


@njit(cache=True, nogil=True, error_model="numpy")
def _alpha_beta(same_target, speed, held, last_speed, last_accel, dt, alpha, beta):
    """One step of :meth:`CavoidController._leader_accel`'s filter, vehicle by vehicle (in
    one compiled call: its dozen NumPy calls cost a study step some 20 us): the new speed and
    acceleration estimates as the rows of one array."""
    n = speed.size
    if not (same_target.size == held.size == last_speed.size == last_accel.size == n):
        raise ValueError("the leader filter's arrays differ in length")
    out = np.empty((2, n))
    for k in range(n):
        same = same_target[k] and math.isfinite(speed[k]) and math.isfinite(last_speed[k])
        if same:
            predicted = last_speed[k] + last_accel[k] * dt
            residual = 0.0 if held[k] else speed[k] - predicted
            out[0, k] = predicted + alpha * residual
            out[1, k] = last_accel[k] + beta * residual / dt
        else:
            out[0, k] = speed[k]
            out[1, k] = 0.0
    return out
