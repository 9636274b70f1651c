"""The one place that talks to SUMO: start a scenario and step it, through libsumo or TraCI.

libsumo (default) runs SUMO inside this process and is far faster; TraCI talks to a SUMO process
through a socket and is what lets a user watch a run in sumo-gui. Both modules share one API, so one
class serves both: the module is a handle passed in, never a global reached for.

Through libsumo a step's state is read by one getter call per variable and vehicle: each costs
about half a microsecond, while a subscription made SUMO's own step several microseconds per
vehicle dearer (docs/performance.md section 1, "Reading SUMO"). Through TraCI every call is a
socket round trip, so there every vehicle is subscribed once to the variables the controller
needs, and one ``getSubscriptionResults`` per vehicle and step returns them.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import os
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path
from types import ModuleType
from typing import Literal

import numpy as np

from sumo_cavoid.control.interface import World, rows_of
from sumo_cavoid.scenario import Scenario, ScenarioError
from sumo_cavoid.sim import protocol as tc
from sumo_cavoid.sim.roads import build_network, sumo_binary, sumo_home
from sumo_cavoid.sim.routes import route_xml

Backend = Literal["libsumo", "traci"]

# What changes every step is subscribed; a vehicle's body (its type's length, width and minGap)
# is read once when it appears: a third fewer values to fetch for every vehicle and step.
_VARS = (
    tc.VAR_POSITION,
    tc.VAR_ANGLE,
    tc.VAR_SPEED,
    tc.VAR_ACCELERATION,
    tc.VAR_LANE_ID,
    tc.VAR_LANE_INDEX,
    tc.VAR_LANEPOSITION,
)
SPEED_MODE_UNCHECKED = 32  # all of SUMO's safety checks off: a bad controller really crashes
LANE_CHANGE_MODE_NONE = 0  # SUMO changes no lane by itself; scripted changes happen as asked
_labels = itertools.count()
_NO_LEADER = ("", -1.0)
_POSITION = itemgetter(tc.VAR_POSITION)
_SCALARS = itemgetter(tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ACCELERATION, tc.VAR_LANE_INDEX,
                      tc.VAR_LANEPOSITION)  # fmt: skip
_LANE_ID = itemgetter(tc.VAR_LANE_ID)


class _Calls:
    """The per-vehicle functions a step calls, by name. Through libsumo they are its compiled
    functions themselves: ``libsumo.vehicle.getSpeed`` is a Python function that only passes its
    arguments on to ``_libsumo.vehicle_getSpeed``, a quarter of each call's cost. (libsumo's
    ``getLeader`` wrapper turns ``("", -1)`` into None where asked to; the callers take both.)"""

    NAMES = ("getPosition", "getAngle", "getSpeed", "getAcceleration", "getLaneID",
             "getLanePosition", "getLeader", "getAllowedSpeed", "setSpeed")  # fmt: skip

    def __init__(self, api: ModuleType):
        compiled = getattr(api, "_libsumo", None)
        self.libsumo = compiled is not None  # else TraCI: the module, or one of its connections
        for name in self.NAMES:
            direct = getattr(compiled, f"vehicle_{name}", None)
            setattr(self, name, direct or getattr(api.vehicle, name))


class _LaneIndex(dict):
    """A lane's index from its id, ``<edge>_<index>`` in SUMO (internal lanes too), cached."""

    def __missing__(self, lane_id: str) -> int:
        index = self[lane_id] = int(lane_id.rpartition("_")[2]) if lane_id else -1
        return index


@dataclass(frozen=True)
class Collision:
    time_s: float
    collider: str
    victim: str
    kind: str


class Simulation:
    """A running SUMO simulation of one scenario."""

    def __init__(
        self,
        api: ModuleType,
        step_s: float,
        ssm_file: Path,
        tmp: tempfile.TemporaryDirectory,
        net_path: Path | None = None,
    ):
        self.api = api
        self.net_path = net_path  # the network SUMO runs on
        self.step_s = step_s
        self.ssm_file = ssm_file
        self._tmp = tmp
        self._body: dict[str, tuple[float, float, float]] = {}  # length, width, minGap
        self._watched: dict[str, float] = {}  # vehicles whose lane leader is read too, and range
        self.watch_all_m: float | None = None  # a study: every vehicle's leader within this
        self._results: dict = {}  # TraCI: the last world()'s subscription results by vehicle
        self._world_ids: tuple[str, ...] = ()  # and its vehicles
        self._dims = np.zeros((2, 0))
        self._lane_index = _LaneIndex()
        # libsumo: getters (no subscriptions); TraCI: subscriptions (one round trip per vehicle)
        self.calls = _Calls(api)
        self._dt = float(api.simulation.getDeltaT())  # SUMO's TS, for the accelerations
        self._last_speeds: tuple[tuple[str, ...], np.ndarray, float] = ((), np.zeros(0), math.nan)
        self.by_call = self.calls.libsumo
        self.time_s = float(api.simulation.getTime())
        self._step_began_s = self.time_s  # of the last step: when SUMO stamps its collisions

    def step(self) -> None:
        self._step_began_s = self.time_s
        self.api.simulationStep()
        self.time_s = float(self.api.simulation.getTime())

    def world(self) -> World:
        """Every vehicle's state now (new vehicles' bodies are read, and through TraCI their
        subscriptions made, here).

        The columns are gathered without a Python loop of ours: through libsumo one ``map`` of a
        getter over the ids per variable, the lane index from the lane's id (SUMO names a lane
        ``<edge>_<index>``), the acceleration from the speeds (:meth:`_accelerations`); through
        TraCI one ``getSubscriptionResults`` per vehicle (libsumo's ``getAllSubscriptionResults``
        grows faster than linearly: twice as slow at 3000 vehicles), the columns taken by
        ``itemgetter``. Bodies are cached as each vehicle appears.
        """
        vehicle = self.api.vehicle
        ids = tuple(vehicle.getIDList())
        n = len(ids)
        if ids != self._world_ids:
            self._new_vehicles(ids)
        if self.by_call:
            c = self.calls
            # one list, one array: at a few vehicles NumPy's per-call cost is what a read costs
            position = list(map(c.getPosition, ids))
            values = [p[0] for p in position]
            values += [p[1] for p in position]
            for get in (c.getAngle, c.getSpeed, c.getLanePosition):
                values += map(get, ids)
            x, y, angle, speed, lane_pos = np.array(values, dtype=float).reshape(5, n)
            accel = self._accelerations(ids, speed)
            lane_id = tuple(map(c.getLaneID, ids))
            lane = np.fromiter(map(self._lane_index.__getitem__, lane_id), int, n)
        else:
            rows = list(map(vehicle.getSubscriptionResults, ids))
            self._results = dict(zip(ids, rows, strict=True))
            # three conversions of lists of tuples, whatever the number of vehicles
            x, y = np.array(list(map(_POSITION, rows)), dtype=float).reshape(-1, 2).T
            values = np.array(list(map(_SCALARS, rows)), dtype=float).reshape(-1, 5).T
            angle, speed, accel, lane, lane_pos = values
            lane = lane.astype(int)
            lane_id = tuple(map(_LANE_ID, rows))
        length, width = self._dims
        return World(
            time_s=self.time_s,
            ids=ids,
            x_m=x,
            y_m=y,
            heading_rad=np.radians(90.0 - angle),
            speed_mps=speed,
            accel_mps2=accel,
            lane=lane,
            lane_pos_m=lane_pos,
            length_m=length,
            width_m=width,
            lane_id=lane_id,
        )

    def _accelerations(self, ids: tuple[str, ...], speed: np.ndarray) -> np.ndarray:
        """Each vehicle's acceleration over the last step: SUMO's own ``(v - v_before) / TS``
        (``MSVehicle::executeMove``), from the speeds this read and the last one, bit for bit;
        read from SUMO for a vehicle the last read did not see, or after more than one step; 0
        for one SUMO has just put back after a teleport (its speed jumped: no braking of its
        own, nor a measure's hard brake)."""
        accel = self._derived_accelerations(ids, speed)
        back = self.api.simulation.getEndingTeleportIDList()
        if back:
            where = dict(zip(ids, range(len(ids)), strict=True))
            rows = [where[v] for v in back if v in where]
            if rows:
                accel = accel.copy()
                accel[rows] = 0.0
        return accel

    def _derived_accelerations(self, ids: tuple[str, ...], speed: np.ndarray) -> np.ndarray:
        last_ids, last_speed, last_time = self._last_speeds
        self._last_speeds = (ids, speed, self.time_s)
        one_step = abs(self.time_s - last_time - self._dt) <= 1e-9  # False for the first read
        if not (one_step and last_ids):  # nothing to derive from
            return np.fromiter(map(self.calls.getAcceleration, ids), float, len(ids))
        if ids == last_ids:
            return (speed - last_speed) / self._dt
        rows = rows_of(last_ids, ids)
        accel = (speed - last_speed[rows]) / self._dt  # rows -1: replaced below
        new = np.flatnonzero(rows < 0)
        if new.size:
            accel[new] = list(map(self.calls.getAcceleration, map(ids.__getitem__, new.tolist())))
        return accel

    def _new_vehicles(self, ids: tuple[str, ...]) -> None:
        """The vehicles on the road changed: read the bodies of new ones (and through TraCI
        subscribe them), and keep the bodies' columns until the vehicles change again."""
        if not self._body.keys() >= set(ids):
            self._subscribe_new(ids)
        self._world_ids = ids
        dims = np.array(list(map(self._body.__getitem__, ids)), dtype=float).reshape(-1, 3).T.copy()
        dims.flags.writeable = False  # shared by every step's World until the vehicles change
        self._dims = dims[:2]

    def _subscribe_new(self, ids: tuple[str, ...]) -> None:
        vehicle, body = self.api.vehicle, self._body
        for vid in ids:
            if vid not in body:
                if not self.by_call:
                    vehicle.subscribe(vid, _VARS)
                    if (dist := self._leader_range(vid)) is not None:
                        vehicle.subscribeLeader(vid, dist)  # merges into the same subscription
                body[vid] = (vehicle.getLength(vid), vehicle.getWidth(vid), vehicle.getMinGap(vid))

    def _leader_range(self, vid: str) -> float | None:
        return self._watched.get(vid, self.watch_all_m)

    def watch_leaders(self, ids: tuple[str, ...], dist_m: float) -> None:
        """Read these vehicles' lane leaders too, up to ``dist_m`` ahead (through TraCI they are
        subscribed when each vehicle appears, or now if it is on the road already)."""
        self._watched.update(dict.fromkeys(ids, dist_m))
        if not self.by_call:
            for vid in ids:
                if vid in self._body:
                    self.api.vehicle.subscribeLeader(vid, dist_m)

    def lane_leaders(self, ids: tuple[str, ...]) -> tuple[list[str | None], np.ndarray]:
        """SUMO's own lane leaders of watched vehicles and the bumper-to-bumper gaps, in the
        state of the last :meth:`world`, as SUMO's car following sees them (NaN: none within
        range). After bodies have passed through each other SUMO keeps the lane's order, so
        a "leader" may be behind: :meth:`ahead` drops those for scoring."""
        if self.by_call:
            get_leader, watched, dist = self.calls.getLeader, self._watched, self.watch_all_m
            ranges = [watched.get(v, dist) for v in ids]
            pairs = [
                _NO_LEADER if r is None else get_leader(v, r) or _NO_LEADER
                for v, r in zip(ids, ranges, strict=True)
            ]
        else:
            results = self._results
            pairs = [results[v].get(tc.VAR_LEADER) or _NO_LEADER for v in ids]
        # SUMO's leader gap excludes the minGap; one Python pass and one array, whatever n
        body = self._body
        gaps = np.array(
            [g + body[v][2] if name else math.nan for (name, g), v in zip(pairs, ids, strict=True)],
            dtype=float,
        )
        return [name or None for name, _ in pairs], gaps

    def ahead(
        self, ids: tuple[str, ...], names: list[str | None], gaps: np.ndarray
    ) -> tuple[list[str | None], np.ndarray]:
        """:meth:`lane_leaders` less the "leaders" that are behind: bodies that overlap by more
        than their lengths have passed through each other (the ground truth for scoring)."""
        small = gaps.size <= 64  # a Python pass where NumPy's per-call cost is more
        if not (any(g < 0.0 for g in gaps.tolist()) if small else (gaps < 0.0).any()):
            return names, gaps  # no overlap: the usual step
        body, out = self._body, None
        for k in np.flatnonzero(gaps < 0.0).tolist():  # only after a collision
            if -gaps[k] > body[ids[k]][0] + body.get(names[k], (0.0,))[0]:
                if out is None:
                    out = (list(names), gaps.copy())
                out[0][k], out[1][k] = None, math.nan
        return (names, gaps) if out is None else out

    def leaders(self, ids: tuple[str, ...]) -> tuple[list[str | None], np.ndarray]:
        """The lane leaders ahead of watched vehicles, and the gaps (:meth:`ahead`; ground
        truth for scoring only; NaN: none within range)."""
        return self.ahead(ids, *self.lane_leaders(ids))

    def take_control(self, vid: str) -> None:
        """Switch SUMO's safety guard and lane changing off for a vehicle this package drives."""
        self.api.vehicle.setSpeedMode(vid, SPEED_MODE_UNCHECKED)
        self.api.vehicle.setLaneChangeMode(vid, LANE_CHANGE_MODE_NONE)

    def hold_lane(self, vid: str) -> None:
        self.api.vehicle.setLaneChangeMode(vid, LANE_CHANGE_MODE_NONE)

    def set_speeds(
        self, ids: list[str] | tuple[str, ...], speeds_mps: np.ndarray | list[float]
    ) -> None:
        """The speed each vehicle has at the end of the next step (held until changed)."""
        set_speed = self.calls.setSpeed
        if isinstance(speeds_mps, np.ndarray):
            speeds_mps = speeds_mps.tolist()
        for vid, v in zip(ids, speeds_mps, strict=True):
            set_speed(vid, v)

    def change_lane(self, vid: str, lane: int) -> None:
        self.api.vehicle.changeLane(vid, int(lane), self.step_s)

    def collisions(self) -> list[Collision]:
        return [
            Collision(self._step_began_s, c.collider, c.victim, c.type)  # as SUMO's log
            for c in self.api.simulation.getCollisions()
        ]

    def close(self) -> None:
        """End SUMO (which writes the SSM output) and remove the temporary files later."""
        try:
            self.api.close()
        except Exception:  # the connection is already gone (SUMO ended or crashed)
            pass

    def cleanup(self) -> None:
        self._tmp.cleanup()


def command(
    net: Path, routes: Path, step_s: float, seed: int, ssm_file: Path, gui: bool = False
) -> list[str]:
    """SUMO's command line: the one function that builds it (runs and the benchmark alike)."""
    return [
        sumo_binary("sumo-gui" if gui else "sumo"),
        "--net-file", str(net),
        "--route-files", str(routes),
        "--step-length", f"{step_s:g}",
        "--begin", "0",
        "--seed", str(seed),
        "--collision.action", "warn",  # keep both vehicles: the collision is counted, not hidden
        "--collision.mingap-factor", "0",  # physical contact only
        "--collision.check-junctions", "true",
        "--time-to-teleport", "-1",
        "--no-step-log", "true",
        "--no-warnings", "true",
        "--device.ssm.file", str(ssm_file),
        *(["--start", "--quit-on-end"] if gui else []),
    ]  # fmt: skip


def start(scenario: Scenario, backend: Backend = "libsumo", gui: bool = False) -> Simulation:
    """Build the road (cached), write the routes and start SUMO; vehicles enter at t = 0.

    A network of the user's (``road.net_file``) that SUMO refuses is the scenario's
    :class:`ScenarioError`, with SUMO's own message (:func:`connect_checked`); the tool's own
    network and routes are not input, and their failure stays a failed run."""
    net = scenario.net_path or build_network(scenario.road)
    routes = functools.partial(route_xml, scenario)
    refused = (str(scenario.path), "road.net_file") if scenario.net_path else None
    return launch(net, routes, scenario.step_s, scenario.seed, backend, gui, refused)


def libsumo() -> ModuleType:
    """The libsumo module. Its import prints a pyarrow version warning on standard output (which
    must stay the commands' results alone); this package uses none of its pyarrow calls."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo

    return libsumo


def display_problem() -> str | None:
    """Why sumo-gui cannot open a window here (one line), or None. On X11 and Wayland systems
    it needs a display; without one it would retry its connection for about a minute."""
    import os
    import sys

    if sys.platform in ("darwin", "win32"):
        return None
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    return (
        "no display to open sumo-gui on (DISPLAY and WAYLAND_DISPLAY are unset); run without --gui"
    )


def launch(
    net: Path,
    routes: Callable[[str], str],
    step_s: float,
    seed: int = 0,
    backend: Backend = "libsumo",
    gui: bool = False,
    refused: tuple[str, str] | None = None,
) -> Simulation:
    """Start SUMO on ``net`` with the route file ``routes(ssm_file)`` (the text, given where the
    SSM output goes); both live in a temporary directory :meth:`Simulation.cleanup` removes.
    With ``refused`` (file, field), SUMO refusing to load them raises that :class:`ScenarioError`
    (:func:`connect_checked`)."""
    tmp = tempfile.TemporaryDirectory(prefix="sumo_cavoid-")
    ssm_file = Path(tmp.name) / "ssm.xml"
    route_path = Path(tmp.name) / "scenario.rou.xml"
    route_path.write_text(routes(str(ssm_file)))
    if gui and (problem := display_problem()):
        tmp.cleanup()
        raise RuntimeError(problem)
    cmd = command(net, route_path, step_s, seed, ssm_file, gui)
    try:
        if refused is None:
            api = connect(cmd, "traci" if gui else backend)
        else:  # SUMO's errors also go to the log: a TraCI SUMO writes its own standard error
            log = Path(tmp.name) / "sumo.log"
            cmd += ["--log", str(log)]
            api = connect_checked(cmd, "traci" if gui else backend, *refused, log)
    except BaseException:
        tmp.cleanup()
        raise
    return Simulation(api, step_s, ssm_file, tmp, Path(net))


def connect(cmd: list[str], backend: Backend) -> ModuleType:
    """Start SUMO with ``cmd``: in this process (libsumo), or as a process TraCI talks to (a
    new connection, made the current one); returns the module to drive it with."""
    if backend == "libsumo":
        api = libsumo()
        api.start(cmd)
        return api
    import contextlib
    import io
    import os

    import traci as api

    os.environ.setdefault("SUMO_HOME", sumo_home())
    with contextlib.redirect_stdout(io.StringIO()):  # its "Retrying in 1 seconds"
        api.start(cmd, label=f"sumo_cavoid-{next(_labels)}")
    return api


def connect_checked(
    cmd: list[str],
    backend: Backend,
    file: str,
    field: str | Callable[[list[str]], str],
    log: Path | None = None,
) -> ModuleType:
    """:func:`connect`, where SUMO refusing its input files is the input's error: a
    :class:`ScenarioError` of ``file`` and ``field`` (or ``field(errors)``, the field SUMO's
    errors point at) with SUMO's own message, its ``Error:`` lines from its standard error and
    from ``log`` (the ``--log`` file of ``cmd``) as one line."""
    # libsumo's SUMO writes on this process's standard error; a TraCI SUMO is a child that
    # would keep writing its warnings into the catch, so it keeps its own (they are in the log)
    caught = _stderr_kept() if backend == "libsumo" else contextlib.nullcontext(lambda: "")
    with caught as said:
        try:
            return connect(cmd, backend)
        except Exception as e:  # SUMO refused the user's files: its own message is the error
            text = said() + "\n" + (log.read_text(errors="replace") if log and log.exists() else "")
            errors = load_errors(text)
            message = "; ".join(errors) or str(e) or type(e).__name__
            where = field(errors) if callable(field) else field
            raise ScenarioError(file, where, f"SUMO cannot load it: {message}") from None


def load_errors(text: str) -> list[str]:
    """SUMO's errors in its output ``text``, once each: an ``Error:`` line with the indented
    lines after it, which hold the reason (``On processing option '--x':`` / `` No option with
    the name 'x' exists.``)."""
    errors: list[str] = []
    reason = False  # the lines after an error, while they are indented
    for line in text.splitlines():
        if line.lstrip().startswith("Error:"):
            errors.append(line.lstrip()[len("Error:") :].strip())
            reason = True
        elif reason and line[:1].isspace() and line.strip():
            errors[-1] = f"{errors[-1]} {line.strip()}"
        else:
            reason = False
    return list(dict.fromkeys(errors))


@contextlib.contextmanager
def _stderr_kept():
    """Catch what is written on the process's standard error (SUMO writes its load errors there
    itself, beside this process's Python) while the block runs; a failed load gives its text to
    the one-line error instead, and a good one passes it on (warnings are never silenced)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as caught:
        os.dup2(caught.fileno(), 2)
        failed = False

        def said() -> str:
            os.dup2(saved, 2)
            caught.seek(0)
            return caught.read().decode(errors="replace")

        try:
            yield said
        except BaseException:
            failed = True
            raise
        finally:
            text = said()
            os.close(saved)
            if text and not failed:
                sys.stderr.write(text)
                sys.stderr.flush()
