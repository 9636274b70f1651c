"""The scenario model: frozen dataclasses of a validated scenario file (docs/scenarios.md).

Lanes are SUMO's lane indices: 0 is the rightmost lane. Gaps and positions are measured along the
road (SUMO's lane positions), bumper to bumper.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np

from sumo_cavoid.common import config
from sumo_cavoid.common.units import KMH_PER_MPS
from sumo_cavoid.control.actuation import ActuationParams
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.control.sensors import SensorParams
from sumo_cavoid.scenario.road import Road

SUMO_MODELS = ("sumo:ACC", "sumo:CACC", "sumo:IDM", "sumo:EIDM", "sumo:Krauss")
VEHICLE_LENGTH_M = 4.5
VEHICLE_WIDTH_M = 1.8
MAX_TRAFFIC = 100_000  # background vehicles of one run: beyond, memory runs out before SUMO starts
# format = "auto" writes Parquet above this many rows (vehicles x logged steps, an upper bound):
# about 30 MB of CSV, where CSV stops being a file to open in a spreadsheet
PARQUET_ABOVE_ROWS = 250_000
LOG_CHOICES = ("all", "controlled", "none")
OutputFormat = Literal["auto", "csv", "parquet"]


class ScenarioError(ValueError):
    """A scenario file that cannot be run: ``file``, the dotted ``field`` and the ``message``."""

    def __init__(self, file: str, field: str, message: str) -> None:
        super().__init__(f"{file}: {field}: {message}")
        self.file, self.field, self.message = file, field, message


@dataclass(frozen=True)
class Ego:
    """The scenario's ``[ego]`` table: the vehicle under test."""

    speed_kmh: float = 72.0
    set_speed_kmh: float | None = None  # v_des; default: speed_kmh
    lane: int = 0
    start_m: float = 20.0  # position of the front bumper along the route at t = 0
    controller: str = "cavoid"  # "cavoid", a registered plug-in, or one of SUMO_MODELS
    compensation: Literal["map", "exact", "paper", "none"] = "map"
    actuation: Literal["plant", "lag", "ideal"] = "plant"
    length_m: float = VEHICLE_LENGTH_M
    width_m: float = VEHICLE_WIDTH_M

    @property
    def set_speed_mps(self) -> float:
        kmh = self.speed_kmh if self.set_speed_kmh is None else self.set_speed_kmh
        return kmh / KMH_PER_MPS

    def problems(self) -> list[tuple[str, str]]:
        out = config.within(self, "speed_kmh", 0.0, 200.0)
        if self.set_speed_kmh is not None:
            out += config.within(self, "set_speed_kmh", 1.0, 200.0)
        out += config.non_negative(self, "lane", "start_m") + config.positive(self, "length_m")
        out += config.positive(self, "width_m")
        return out


@dataclass(frozen=True)
class Vehicle:
    """One ``[[vehicle]]`` entry: other traffic, placed by its gap ahead of the ego."""

    id: str = ""
    lane: int = 0
    gap_m: float = 65.0  # initial bumper-to-bumper distance ahead of the ego (negative: behind it)
    speed_kmh: float = 36.0
    speed_profile: tuple[tuple[float, ...], ...] = ()  # (time s, km/h) breakpoints
    lane_changes: tuple[tuple[float, ...], ...] = ()  # (time s, lane)
    length_m: float = VEHICLE_LENGTH_M
    width_m: float = VEHICLE_WIDTH_M
    controller: str = ""  # "": follows speed_profile; else driven like the ego ("cavoid", ...)
    set_speed_kmh: float | None = None  # v_des of a driven vehicle; default: speed_kmh
    depart_s: float = 0.0  # > 0: enters at the road's start then (gap_m is not used)
    NOT_EMPTY: ClassVar[dict[str, str]] = {
        "speed_profile": "leave it out to drive at speed_kmh throughout",
        "lane_changes": "leave it out for no lane change",
    }

    @property
    def set_speed_mps(self) -> float:
        kmh = self.speed_kmh if self.set_speed_kmh is None else self.set_speed_kmh
        return kmh / KMH_PER_MPS

    def problems(self) -> list[tuple[str, str]]:
        out = []
        if not self.id:
            out.append(("id", "is required (a non-empty string)"))
        if self.controller and self.speed_profile:
            out.append(("speed_profile", "is for vehicles without a controller"))
        if self.set_speed_kmh is not None:
            out += config.within(self, "set_speed_kmh", 1.0, 200.0)
        out += config.non_negative(self, "lane") + config.within(self, "speed_kmh", 0.0, 200.0)
        out += config.positive(self, "length_m", "width_m") + config.non_negative(self, "depart_s")
        for i, point in enumerate(self.speed_profile):
            if len(point) != 2:
                out.append((f"speed_profile[{i}]", "must be a pair [time_s, speed_kmh]"))
            elif point[0] < 0 or point[1] < 0 or point[1] > 200:
                out.append((f"speed_profile[{i}]", "needs time >= 0 and 0 <= speed <= 200 km/h"))
            elif i and point[0] <= self.speed_profile[i - 1][0]:
                out.append((f"speed_profile[{i}]", "times must increase strictly"))
        for i, change in enumerate(self.lane_changes):
            if len(change) != 2 or change[0] < 0 or change[1] != int(change[1]) or change[1] < 0:
                out.append((f"lane_changes[{i}]", "must be a pair [time_s >= 0, lane index]"))
        return out

    def speed_mps_at(self, t_s: float) -> float:
        """The speed profile (linear between breakpoints, held outside); constant without one.

        ``np.interp``'s arithmetic for one point, in Python floats (a profiled vehicle's speed
        is read every step, and the NumPy call costs several microseconds)."""
        if not self.speed_profile:
            return self.speed_kmh / KMH_PER_MPS
        points = self.speed_profile
        if t_s != t_s:
            kmh = math.nan
        elif t_s < points[0][0]:
            kmh = float(points[0][1])
        elif t_s >= points[-1][0]:
            kmh = float(points[-1][1])
        else:
            j = bisect.bisect_right(points, (t_s, math.inf)) - 1  # points[j] <= t_s < the next
            (x0, y0), (x1, y1) = points[j], points[j + 1]
            x0, y0, x1, y1 = float(x0), float(y0), float(x1), float(y1)
            kmh = y0 if t_s == x0 else (y1 - y0) / (x1 - x0) * (t_s - x0) + y0
        return kmh / KMH_PER_MPS


def front_position_m(ego: Ego, vehicle: Vehicle) -> float:
    """Position of ``vehicle``'s front bumper along the route at t = 0 (SUMO's departPos)."""
    if vehicle.gap_m >= 0:
        return ego.start_m + vehicle.gap_m + vehicle.length_m
    return ego.start_m - ego.length_m + vehicle.gap_m


@dataclass(frozen=True)
class Traffic:
    """The optional ``[traffic]`` table: background traffic for traffic-level studies.

    The road is filled at t = 0, every lane, with vehicles at the ego's speed spaced for
    ``flow_veh_h`` per lane (spacing = speed * 3600 / flow), from the road's start to as far as
    none of them can reach the road's end within the run. With ``inflow = true`` the fill runs
    to the road's end instead, and during the run vehicles keep entering at the road's start,
    every lane, one per ``3600 / flow_veh_h`` s (lanes staggered), at the same speed, as soon as
    there is room (SUMO's insertion checks), and leave at its end. A ``cavoid_share`` of the
    fill and of the inflow (chosen with the scenario's seed) is driven by the cavoid controller,
    the rest by ``other_controller`` (one of SUMO's models). No vehicle is placed within 10 m
    of the ego or of a ``[[vehicle]]`` in its lane, nor alongside the ego.
    """

    flow_veh_h: float = 0.0  # per lane
    cavoid_share: float = 0.0
    other_controller: Literal[SUMO_MODELS] = "sumo:Krauss"  # type: ignore[valid-type]
    inflow: bool = False

    def problems(self) -> list[tuple[str, str]]:
        out = config.within(self, "flow_veh_h", 0.0, 5000.0)
        out += config.within(self, "cavoid_share", 0.0, 1.0)
        if self.inflow and self.flow_veh_h <= 0:
            out.append(("inflow", "needs flow_veh_h > 0"))
        return out

    def vehicles(
        self, road: Road, ego: Ego, placed: tuple[Vehicle, ...], duration_s: float, seed: int
    ) -> tuple[Vehicle, ...]:
        """The background vehicles, ids ``traffic0``, ``traffic1``, ... (see the class)."""
        if self.flow_veh_h <= 0:
            return ()
        v = max(ego.speed_kmh / KMH_PER_MPS, 1.0)
        spacing = max(v * 3600.0 / self.flow_veh_h, VEHICLE_LENGTH_M + 5.0)
        if self.inflow:
            end = road.route_length_m - 50.0
        else:
            reach = 1.1 * max(ego.speed_kmh, ego.set_speed_kmh or 0.0) / KMH_PER_MPS * duration_s
            end = road.route_length_m - reach - 50.0
        # (lane, rear, front) of the bodies already on the road at t = 0
        taken = [(ego.lane, ego.start_m - ego.length_m, ego.start_m)]
        for o in placed:
            if o.depart_s == 0.0:
                front = front_position_m(ego, o)
                taken.append((o.lane, front - o.length_m, front))
        count = road.lanes * (end / spacing + (duration_s * v / spacing if self.inflow else 0.0))
        if count > MAX_TRAFFIC:
            raise config.ConfigError(
                "traffic.flow_veh_h",
                f"would place about {count:.3g} vehicles on this road; at most {MAX_TRAFFIC}",
            )
        slots = []
        for lane in range(road.lanes):
            for front in np.arange(VEHICLE_LENGTH_M + lane * spacing / road.lanes, end, spacing):
                beside = (
                    ego.start_m - ego.length_m - 10.0
                    < front
                    < ego.start_m + VEHICLE_LENGTH_M + 10.0
                )
                clash = any(
                    ln == lane and front - VEHICLE_LENGTH_M - 10.0 < f and r < front + 10.0
                    for ln, r, f in taken
                )
                if not (beside or clash):
                    slots.append((lane, float(front), 0.0))
        if self.inflow:
            headway = spacing / v
            for lane in range(road.lanes):
                first = headway * (1.0 + lane / road.lanes)
                slots += [(lane, 0.0, float(t)) for t in np.arange(first, duration_s, headway)]
        rng = np.random.default_rng(seed)
        cavoid = set(rng.permutation(len(slots))[: round(self.cavoid_share * len(slots))].tolist())
        out = []
        for k, (lane, front, depart) in enumerate(slots):
            ahead = front > ego.start_m
            gap = (
                front - ego.start_m - VEHICLE_LENGTH_M
                if ahead
                else front - ego.start_m + ego.length_m
            )
            out.append(Vehicle(
                id=f"traffic{k}", lane=lane, gap_m=gap, speed_kmh=v * KMH_PER_MPS, depart_s=depart,
                controller="cavoid" if k in cavoid else self.other_controller,
            ))  # fmt: skip
        return tuple(out)


@dataclass(frozen=True)
class Output:
    """The optional ``[output]`` table: what the time series holds and how it is written.

    ``period_s`` None logs every step; ``vehicles`` is one of :data:`LOG_CHOICES` or the ids of
    the vehicles to log. The summary is computed from every step of every vehicle whatever is
    logged (docs/outputs.md section 2).
    """

    format: OutputFormat = "auto"
    period_s: float | None = None
    vehicles: str | tuple[str, ...] = "all"

    def log_every(self, step_s: float) -> int:
        """Steps between two logged steps of a run at ``step_s``."""
        return 1 if self.period_s is None else round(self.period_s / step_s)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: everything a run needs, nothing left to check."""

    name: str
    path: Path
    duration_s: float
    step_s: float
    mu: float
    seed: int
    road: Road
    ego: Ego
    vehicles: tuple[Vehicle, ...]
    planner: PlannerParams
    actuation: ActuationParams
    sensors: SensorParams
    traffic: Traffic
    net_path: Path | None = None  # kind = "net": the resolved network file
    output: Output = Output()

    @property
    def steps(self) -> int:
        return round(self.duration_s / self.step_s)

    @property
    def log_every(self) -> int:
        """Steps between two logged steps (``[output] period_s``)."""
        return self.output.log_every(self.step_s)

    @property
    def timeseries_format(self) -> Literal["csv", "parquet"]:
        """``[output] format``, with ``auto`` resolved: Parquet for a large run, else CSV."""
        if self.output.format != "auto":
            return self.output.format
        logged = self.output.vehicles
        if logged == "none":
            return "csv"
        if logged == "all":
            count = 1 + len(self.vehicles)
        elif logged == "controlled":
            count = 1 + sum(1 for v in self.vehicles if v.controller not in ("", *SUMO_MODELS))
        else:
            count = len(logged)
        rows = count * (self.steps // self.log_every + 1)
        return "parquet" if rows > PARQUET_ABOVE_ROWS else "csv"
