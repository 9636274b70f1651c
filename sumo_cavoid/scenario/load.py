"""Scenario files (TOML): parsed once into the frozen dataclasses of ``model``, checked per field.

A bad file raises :class:`ScenarioError` naming the file and the dotted field, before SUMO starts;
the command line prints it as one line ``error: FILE: FIELD: what is wrong`` and exits with 2
(docs/scenarios.md).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from sumo_cavoid.common import config
from sumo_cavoid.common.config import ConfigError
from sumo_cavoid.control import registry
from sumo_cavoid.control.actuation import ActuationParams
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.control.sensors import SensorParams
from sumo_cavoid.scenario.model import (
    LOG_CHOICES,
    SUMO_MODELS,
    Ego,
    Output,
    OutputFormat,
    Scenario,
    ScenarioError,
    Traffic,
    Vehicle,
    front_position_m,
)
from sumo_cavoid.scenario.road import Road

TOP_KEYS = ("name", "duration_s", "step_s", "mu", "seed")
NAME_MAX = 200  # the run directory's name, with room for the temporary prefix of a file name
NAME_PATTERN = re.compile(rf"[A-Za-z0-9_+=][A-Za-z0-9._+=-]{{0,{NAME_MAX - 1}}}")
# what the commands write beside the run directories: a run may not be named like them
RESERVED_NAMES = frozenset(
    ("summary.csv", "figures", "report.md", "report.html", "claims.json", "reproduce.json",
     "bench.json", "bench.md")
)  # fmt: skip
VEHICLE_ID_PATTERN = re.compile(r"[A-Za-z0-9_.:+#-]{1,100}")  # a safe subset of SUMO's ids
TABLES = ("road", "ego", "controller", "sensors", "vehicle", "traffic", "output")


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
    data = read_toml(path)
    if not data:  # nothing but defaults is almost surely the wrong file, not a scenario
        raise ScenarioError(str(path), "file", "is empty")
    if "scenarios" in data:  # run takes scenarios; batch takes a grid of them
        raise ScenarioError(str(path), "grid", "this is a batch grid: sumo-cavoid batch FILE")
    return build(path, data, overrides, from_mapping)


def build(path: Path, data: dict[str, Any], overrides: Mapping[str, Any] | None, validate):
    """``validate(data, path)`` after ``overrides``; a :class:`ConfigError` becomes the file's
    :class:`ScenarioError` (scenario and study files alike)."""
    try:
        for key, value in (overrides or {}).items():
            _override(data, key, value)
        return validate(data, path)
    except ConfigError as e:
        raise ScenarioError(str(path), e.field, e.message) from None


def check_whole_steps(end_s: float, step_s: float, field: str, begin_s: float = 0.0) -> None:
    """A run's end must be a whole number of steps after its begin: SUMO would silently end at
    the next one."""
    steps = (end_s - begin_s) / step_s
    if abs(steps - round(steps)) > 1e-6:
        after = f" after the config's begin {begin_s:g} s" if begin_s else ""
        raise ConfigError(
            field, f"must be a whole number of steps of {step_s:g} s{after}, got {end_s:g}"
        )


def first_unconnected(net, edge_ids) -> int | None:
    """The index of the first edge of a route (ids in ``net``) that does not follow the one
    before it (SUMO refuses such a route), or None."""
    for i in range(1, len(edge_ids)):
        if net.getEdge(edge_ids[i]) not in net.getEdge(edge_ids[i - 1]).getOutgoing():
            return i
    return None


def run_name(data: Mapping[str, Any], path: Path) -> str:
    """The ``name`` field (default: the file's stem), checked as the name of a run directory."""
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise ConfigError(
            "name",
            f"must be 1-{NAME_MAX} letters, digits and . _ + = - (not first: . or -), got {name!r}",
        )
    if name in RESERVED_NAMES:
        raise ConfigError("name", f"{name!r} is the name of an output file; choose another")
    return name


def read_toml(path: Path) -> dict[str, Any]:
    """The file's TOML (raises :class:`ScenarioError` for a missing, unreadable or bad one)."""
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ScenarioError(str(path), "file", "not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(str(path), "toml", f"not valid TOML ({e})") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(str(path), "file", f"not UTF-8 text (byte {e.start})") from None
    except IsADirectoryError:
        raise ScenarioError(str(path), "file", "is a directory") from None
    except OSError as e:
        raise ScenarioError(str(path), "file", f"cannot be read ({e.strerror})") from None
    except ValueError as e:  # an integer of more digits than Python converts; a NUL in the path
        raise ScenarioError(str(path), "toml", f"not readable ({e})") from None
    except RecursionError:
        raise ScenarioError(str(path), "toml", "nested too deeply") from None


def _takes_new_vehicles(name: str) -> bool:
    return name in SUMO_MODELS or registry.takes_new_vehicles(name)


def check_controller(name: str, field: str) -> None:
    if name in SUMO_MODELS:
        return
    problem = "unknown" if name.startswith("sumo:") else registry.plugin_problem(name)
    if problem == "unknown":
        choices = ", ".join([*registry.BUILTINS, *SUMO_MODELS, *sorted(registry.registered())])
        raise ConfigError(
            field, f"unknown controller {name!r}; choose from {choices} or 'module:factory'"
        )
    if problem:
        raise ConfigError(field, f"controller {name!r} {problem}")


OVERRIDE_PART = re.compile(r"([A-Za-z0-9_]+)(?:\[([0-9]+)\])?")  # ASCII digits only


def _override(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``data[a][b]...`` from ``"a.b"``; ``"vehicle[1].x"`` indexes the array of tables."""
    field = config.shown(dotted)
    node: Any = data
    parts = dotted.split(".")
    for depth, part in enumerate(parts):
        match = OVERRIDE_PART.fullmatch(part)
        if not match:
            name = part.partition("[")[0]
            if "[" in part:
                raise ConfigError(field, f"{part!r}: write an index as {name}[0], {name}[1], ...")
            raise ConfigError(field, f"{part!r}: write a field as table.key or table[0].key")
        name, index = match.groups()
        last = depth == len(parts) - 1
        if not isinstance(node, dict):
            raise ConfigError(field, f"{parts[depth - 1]!r} is not a table")
        if index is not None:
            items, i = node.get(name), int(index)
            if not isinstance(items, list) or not 0 <= i < len(items):
                raise ConfigError(field, f"the scenario has no {name}[{i}] to override")
            if last:
                items[i] = value
            node = items[i]
        elif last:
            node[name] = value
        else:
            node = node.setdefault(name, {})


def _number(data: Mapping[str, Any], key: str, default: float, lo: float, hi: float) -> float:
    value = config.coerce(data.get(key, default), float, key)
    if not lo <= value <= hi:
        raise ConfigError(key, f"must be between {lo:g} and {hi:g}, got {value!r}")
    return value


def controller_params(table: Any) -> tuple[PlannerParams, ActuationParams]:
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
    name = run_name(data, path)
    duration_s = _number(data, "duration_s", 40.0, 0.1, 86400.0)
    step_s = _number(data, "step_s", 0.1, 0.001, 1.0)
    check_whole_steps(duration_s, step_s, "duration_s")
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
            what = "is a directory" if net_path.is_dir() else "no such file"
            raise ConfigError("road.net_file", f"{what}: {config.shown(road.net_file)}")
        lanes, max_lanes, length = _net_route(net_path, road)
    ego = config.build(Ego, data.get("ego"), "ego")
    check_controller(ego.controller, "ego.controller")
    raw_vehicles = data.get("vehicle", [])
    if not isinstance(raw_vehicles, list):
        raise ConfigError("vehicle", "must be an array of tables ([[vehicle]])")
    vehicles = tuple(config.build(Vehicle, v, f"vehicle[{i}]") for i, v in enumerate(raw_vehicles))
    for i, v in enumerate(vehicles):
        if v.controller:
            check_controller(v.controller, f"vehicle[{i}].controller")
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
    planner, actuation = controller_params(data.get("controller"))
    sensors = config.build(SensorParams, data.get("sensors"), "sensors")
    traffic = config.build(Traffic, data.get("traffic"), "traffic")
    if traffic.flow_veh_h > 0 and road.kind == "net":
        raise ConfigError("traffic.flow_veh_h", "needs a built-in road (straight or curved)")
    vehicles += traffic.vehicles(road, ego, vehicles, duration_s, seed)

    first = f"first edge ({road.route[0]!r})" if road.kind == "net" else "road"
    _check_placement(lanes, max_lanes, length, ego, vehicles, first)
    ids = ("ego", *(v.id for v in vehicles))
    output = output_table(data.get("output"), duration_s, step_s, ids)
    return Scenario(
        name=name, path=path, duration_s=duration_s, step_s=step_s, mu=mu, seed=seed, road=road,
        ego=ego, vehicles=vehicles, planner=planner, actuation=actuation, sensors=sensors,
        traffic=traffic, net_path=net_path, output=output,
    )  # fmt: skip


def output_table(
    table: Any,
    duration_s: float | None,
    step_s: float,
    ids: tuple[str, ...] | None,
    default: Output = Output(),  # noqa: B008 (frozen)
    length_field: str = "duration_s",
) -> Output:
    """The ``[output]`` table, checked against the run's step and its vehicles' ids (``ids``
    None: not known before SUMO runs, as a study's; ``duration_s`` None: no end given)."""
    if table is None:
        return default
    if not isinstance(table, Mapping):
        raise ConfigError("output", "must be a table")
    config.check_keys(table, ("format", "period_s", "vehicles"), "output")
    fmt = config.coerce(table.get("format", "auto"), OutputFormat, "output.format")
    period = table.get("period_s")
    if period is not None:
        period = config.coerce(period, float, "output.period_s")
        steps = period / step_s
        longest = math.inf if duration_s is None else duration_s
        if not 0 < period <= longest or abs(steps - round(steps)) > 1e-6:
            most = "" if duration_s is None else f", at most {length_field} ({duration_s:g} s)"
            raise ConfigError(
                "output.period_s",
                f"must be a whole number of steps of {step_s:g} s{most}, got {period!r}",
            )
    vehicles = table.get("vehicles", default.vehicles)
    if isinstance(vehicles, str):
        if vehicles not in LOG_CHOICES:
            shown = ", ".join(repr(c) for c in LOG_CHOICES)
            raise ConfigError(
                "output.vehicles", f"must be {shown} or a list of ids, got {config.shown(vehicles)}"
            )
    else:
        vehicles = config.coerce(vehicles, tuple[str, ...], "output.vehicles")
        if not vehicles:
            raise ConfigError("output.vehicles", 'is an empty list; write "none" to log nothing')
        known, seen = set(ids or ()), set()
        for i, vid in enumerate(vehicles):
            if ids is not None and vid not in known:
                raise ConfigError(f"output.vehicles[{i}]", f"no vehicle {vid!r} in the scenario")
            if vid in seen:
                raise ConfigError(f"output.vehicles[{i}]", f"duplicate id {vid!r}")
            seen.add(vid)
    return Output(format=fmt, period_s=period, vehicles=vehicles)


@functools.lru_cache(maxsize=8)
def _read_net(path: str, mtime_ns: int):
    """A network read once per file version: a batch validates every variant against it."""
    import sumolib

    return sumolib.net.readNet(path)


def _root_element(path: Path) -> str:
    """The tag of an XML file's root element (gzip-compressed or not), read from its start."""
    import gzip
    import xml.etree.ElementTree as ET

    try:
        with path.open("rb") as raw:
            gz = raw.read(2) == b"\x1f\x8b"
        with (gzip.open if gz else open)(path, "rb") as f:
            _, elem = next(ET.iterparse(f, events=("start",)))
    except (ET.ParseError, OSError, EOFError, StopIteration) as e:
        raise ConfigError("road.net_file", f"not a SUMO network ({unreadable_reason(e)})") from None
    return elem.tag


def unreadable_reason(e: Exception) -> str:
    """An exception as a short reason on one line: an XML error's own message (it names the
    line), else its type."""
    from xml.etree.ElementTree import ParseError

    if isinstance(e, ParseError):
        return f"unreadable XML: {e}"
    return type(e).__name__


def _net_route(net_path: Path, road: Road) -> tuple[int, int, float]:
    """Check a ``kind = "net"`` route against its network.

    Every edge must exist and lead to the next. Vehicles depart on the first edge, so its lane
    count and length bound where they start; returns those and the most lanes of any edge.
    """
    root = _root_element(net_path)
    if root != "net":  # sumolib would read a route file as an empty network
        raise ConfigError(
            "road.net_file", f"not a SUMO network (its root element is <{root}>, not <net>)"
        )
    try:
        net = _read_net(str(net_path), net_path.stat().st_mtime_ns)
    except Exception as e:  # sumolib raises whatever its XML parser does
        raise ConfigError("road.net_file", f"not a SUMO network ({unreadable_reason(e)})") from None
    for i, edge_id in enumerate(road.route):
        if not net.hasEdge(edge_id):
            raise ConfigError(f"road.route[{i}]", f"no edge {edge_id!r} in {road.net_file}")
    if (i := first_unconnected(net, road.route)) is not None:
        raise ConfigError(
            f"road.route[{i}]", f"edge {road.route[i]!r} does not follow {road.route[i - 1]!r}"
        )
    edges = [net.getEdge(e) for e in road.route]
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
