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
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Protocol

import numpy as np
from numba import njit

from sumo_cavoid.control.actuation import ActuationParams, _plant_step, make_actuator
from sumo_cavoid.control.geometry import COMPENSATION_MODES
from sumo_cavoid.control.interface import Command, Observation, World, reindex_state, rows_of
from sumo_cavoid.control.lanemap import LaneMap
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.control.planner import _plan_constants, _plan_kernel, held_mu, plan
from sumo_cavoid.control.sensors import (
    DENSE_PAIRS,
    CurvatureEstimator,
    Detections,
    SensorParams,
    _curvature_kernel,
    _dense_pairs,
    _scan_kernel,
    fov_of,
    radar_arrays,
)
from sumo_cavoid.control.targeting import Bodies, Placement, TargetTracker, _track_kernel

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
        s = config.sensors
        noisy = s.range_noise_m or s.bearing_noise_deg or s.range_rate_noise_mps or s.dropout
        # the fused step (_step_fused) where it gives the staged step's commands (and no timer)
        self._fused = config.actuation == "plant" and not noisy and not s.yaw_rate_noise_radps > 0.0
        # the yaw-rate circle's compensation (off the lane map, "map" is "exact")
        self._yaw_mode = "exact" if config.compensation == "map" else config.compensation
        self._fov = fov_of(s)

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
        timer = self.timer
        if timer is not None:
            timer.start()
        i = np.asarray(obs.index)
        if i.size and i.dtype.kind not in "iu":
            raise ValueError(f"the observation's index holds {i.dtype} values, not rows")
        i = i.astype(np.intp, copy=False)
        if i.shape != (self.n,) or (obs.ids is not self.ids and tuple(obs.ids) != self.ids):
            foreign = sorted(set(obs.ids) - set(self.ids))[:3]
            raise ValueError(
                f"the observation's vehicles ({i.size}"
                + (f"; {', '.join(map(repr, foreign))} among them" if foreign else "")
                + f") are not the {self.n} the controller drives: reindex it first"
            )
        if abs(obs.step_s - self.config.step_s) > 1e-9:
            raise ValueError(
                f"the observation's step_s {obs.step_s:g} s is not the controller's "
                f"{self.config.step_s:g} s"
            )
        obs = _in_float64(obs)
        world = obs.world
        speed = world.speed_mps[i]
        if self.actuator is None:
            self.actuator = self._make_actuator(speed)
        if (
            self._fused and timer is None and obs.set_speed_mps is not None
            and i.size * world.speed_mps.size < DENSE_PAIRS
        ):  # fmt: skip
            return self._step_fused(obs, i)
        return self._step_staged(obs, i, speed)

    def _step_staged(self, obs: Observation, i: np.ndarray, speed: np.ndarray) -> Command:
        """The step stage by stage: each stage's own call (and the timer's laps between)."""
        cfg, world, timer = self.config, obs.world, self.timer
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
            placement, rate = self._placement(obs.lane_map, world, i, heading, detections, speed)
            detections = replace(detections, rho_rate_mps=rate)
        width = self._full("lane_width", cfg.lane_width_m)
        bodies = Bodies(world.x_m[i], world.y_m[i], heading, world.width_m[i], world.x_m,
                        world.y_m, world.heading_rad, world.length_m, world.width_m)  # fmt: skip
        sel = self.tracker.update(detections, c, self._yaw_mode, width, speed, world.ids, placement,
                                  bodies=bodies)  # fmt: skip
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
        mu = self._full("mu", held_mu(obs.mu))
        result = plan(
            speed, None if obs.set_speed_mps is None else _floats(obs.set_speed_mps, self.n),
            sel.gap_m, leader_speed, mu,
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
        command = _command(
            act.accel_mps2, target, sel.gap_m, sel.range_rate_mps, result.d_des_m,
            result.accel_mps2, act.throttle_pct, act.brake_mpa, result.mode, sel.lateral_m,
        )  # fmt: skip
        if timer is not None:
            timer.lap("other")
        return command

    def _step_fused(self, obs: Observation, i: np.ndarray) -> Command:
        """The same step in two compiled calls, :func:`_sense` and :func:`_act` (the lane
        map's placement, where it applies, between them): at a few vehicles the stages' own
        calls, checks and results cost several times their arithmetic (docs/performance.md
        section 1). The same arithmetic in the same order, so the same commands bit for bit
        (tests/test_cavoid.py, tests/test_study_sumo.py); taken where that holds: no noise (its
        draws sit between the stages), the plant, and the radar's dense pairs. The inputs go
        in as float64 arrays, as the stages convert them (another type would compile the
        kernels again)."""
        cfg, world = self.config, obs.world
        curv, yaw, sensors, tracker, act = (
            self.curvature, self.curvature.yaw, cfg.sensors, self.tracker, self.actuator
        )  # fmt: skip
        ox, oy, oh, ov, olen, owid = (
            world.x_m, world.y_m, world.heading_rad, world.speed_mps, world.length_m,
            world.width_m,
        )  # fmt: skip
        speed, step_s = ov[i], float(obs.step_s)
        ex, ey = ox[i], oy[i]
        sensed, pairs, values = _sense(
            ex, ey, oh[i], speed, olen[i], cfg.compensation != "none", ox, oy, oh, ov,
            olen, owid, i, yaw._heading, yaw._stages, yaw._seeded, curv._speed, curv._seeded,
            curv._c, yaw.alpha, yaw.dt_s, sensors.min_speed_for_curvature_mps,
            sensors.radar_range_m, *self._fov,
        )  # fmt: skip
        c, heading = sensed
        n, m = i.size, world.x_m.size
        place, rate = _NO_PLACEMENT, values[2]
        if cfg.compensation == "map" and obs.lane_map is not None and world.lane_id:
            det = Detections((n, m), pairs[0], pairs[1], values[0], values[1], values[2])
            place, rate = self._placement(obs.lane_map, world, i, heading, det, speed)
        known, prev = tracker.begin(m, world.ids)
        mode = COMPENSATION_MODES.index(self._yaw_mode)
        gains = self._filter_gains(step_s)
        t, b, model, pid = act.tables.throttle, act.tables.brake, act.model, act.pid
        t_delay, b_delay = model._throttle_delay, model._brake_delay
        floats, ints = _act(
            pairs[0], pairs[1], values[0], values[1], rate, c, mode,
            self._full("lane_width", cfg.lane_width_m), place.along_m, place.lateral_m,
            place.width_m, place.mapped, place.heading_rad, place.ego_lateral_m, ex, ey, heading,
            owid[i], ox, oy, oh, olen, owid, prev, tracker._gap, tracker._rate, tracker._lateral,
            tracker._target_speed, tracker._unseen_s, speed, tracker.dt_s,
            tracker.params.target_hold_s,
            cfg.planner.leader_model == "constant_accel", self.leader_speed, self.leader_accel,
            step_s, gains[1], gains[2],
            _floats(obs.set_speed_mps, n), self._full("mu", held_mu(obs.mu)), self.prev_a_des,
            self.risk_latched,
            _plan_constants(cfg.planner, step_s),
            act._constants, t.speed_mps, t.accel_mps2, t._corners, b.speed_mps, b.accel_mps2,
            b._corners, pid.integral_mps2, pid.previous_error_mps2, act.previous_mode,
            act.pedal, act.measured_accel_mps2, act._blocked_up, act._blocked_down,
            model.speed_mps, model.throttle_lag_pct, model.brake_lag_mpa, t_delay.buffer,
            t_delay.head, b_delay.buffer, b_delay.head,
        )  # fmt: skip
        col, mode_of = ints
        tracker.end(col, known, floats[5:8], floats[3], floats[4])
        if cfg.planner.leader_model == "constant_accel":
            self.leader_speed, self.leader_accel = floats[8], floats[9]
        self.prev_a_des = floats[10]
        self.risk_latched = mode_of == _RISK
        act.advance_delays()
        return _command(
            floats[15], self._target_ids(world.ids)[col], floats[0], floats[1], floats[12],
            floats[10], floats[13], floats[14], mode_of, floats[2],
        )  # fmt: skip

    def _full(self, name: str, value: float) -> np.ndarray:
        """``value`` for every vehicle, kept while it and the vehicles are the same (the
        stages only read it; writable, as a read-only array compiles a kernel again)."""
        kept = self._kept.get(name)
        if kept is None or kept[0] != value or kept[1].size != self.n:
            kept = self._kept[name] = (value, np.full(self.n, float(value)))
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
        speed: np.ndarray,
    ) -> tuple[Placement, np.ndarray]:
        """The detections placed on each ego's lane path ahead (compensation ``"map"``), and
        their range rates as rates along the path (:func:`_along_path_rate`).

        A detection goes back to the network frame through the radar's own pose; the ego's
        place on its path is SUMO's lane and lane position (its front bumper's), and its offset
        from the path is its front bumper's, placed with the detections (off the lane's centre
        in the sublane model).
        """
        lane_ids = world.lane_id
        lane = lane_map.lookup([lane_ids[r] for r in i.tolist()])
        e, k, n = det.ego, det.ego.size, i.size
        bearing = heading_rad[e] + det.theta_rad
        ex, ey = world.x_m[i], world.y_m[i]
        px = np.concatenate((ex[e] + det.rho_m * np.cos(bearing), ex))
        py = np.concatenate((ey[e] + det.rho_m * np.sin(bearing), ey))
        placed = lane_map.place(
            lane, world.lane_pos_m[i], np.concatenate((e, np.arange(n))), px, py,
            np.concatenate((det.rho_m, np.zeros(n))),
        )  # fmt: skip
        along, lateral, width, path_rad = (values[:k] for values in placed)
        mapped = lane[e] >= 0
        ego_lateral = placed[1][k:]
        return Placement(along, lateral, width, mapped, path_rad, ego_lateral), _along_path_rate(
            det.rho_rate_mps, det.theta_rad, bearing, path_rad, speed[e], mapped
        )

    def _make_actuator(self, speed_mps: np.ndarray):
        cfg = self.config
        # a vehicle's own model starts at rest where its speed reading is not a speed
        speed = np.where(np.isfinite(speed_mps), speed_mps, 0.0)
        return make_actuator(cfg.actuation, cfg.actuation_params, self.n, cfg.step_s, speed)

    def _filter_gains(self, dt: float) -> tuple[float, float, float]:
        """The leader filter's ``(dt, alpha, beta)`` (:meth:`_leader_accel`), kept per ``dt``."""
        if self._gains[0] != dt:
            p = np.exp(-dt / LEADER_FILTER_TIME_CONSTANT_S)
            self._gains = (dt, 1.0 - p * p, (1.0 - p) ** 2)
        return self._gains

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
        _, alpha, beta = self._filter_gains(dt)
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


_F64 = np.dtype(np.float64)
_WORLD_FLOATS = ("x_m", "y_m", "heading_rad", "speed_mps", "length_m", "width_m", "lane_pos_m")


def _in_float64(obs: Observation) -> Observation:
    """``obs`` with the world's columns the controller reads as float64 arrays (the sim layer's
    are; a user's may be float32 or int), so both of its paths compute alike."""
    w = obs.world
    if (
        w.x_m.dtype == w.y_m.dtype == w.heading_rad.dtype == w.speed_mps.dtype
        == w.length_m.dtype == w.width_m.dtype == w.lane_pos_m.dtype == _F64
    ):  # fmt: skip
        return obs
    floats = {f: np.asarray(getattr(w, f), dtype=float) for f in _WORLD_FLOATS}
    return replace(obs, world=replace(w, **floats))


def _floats(values, n: int) -> np.ndarray:
    """Set speeds as a writable, contiguous float64 ``(n,)`` array (no copy if they are one)."""
    a = np.asarray(values, dtype=float)
    if a.shape != (n,) or not (a.flags.c_contiguous and a.flags.writeable):
        if a.size not in (1, n):
            raise ValueError(
                f"the observation's set_speed_mps has {a.size} values for {n} vehicles"
            )
        a = np.array(np.broadcast_to(a.reshape(-1) if a.size == n else a.reshape(()), (n,)))
    return a


@njit(cache=True, nogil=True, error_model="numpy")
def _along_path_rate(rate, theta, bearing, path_rad, v_ego, mapped):  # pragma: no cover
    """Range rates as closing rates along the path (compensation ``"map"``, docs/method.md
    section 2): the Doppler rate is ``v2 cos(psi2 - beta) - v1 cos(theta)`` (line of sight
    ``beta``, its bearing ``theta`` off the radar's axis, along which the ego moves), so with the
    target moving along the path at its foot (``psi2``) its speed is ``(rate + v1 cos(theta)) /
    cos(psi2 - beta)`` and the rate along the path that less ``v1``. A leader round a bend or
    past a kink of the lanes moves partly across the line of sight; read as closing, that was
    braking for nothing. Kept as measured where the path there is more than 60 degrees off the
    line of sight (a crossing, not a leader) or the detection is not on the map (``v_ego`` per
    detection; one compiled pass, as NumPy's calls cost some 20 us a step at a few)."""
    out = rate.copy()
    for p in range(rate.size):
        toward = np.cos(path_rad[p] - bearing[p])  # False below for NaN: not placed
        if mapped[p] and toward > 0.5 and np.isfinite(v_ego[p]):
            out[p] = (rate[p] + v_ego[p] * np.cos(theta[p])) / toward - v_ego[p]
    return out


def _command(accel, target, gap, rate, d_des, a_des, throttle, brake, mode, lateral) -> Command:
    """The step's command and its log columns (docs/outputs.md section 1)."""
    return Command(
        accel_mps2=accel,
        log={
            "target": target,
            "gap_m": gap,
            "range_rate_mps": rate,
            "d_des_m": d_des,
            "a_des_mps2": a_des,
            "throttle_pct": throttle,
            "brake_mpa": brake,
            "mode": MODE_NAMES[mode],
            "target_lateral_m": lateral,
        },
    )


_NO_PLACEMENT = Placement(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool),
                          np.zeros(0), np.zeros(0))  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _sense(
    ex, ey, h, v, length, compensate, ox, oy, oh, ov, olen, owid, exclude,
    prev_h, stages, yaw_seeded, speed_stages, seeded, c, alpha, dt, min_speed, radar_range,
    half_fov, near_range, half_near,
):  # pragma: no cover (compiled)  # fmt: skip
    """The staged step's yaw-rate sensor and curvature (``CurvatureEstimator.update``), the
    radar's turn with the front bumper and its noise-free dense scan (``radar_arrays``): the
    curvature and radar heading as rows, the detections' pairs and values."""
    m = ox.size
    if not (oy.size == oh.size == ov.size == olen.size == owid.size == m):
        raise ValueError("the world's columns differ in length")
    if not (prev_h.size == seeded.size == c.size == exclude.size == h.size):
        raise ValueError("the observation's vehicles are not the controller's")
    _curvature_kernel(h, v, np.zeros(0), prev_h, stages, yaw_seeded, speed_stages, seeded, c,
                      alpha, dt, min_speed)  # fmt: skip
    out = np.empty((2, h.size))
    out[0] = c
    for e in range(h.size):
        out[1, e] = h[e] + c[e] * length[e] / 2.0 if compensate else h[e]
    ij = _dense_pairs(ex, ey, ox, oy, olen, owid, radar_range, exclude)
    pairs, values = _scan_kernel(ij[0], ij[1], ex, ey, out[1], v, ox, oy, oh, ov, olen, owid,
                                 radar_range, half_fov, near_range, half_near, np.zeros((4, 0)),
                                 False, 0.0)  # fmt: skip
    return out, pairs, values


@njit(cache=True, nogil=True, error_model="numpy")
def _act(
    ego, obj, rho, theta, rho_rate, c, mode, width, map_along, map_lateral, map_width, mapped,
    map_heading, ego_lateral, rx, ry, rh, ew, bx, by, bh, blen, bwid, prev, last_gap, last_rate,
    last_lateral,
    last_speed, last_unseen, v_ego, dt, hold_s,
    const_accel, leader_speed, leader_accel, step_s, alpha, beta,
    v_des, mu, prev_a_des, risk_latched, plan_k,
    plant_k, t_speed, t_accel, t_corners, b_speed, b_accel, b_corners, integral, previous_error,
    previous_mode, pedal, measured, blocked_up, blocked_down, speed, throttle_lag, brake_lag,
    throttle_buffer, throttle_head, brake_buffer, brake_head,
):  # pragma: no cover (compiled)  # fmt: skip
    """The staged step's tracking (``TargetTracker.update``), leader filter, planner (``plan``)
    and plant (``PlantActuator.step``) in one call, the state updated as they update it.

    Returns the float rows: the tracker's 8 (gap, rate, lateral, target speed, unseen time,
    copies of the first three), the filter's 2, the plan's 3 (command, cost, d_des), the
    plant's 4 (throttle, brake, acceleration, end speed); and the int rows: target column and
    mode."""
    n = c.size
    col, held, tracked = _track_kernel(
        ego, obj, rho, theta, rho_rate, c, mode, width, map_along, map_lateral, map_width,
        mapped, map_heading, ego_lateral, rx, ry, rh, ew, bx, by, bh, blen, bwid, prev, last_gap,
        last_rate,
        last_lateral, last_speed, last_unseen, v_ego, dt,
        hold_s,
    )  # fmt: skip
    floats = np.full((17, n), np.nan)
    floats[0:8] = tracked
    gap, rate = tracked[0], tracked[1]
    inputs = np.empty((8, n))  # plan()'s rows (planner._PLAN_FILLS' order)
    inputs[0], inputs[1], inputs[2] = v_ego, v_des, gap
    inputs[4], inputs[6] = mu, prev_a_des
    inputs[5] = 0.0
    for k in range(n):
        s = v_ego[k] + rate[k]
        inputs[3, k] = s if (s > 0.0 or s != s) else 0.0  # as np.maximum(s, 0.0): NaN stays
        inputs[7, k] = 1.0 if risk_latched[k] else 0.0
    if const_accel:
        same = np.empty(n, dtype=np.bool_)
        for k in range(n):
            same[k] = col[k] >= 0 and col[k] == prev[k]
        filtered = _alpha_beta(same, v_ego + rate, held, leader_speed, leader_accel, step_s,
                               alpha, beta)  # fmt: skip
        floats[8:10] = filtered
        inputs[5] = filtered[1]
    planned = np.empty((3, n))
    plan_mode = np.empty(n, dtype=np.int8)
    _plan_kernel(0, n, inputs, plan_k, planned, plan_mode, np.empty(n, dtype=np.bool_))
    floats[10:13] = planned
    actuated = np.empty((4, n))
    _plant_step(
        planned[0], plan_mode.astype(np.int64), mu, plant_k, t_speed, t_accel, t_corners,
        b_speed, b_accel, b_corners, integral, previous_error, previous_mode, pedal, measured,
        blocked_up, blocked_down, speed, throttle_lag, brake_lag, throttle_buffer,
        throttle_head, brake_buffer, brake_head, actuated,
    )  # fmt: skip
    floats[13:17] = actuated
    ints = np.empty((2, n), dtype=np.int64)
    ints[0] = col
    ints[1] = plan_mode
    return floats, ints
