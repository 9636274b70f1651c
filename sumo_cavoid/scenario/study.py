"""Study files (TOML): a traffic-level safety study on the user's own SUMO files (docs/studies.md
section 5).

A study names a SUMO configuration (or a network and route files), a controller and the share of
the vehicles it drives. Everything is checked here, before SUMO starts: the files exist and are
what they claim to be, the routes name edges of the network, and the vehicle-type filter selects
a type some vehicle uses. A bad file raises :class:`ScenarioError` (``error: FILE: FIELD: what is
wrong`` on the command line, exit 2).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

from sumo_cavoid.common import config
from sumo_cavoid.common.config import ConfigError
from sumo_cavoid.control import registry
from sumo_cavoid.control.actuation import ActuationParams
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.control.sensors import SensorParams
from sumo_cavoid.scenario.load import (
    build,
    check_controller,
    check_whole_steps,
    controller_params,
    first_unconnected,
    output_table,
    read_toml,
    run_name,
    unreadable_reason,
)
from sumo_cavoid.scenario.model import SUMO_MODELS, Ego, Output
from sumo_cavoid.scenario.road import Road

TOP_KEYS = ("name", "mu", "sumo", "control", "controller", "sensors", "measures", "output")
STUDY_OUTPUT = Output(vehicles="controlled")  # docs/studies.md section 5
DEFAULT_VTYPE = "DEFAULT_VEHTYPE"  # SUMO's type of a vehicle that names none (a passenger car)
SUMO_STEP_S = 1.0  # SUMO's own default step length
# options the tool sets itself (docs/studies.md section 5): a study may not set them again
TOOL_OPTIONS = frozenset((
    "--collision.action", "--collision.mingap-factor", "--collision.check-junctions",
    "--tripinfo-output", "--log", "--log-file", "-l", "--step-length", "--end", "-c",
    "--output-prefix",
    "--configuration-file", "-n", "--net-file", "-r", "--route-files", "-a", "--additional-files",
    "--device.ssm.probability", "--device.ssm.deterministic", "--device.ssm.file",
    "--device.ssm.measures", "--device.ssm.thresholds",
))  # fmt: skip


@dataclass(frozen=True)
class SumoTable:
    """The study's ``[sumo]`` table as written."""

    config: str = ""  # a .sumocfg, relative to the study file
    net_file: str = ""  # or a network and route files
    route_files: tuple[str, ...] = ()
    additional_files: tuple[str, ...] = ()
    end_s: float | None = None  # default: the config's end (else: until every vehicle arrived)
    step_s: float | None = None  # default: the config's step length (else SUMO's, 1 s)
    options: tuple[str, ...] = ()  # passed to SUMO as they are


@dataclass(frozen=True)
class Control:
    """The study's ``[control]`` table: who drives which share of the vehicles."""

    controller: str = "cavoid"
    share: float = 0.0
    vtypes: tuple[str, ...] = ()  # vType ids, vTypeDistribution ids or vClasses; (): any
    seed: int = 0
    compensation: Literal["map", "exact", "paper", "none"] = "map"  # along each vehicle's route
    actuation: Literal["plant", "lag", "ideal"] = "plant"
    lane_width_m: float = 3.2  # SUMO's default lane width: the target corridor's width
    NOT_EMPTY: ClassVar[dict[str, str]] = {
        "vtypes": "leave it out to draw among every road motor vehicle"
    }

    def problems(self) -> list[tuple[str, str]]:
        out = config.within(self, "share", 0.0, 1.0)
        out += config.within(self, "lane_width_m", 2.0, 6.0)
        if not 0 <= self.seed < 2**31:
            out.append(("seed", f"must be between 0 and {2**31 - 1}, got {self.seed}"))
        return out


@dataclass(frozen=True)
class Measures:
    """The study's ``[measures]`` table."""

    ttc_threshold_s: float = 3.0  # TET and TIT count time below this time to collision
    drac_threshold_mps2: float = 3.35  # DRAC exposure counts time beyond this (Archer, 2005)
    hard_brake_mps2: float = 4.0  # a hard-braking event: deceleration beyond this
    leader_range_m: float = 200.0  # how far ahead a vehicle's leader is looked for
    ssm: float = 0.0  # share of the vehicles carrying SUMO's SSM device ("none" 0, "all" 1)

    def problems(self) -> list[tuple[str, str]]:
        out = config.positive(
            self, "ttc_threshold_s", "drac_threshold_mps2", "hard_brake_mps2", "leader_range_m"
        )
        return out + config.within(self, "ssm", 0.0, 1.0)


SSM_WORDS = {"none": 0.0, "all": 1.0}


def _measures(table: Any) -> Measures:
    """``[measures]``, with ``ssm`` given as "none", "all" or a share."""
    if isinstance(table, dict) and "ssm" in table:
        ssm = table["ssm"]
        if isinstance(ssm, str) and ssm in SSM_WORDS:
            table = table | {"ssm": SSM_WORDS[ssm]}
        elif isinstance(ssm, bool) or not isinstance(ssm, int | float):
            raise ConfigError(
                "measures.ssm",
                f'must be "none", "all" or a share between 0 and 1, got {config.shown(str(ssm))}',
            )
    return config.build(Measures, table, "measures")


@dataclass(frozen=True)
class Study:
    """A validated study: the SUMO files resolved and checked, every default filled in."""

    name: str
    path: Path
    mu: float
    config_file: Path | None  # the user's .sumocfg (SUMO reads it as it is), or None
    net_file: Path
    route_files: tuple[Path, ...]
    additional_files: tuple[Path, ...]
    end_s: float | None
    step_s: float
    options: tuple[str, ...]
    control: Control
    measures: Measures
    planner: PlannerParams
    actuation: ActuationParams
    sensors: SensorParams
    vtypes: frozenset[str] | None  # the vType ids the filter selects (None: every vehicle)
    vtype_attrs: dict[str, dict[str, str]] = field(default_factory=dict, compare=False)
    output: Output = STUDY_OUTPUT  # the time series: the controlled vehicles, every step
    # the config's own outputs (option, file name in the run's folder): sim.study.command
    config_outputs: tuple[tuple[str, str], ...] = ()

    @property
    def log_every(self) -> int:
        """Steps between two logged steps (``[output] period_s``)."""
        return self.output.log_every(self.step_s)

    @property
    def timeseries_format(self) -> Literal["csv", "parquet"]:
        """``[output] format``; ``auto`` is Parquet: a study's size is SUMO's to decide."""
        return "parquet" if self.output.format == "auto" else self.output.format

    # what a controller factory reads of a scenario (control.cavoid.config_of)
    @property
    def seed(self) -> int:
        return self.control.seed

    @property
    def ego(self) -> Ego:
        c = self.control
        return Ego(controller=c.controller, compensation=c.compensation, actuation=c.actuation)

    @property
    def road(self) -> Road:
        return Road(lane_width_m=self.control.lane_width_m)

    def chosen(self, vehicle_id: str, vtype: str) -> bool:
        """Whether the controller drives this vehicle: a seeded hash of its id below the share,
        so the choice depends neither on the order of insertion nor on the other vehicles."""
        if self.vtypes is not None and vtype not in self.vtypes:
            return False
        return draw(self.control.seed, vehicle_id) < self.control.share

    def resolved(self) -> dict[str, Any]:
        """The study with every default filled in (written beside the run's summary)."""
        return {
            "name": self.name, "mu": self.mu,
            "sumo": {
                "config": str(self.config_file) if self.config_file else None,
                "net_file": str(self.net_file),
                "route_files": [str(p) for p in self.route_files],
                "additional_files": [str(p) for p in self.additional_files],
                "end_s": self.end_s, "step_s": self.step_s, "options": list(self.options),
                "config_outputs": dict(self.config_outputs),
            },
            "control": dataclasses.asdict(self.control),
            "measures": dataclasses.asdict(self.measures),
            "controller": dataclasses.asdict(self.planner) | dataclasses.asdict(self.actuation),
            "sensors": dataclasses.asdict(self.sensors),
            "selected_vtypes": None if self.vtypes is None else sorted(self.vtypes),
            "output": dataclasses.asdict(self.output),
        }  # fmt: skip


def draw(seed: int, vehicle_id: str) -> float:
    """A number in [0, 1) fixed by the seed and the vehicle id alone."""
    digest = hashlib.blake2b(f"{seed}:{vehicle_id}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0**64


def is_study(data: dict[str, Any]) -> bool:
    """A parsed TOML file is a study when it has a ``[sumo]`` table."""
    return "sumo" in data


def load(path: str | Path, overrides: dict[str, Any] | None = None) -> Study:
    """Read and validate a study file (``overrides``: dotted field -> value, as a batch)."""
    path = Path(path)
    return build(path, read_toml(path), overrides, from_mapping)


def from_mapping(data: dict[str, Any], path: Path) -> Study:
    config.check_keys(data, TOP_KEYS, "")
    name = run_name(data, path)
    if "control" not in data:  # without it the study would be SUMO alone, unasked
        raise ConfigError(
            "control",
            "the table is missing; a study needs [control] with controller and share "
            "(share = 0 runs SUMO alone)",
        )
    mu = config.coerce(data.get("mu", 0.9), float, "mu")
    if not 0.05 <= mu <= 1.2:
        raise ConfigError("mu", f"must be between 0.05 and 1.2, got {mu!r}")
    table = config.build(SumoTable, data.get("sumo"), "sumo")
    control = config.build(Control, data.get("control"), "control")
    check_controller(control.controller, "control.controller")
    if control.controller not in SUMO_MODELS and not registry.takes_new_vehicles(
        control.controller
    ):
        raise ConfigError(
            "control.controller",
            f"{control.controller!r} drives a fixed set of vehicles (it has no reindex); a "
            "study takes vehicles on as SUMO inserts them",
        )
    measures = _measures(data.get("measures"))
    planner, actuation = controller_params(data.get("controller"))
    sensors = config.build(SensorParams, data.get("sensors"), "sensors")

    here = path.parent
    cfg_file, net, routes, adds, end_s, step_s, outputs, lenient = _sumo_files(table, here)
    for i, option in enumerate(table.options):
        if option.split("=")[0] in TOOL_OPTIONS:
            raise ConfigError(
                f"sumo.options[{i}]",
                f"{option!r} is set by the tool or by the study's own keys (docs/studies.md "
                "section 5)",
            )
    net_obj = _read_net(net, "sumo.config" if cfg_file else "sumo.net_file")
    types, used = _check_routes(net_obj, routes, adds, net.name, end_s, lenient)
    if not used:  # docs/studies.md section 5: nothing to drive, nothing to measure
        raise ConfigError(
            "sumo.config" if cfg_file else "sumo.route_files",
            "the route files hold no vehicle, trip or flow",
        )
    vtypes = None
    if control.vtypes:
        vtypes = _select_types(control.vtypes, types, used)
    elif control.share > 0:
        vtypes = _road_vehicle_types(types, used)
    if control.share > 0 and control.controller in SUMO_MODELS:
        for vtype in vtypes if vtypes is not None else used:
            if vtype not in types and vtype != DEFAULT_VTYPE:
                raise ConfigError(
                    "control.controller",
                    f"vehicle type {vtype!r} is not defined in the files; a SUMO model needs it",
                )
    output = output_table(data.get("output"), end_s, step_s, None, STUDY_OUTPUT, "sumo.end_s")
    return Study(
        name=name, path=path, mu=mu, config_file=cfg_file, net_file=net, route_files=routes,
        additional_files=adds, end_s=end_s, step_s=step_s, options=table.options,
        control=control, measures=measures, planner=planner, actuation=actuation,
        sensors=sensors, vtypes=vtypes, vtype_attrs={k: v[1] for k, v in types.items() if v[0]},
        output=output, config_outputs=outputs,
    )  # fmt: skip


def _file(here: Path, name: str, where: str) -> Path:
    path = (here / name).resolve()
    if not path.is_file():
        what = "is a directory" if path.is_dir() else "no such file"
        raise ConfigError(where, f"{what}: {config.shown(name)}")
    return path


def _xml_root(path: Path, where: str) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ConfigError(where, f"{path.name} is not XML ({e})") from None
    except OSError as e:
        raise ConfigError(where, f"{path.name} cannot be read ({e.strerror})") from None


def _sumo_files(table: SumoTable, here: Path):
    """The files SUMO reads, the end and the step (from the config, overridden by the table),
    and whether SUMO is told to drop vehicles with broken routes."""
    if bool(table.config) == bool(table.net_file):
        raise ConfigError("sumo", "give either config or net_file (with route_files)")
    end_s, step_s = table.end_s, table.step_s
    cfg_file, outputs, begin_s, values = None, (), 0.0, {}
    if table.config:
        cfg_file = _file(here, table.config, "sumo.config")
        root = _xml_root(cfg_file, "sumo.config")
        if root.tag not in ("configuration", "sumoConfiguration"):
            raise ConfigError(
                "sumo.config", f"{table.config} is not a SUMO configuration (root <{root.tag}>)"
            )
        values = {el.tag: el.get("value", "") for group in root for el in group}
        values |= {k: v for group in root for k, v in group.attrib.items()}
        base = cfg_file.parent

        def files(key: str, *aliases: str) -> tuple[Path, ...]:
            text = next((values[k] for k in (key, *aliases) if k in values), "")
            names = [n.strip() for n in text.replace(" ", ",").split(",") if n.strip()]
            return tuple(_file(base, n, f"sumo.config: {key}") for n in names)

        nets = files("net-file", "n")
        if len(nets) != 1:
            raise ConfigError("sumo.config", f"{table.config} names no net-file")
        net = nets[0]
        routes = files("route-files", "r")
        adds = files("additional-files", "a") + _own_additional(table, here)
        if end_s is None and "end" in values:
            end_s = _config_number(values, "end")
            if end_s < 0:  # SUMO's "no end" (its default, -1)
                end_s = None
            elif end_s == 0:
                raise ConfigError("sumo.config", f"end {values['end']!r} ends before any step")
        if step_s is None and "step-length" in values:
            step_s = _config_number(values, "step-length")
        if "begin" in values:
            begin_s = _config_number(values, "begin")
        outputs = _config_outputs(values, table.options)
    else:
        net = _file(here, table.net_file, "sumo.net_file")
        if not table.route_files:
            raise ConfigError("sumo.route_files", "at least one route file is needed")
        routes = tuple(
            _file(here, r, f"sumo.route_files[{i}]") for i, r in enumerate(table.route_files)
        )
        adds = _own_additional(table, here)
    step_s = SUMO_STEP_S if step_s is None else step_s
    if not 0.001 <= step_s <= 1.0:
        raise ConfigError("sumo.step_s", f"must be between 0.001 and 1, got {step_s!r}")
    if end_s is not None and end_s <= 0:
        raise ConfigError("sumo.end_s", f"must be > 0, got {end_s!r}")
    if end_s is not None:  # SUMO steps from its begin
        field = "sumo.end_s" if table.end_s is not None else "sumo.config"
        check_whole_steps(end_s, step_s, field, begin_s)
    lenient = _ignores_route_errors(table.options, values)
    return cfg_file, net, routes, adds, end_s, step_s, outputs, lenient


def _own_additional(table: SumoTable, here: Path) -> tuple[Path, ...]:
    """The study's ``additional_files`` (relative to the study file): loaded after a config's
    own, as SUMO's ``-a`` on the command line would replace the config's list."""
    return tuple(
        _file(here, a, f"sumo.additional_files[{i}]") for i, a in enumerate(table.additional_files)
    )


# SUMO's output options without the "-output" suffix, by the name they are another name of
_OUTPUT_ALIASES = {
    "summary": "summary-output", "netstate": "netstate-dump", "ndump": "netstate-dump",
    "netstate-output": "netstate-dump", "vehroutes": "vehroute-output",
    "tripinfo": "tripinfo-output",
}  # fmt: skip
# where an output goes that is no file of its own: left as the config says
_NOT_A_FILE = re.compile(r"^(stdout|stderr|-|/dev/.*|[\w.-]+:\d+)$")


def _config_outputs(
    values: dict[str, str], options: tuple[str, ...] = ()
) -> tuple[tuple[str, str], ...]:
    """The config's own output files, each as (option, its file name in the run's folder):
    written there, not where the config puts them, so runs of one config never write over
    each other's (docs/studies.md section 5). The tool's own tripinfo replaces the config's;
    an output the study's own ``options`` name is theirs (written where they say)."""
    flags = (o[2:].split("=")[0] for o in options if o.startswith("--"))
    own = {_OUTPUT_ALIASES.get(k, k) for k in flags}
    out: list[tuple[str, str]] = []
    names: set[str] = set()
    for key, value in values.items():
        value, canonical = value.strip(), _OUTPUT_ALIASES.get(key, key)
        is_file = value and not _NOT_A_FILE.match(value)
        if not (canonical.endswith("-output") or canonical == "netstate-dump") or not is_file:
            continue
        if canonical == "tripinfo-output" or canonical in own:
            continue
        name = Path(value).name
        if name in names:  # two outputs of one name in different folders
            name = f"{key}.{name}"
        names.add(name)
        out.append((key, name))
    return tuple(out)


def _config_number(values: dict[str, str], key: str) -> float:
    """A time of the config in seconds: a number, or SUMO's ``[D:]H:M:S``."""
    text = values[key].strip()
    try:
        parts = [float(p) for p in text.split(":")]
        if len(parts) not in (1, 3, 4) or (len(parts) > 1 and min(parts) < 0):
            raise ValueError
    except ValueError:
        raise ConfigError("sumo.config", f"{key} {values[key]!r} is not a number") from None
    seconds = 0.0
    for part, unit in zip(reversed(parts), (1.0, 60.0, 3600.0, 86400.0), strict=False):
        seconds += part * unit
    return seconds


@functools.lru_cache(maxsize=8)
def _net(path: str, mtime_ns: int):
    import sumolib

    return sumolib.net.readNet(path)


def _read_net(path: Path, where: str):
    try:
        net = _net(str(path), path.stat().st_mtime_ns)
    except Exception as e:  # sumolib raises whatever its XML parser does
        message = f"{path.name} is not a SUMO network ({unreadable_reason(e)})"
        raise ConfigError(where, message) from None
    if not net.getEdges():  # sumolib reads any XML, and finds no edge in a file of another kind
        raise ConfigError(where, f"{path.name} is not a SUMO network (it has no edges)")
    return net


# route-file elements and the attributes naming edges
_EDGE_ATTRS = {"route": ("edges",), "trip": ("from", "to", "via"), "flow": ("from", "to", "via")}
_TYPED = ("vehicle", "trip", "flow")


def _ignores_route_errors(options: tuple[str, ...], values: dict[str, str]) -> bool:
    """Whether SUMO is told to drop a vehicle with a broken route (``--ignore-route-errors``,
    in the study's options or its config's ``values``) instead of stopping the run."""
    for k, option in enumerate(options):
        name, _, value = option.partition("=")
        if name == "--ignore-route-errors":
            if not value and k + 1 < len(options) and not options[k + 1].startswith("-"):
                value = options[k + 1]
            return value.strip().lower() not in ("false", "0", "no", "off")
    return values.get("ignore-route-errors", "").strip().lower() in ("true", "1", "yes", "on")


def _departs_after(el: ET.Element, end_s: float | None) -> bool:
    """A vehicle departing, or a flow beginning, at or after the run's end (never inserted)."""
    if end_s is None:
        return False
    text = el.get("depart" if el.tag == "vehicle" else "begin", "0")
    try:
        return float(text) >= end_s
    except ValueError:  # "triggered", "now", [D:]H:M:S ...: left to SUMO
        return False


def _check_routes(
    net,
    routes: tuple[Path, ...],
    adds: tuple[Path, ...],
    net_name: str,
    end_s: float | None = None,
    lenient: bool = False,
):
    """Every edge a route, trip or flow names is in the network, and every route a vehicle or
    flow drives leads from each edge to the next (SUMO finds that only when it inserts the
    vehicle, and stops the run): but for vehicles that depart after ``end_s``, and not at all
    when SUMO is told to drop such vehicles (``lenient``).

    Returns the vehicle types the files define (id -> (vClass, attributes); a distribution's id
    maps to its members as ``("", {"members": ...})``) and the types vehicles use.
    """
    types: dict[str, tuple[str, dict[str, str]]] = {}
    used: set[str] = set()
    named: dict[str, tuple[str, Path, ET.Element]] = {}  # route or distribution id -> where
    driven: list[tuple[str, Path, ET.Element, ET.Element | str]] = []  # (..., vehicle, route)
    for group, files in (("route_files", routes), ("additional_files", adds)):
        for i, path in enumerate(files):
            where = f"sumo.{group}[{i}]"
            root = _xml_root(path, where)
            for el in root.iter():
                if el.tag in ("route", "routeDistribution") and el.get("id"):
                    named[el.get("id", "")] = (where, path, el)
                if el.tag in ("vehicle", "flow"):
                    inner = el.find("route")
                    if inner is not None or el.get("route"):
                        driven.append((where, path, el, inner if inner is not None
                                       else el.get("route", "")))  # fmt: skip
            for dist in root.iter("vTypeDistribution"):
                members = [t.get("id", "") for t in dist.iter("vType")]
                members += (dist.get("vTypes") or "").split()
                types[dist.get("id", "")] = ("", {"members": " ".join(members)})
            for vt in root.iter("vType"):
                types[vt.get("id", "")] = (vt.get("vClass", "passenger"), dict(vt.attrib))
            for el in root.iter():
                for attr in _EDGE_ATTRS.get(el.tag, ()):
                    for edge in (el.get(attr) or "").split():
                        if not net.hasEdge(edge):
                            owner = el.get("id") or el.tag
                            raise ConfigError(
                                where,
                                f"{path.name}: {el.tag} {owner!r} names edge {edge!r}, which is "
                                f"not in {net_name}",
                            )
                if el.tag in _TYPED:
                    used.add(el.get("type", DEFAULT_VTYPE))
    for where, path, vehicle, route in driven:
        if not lenient and not _departs_after(vehicle, end_s):
            _check_connected(net, net_name, named, where, path, vehicle, route)
    return types, used


def _check_connected(net, net_name: str, named, where: str, path: Path, vehicle, route) -> None:
    """A vehicle's or flow's route (its own ``<route>``, or the id of a route or distribution)
    leads from each edge to the next; an id the files lack is SUMO's to refuse when it loads."""
    if isinstance(route, str):
        if route not in named:
            return
        where, path, route = named[route]
    members = [route] if route.tag == "route" else list(route.iter("route"))
    if route.tag == "routeDistribution":
        members = [r for r in members if not _never_drawn(r.get("probability"))]
        ids = (route.get("routes") or "").split()
        weights = (route.get("probabilities") or "").split()
        weights += [None] * (len(ids) - len(weights))
        drawn = [r for r, weight in zip(ids, weights, strict=False) if not _never_drawn(weight)]
        members += [named[r][2] for r in drawn if r in named]
    owner = f"{vehicle.tag} {vehicle.get('id') or '?'!r}"
    for r in members:
        edges = (r.get("edges") or "").split()
        if (k := first_unconnected(net, edges)) is not None:
            which = f" (route {r.get('id')!r})" if r.get("id") else ""
            raise ConfigError(
                where,
                f"{path.name}: {owner} has no valid route: no connection between edge "
                f"{edges[k - 1]!r} and edge {edges[k]!r}{which} in {net_name}; SUMO would stop "
                "the run when it inserts the vehicle",
            )


def _never_drawn(probability: str | None) -> bool:
    """A distribution member of probability 0, which SUMO never draws."""
    try:
        return probability is not None and float(probability) == 0.0
    except ValueError:
        return False


# vClasses no car-following controller drives unless named (control.vtypes): people, bicycles,
# vehicles on rails, water or in the air
NOT_DRIVEN_CLASSES = frozenset((
    "pedestrian", "bicycle", "wheelchair", "scooter", "tram", "rail_urban", "rail",
    "rail_electric", "rail_fast", "subway", "cable_car", "ship", "container", "aircraft", "drone",
))  # fmt: skip
# SUMO's own types, used where a vehicle, flow or person trip names none of the files'
SUMO_DEFAULT_CLASSES = {
    "DEFAULT_VEHTYPE": "passenger", "DEFAULT_PEDTYPE": "pedestrian",
    "DEFAULT_BIKETYPE": "bicycle", "DEFAULT_TAXITYPE": "taxi", "DEFAULT_RAILTYPE": "rail",
    "DEFAULT_CONTAINERTYPE": "container",
}  # fmt: skip


def _concrete(types, used: set[str]) -> set[str]:
    """The vType ids behind ``used`` (a distribution's members in its place)."""
    concrete: set[str] = set()
    for vtype in used:
        if vtype in types and types[vtype][0] == "":  # a distribution: its members
            concrete.update(types[vtype][1]["members"].split())
        else:
            concrete.add(vtype)
    return concrete


def _vclass(types, vtype: str) -> str:
    return types[vtype][0] if vtype in types else SUMO_DEFAULT_CLASSES.get(vtype, "passenger")


def _road_vehicle_types(types, used: set[str]) -> frozenset[str] | None:
    """Without a ``vtypes`` filter: the types of road motor vehicles (None: every type used)."""
    concrete = _concrete(types, used)
    driven = frozenset(t for t in concrete if _vclass(types, t) not in NOT_DRIVEN_CLASSES)
    if not driven and concrete:
        classes = ", ".join(sorted({_vclass(types, t) for t in concrete}))
        raise ConfigError(
            "control.vtypes",
            f"the route files use no road motor vehicle ({classes}); name the types to drive",
        )
    return None if driven == concrete else driven


def _select_types(wanted: tuple[str, ...], types, used: set[str]) -> frozenset[str]:
    """The vType ids a filter of ids, distribution ids and vClasses selects among those used."""
    concrete = _concrete(types, used)
    selected = set()
    for want in wanted:
        if want in types and types[want][0] == "":
            selected.update(types[want][1]["members"].split())
        selected.update(t for t in concrete if t == want or _vclass(types, t) == want)
    selected &= concrete
    if not selected:
        shown = ", ".join(sorted(concrete)) or "none"
        raise ConfigError(
            "control.vtypes",
            f"selects no vehicle type the route files use (they use: {shown})",
        )
    return frozenset(selected)
