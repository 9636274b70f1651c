"""The ego's longitudinal dynamics (the part CarSim modelled in the paper): parameters and a plant.

SUMO moves vehicles kinematically, so the powertrain, the brakes, the resistances and the tyre-road
limit live here (docs/method.md section 7). Everything is pure NumPy and vectorised over vehicles:
state arrays have shape ``(n,)``; one :class:`VehicleParams` is shared by all ``n`` vehicles.

Force model (SI units; ``v`` speed, ``m`` mass, ``g`` gravity)::

    F_engine = throttle * min(T_max * i_1 * eta / r_w, P_max * eta / v)     (tractive envelope)
    F_brake  = K_b * p                                                      (brake gain, N/MPa)
    F_drag   = rho * Cd * A * v^2 / 2
    F_roll   = f_r * m * g * cos(theta)
    F_grade  = m * g * sin(theta),        theta = atan(grade)
    a        = clip((F_engine - F_brake - F_drag - F_roll - F_grade) / m, -mu g, +mu g)

The throttle and the brake pressure reach the forces through a dead time and then a first-order
lag each (the actuators). Speed never goes below zero: a stopped car whose resisting forces exceed
its drive force stays stopped instead of rolling backwards.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sumo_cavoid.common.units import G_MPS2

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class VehicleParams:
    """Longitudinal parameters of a mid-size passenger car (a C/D-segment sedan).

    The defaults are typical textbook values, not one manufacturer's data: their orders of
    magnitude are those given for passenger cars in T. D. Gillespie, *Fundamentals of Vehicle
    Dynamics* (SAE, 1992), ch. 2-4 (tractive effort, braking, road loads) and J. Y. Wong, *Theory
    of Ground Vehicles* (4th ed., Wiley, 2008), ch. 1 and 3 (rolling resistance, aerodynamics,
    power-limited performance), and R. Rajamani, *Vehicle Dynamics and Control* (2nd ed.,
    Springer, 2012), ch. 5-6 (first-order actuator lags of a longitudinal control loop).
    """

    mass_kg: float = 1500.0  # mid-size sedan with driver (typical 1400-1600 kg)
    air_density_kgpm3: float = 1.225  # ISA sea level, 15 degC
    drag_coefficient: float = 0.30  # modern sedan Cd (typical 0.28-0.32)
    frontal_area_m2: float = 2.2  # mid-size car (typical 2.0-2.3 m^2)
    rolling_resistance: float = 0.012  # radial tyres on asphalt/concrete (Wong: 0.010-0.015)
    grade_pct: float = 0.0  # road grade, positive uphill [%]
    wheel_radius_m: float = 0.31  # dynamic radius of a 205/55 R16 tyre
    engine_max_torque_nm: float = 250.0  # 2.0 l turbo petrol or 2.5 l naturally aspirated
    engine_max_power_w: float = 110e3  # same engine, ~150 PS
    first_gear_ratio: float = 13.0  # overall ratio in first gear: gearbox 3.5 x final drive 3.7
    driveline_efficiency: float = 0.90  # manual/automatic driveline (typical 0.85-0.92)
    brake_gain_npmpa: float = 2500.0  # total wheel force per line pressure [N/MPa], 4 disc brakes
    brake_max_mpa: float = 10.0  # full line pressure: ~1.7 g at 1500 kg, beyond any mu <= 1
    throttle_time_constant_s: float = 0.30  # engine torque build-up (manifold filling, turbo)
    throttle_dead_time_s: float = 0.05  # electronic throttle and induction-to-torque delay
    brake_time_constant_s: float = 0.20  # hydraulic pressure build-up (booster, lines, calipers)
    brake_dead_time_s: float = 0.03  # pad clearance and valve opening

    def scaled(self, mass_factor: float = 1.0, drag_factor: float = 1.0) -> VehicleParams:
        """This car with its mass and drag coefficient multiplied (a model error to compensate)."""
        return dataclasses.replace(
            self,
            mass_kg=self.mass_kg * mass_factor,
            drag_coefficient=self.drag_coefficient * drag_factor,
        )

    @property
    def traction_limit_n(self) -> float:
        """Wheel force in first gear at full engine torque (the low-speed part of the envelope)."""
        return (
            self.engine_max_torque_nm
            * self.first_gear_ratio
            * self.driveline_efficiency
            / self.wheel_radius_m
        )

    @property
    def grade_rad(self) -> float:
        return math.atan(self.grade_pct / 100.0)

    @functools.cached_property
    def forces(self) -> ForceConstants:
        """The force model's scalar constants, computed once (the plant uses them every 10 ms)."""
        weight = self.mass_kg * G_MPS2
        theta = self.grade_rad
        return ForceConstants(
            drag_n_per_mps2=0.5
            * self.air_density_kgpm3
            * self.drag_coefficient
            * self.frontal_area_m2,
            rolling_n=self.rolling_resistance * weight * math.cos(theta),
            grade_n=weight * math.sin(theta),
            traction_limit_n=self.traction_limit_n,
            wheel_power_w=self.engine_max_power_w * self.driveline_efficiency,
        )


@dataclass(frozen=True)
class ForceConstants:
    """Scalars of the force model, each evaluated as the formulas in the module docstring write it.

    Kept in the same operation order as a direct evaluation, so a cached constant gives bit for
    bit the force a fresh evaluation would.
    """

    drag_n_per_mps2: float  # rho Cd A / 2: drag force per (m/s)^2
    rolling_n: float  # f_r m g cos(theta)
    grade_n: float  # m g sin(theta)
    traction_limit_n: float  # T_max i_1 eta / r_w
    wheel_power_w: float  # P_max eta


NOMINAL = VehicleParams()
"""The car the calibration tables are built from (what the controller believes)."""

PLANT_MASS_FACTOR = 1.10  # default model error: a loaded car (passengers and luggage, +150 kg)
PLANT_DRAG_FACTOR = 1.15  # default model error: roof box / open windows / crosswind
DEFAULT_PLANT = NOMINAL.scaled(PLANT_MASS_FACTOR, PLANT_DRAG_FACTOR)
"""The simulated car by default: heavier and draggier than NOMINAL, so the PID has work to do."""


def max_engine_force_n(speed_mps: ArrayLike, params: VehicleParams) -> FloatArray:
    """Wheel force at full throttle: torque-limited in first gear, power-limited above.

    This is the envelope of a stepped gearbox's tractive-effort curves (Gillespie ch. 2) without
    the steps between gears: an ideal gearbox that always holds the engine at peak power once first
    gear's torque limit is passed. It keeps the calibration surface smooth, like Fig. 10's.
    """
    speed = np.asarray(speed_mps, dtype=float)
    k = params.forces
    # Below ~0.1 m/s the power limit is infinite; the torque limit applies there anyway.
    return np.minimum(k.traction_limit_n, k.wheel_power_w / np.maximum(speed, 0.1))


def resistance_force_n(speed_mps: ArrayLike, params: VehicleParams) -> FloatArray:
    """Drag, rolling resistance and grade at this speed [N] (positive: slows the car)."""
    speed = np.asarray(speed_mps, dtype=float)
    k = params.forces
    return k.drag_n_per_mps2 * speed**2 + k.rolling_n + k.grade_n


def steady_accel(
    speed_mps: ArrayLike,
    throttle_pct: ArrayLike,
    brake_mpa: ArrayLike,
    params: VehicleParams,
    mu: ArrayLike = np.inf,
) -> FloatArray:
    """Acceleration once the actuators have settled at these pedal values, at this speed.

    The inverse of this function (with ``mu`` unbounded) is what the calibration tables hold.
    At standstill the value may be negative: :class:`LongitudinalModel` keeps the car stopped.
    """
    speed = np.asarray(speed_mps, dtype=float)
    # np.minimum/np.maximum rather than np.clip: the same values without np.clip's Python-level
    # dispatch, which cost more than the arithmetic on the plant's small per-substep arrays.
    throttle = np.minimum(np.maximum(throttle_pct, 0.0), 100.0)
    engine = throttle / 100.0 * max_engine_force_n(speed, params)
    brake = params.brake_gain_npmpa * np.minimum(np.maximum(brake_mpa, 0.0), params.brake_max_mpa)
    accel = (engine - brake - resistance_force_n(speed, params)) / params.mass_kg
    # Tyre-road limit: the road transmits at most mu m g. It bounds the car's whole longitudinal
    # acceleration (drag included), the reading of the paper's |a| <= mu g (eq. 22) that the
    # planner relies on; aerodynamic drag alone is <= 0.25 m/s^2 below 100 km/h, so the
    # simplification errs by a few percent of g at most, on the safe side of a stopping distance.
    limit = np.asarray(mu, dtype=float) * G_MPS2
    return np.minimum(np.maximum(accel, -limit), limit)


def coast_accel(speed_mps: ArrayLike, params: VehicleParams) -> FloatArray:
    """Acceleration with throttle 0 and brake 0 (road loads only), the pivot of the pedal switch.

    Paper Fig. 11: a demand above this is met with the throttle, one below it with the brake.
    """
    speed = np.asarray(speed_mps, dtype=float)
    return -resistance_force_n(speed, params) / params.mass_kg


class DeadTime:
    """A pure delay of ``steps`` calls: a ring buffer of past commands, one row per call."""

    VEHICLE_STATE = ("buffer",)  # (steps, n); the head is shared by all vehicles

    def __init__(self, initial: FloatArray, steps: int) -> None:
        self.buffer = np.tile(initial, (steps, 1))
        self.head = 0

    def push(self, command: FloatArray) -> FloatArray:
        """Store ``command`` and return the one pushed ``steps`` calls ago."""
        if self.buffer.shape[0] == 0:
            return command
        delayed = self.buffer[self.head].copy()
        self.buffer[self.head] = command
        self.head = (self.head + 1) % self.buffer.shape[0]
        return delayed


class LongitudinalModel:
    """The simulated car: speed, actuator lags and dead-time buffers of ``n`` vehicles.

    Integration runs at a fixed ``substep_s`` (10 ms by default, a powertrain ECU's rate); a call
    to :meth:`step` advances a whole number of substeps. The dead times are rounded to whole
    substeps. Pedal commands are held constant over a call (zero-order hold).

    Parameters
    ----------
    params
        The simulated car (by default :data:`DEFAULT_PLANT`, which differs from the calibration's
        :data:`NOMINAL`).
    speed_mps
        Initial speeds, shape ``(n,)``.
    substep_s
        Integration step.
    throttle_pct, brake_mpa
        Initial pedal state: the lags and the dead-time buffers start settled at these values
        (a car already cruising with its throttle held, rather than one that lifts off at t = 0).
    """

    VEHICLE_STATE = ("speed_mps", "throttle_lag_pct", "brake_lag_mpa")
    VEHICLE_PARTS = ("_throttle_delay", "_brake_delay")

    def __init__(
        self,
        params: VehicleParams,
        speed_mps: ArrayLike,
        substep_s: float = 0.01,
        throttle_pct: ArrayLike = 0.0,
        brake_mpa: ArrayLike = 0.0,
    ) -> None:
        if not substep_s > 0:
            raise ValueError(f"substep_s must be > 0, got {substep_s!r}")
        self.params = params
        self.substep_s = float(substep_s)
        self.speed_mps = np.maximum(np.array(speed_mps, dtype=float).reshape(-1), 0.0)
        n = self.speed_mps.size
        throttle = np.broadcast_to(np.clip(throttle_pct, 0.0, 100.0), (n,)).astype(float)
        brake = np.broadcast_to(np.clip(brake_mpa, 0.0, params.brake_max_mpa), (n,)).astype(float)
        # Lag outputs: the throttle and pressure the engine and the calipers actually see.
        self.throttle_lag_pct = throttle.copy()
        self.brake_lag_mpa = brake.copy()
        self._throttle_delay = DeadTime(throttle, round(params.throttle_dead_time_s / substep_s))
        self._brake_delay = DeadTime(brake, round(params.brake_dead_time_s / substep_s))
        self._throttle_alpha = 1.0 - math.exp(-self.substep_s / params.throttle_time_constant_s)
        self._brake_alpha = 1.0 - math.exp(-self.substep_s / params.brake_time_constant_s)

    @property
    def n(self) -> int:
        return self.speed_mps.size

    def substeps(self, dt_s: float) -> int:
        """How many substeps ``dt_s`` is; it must be a whole number of them."""
        k = round(dt_s / self.substep_s)
        if k < 1 or abs(k * self.substep_s - dt_s) > 1e-9 * max(dt_s, 1.0):
            raise ValueError(f"dt_s={dt_s!r} is not a whole number of substeps of {self.substep_s}")
        return k

    def step(
        self, throttle_pct: ArrayLike, brake_mpa: ArrayLike, mu: ArrayLike, dt_s: float
    ) -> FloatArray:
        """Advance by ``dt_s`` under these pedal commands; return the realised acceleration.

        Returns
        -------
        accel_mps2
            ``(v_end - v_start) / dt_s``: the mean acceleration actually realised, which is 0 for a
            car held at standstill (it does not roll backwards).
        """
        k = self.substeps(dt_s)
        n = self.n
        throttle = np.broadcast_to(self._throttle_range(throttle_pct), (n,)).astype(float)
        brake = np.broadcast_to(self._brake_range(brake_mpa), (n,)).astype(float)
        mu = np.broadcast_to(np.asarray(mu, dtype=float), (n,))
        start = self.speed_mps.copy()
        for _ in range(k):
            self._advance(throttle, brake, mu)
        return (self.speed_mps - start) / dt_s

    def substep(
        self, throttle_pct: FloatArray, brake_mpa: FloatArray, mu: FloatArray
    ) -> FloatArray:
        """One substep: :meth:`step` with ``dt_s = substep_s``, for inputs of shape ``(n,)``.

        Without the checks and broadcasts :meth:`step` makes; the pedal values are still clipped
        to their ranges. The result equals ``step(throttle_pct, brake_mpa, mu, substep_s)``. The
        plant actuator's compiled loop does the same per element (tests/test_plant_compiled.py).
        """
        start = self.speed_mps
        self._advance(self._throttle_range(throttle_pct), self._brake_range(brake_mpa), mu)
        return (self.speed_mps - start) / self.substep_s

    def _throttle_range(self, throttle_pct: ArrayLike) -> FloatArray:
        return np.minimum(np.maximum(throttle_pct, 0.0), 100.0)

    def _brake_range(self, brake_mpa: ArrayLike) -> FloatArray:
        return np.minimum(np.maximum(brake_mpa, 0.0), self.params.brake_max_mpa)

    def _advance(self, throttle: FloatArray, brake: FloatArray, mu: FloatArray) -> None:
        """Integrate one substep (explicit Euler) under pedal commands within their ranges."""
        throttle_in = self._throttle_delay.push(throttle)
        brake_in = self._brake_delay.push(brake)
        self.throttle_lag_pct += self._throttle_alpha * (throttle_in - self.throttle_lag_pct)
        self.brake_lag_mpa += self._brake_alpha * (brake_in - self.brake_lag_mpa)
        accel = steady_accel(
            self.speed_mps, self.throttle_lag_pct, self.brake_lag_mpa, self.params, mu
        )
        # A new array, not an in-place update: callers may hold the previous speed array.
        self.speed_mps = np.maximum(self.speed_mps + accel * self.substep_s, 0.0)
