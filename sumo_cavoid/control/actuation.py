"""Acceleration compensation and actuation: PID, calibration tables, pedal switching, actuators.

Paper section 4 (Table 1, Figs. 9-11) and docs/method.md section 6. The planner's desired
acceleration ``a_des`` reaches the road through one of three actuators, chosen per scenario
(``[ego] actuation``), all behind one interface (:func:`make_actuator`)::

    "plant": a_des -> PID on (a_des - a_measured) -> a_cmd = a_des + compensation
             -> switching logic (Fig. 11) -> calibration tables (Fig. 10) -> throttle / brake
             -> LongitudinalModel (the car, heavier and draggier than the tables believe)
    "lag":   first-order lag of a_des, bounded by mu g
    "ideal": a_des applied directly, bounded by mu g

In every mode ``Mode.RISK`` means full braking: full brake pressure with the throttle at its
minimum for the plant, ``-mu g`` for the lag and ideal actuators.

Vectorised over the ``n`` controlled vehicles: no Python loop over vehicles. The plant
actuator runs its PID, switching and model at a substep (10 ms by default, a powertrain ECU's
rate) inside each SUMO step, for two reasons: the actuators' dead times (30-50 ms) are shorter
than a 0.1 s SUMO step and would round away; and with the paper's ``kp = 4`` a loop closed only
every 0.1 s around the 0.2 s brake lag has its discrete pole near -0.8 (each step overshoots the
last, slowly damped), whereas at 10 ms it is a continuous-like loop with a phase margin of about
55 degrees (crossover ~19 rad/s against the brake lag, dead time and one substep of measurement).

The substep loop is the hot path of a closed-loop run (10 passes per SUMO step) on arrays of a
few elements, where NumPy's cost is its number of calls, not arithmetic; so
:meth:`PlantActuator.step` runs it compiled (``_plant_step``, Numba), element by element with
the same formulas as the NumPy building blocks (:class:`AccelerationPID`, :func:`switch_pedals`,
``CalibrationTable.lookup``, ``LongitudinalModel.substep``), which remain the reference it is
tested against (docs/performance.md section 1).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal, Protocol

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from sumo_cavoid.common import config
from sumo_cavoid.control.calibration import CalibrationTables, load_calibration
from sumo_cavoid.control.modes import Mode
from sumo_cavoid.control.vehicle import (
    G_MPS2,
    NOMINAL,
    PLANT_DRAG_FACTOR,
    PLANT_MASS_FACTOR,
    LongitudinalModel,
    VehicleParams,
    coast_accel,
)

FloatArray = NDArray[np.float64]

ACTUATION_PREFIXES = ("pid_", "lag_", "hysteresis_", "plant_")
"""``[controller]`` keys starting with one of these belong to :class:`ActuationParams`."""

ActuatorKind = Literal["plant", "lag", "ideal"]


class Pedal(IntEnum):
    """Which pedal the switching logic has engaged (paper Fig. 11)."""

    THROTTLE = 0
    BRAKE = 1


# Plain ints for the per-substep comparisons (an enum member's attribute lookup costs more than
# the comparison on a small array).
_BRAKE = int(Pedal.BRAKE)
_RISK = int(Mode.RISK)


@dataclass(frozen=True)
class ActuationParams:
    """The scenario's ``[controller]`` keys that belong to the actuation (section 4).

    Build with ``config.build(ActuationParams, table, "controller")`` from the keys whose names
    start with one of :data:`ACTUATION_PREFIXES`.
    """

    pid_kp: float = 4.0  # paper section 4
    pid_ki: float = 2.0  # [1/s] paper section 4
    pid_kd: float = 0.0  # [s] paper section 4
    pid_output_limit_mps2: float = 5.0  # bound on the compensation added to a_des
    lag_time_constant_s: float = 0.3  # "lag" actuator: first-order time constant
    # Throttle -> brake only once the command is this far below the coasting acceleration
    # (brake -> throttle at the coasting acceleration itself): wider than the command's ripple
    # from the PID (kp + 1 = 5 times a step in a_des) on a noisy follow, narrow enough that the
    # coasting it causes is small beside the comfort limits (ISO 15622 ~ 2-3.5 m/s^2).
    hysteresis_mps2: float = 0.3
    plant_mass_factor: float = PLANT_MASS_FACTOR  # simulated mass / calibration's mass
    plant_drag_factor: float = PLANT_DRAG_FACTOR  # simulated Cd / calibration's Cd
    plant_grade_pct: float = 0.0  # road grade seen by the simulated car (tables assume flat)
    plant_substep_s: float = 0.01  # upper bound of the plant's integration and PID step

    def problems(self) -> list[tuple[str, str]]:
        return [
            *config.non_negative(self, "pid_kp", "pid_ki", "pid_kd", "hysteresis_mps2"),
            *config.positive(self, "pid_output_limit_mps2", "lag_time_constant_s"),
            *config.within(self, "hysteresis_mps2", 0.0, 2.0),
            *config.within(self, "plant_mass_factor", 0.5, 2.0),
            *config.within(self, "plant_drag_factor", 0.5, 2.0),
            *config.within(self, "plant_grade_pct", -30.0, 30.0),
            *config.positive(self, "plant_substep_s"),
            *config.within(self, "plant_substep_s", 0.0, 0.1),
        ]

    def plant_vehicle(self, nominal: VehicleParams = NOMINAL) -> VehicleParams:
        """The simulated car: ``nominal`` with this model error (mass, drag) and grade."""
        scaled = nominal.scaled(self.plant_mass_factor, self.plant_drag_factor)
        return dataclasses.replace(scaled, grade_pct=self.plant_grade_pct)


# ----------------------------------------------------------------------------------------------
# PID compensation (paper section 4, Table 1 "PID closed-loop control", Fig. 9)


class AccelerationPID:
    """PID on the acceleration deviation ``a_des - a_measured``; its output is added to ``a_des``.

    Anti-windup by conditional integration: the integral is frozen while the output is at its
    limit, or the actuator is saturated (``blocked_up``/``blocked_down``), in the direction the
    error pushes. The derivative acts on the error (``kd = 0`` in the paper, so it is inert
    unless configured).
    """

    VEHICLE_STATE = ("integral_mps2", "previous_error_mps2")

    def __init__(self, kp: float, ki: float, kd: float, output_limit_mps2: float, n: int) -> None:
        self.kp, self.ki, self.kd = kp, ki, kd
        self.output_limit_mps2 = output_limit_mps2
        self.integral_mps2 = np.zeros(n)
        self.previous_error_mps2 = np.full(n, np.nan)  # NaN: no previous error (no derivative)

    def reset(self, mask: ArrayLike) -> None:
        """Forget the integral and the previous error where ``mask`` is true (a mode change)."""
        mask = np.asarray(mask, dtype=bool)
        self.integral_mps2[mask] = 0.0
        self.previous_error_mps2[mask] = np.nan

    def step(
        self,
        error_mps2: FloatArray,
        dt_s: float,
        blocked_up: FloatArray | bool = False,
        blocked_down: FloatArray | bool = False,
    ) -> FloatArray:
        """The compensation for this error over ``dt_s``, within ``+-output_limit_mps2``."""
        proportional = self.kp * error_mps2
        candidate = self.integral_mps2 + self.ki * error_mps2 * dt_s
        unclipped = proportional + candidate
        if self.kd != 0.0:  # the paper's kd = 0 needs no derivative (it runs every substep)
            rate = (error_mps2 - self.previous_error_mps2) / dt_s
            derivative = self.kd * np.nan_to_num(rate, nan=0.0)
            unclipped = unclipped + derivative
        self.previous_error_mps2 = error_mps2.copy()
        limit = self.output_limit_mps2
        hold = ((error_mps2 > 0) & ((unclipped > limit) | blocked_up)) | (
            (error_mps2 < 0) & ((unclipped < -limit) | blocked_down)
        )
        self.integral_mps2 = np.where(hold, self.integral_mps2, candidate)
        output = proportional + self.integral_mps2
        if self.kd != 0.0:
            output = output + derivative
        return np.minimum(np.maximum(output, -limit), limit)


# ----------------------------------------------------------------------------------------------
# Switching logic (paper Fig. 11)


@dataclass(frozen=True)
class PedalCommand:
    """What the switching logic sends to the car: the engaged pedal and both pedal values."""

    pedal: NDArray[np.int64]  # Pedal values
    throttle_pct: FloatArray
    brake_mpa: FloatArray


def switch_pedals(
    demand_mps2: ArrayLike,
    accel_cmd_mps2: ArrayLike,
    speed_mps: ArrayLike,
    mode: ArrayLike,
    previous_pedal: ArrayLike,
    tables: CalibrationTables,
    hysteresis_mps2: float,
) -> PedalCommand:
    """Choose throttle or brake by the demand, look the command up in its table (Fig. 11).

    - ``Mode.RISK``: full brake pressure, throttle at its minimum (0 %).
    - Otherwise the ``demand`` is compared with the coasting acceleration ``a_c(v)`` of the
      tables' car: from the throttle, switch to the brake when ``demand < a_c - hysteresis``;
      from the brake, switch to the throttle when ``demand > a_c``. In the band
      ``[a_c - hysteresis, a_c]`` the throttle side coasts (throttle table = 0 below ``a_c``),
      as a driver lifts off before braking; the brake side keeps braking lightly. The demand must
      cross the whole band to switch twice, so ripple smaller than the band cannot chatter.
    - The engaged pedal's value is its table at the command ``accel_cmd`` (0 where the command
      is on the other side of ``a_c``: a short coast, never the other pedal).

    The plant actuator passes ``demand = a_des + PID integral`` (the slow part of the
    compensation, which carries the model error) and ``accel_cmd = a_des + whole PID output``:
    the proportional term reacts to each step in ``a_des`` with ``kp + 1 = 5`` times its size,
    which would turn small noise in ``a_des`` into pedal chatter if it chose the pedal.

    Exactly one pedal is engaged, and the other one's value is 0: throttle and brake are never
    commanded together.
    """
    demand = np.asarray(demand_mps2, dtype=float)
    speed = np.asarray(speed_mps, dtype=float)
    risk = np.asarray(mode) == _RISK
    coast = coast_accel(speed, tables.vehicle)
    # From the brake, only a demand above a_c releases it ("not above", so a NaN demand brakes);
    # from the throttle, only one below the band engages it.
    braking = np.where(
        np.asarray(previous_pedal) == _BRAKE, ~(demand > coast), demand < coast - hysteresis_mps2
    )
    braking = braking | risk
    accel = np.asarray(accel_cmd_mps2, dtype=float)
    # A table no vehicle uses is not looked up: its values would all be replaced by 0 (the
    # usual case with one vehicle, and half the work). Only when that cannot change the shape.
    skip = accel.shape == braking.shape == speed.shape
    throttle_table, brake_table = tables.lookup(
        accel, speed, throttle=not (skip and braking.all()), brake=not (skip and not braking.any())
    )
    throttle = np.where(braking, 0.0, throttle_table)
    brake = np.where(braking, np.where(risk, tables.vehicle.brake_max_mpa, brake_table), 0.0)
    # Pedal.THROTTLE is 0 and Pedal.BRAKE is 1: the flag is the pedal.
    return PedalCommand(pedal=braking.astype(np.int64), throttle_pct=throttle, brake_mpa=brake)


# ----------------------------------------------------------------------------------------------
# Actuators: one interface for "plant", "lag" and "ideal"


@dataclass(frozen=True)
class ActuationStep:
    """What one SUMO step of actuation did, per vehicle (arrays of shape ``(n,)``).

    ``throttle_pct`` and ``brake_mpa`` are the pedal commands at the end of the step for the
    plant; they are NaN for the lag and ideal actuators, which have no pedals (NaN, not 0: a 0
    would claim the pedal was released).
    """

    accel_mps2: FloatArray  # mean acceleration realised over the step: (v_end - v_start) / dt
    speed_mps: FloatArray  # speed at the end of the step, >= 0: write this to SUMO
    throttle_pct: FloatArray
    brake_mpa: FloatArray


class Actuator(Protocol):
    """Turns the planner's ``a_des`` into motion, one SUMO step of ``dt_s`` per call."""

    dt_s: float

    def step(self, a_des_mps2: ArrayLike, mode: ArrayLike, mu: ArrayLike) -> ActuationStep:
        """Advance by one step under ``a_des_mps2`` and the planner's ``mode`` (Mode values)."""
        ...


def _bounded_command(a_des_mps2: ArrayLike, mode: ArrayLike, limit_mps2: FloatArray) -> FloatArray:
    """``a_des`` within ``+-mu g``, and ``-mu g`` under ``Mode.RISK`` (full braking)."""
    a = np.clip(np.asarray(a_des_mps2, dtype=float), -limit_mps2, limit_mps2)
    return np.where(np.asarray(mode) == Mode.RISK, -limit_mps2, a)


class _KinematicActuator:
    """Shared integration of the ideal and lag actuators: speed clipped at 0, accel realised."""

    VEHICLE_STATE: tuple[str, ...] = ("speed_mps",)

    def __init__(self, n: int, dt_s: float, speed_mps: ArrayLike) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.dt_s = float(dt_s)
        self.speed_mps = np.maximum(np.broadcast_to(speed_mps, (n,)).astype(float), 0.0)
        self.n = n

    def _advance(self, accel_mps2: FloatArray) -> ActuationStep:
        start = self.speed_mps
        self.speed_mps = np.maximum(start + accel_mps2 * self.dt_s, 0.0)
        realised = (self.speed_mps - start) / self.dt_s
        nan = np.full(self.n, np.nan)
        return ActuationStep(realised, self.speed_mps.copy(), nan, nan.copy())

    def _limit(self, mu: ArrayLike) -> FloatArray:
        return np.broadcast_to(np.asarray(mu, dtype=float) * G_MPS2, (self.n,))


class IdealActuator(_KinematicActuator):
    """The commanded acceleration applied directly, bounded by ``mu g`` (speed never below 0)."""

    def step(self, a_des_mps2: ArrayLike, mode: ArrayLike, mu: ArrayLike) -> ActuationStep:
        return self._advance(_bounded_command(a_des_mps2, mode, self._limit(mu)))


class LagActuator(_KinematicActuator):
    """A first-order lag of the bounded command: ``tau a' = a_cmd - a``, exact for a held command.

    The realised acceleration over a step is the lag's state after it, so a step command reaches
    ``1 - exp(-k dt / tau)`` of its size after ``k`` steps (63 % at one time constant).
    """

    VEHICLE_STATE = ("speed_mps", "accel_mps2")

    def __init__(self, n: int, dt_s: float, speed_mps: ArrayLike, time_constant_s: float) -> None:
        super().__init__(n, dt_s, speed_mps)
        self.alpha = 1.0 - math.exp(-self.dt_s / time_constant_s)
        self.accel_mps2 = np.zeros(n)

    def step(self, a_des_mps2: ArrayLike, mode: ArrayLike, mu: ArrayLike) -> ActuationStep:
        target = _bounded_command(a_des_mps2, mode, self._limit(mu))
        self.accel_mps2 = self.accel_mps2 + self.alpha * (target - self.accel_mps2)
        result = self._advance(self.accel_mps2)
        # A car held at standstill has no acceleration: do not keep a negative lag state that
        # would delay the next start.
        self.accel_mps2 = np.where(result.speed_mps <= 0.0, result.accel_mps2, self.accel_mps2)
        return result


class PlantActuator:
    """PID + switching + calibration tables driving the :class:`LongitudinalModel` (Table 1).

    Each SUMO step of ``dt_s`` is split into ``k`` equal substeps no longer than
    ``params.plant_substep_s``. At every substep the PID reads the acceleration the car realised
    over the previous substep (the acceleration sensor), the compensated command is bounded by
    ``+-mu g``, the switching logic picks the pedal and the tables give its value.
    """

    VEHICLE_STATE = (
        "pedal", "previous_mode", "measured_accel_mps2", "_blocked_up", "_blocked_down",
    )  # fmt: skip
    VEHICLE_PARTS = ("model", "pid")

    def __init__(
        self,
        params: ActuationParams,
        n: int,
        dt_s: float,
        speed_mps: ArrayLike,
        tables: CalibrationTables | None = None,
    ) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.dt_s = float(dt_s)
        self.params = params
        self.tables = load_calibration() if tables is None else tables
        self.substeps = max(1, math.ceil(dt_s / params.plant_substep_s - 1e-9))
        speed = np.maximum(np.broadcast_to(speed_mps, (n,)).astype(float), 0.0)
        # Start as a car cruising at its speed: throttle held where the tables say a = 0.
        throttle0 = self.tables.throttle.lookup(np.zeros(n), speed)
        self.model = LongitudinalModel(
            params.plant_vehicle(self.tables.vehicle),
            speed,
            substep_s=self.dt_s / self.substeps,
            throttle_pct=throttle0,
        )
        self.pid = AccelerationPID(
            params.pid_kp, params.pid_ki, params.pid_kd, params.pid_output_limit_mps2, n
        )
        self.pedal = np.full(n, Pedal.THROTTLE, dtype=np.int64)
        self.previous_mode = np.full(n, -1)  # no mode yet: the first step counts as a change
        self.measured_accel_mps2 = np.zeros(n)
        self._blocked_up = np.zeros(n, dtype=bool)
        self._blocked_down = np.zeros(n, dtype=bool)

    @property
    def speed_mps(self) -> FloatArray:
        return self.model.speed_mps

    def step(self, a_des_mps2: ArrayLike, mode: ArrayLike, mu: ArrayLike) -> ActuationStep:
        n, model, pid = self.model.n, self.model, self.pid
        a_des, mode, mu = (
            _vector(a_des_mps2, n, float),
            _vector(mode, n, np.int64),
            _vector(mu, n, float),
        )
        out = np.empty((4, n))  # the ActuationStep's rows: throttle, brake, acceleration, speed
        t_delay, b_delay = model._throttle_delay, model._brake_delay
        t, b = self.tables.throttle, self.tables.brake
        _plant_step(
            a_des, mode, mu, self._constants, t.speed_mps, t.accel_mps2, t._corners,
            b.speed_mps, b.accel_mps2, b._corners,
            pid.integral_mps2, pid.previous_error_mps2, self.previous_mode, self.pedal,
            self.measured_accel_mps2, self._blocked_up, self._blocked_down,
            model.speed_mps, model.throttle_lag_pct, model.brake_lag_mpa,
            t_delay.buffer, t_delay.head, b_delay.buffer, b_delay.head, out,
        )  # fmt: skip
        self.advance_delays()
        throttle, brake, accel, speed = out
        return ActuationStep(accel_mps2=accel, speed_mps=speed, throttle_pct=throttle,
                             brake_mpa=brake)  # fmt: skip

    def advance_delays(self) -> None:
        """Move the pedals' dead-time rings on by the step's substeps (after :func:`_plant_step`,
        which reads and writes them from the heads as they were)."""
        for delay in (self.model._throttle_delay, self.model._brake_delay):
            delay.head = (delay.head + self.substeps) % max(delay.buffer.shape[0], 1)

    @functools.cached_property
    def _constants(self) -> FloatArray:
        """What :func:`_plant_step` reads as ``k_``, in its order."""
        p, m, tables = self.pid, self.model, self.tables
        coast, plant = tables.vehicle, m.params
        cf, pf = coast.forces, plant.forces
        return np.array([
            self.substeps, m.substep_s, p.kp, p.ki, p.kd, p.output_limit_mps2,
            self.params.hysteresis_mps2, _RISK,
            cf.drag_n_per_mps2, cf.rolling_n, cf.grade_n, coast.mass_kg, coast.brake_max_mpa,
            tables.throttle._max_value, tables.brake._max_value,
            pf.drag_n_per_mps2, pf.rolling_n, pf.grade_n, pf.traction_limit_n, pf.wheel_power_w,
            plant.brake_gain_npmpa, plant.brake_max_mpa, plant.mass_kg,
            m._throttle_alpha, m._brake_alpha, self.dt_s,
        ], dtype=float)  # fmt: skip


def _vector(x: ArrayLike, n: int, dtype) -> np.ndarray:
    """``x`` as a contiguous ``(n,)`` array of ``dtype`` (no copy when it already is one)."""
    x = np.asarray(x, dtype=dtype)
    if x.shape != (n,):
        x = np.ascontiguousarray(np.broadcast_to(x, (n,)))
    return x


def make_actuator(
    kind: ActuatorKind, params: ActuationParams, n: int, dt_s: float, speed_mps: ArrayLike
) -> Actuator:
    """The actuator of ``kind`` for ``n`` vehicles starting at ``speed_mps``, stepping ``dt_s``."""
    if kind == "plant":
        return PlantActuator(params, n, dt_s, speed_mps)
    if kind == "lag":
        return LagActuator(n, dt_s, speed_mps, params.lag_time_constant_s)
    if kind == "ideal":
        return IdealActuator(n, dt_s, speed_mps)
    raise ValueError(f"unknown actuation {kind!r}; expected 'plant', 'lag' or 'ideal'")


# ----------------------------------------------------------------------------------------------
# The plant actuator's substep loop, compiled: the same formulas as AccelerationPID.step,
# switch_pedals, CalibrationTable.lookup and LongitudinalModel.substep, element by element, so one
# vehicle costs microseconds instead of a hundred NumPy calls per step. NaN propagates as in
# np.minimum/np.maximum.

_jit = njit(cache=True, nogil=True, error_model="numpy")


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _lo(x: float, bound: float) -> float:
    """np.maximum(x, bound)."""
    return x if (x >= bound or x != x) else bound


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _hi(x: float, bound: float) -> float:
    """np.minimum(x, bound)."""
    return x if (x <= bound or x != x) else bound


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _locate(points, x: float):
    """_Cells.locate for one value: the cell and the fraction in it (a NaN lands in the last
    cell, as in np.searchsorted)."""
    cells = points.size - 1
    x = _hi(_lo(x, points[0]), points[cells])
    if x != x:
        return cells - 1, math.nan
    lo, hi = 0, points.size  # first index with points[index] > x (searchsorted side="right")
    while lo < hi:
        mid = (lo + hi) // 2
        if points[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    i = min(lo - 1, cells - 1)
    return i, (x - points[i]) / (points[i + 1] - points[i])  # _Cells.lower and .width


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _table(accel_axis, corners, max_value, speed_cells, j, tv, x):
    """CalibrationTable.interpolate for one value with its speed located."""
    i, ta = _locate(accel_axis, x)
    row = i * speed_cells + j
    sv = 1.0 - tv
    value = (1.0 - ta) * (sv * corners[row, 0] + tv * corners[row, 1]) + ta * (
        sv * corners[row, 2] + tv * corners[row, 3]
    )
    return _hi(_lo(value, 0.0), max_value)


@_jit
def _plant_step(
    a_des, mode, mu, k_, t_speed, t_accel, t_corners, b_speed, b_accel, b_corners,
    integral, previous_error, previous_mode, pedal, measured, blocked_up, blocked_down,
    speed, throttle_lag, brake_lag, throttle_buffer, throttle_head, brake_buffer, brake_head,
    out,
):  # fmt: skip
    """One SUMO step of PlantActuator for every vehicle, state updated in place; ``k_`` holds
    the constants (PlantActuator._constants). One flat array rather than tuples: the
    dispatcher types an array in C but a tuple in Python, which would cost more than the step.
    ``out`` gets the ActuationStep: throttle, brake, the mean acceleration, the end speed."""
    substeps, h, kp, ki, kd, out_limit, hysteresis, risk_mode = k_[:8]
    coast_drag, coast_rolling, coast_grade, coast_mass, brake_full, t_max, b_max = k_[8:15]
    drag, rolling, grade, traction, power, gain, brake_max, mass, t_alpha, b_alpha = k_[15:25]
    dt = k_[25]
    t_steps, b_steps = throttle_buffer.shape[0], brake_buffer.shape[0]
    t_cells, b_cells = t_speed.size - 1, b_speed.size - 1
    for k in range(a_des.size):
        a, risk, limit = a_des[k], mode[k] == int(risk_mode), mu[k] * G_MPS2
        lower = -limit
        start = speed[k]
        if mode[k] != previous_mode[k]:  # a new control task: forget the old one's integral
            integral[k] = 0.0
            previous_error[k] = math.nan
            previous_mode[k] = mode[k]
        for s in range(int(substeps)):
            # AccelerationPID.step
            error = a - measured[k]
            proportional = kp * error
            candidate = integral[k] + ki * error * h
            unclipped = proportional + candidate
            derivative = 0.0
            if kd != 0.0:
                rate = (error - previous_error[k]) / h
                derivative = kd * (0.0 if rate != rate else rate)
                unclipped = unclipped + derivative
            previous_error[k] = error
            hold = (error > 0 and (unclipped > out_limit or blocked_up[k])) or (
                error < 0 and (unclipped < -out_limit or blocked_down[k])
            )
            if not hold:
                integral[k] = candidate
            output = proportional + integral[k]
            if kd != 0.0:
                output = output + derivative
            compensation = _hi(_lo(output, -out_limit), out_limit)
            accel_cmd = _hi(_lo(a + compensation, lower), limit)
            # switch_pedals
            v = speed[k]
            demand = a + integral[k]
            coast = -(coast_drag * v**2 + coast_rolling + coast_grade) / coast_mass
            if pedal[k] == 1:
                braking = not (demand > coast)
            else:
                braking = demand < coast - hysteresis
            braking = braking or risk
            if braking:
                throttle = 0.0
                if risk:
                    brake = brake_full
                else:
                    j, tv = _locate(b_speed, v)
                    brake = _table(b_accel, b_corners, b_max, b_cells, j, tv, accel_cmd)
            else:
                j, tv = _locate(t_speed, v)
                throttle = _table(t_accel, t_corners, t_max, t_cells, j, tv, accel_cmd)
                brake = 0.0
            pedal[k] = 1 if braking else 0
            # LongitudinalModel.substep
            throttle_in = _hi(_lo(throttle, 0.0), 100.0)
            brake_in = _hi(_lo(brake, 0.0), brake_max)
            if t_steps:
                row = (throttle_head + s) % t_steps
                throttle_in, throttle_buffer[row, k] = throttle_buffer[row, k], throttle_in
            if b_steps:
                row = (brake_head + s) % b_steps
                brake_in, brake_buffer[row, k] = brake_buffer[row, k], brake_in
            throttle_lag[k] += t_alpha * (throttle_in - throttle_lag[k])
            brake_lag[k] += b_alpha * (brake_in - brake_lag[k])
            engine = (
                _hi(_lo(throttle_lag[k], 0.0), 100.0) / 100.0 * _hi(traction, power / _lo(v, 0.1))
            )
            force = engine - gain * _hi(_lo(brake_lag[k], 0.0), brake_max)
            accel = (force - (drag * v**2 + rolling + grade)) / mass
            accel = _hi(_lo(accel, lower), limit)
            speed[k] = _lo(v + accel * h, 0.0)
            measured[k] = (speed[k] - v) / h
            if risk:  # the PID's output is not used under RISK: held at zero
                integral[k] = 0.0
                previous_error[k] = math.nan
            blocked_up[k] = accel_cmd >= limit or throttle >= 100.0
            blocked_down[k] = accel_cmd <= lower or brake >= brake_full or speed[k] <= 0
            out[0, k], out[1, k] = throttle, brake
        out[2, k], out[3, k] = (speed[k] - start) / dt, speed[k]
