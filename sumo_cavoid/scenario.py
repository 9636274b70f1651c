"""Scenario files (TOML, DESIGN section 3): parsed once into frozen dataclasses, checked per field.

A bad file raises :class:`ScenarioError` naming the file and the dotted field, before SUMO starts;
the command line prints it as one line ``error: FILE: FIELD: what is wrong`` and exits with 2.

Lanes are SUMO's lane indices: 0 is the rightmost lane. Gaps and positions are measured along the
road (SUMO's lane positions), bumper to bumper.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from sumo_cavoid import config, controllers
from sumo_cavoid.actuation import ActuationParams
from sumo_cavoid.config import ConfigError
from sumo_cavoid.planner import PlannerParams
from sumo_cavoid.roads import Road
from sumo_cavoid.sensors import SensorParams

SUMO_MODELS = ("sumo:ACC", "sumo:CACC", "sumo:IDM", "sumo:EIDM", "sumo:Krauss")
VEHICLE_LENGTH_M = 4.5
VEHICLE_WIDTH_M = 1.8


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
    compensation: Literal["exact", "paper", "none"] = "exact"
    actuation: Literal["plant", "lag", "ideal"] = "plant"
    length_m: float = VEHICLE_LENGTH_M
    width_m: float = VEHICLE_WIDTH_M

    @property
    def set_speed_mps(self) -> float:
        kmh = self.speed_kmh if self.set_speed_kmh is None else self.set_speed_kmh
        return kmh / 3.6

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

    @property
    def set_speed_mps(self) -> float:
        kmh = self.speed_kmh if self.set_speed_kmh is None else self.set_speed_kmh
        return kmh / 3.6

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
        """The speed profile (linear between breakpoints, held outside); constant without one."""
        if not self.speed_profile:
            return self.speed_kmh / 3.6
        times, kmh = zip(*self.speed_profile, strict=True)
        return float(np.interp(t_s, times, kmh)) / 3.6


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
        v = max(ego.speed_kmh / 3.6, 1.0)
        spacing = max(v * 3600.0 / self.flow_veh_h, VEHICLE_LENGTH_M + 5.0)
        if self.inflow:
            end = road.route_length_m - 50.0
        else:
            reach = 1.1 * max(ego.speed_kmh, ego.set_speed_kmh or 0.0) / 3.6 * duration_s
            end = road.route_length_m - reach - 50.0
        # (lane, rear, front) of the bodies already on the road at t = 0
        taken = [(ego.lane, ego.start_m - ego.length_m, ego.start_m)]
        for o in placed:
            if o.depart_s == 0.0:
                front = front_position_m(ego, o)
                taken.append((o.lane, front - o.length_m, front))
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
                id=f"traffic{k}", lane=lane, gap_m=gap, speed_kmh=v * 3.6, depart_s=depart,
                controller="cavoid" if k in cavoid else self.other_controller,
            ))  # fmt: skip
        return tuple(out)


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

    @property
    def steps(self) -> int:
        return round(self.duration_s / self.step_s)


TOP_KEYS = ("name", "duration_s", "step_s", "mu", "seed")
NAME_MAX = 200  # the run directory's name, with room for the temporary prefix of a file name
NAME_PATTERN = re.compile(rf"[A-Za-z0-9_+=][A-Za-z0-9._+=-]{{0,{NAME_MAX - 1}}}")
# what the commands write beside the run directories: a run may not be named like them
RESERVED_NAMES = frozenset(
    ("summary.csv", "figures", "report.md", "report.html", "claims.json", "reproduce.json",
     "bench.json", "bench.md")
)  # fmt: skip
VEHICLE_ID_PATTERN = re.compile(r"[A-Za-z0-9_.:+#-]{1,100}")  # a safe subset of SUMO's ids
TABLES = ("road", "ego", "controller", "sensors", "vehicle", "traffic")


def load(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario file, with optional ``overrides`` of its fields.

    ``overrides`` maps dotted field paths (``"ego.speed_kmh"``, ``"controller.t_h_s"``,
    ``"vehicle[0].gap_m"``, ``"name"``) to values, as a batch grid sweeps them.

    Raises
    ------
    ScenarioError
        For a missing or unreadable file, a TOML syntax error, or any bad field.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ScenarioError(str(path), "file", "not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(str(path), "toml", f"not valid TOML ({e})") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(str(path), "file", f"not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise ScenarioError(str(path), "file", f"cannot be read ({e.strerror})") from None
    try:
        for key, value in (overrides or {}).items():
            _override(data, key, value)
        return from_mapping(data, path)
    except ConfigError as e:
        raise ScenarioError(str(path), e.field, e.message) from None


def _takes_new_vehicles(name: str) -> bool:
    """Whether vehicles may join ``name``'s set during a run: SUMO's models and the cavoid
    controller take them; a plug-in class only with a ``reindex`` (a factory function that is
    not a class cannot be told apart here, and is trusted)."""
    if name in SUMO_MODELS:
        return True
    factory = controllers.resolve(name)
    return not isinstance(factory, type) or hasattr(factory, "reindex")


def _check_controller(name: str, field: str) -> None:
    if name not in SUMO_MODELS and not controllers.is_plugin_name(name):
        choices = ", ".join(["cavoid", *SUMO_MODELS, *sorted(controllers.registered())])
        raise ConfigError(
            field, f"unknown controller {name!r}; choose from {choices} or 'module:factory'"
        )


def _override(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``data[a][b]...`` from ``"a.b"``; ``"vehicle[1].x"`` indexes the array of tables."""
    node: Any = data
    parts = dotted.split(".")
    for depth, part in enumerate(parts):
        name, _, index = part.partition("[")
        last = depth == len(parts) - 1
        if index:
            items = node.get(name)
            if not re.fullmatch(r"[0-9]+\]", index):
                raise ConfigError(dotted, f"{part!r}: write an index as {name}[0], {name}[1], ...")
            i = int(index[:-1])  # ASCII digits only (isdigit() would take "²")
            if not isinstance(items, list) or not 0 <= i < len(items):
                raise ConfigError(dotted, f"the scenario has no {name}[{i}] to override")
            if last:
                items[i] = value
            node = items[i]
        elif last:
            node[name] = value
        else:
            node = node.setdefault(name, {})
            if not isinstance(node, dict):
                raise ConfigError(dotted, f"{name} is not a table")


def _number(data: Mapping[str, Any], key: str, default: float, lo: float, hi: float) -> float:
    value = config.coerce(data.get(key, default), float, key)
    if not lo <= value <= hi:
        raise ConfigError(key, f"must be between {lo:g} and {hi:g}, got {value!r}")
    return value


def _controller_params(table: Any) -> tuple[PlannerParams, ActuationParams]:
    """Split the flat ``[controller]`` table between the planner's and the actuation's fields."""
    if table is None:
        table = {}
    if not isinstance(table, Mapping):
        raise ConfigError("controller", "must be a table")
    planner_keys = {f.name for f in dataclasses.fields(PlannerParams)}
    actuation_keys = {f.name for f in dataclasses.fields(ActuationParams)}
    config.check_keys(table, planner_keys | actuation_keys, "controller")
    planner = config.build(
        PlannerParams, {k: v for k, v in table.items() if k in planner_keys}, "controller"
    )
    actuation = config.build(
        ActuationParams, {k: v for k, v in table.items() if k in actuation_keys}, "controller"
    )
    return planner, actuation


def from_mapping(data: Mapping[str, Any], path: Path) -> Scenario:
    """Validate parsed TOML ``data``; raises :class:`ConfigError` naming the field."""
    config.check_keys(data, TOP_KEYS + TABLES, "")
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise ConfigError(
            "name",
            f"must be 1-{NAME_MAX} letters, digits and . _ + = - (not first: . or -), got {name!r}",
        )
    if name in RESERVED_NAMES:
        raise ConfigError("name", f"{name!r} is the name of an output file; choose another")
    duration_s = _number(data, "duration_s", 40.0, 0.1, 86400.0)
    step_s = _number(data, "step_s", 0.1, 0.001, 1.0)
    if abs(duration_s / step_s - round(duration_s / step_s)) > 1e-6:
        raise ConfigError("duration_s", f"must be a whole number of steps of {step_s:g} s")
    mu = _number(data, "mu", 0.9, 0.05, 1.2)
    seed = config.coerce(data.get("seed", 0), int, "seed")
    if not 0 <= seed < 2**31:
        raise ConfigError("seed", f"must be between 0 and {2**31 - 1}, got {seed}")

    road = config.build(Road, data.get("road"), "road")
    net_path = None
    lanes, max_lanes, length = road.lanes, road.lanes, road.route_length_m
    if road.kind == "net":
        net_path = (path.parent / road.net_file).resolve()
        if not net_path.is_file():
            raise ConfigError("road.net_file", f"no such file: {road.net_file}")
        lanes, max_lanes, length = _net_route(net_path, road)
    ego = config.build(Ego, data.get("ego"), "ego")
    _check_controller(ego.controller, "ego.controller")
    raw_vehicles = data.get("vehicle", [])
    if not isinstance(raw_vehicles, list):
        raise ConfigError("vehicle", "must be an array of tables ([[vehicle]])")
    vehicles = tuple(config.build(Vehicle, v, f"vehicle[{i}]") for i, v in enumerate(raw_vehicles))
    for i, v in enumerate(vehicles):
        if v.controller:
            _check_controller(v.controller, f"vehicle[{i}].controller")
        if v.depart_s >= duration_s:
            raise ConfigError(
                f"vehicle[{i}].depart_s", f"must be before the run's end ({duration_s:g} s)"
            )
        if v.depart_s > 0 and v.controller and not _takes_new_vehicles(v.controller):
            raise ConfigError(
                f"vehicle[{i}].depart_s",
                f"controller {v.controller!r} drives a fixed set of vehicles (it has no "
                "reindex), so it cannot take this one on during the run",
            )
    planner, actuation = _controller_params(data.get("controller"))
    sensors = config.build(SensorParams, data.get("sensors"), "sensors")
    traffic = config.build(Traffic, data.get("traffic"), "traffic")
    if traffic.flow_veh_h > 0 and road.kind == "net":
        raise ConfigError("traffic.flow_veh_h", "needs a built-in road (straight or curved)")
    vehicles += traffic.vehicles(road, ego, vehicles, duration_s, seed)

    first = f"first edge ({road.route[0]!r})" if road.kind == "net" else "road"
    _check_placement(lanes, max_lanes, length, ego, vehicles, first)
    return Scenario(
        name=name, path=path, duration_s=duration_s, step_s=step_s, mu=mu, seed=seed, road=road,
        ego=ego, vehicles=vehicles, planner=planner, actuation=actuation, sensors=sensors,
        traffic=traffic, net_path=net_path,
    )  # fmt: skip


@functools.lru_cache(maxsize=8)
def _read_net(path: str, mtime_ns: int):
    """A network read once per file version: a batch validates every variant against it."""
    import sumolib

    return sumolib.net.readNet(path)


def _net_route(net_path: Path, road: Road) -> tuple[int, int, float]:
    """Check a ``kind = "net"`` route against its network.

    Every edge must exist and lead to the next. Vehicles depart on the first edge, so its lane
    count and length bound where they start; returns those and the most lanes of any edge.
    """
    try:
        net = _read_net(str(net_path), net_path.stat().st_mtime_ns)
    except Exception as e:  # sumolib raises whatever its XML parser does
        raise ConfigError("road.net_file", f"not a SUMO network ({type(e).__name__})") from None
    edges = []
    for i, edge_id in enumerate(road.route):
        if not net.hasEdge(edge_id):
            raise ConfigError(f"road.route[{i}]", f"no edge {edge_id!r} in {road.net_file}")
        edges.append(net.getEdge(edge_id))
        if i and edges[-1] not in edges[-2].getOutgoing():
            raise ConfigError(
                f"road.route[{i}]", f"edge {edge_id!r} does not follow {road.route[i - 1]!r}"
            )
    most = max(e.getLaneNumber() for e in edges)
    return edges[0].getLaneNumber(), most, edges[0].getLength()


def _check_placement(
    lanes: int,
    max_lanes: int,
    length: float,
    ego: Ego,
    vehicles: tuple[Vehicle, ...],
    road_name: str = "road",
) -> None:
    """Lanes exist, ids are valid and unique, every vehicle is on the road and none overlap.

    Vehicles start on ``lanes`` lanes and within ``length`` m; they may change to any of
    ``max_lanes`` later.
    """
    if ego.lane >= lanes:
        raise ConfigError("ego.lane", f"must be below the road's {lanes} lanes, got {ego.lane}")
    seen = {"ego"}
    if not ego.length_m <= ego.start_m <= length:
        raise ConfigError(
            "ego.start_m", f"must be between the ego's length and the {length:g} m road's end"
        )
    # (lane, rear, front, file order, id) of every body on the road at t = 0
    bodies = [(ego.lane, ego.start_m - ego.length_m, ego.start_m, -1, "ego")]
    for i, v in enumerate(vehicles):
        where = f"vehicle[{i}]"
        if not VEHICLE_ID_PATTERN.fullmatch(v.id):
            raise ConfigError(
                f"{where}.id", f"must be 1-100 letters, digits and _ . : + # -, got {v.id!r}"
            )
        if v.id in seen:
            raise ConfigError(f"{where}.id", f"duplicate id {v.id!r}")
        seen.add(v.id)
        if v.lane >= lanes:
            raise ConfigError(
                f"{where}.lane", f"must be below the road's {lanes} lanes, got {v.lane}"
            )
        for j, (_, lane) in enumerate(v.lane_changes):
            if lane >= max_lanes:
                raise ConfigError(f"{where}.lane_changes[{j}]", f"lane {int(lane)} does not exist")
        if v.depart_s > 0.0:  # enters at the road's start when there is room (SUMO checks)
            continue
        front = front_position_m(ego, v)
        if front > length:
            raise ConfigError(
                f"{where}.gap_m",
                f"places the vehicle beyond the end of the {length:g} m {road_name}",
            )
        if front - v.length_m < 0:
            raise ConfigError(f"{where}.gap_m", "places the vehicle before the start of the road")
        bodies.append((v.lane, front - v.length_m, front, i, v.id))
    # sorted along each lane, a body overlaps another iff it starts before the previous ends
    bodies.sort()
    for (lane_a, _, front_a, i_a, id_a), (lane_b, rear_b, _, i_b, id_b) in itertools.pairwise(
        bodies
    ):
        if lane_a == lane_b and rear_b < front_a:
            i, other = (i_b, id_a) if i_b > i_a else (i_a, id_b)  # name the later entry
            raise ConfigError(f"vehicle[{i}].gap_m", f"places the vehicle on top of {other!r}")
