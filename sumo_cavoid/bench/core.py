"""Performance benchmark (``sumo-cavoid bench``): the controller beside SUMO's own ACC, in one run.

docs/performance.md section 1. Everything is measured in the same process and run, so the figures are
comparable as ratios on whatever machine runs them:

- **controller**: :class:`~sumo_cavoid.control.cavoid.CavoidController` ``step`` per controlled vehicle
  per step, for 1, 10, 100 and 1000 controlled vehicles, on synthetic ground-truth snapshots
  (:class:`~sumo_cavoid.control.interface.World`: each ego with a leader ahead in its lane and a neighbour in
  the next lane, on a straight two-lane road), advanced kinematically between steps so that the
  tracker, the filters and the plant see a moving scene. It is broken down by stage: radar,
  tracking (target selection and compensation), planner, actuation, and the rest (yaw-rate
  sensor, leader-acceleration filter, log columns).
- **sumo**: SUMO's step per vehicle for ``N`` vehicles driven by its built-in
  ``carFollowModel="ACC"``, and for the same ``N`` vehicles commanded by ``setSpeed`` (what the
  co-simulation loop pays on top of the controller: SUMO's step plus the subscription read and
  one ``setSpeed`` per vehicle).
- **solver**: :func:`sumo_cavoid.bench.solver.solver_benchmark` (``plan()`` per vehicle against
  SciPy SLSQP per solve and a dense-grid reference).
- **closed loop**: simulated seconds per wall second of every shipped paper scenario through
  :func:`sumo_cavoid.run.loop.run`, and of one scenario with many cavoid-driven vehicles through
  the same loop (logging included: the path a user's run takes).

libsumo runs one simulation at a time per process: the SUMO parts start and close their
simulations one after another. Times are wall-clock (``time.perf_counter``); per-step figures are
medians over the timed steps (robust to other load on a shared machine), totals are sums.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.metadata
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable, Iterator
from importlib import resources
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np

from sumo_cavoid import scenario
from sumo_cavoid.control import cavoid
from sumo_cavoid.control.interface import Observation, World
from sumo_cavoid.scenario.road import EDGE_ID, Road
from sumo_cavoid.sim import Simulation, roads

STEP_S = 0.1  # [s] the paper scenarios' SUMO step
LANE_WIDTH_M = 4.0  # [m] as the paper's road
VEHICLE_LENGTH_M = 5.0  # [m]
VEHICLE_WIDTH_M = 1.8  # [m]
GROUP_SPACING_M = 120.0  # [m] between consecutive (ego, leader, neighbour) groups
ACC_SPACING_M = 50.0  # [m] between consecutive vehicles of one lane in the SUMO baselines
BASE_SCENARIO = "s51_straight_const_ego72.toml"  # the controller's parameters come from here
STAGES = ("radar", "tracking", "planner", "actuation")

# SUMO's own ACC as a baseline: deterministic, the default ACC gains, a passenger car's limits.
_ACC_TYPE = 'carFollowModel="ACC" maxSpeed="36" speedFactor="1" speedDev="0"'
# Vehicles this package commands: as sim.routes gives them (SUMO's limits far beyond any car,
# so SUMO never clips a command).
_COMMANDED_TYPE = (
    'carFollowModel="Krauss" sigma="0" accel="20" decel="20" emergencyDecel="20" '
    'maxSpeed="70" speedFactor="1" speedDev="0"'
)
SETSPEED_MPS = 25.0  # [m/s] the setSpeed baseline's common speed: nobody closes on anybody


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How much to measure: the full bench, or the smoke test's few seconds."""

    controller_n: tuple[int, ...] = (1, 10, 100, 1000)
    controller_steps_small: int = 200  # timed steps for n <= 10
    controller_steps_large: int = 40  # timed steps for n > 10 (each step costs more)
    sumo_n: tuple[int, ...] = (10, 100, 1000)
    sumo_steps: int = 200
    solver: dict[str, Any] = dataclasses.field(default_factory=dict)
    paper_duration_s: float | None = None  # None: each scenario's own duration
    paper_scenarios: int | None = None  # None: all shipped scenarios
    loop_n: tuple[int, ...] = (100, 1000)
    loop_duration_s: float = 20.0
    warmup_steps: int = 5


FULL = Sizes()
QUICK = Sizes(
    controller_n=(1, 10),
    controller_steps_small=4,
    controller_steps_large=4,
    sumo_n=(10,),
    sumo_steps=5,
    solver={"sizes": (1, 10), "repeats": 1, "slsqp_states": 3, "grid_step_mps2": 1e-2},
    paper_duration_s=1.0,
    paper_scenarios=1,
    loop_n=(3,),
    loop_duration_s=0.5,
    warmup_steps=2,
)


def run_bench(out_dir: Path | None = None, quick: bool = False) -> dict[str, Any]:
    """Measure everything of docs/performance.md section 1 in one run; print it as a table.

    Parameters
    ----------
    out_dir
        When given, ``out_dir/bench.json`` (all figures) and ``out_dir/bench.md`` (the table) are
        written, each atomically.
    quick
        Tiny sizes and repeats (seconds, not minutes): for the smoke test, not for figures.

    Returns
    -------
    dict
        ``machine``, ``controller`` (per ``n``: µs per vehicle step, total and by stage),
        ``sumo`` (per ``N``: µs per vehicle step, ACC and setSpeed), ``solver``,
        ``closed_loop`` (``paper`` per scenario and ``many`` per ``n``: simulated s per wall s),
        ``ratios``, ``quick`` and ``wall_s``.
    """
    sizes = QUICK if quick else FULL
    wall = time.perf_counter()
    base = load_base_scenario()
    out: dict[str, Any] = {"quick": quick, "machine": machine()}
    out["controller"] = {str(n): controller_cost(base, n, sizes) for n in sizes.controller_n}
    out["sumo"] = {str(n): sumo_cost(n, sizes) for n in sizes.sumo_n}
    out["machine"]["sumo_runtime"] = _sumo_runtime_version()
    out["solver"] = solver_cost(sizes)
    out["closed_loop"] = {
        "paper": paper_closed_loop(sizes),
        "many": {str(n): many_closed_loop(base, n, sizes) for n in sizes.loop_n},
    }
    out["ratios"] = ratios(out)
    out["wall_s"] = time.perf_counter() - wall
    table = format_table(out)
    print(table)
    if out_dir is not None:
        from sumo_cavoid.study.results import write_json, write_text  # pandas only when writing

        write_json(Path(out_dir) / "bench.json", _finite(out))
        write_text(Path(out_dir) / "bench.md", table + "\n")
    return out


# ----------------------------------------------------------------------------------------------
# Machine


def machine() -> dict[str, Any]:
    """What ran the bench: CPU count, platform, Python, NumPy, Numba, SciPy and SUMO versions."""

    def version(dist: str) -> str | None:
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            return None

    return {
        "cpu_count": os.cpu_count(),
        "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": version("numba"),
        "scipy": version("scipy"),
        "eclipse_sumo": version("eclipse-sumo"),
        "libsumo": version("libsumo"),
    }


def _sumo_runtime_version() -> str | None:
    """SUMO's own version string, from a libsumo that has run (``getVersion`` needs no sim)."""
    try:
        import libsumo

        return str(libsumo.getVersion()[1])
    except Exception:  # informational only: the bench goes on without it
        return None


# ----------------------------------------------------------------------------------------------
# Controller cost on synthetic worlds


def load_base_scenario() -> scenario.Scenario:
    """The shipped scenario whose controller, sensor and actuation parameters the bench uses."""
    folder = resources.files("sumo_cavoid") / "data" / "scenarios"
    with resources.as_file(folder / BASE_SCENARIO) as path:
        return scenario.load(path)


@dataclasses.dataclass
class SyntheticTraffic:
    """``n`` groups along a straight two-lane road along +x: ego and leader in lane 0 (y = -2 m),
    a neighbour in lane 1 (y = +2 m) beside or just ahead of the ego.

    Rows ``0..n-1`` are the egos, ``n..2n-1`` their leaders, ``2n..3n-1`` the neighbours. Leaders
    and neighbours keep their speed; egos move with the controller's acceleration.
    """

    ids: tuple[str, ...]
    x_m: np.ndarray
    y_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    n: int
    time_s: float = 0.0

    @classmethod
    def build(cls, n: int, rng: np.random.Generator) -> SyntheticTraffic:
        start = np.arange(n) * GROUP_SPACING_M
        ego_v = rng.uniform(15.0, 30.0, n)  # 54-108 km/h: the paper's speed range
        gap = rng.uniform(20.0, 70.0, n)  # bumper to bumper
        leader_v = np.maximum(ego_v + rng.normal(0.0, 3.0, n), 0.0)
        x = np.concatenate([start, start + gap + VEHICLE_LENGTH_M, start + rng.uniform(-20, 40, n)])
        half = LANE_WIDTH_M / 2
        y = np.concatenate([np.full(2 * n, -half), np.full(n, half)])
        ids = tuple(
            [f"ego{i}" for i in range(n)]
            + [f"lead{i}" for i in range(n)]
            + [f"side{i}" for i in range(n)]
        )
        speed = np.concatenate([ego_v, leader_v, rng.uniform(15.0, 30.0, n)])
        return cls(ids, x, y, speed, np.zeros(3 * n), n)

    def world(self) -> World:
        m = self.x_m.size
        return World(
            time_s=self.time_s,
            ids=self.ids,
            x_m=self.x_m.copy(),
            y_m=self.y_m.copy(),
            heading_rad=np.zeros(m),
            speed_mps=self.speed_mps.copy(),
            accel_mps2=self.accel_mps2.copy(),
            lane=(self.y_m > 0).astype(int),
            lane_pos_m=self.x_m.copy(),
            length_m=np.full(m, VEHICLE_LENGTH_M),
            width_m=np.full(m, VEHICLE_WIDTH_M),
        )

    def advance(self, ego_accel_mps2: np.ndarray, dt_s: float) -> None:
        """One step: egos under the commanded acceleration (stopping at 0), others constant."""
        n = self.n
        v0 = self.speed_mps[:n]
        v1 = np.maximum(v0 + ego_accel_mps2 * dt_s, 0.0)
        self.accel_mps2[:n] = (v1 - v0) / dt_s
        self.x_m[:n] += 0.5 * (v0 + v1) * dt_s
        self.x_m[n:] += self.speed_mps[n:] * dt_s
        self.speed_mps[:n] = v1
        self.time_s += dt_s


def _observation(world: World, ids: tuple[str, ...], index: np.ndarray, base, t_s: float):
    n = len(ids)
    return Observation(
        time_s=t_s,
        step_s=base.step_s,
        mu=base.mu,
        ids=ids,
        index=index,
        world=world,
        set_speed_mps=np.full(n, base.ego.set_speed_mps),
        # Ground truth the loop reads only for its logs; the controller senses for itself.
        leader_gap_m=np.full(n, np.nan),
        leader_speed_mps=np.full(n, np.nan),
    )


class _StageClock:
    """Accumulates the wall time of wrapped callables, per stage name, for the current step."""

    def __init__(self) -> None:
        self.current: dict[str, float] = dict.fromkeys(STAGES, 0.0)

    def wrap(self, stage: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.current[stage] += time.perf_counter() - t0

        return timed

    def take(self) -> dict[str, float]:
        done, self.current = self.current, dict.fromkeys(STAGES, 0.0)
        return done


@contextlib.contextmanager
def _timed_stages(controller: cavoid.CavoidController, clock: _StageClock) -> Iterator[None]:
    """Time the controller's four stages without changing what it computes.

    ``radar`` and ``plan`` are looked up in :mod:`sumo_cavoid.control.cavoid`'s namespace at each call, so
    patching them there (restored on exit) times exactly the calls ``step`` makes; the tracker's
    and the actuator's methods are shadowed on those instances only.
    """
    tracker, actuator = controller.tracker, controller.actuator
    with (
        mock.patch.object(cavoid, "radar", clock.wrap("radar", cavoid.radar)),
        mock.patch.object(cavoid, "plan", clock.wrap("planner", cavoid.plan)),
    ):
        tracker.update = clock.wrap("tracking", tracker.update)  # type: ignore[method-assign]
        actuator.step = clock.wrap("actuation", actuator.step)  # type: ignore[union-attr]
        try:
            yield
        finally:
            del tracker.update, actuator.step  # back to the class's methods


def controller_cost(base: scenario.Scenario, n: int, sizes: Sizes = FULL) -> dict[str, Any]:
    """µs per controlled vehicle per step of ``CavoidController.step``, total and by stage."""
    rng = np.random.default_rng(n)
    traffic = SyntheticTraffic.build(n, rng)
    ids = traffic.ids[:n]
    index = np.arange(n)
    controller = cavoid.from_scenario(base, ids)
    for _ in range(sizes.warmup_steps):  # builds the actuator, fills the filters and tracker
        cmd = controller.step(_observation(traffic.world(), ids, index, base, traffic.time_s))
        traffic.advance(cmd.accel_mps2, base.step_s)
    clock = _StageClock()
    totals, stages = [], []
    with _timed_stages(controller, clock):
        steps = sizes.controller_steps_small if n <= 10 else sizes.controller_steps_large
        for _ in range(steps):
            obs = _observation(traffic.world(), ids, index, base, traffic.time_s)
            t0 = time.perf_counter()
            cmd = controller.step(obs)
            totals.append(time.perf_counter() - t0)
            stages.append(clock.take())
            traffic.advance(cmd.accel_mps2, base.step_s)
    unseen = [s for s in STAGES if not any(st[s] > 0.0 for st in stages)]
    if unseen:  # cavoid.step no longer calls these through the names _timed_stages wraps
        raise RuntimeError(f"bench: stage(s) {unseen} were never timed; update _timed_stages")
    per_vehicle = 1e6 / n
    by_stage = {s: float(np.median([st[s] for st in stages])) * per_vehicle for s in STAGES}
    total = float(np.median(totals)) * per_vehicle
    by_stage["other"] = max(total - sum(by_stage.values()), 0.0)
    return {
        "n": n,
        "objects": traffic.x_m.size,
        "steps": len(totals),
        "us_per_vehicle_step": total,
        "stage_us_per_vehicle_step": by_stage,
        "ms_per_step": float(np.median(totals)) * 1e3,
    }


# ----------------------------------------------------------------------------------------------
# SUMO: its own ACC, and setSpeed-driven vehicles (the co-simulation overhead)


def _sumo_command(net: Path, routes: Path) -> list[str]:
    """SUMO's options as :func:`sumo_cavoid.sim.command` sets them (without the SSM device)."""
    return [
        roads.sumo_binary("sumo"),
        "--net-file", str(net),
        "--route-files", str(routes),
        "--step-length", f"{STEP_S:g}",
        "--begin", "0",
        "--seed", "0",
        "--collision.action", "warn",
        "--collision.mingap-factor", "0",
        "--time-to-teleport", "-1",
        "--no-step-log", "true",
        "--no-warnings", "true",
    ]  # fmt: skip


def _route_file(vehicles: list[tuple[str, str, int, float, float]], types: dict[str, str]) -> str:
    """Route XML: ``types`` id -> attributes; vehicles (id, type, lane, front pos, speed)."""
    lines = ["<routes>"]
    for tid, attrs in types.items():
        lines.append(
            f'    <vType id="{tid}" {attrs} length="{VEHICLE_LENGTH_M:g}" '
            f'width="{VEHICLE_WIDTH_M:g}" minGap="2.5"/>'
        )
    lines.append(f'    <route id="main" edges="{EDGE_ID}"/>')
    for vid, tid, lane, pos, speed in vehicles:
        lines.append(
            f'    <vehicle id="{vid}" type="{tid}" route="main" depart="0" departLane="{lane}" '
            f'departPos="{pos:.3f}" departSpeed="{speed:.3f}" insertionChecks="none"/>'
        )
    lines.append("</routes>")
    return "\n".join(lines) + "\n"


@contextlib.contextmanager
def _sumo(road_length_m: float, routes_xml: str) -> Iterator[Simulation]:
    """A libsumo simulation of these routes on a straight two-lane road, closed on exit."""
    net = roads.build_network(Road(kind="straight", lanes=2, lane_width_m=LANE_WIDTH_M,
                              length_m=road_length_m))  # fmt: skip
    import libsumo

    tmp = tempfile.TemporaryDirectory(prefix="sumo_cavoid-bench-")
    routes = Path(tmp.name) / "bench.rou.xml"
    routes.write_text(routes_xml)
    libsumo.start(_sumo_command(net, routes))
    simulation = Simulation(libsumo, STEP_S, Path(tmp.name) / "ssm.xml", tmp)
    try:
        yield simulation
    finally:
        simulation.close()
        simulation.cleanup()


def _platoons(n: int, vtype: str, duration_s: float) -> tuple[float, list]:
    """``n`` vehicles in two lanes, ``ACC_SPACING_M`` apart, at 20-30 m/s: (road length, rows)."""
    per_lane = math.ceil(n / 2)
    rng = np.random.default_rng(n)
    rows = []
    for k in range(n):
        lane, rank = k % 2, k // 2
        pos = 50.0 + (per_lane - 1 - rank) * ACC_SPACING_M  # rank 0 leads its lane
        rows.append((f"v{k}", vtype, lane, pos, float(rng.uniform(20.0, 30.0))))
    return 50.0 + per_lane * ACC_SPACING_M + 40.0 * duration_s + 500.0, rows


def sumo_cost(n: int, sizes: Sizes = FULL) -> dict[str, Any]:
    """µs per vehicle per step: SUMO's ACC, and setSpeed-driven vehicles (step + I/O).

    The same placements for both: two lanes of vehicles ``ACC_SPACING_M`` apart. Under ACC they
    start at 20-30 m/s and settle into following; under setSpeed (SUMO's checks off, as for the
    controller's vehicles) all are held at ``SETSPEED_MPS``.
    """
    steps, warmup = sizes.sumo_steps, sizes.warmup_steps
    duration = (steps + warmup + 1) * STEP_S
    out: dict[str, Any] = {"n": n, "steps": steps}

    length, rows = _platoons(n, "acc", duration)
    with _sumo(length, _route_file(rows, {"acc": _ACC_TYPE})) as simulation:
        for _ in range(warmup + 1):  # the first step inserts the vehicles
            simulation.step()
        present = len(simulation.api.vehicle.getIDList())
        times = []
        for _ in range(steps):
            t0 = time.perf_counter()
            simulation.step()
            times.append(time.perf_counter() - t0)
    out["acc_vehicles"] = present
    out["acc_us_per_vehicle_step"] = float(np.median(times)) * 1e6 / n

    length, rows = _platoons(n, "cmd", duration)
    with _sumo(length, _route_file(rows, {"cmd": _COMMANDED_TYPE})) as simulation:
        simulation.step()
        ids = tuple(r[0] for r in rows)
        for vid in ids:
            simulation.take_control(vid)
        # One common speed: with SUMO's checks off, different speeds would drive vehicles through
        # each other, and collision handling is not what this measures.
        speeds = np.full(len(ids), SETSPEED_MPS)
        step_t, io_t = [], []
        for k in range(warmup + steps):
            t0 = time.perf_counter()
            world = simulation.world()  # subscriptions, as the loop reads them
            simulation.set_speeds(ids, speeds)
            t1 = time.perf_counter()
            simulation.step()
            t2 = time.perf_counter()
            if k >= warmup:
                io_t.append(t1 - t0)
                step_t.append(t2 - t1)
    out["setspeed_vehicles"] = len(world.ids)
    out["setspeed_step_us_per_vehicle_step"] = float(np.median(step_t)) * 1e6 / n
    out["setspeed_io_us_per_vehicle_step"] = float(np.median(io_t)) * 1e6 / n
    out["setspeed_us_per_vehicle_step"] = (
        out["setspeed_step_us_per_vehicle_step"] + out["setspeed_io_us_per_vehicle_step"]
    )
    return out


# ----------------------------------------------------------------------------------------------
# Solver


def solver_cost(sizes: Sizes = FULL) -> dict[str, Any]:
    """:func:`sumo_cavoid.bench.solver.solver_benchmark`, with a summary of its per-state J."""
    from sumo_cavoid.bench.solver import solver_benchmark  # imports SciPy when called

    result = dict(solver_benchmark(**sizes.solver))
    j_plan = np.asarray(result.get("j_plan", []), dtype=float)
    j_slsqp = np.asarray(result.get("j_slsqp", []), dtype=float)
    j_grid = np.asarray(result.get("j_grid", []), dtype=float)
    summary: dict[str, Any] = {"states": int(j_plan.size)}
    if j_plan.size:
        with np.errstate(invalid="ignore", divide="ignore"):
            summary["slsqp_infeasible_share"] = float(np.mean(~np.isfinite(j_slsqp)))
            feasible = np.isfinite(j_slsqp)
            excess = (j_slsqp[feasible] - j_plan[feasible]) / np.abs(j_plan[feasible])
            summary["slsqp_median_excess_rel"] = float(np.median(excess)) if excess.size else 0.0
            summary["slsqp_max_excess_rel"] = float(np.max(excess)) if excess.size else 0.0
            summary["plan_vs_grid_max_rel"] = float(np.max((j_plan - j_grid) / np.abs(j_grid)))
    result["summary"] = summary
    return result


# ----------------------------------------------------------------------------------------------
# Closed loop


def _paper_scenario_paths() -> list[Path]:
    folder = Path(str(resources.files("sumo_cavoid") / "data" / "scenarios"))
    return sorted(folder.glob("*.toml"))


def paper_closed_loop(sizes: Sizes = FULL) -> dict[str, Any]:
    """Simulated s per wall s of each shipped scenario through :func:`sumo_cavoid.run.loop.run`.

    ``wall_s`` is the run's whole wall time (SUMO start, the loop with its logging, SUMO close):
    what a user waits for. The network is built (and cached) before the clock starts.
    """
    from sumo_cavoid.run import loop  # pandas: only when the closed loop is measured

    paths = _paper_scenario_paths()[: sizes.paper_scenarios]
    out: dict[str, Any] = {}
    for path in paths:
        sc = scenario.load(path)
        if sizes.paper_duration_s is not None:
            sc = dataclasses.replace(sc, duration_s=sizes.paper_duration_s)
        if sc.net_path is None:
            roads.build_network(sc.road)  # built and cached outside the timed run
        result = loop.run(sc)
        sim_s = sc.steps * sc.step_s
        out[sc.name] = {
            "sim_s": sim_s,
            "wall_s": result.wall_s,
            "sim_s_per_wall_s": sim_s / result.wall_s,
            "collisions": len(result.collisions),
        }
    return out


def many_closed_loop(base: scenario.Scenario, n: int, sizes: Sizes = FULL) -> dict[str, Any]:
    """``n`` cavoid-driven vehicles in one :func:`sumo_cavoid.run.loop.run`: simulated s per wall s.

    ``n`` groups as in :class:`SyntheticTraffic` (ego and leader in lane 0, a neighbour in lane
    1), written as one scenario: the first ego is the scenario's ego, the others are
    ``[[vehicle]]`` entries with ``controller = "cavoid"`` (one vectorised controller for all),
    leaders and neighbours are SUMO's Krauss drivers at their speeds with SUMO's checks on (so
    they never run into the controlled vehicle of the group ahead). The whole user path is
    timed: subscriptions, ground-truth leaders, the controller, setSpeed and the logging.
    """
    rng = np.random.default_rng(n)
    traffic = SyntheticTraffic.build(n, rng)
    duration_s = sizes.loop_duration_s
    start_m = 50.0  # the first ego's front bumper
    length = 100.0 + float(traffic.x_m.max()) + 40.0 * duration_s + 500.0
    vehicles = []
    for k, vid in enumerate(traffic.ids[1:], start=1):
        front = start_m + float(traffic.x_m[k])
        ahead = front >= start_m + VEHICLE_LENGTH_M
        gap = front - start_m - VEHICLE_LENGTH_M if ahead else front - start_m + VEHICLE_LENGTH_M
        vehicles.append({
            "id": vid, "lane": int(traffic.y_m[k] > 0), "gap_m": gap,
            "speed_kmh": float(traffic.speed_mps[k]) * 3.6,
            "length_m": VEHICLE_LENGTH_M, "width_m": VEHICLE_WIDTH_M,
            "controller": "cavoid" if k < n else "sumo:Krauss",
        })  # fmt: skip
    data = {
        "name": f"bench_many_{n}", "duration_s": duration_s, "step_s": STEP_S, "mu": base.mu,
        "road": {"kind": "straight", "lanes": 2, "lane_width_m": LANE_WIDTH_M, "length_m": length},
        "ego": {"speed_kmh": float(traffic.speed_mps[0]) * 3.6, "start_m": start_m,
                "length_m": VEHICLE_LENGTH_M, "width_m": VEHICLE_WIDTH_M,
                "actuation": base.ego.actuation, "compensation": base.ego.compensation},
        "vehicle": vehicles,
    }  # fmt: skip
    sc = scenario.from_mapping(data, Path(f"bench_many_{n}.toml"))
    roads.build_network(sc.road)  # built and cached outside the timed run
    control_s = 0.0
    step = cavoid.CavoidController.step

    def timed_step(self, obs):
        nonlocal control_s
        t0 = time.perf_counter()
        try:
            return step(self, obs)
        finally:
            control_s += time.perf_counter() - t0

    from sumo_cavoid.run import loop  # pandas: only when the closed loop is measured

    with mock.patch.object(cavoid.CavoidController, "step", timed_step):
        result = loop.run(sc)
    wall = result.wall_s
    sim_s = float(result.timeseries["time_s"].max())
    steps = round(sim_s / STEP_S)
    return {
        "n": n,
        "vehicles": len(traffic.ids),
        "sim_s": sim_s,
        "wall_s": wall,
        "sim_s_per_wall_s": sim_s / wall if wall > 0 else math.inf,
        "controller_share": control_s / wall if wall > 0 else 0.0,
        "us_per_vehicle_step": wall / max(steps, 1) / n * 1e6,
        "collisions": len(result.collisions),
        "ended_early": result.ended_early,
    }


# ----------------------------------------------------------------------------------------------
# Ratios and the table


def ratios(out: dict[str, Any]) -> dict[str, Any]:
    """The comparisons docs/performance.md section 1 names, at the sizes both sides were measured at."""
    r: dict[str, Any] = {"controller_per_acc": {}, "loop_per_acc": {}}
    for key, sumo in out["sumo"].items():
        acc = sumo["acc_us_per_vehicle_step"]
        ctrl = out["controller"].get(key)
        if ctrl is not None and acc > 0:
            r["controller_per_acc"][key] = ctrl["us_per_vehicle_step"] / acc
            # What one controlled vehicle costs in the co-simulation (controller + SUMO step +
            # subscriptions + setSpeed) against one vehicle SUMO drives itself with its ACC.
            r["loop_per_acc"][key] = (
                ctrl["us_per_vehicle_step"] + sumo["setspeed_us_per_vehicle_step"]
            ) / acc
    solver = out["solver"]
    if "speedup" in solver:
        r["slsqp_per_plan"] = solver["speedup"]
    return r


SOLVER_TARGET_US = 5.0  # plan() per vehicle at 1000 vehicles
SLSQP_TARGET_RATIO = 100.0  # SLSQP per solve / plan() per vehicle


def _verdict(x: float | None, ok: Callable[[float], bool]) -> str:
    if x is None or not math.isfinite(x):
        return "not measured"
    return f"{_fmt(x)}, {'met' if ok(x) else 'not met'}"


def _fmt(x: float | None, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"


def format_table(out: dict[str, Any]) -> str:
    """The bench as Markdown tables (readable as plain text)."""
    m = out["machine"]
    lines = [
        "# sumo-cavoid bench" + (" (quick: sizes too small for figures)" if out["quick"] else ""),
        "",
        f"machine: {m['cpu_count']} CPUs ({m['processor']}), {m['platform']}; Python "
        f"{m['python']}, NumPy {m['numpy']}, Numba {m.get('numba')}, SciPy {m['scipy']}, "
        f"{m.get('sumo_runtime') or 'SUMO ' + str(m['eclipse_sumo'])}",
        "",
        "## Controller cost per controlled vehicle per step [µs] (synthetic worlds)",
        "",
        "| n | objects | total | radar | tracking | planner | actuation | other | ms/step |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in out["controller"].values():
        s = c["stage_us_per_vehicle_step"]
        lines.append(
            f"| {c['n']} | {c['objects']} | {_fmt(c['us_per_vehicle_step'])} | "
            + " | ".join(_fmt(s[k]) for k in (*STAGES, "other"))
            + f" | {_fmt(c['ms_per_step'])} |"
        )
    lines += [
        "",
        "## SUMO per vehicle per step [µs]",
        "",
        "| N | ACC (SUMO's model) | setSpeed: SUMO step | setSpeed: subscriptions + setSpeed "
        "| setSpeed total | controller / ACC | co-sim vehicle / ACC |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    r = out["ratios"]
    for key, s in out["sumo"].items():
        lines.append(
            f"| {s['n']} | {_fmt(s['acc_us_per_vehicle_step'])} | "
            f"{_fmt(s['setspeed_step_us_per_vehicle_step'])} | "
            f"{_fmt(s['setspeed_io_us_per_vehicle_step'])} | "
            f"{_fmt(s['setspeed_us_per_vehicle_step'])} | "
            f"{_fmt(r['controller_per_acc'].get(key))} | {_fmt(r['loop_per_acc'].get(key))} |"
        )
    sol = out["solver"]
    summary = sol.get("summary", {})
    plan_us = sol.get("plan_us_per_vehicle", {})
    at_1000 = plan_us.get(1000)
    ratio_1000 = sol.get("speedup") if at_1000 is not None else None  # speedup is at the largest
    lines += [
        "",
        "## Solver",
        "",
        "plan() per vehicle [µs]: "
        + ", ".join(f"n={k}: {_fmt(v)}" for k, v in plan_us.items())
        + f"; SciPy SLSQP per solve: {_fmt(sol.get('slsqp_us_per_solve'))} µs; "
        f"SLSQP / plan: {_fmt(sol.get('speedup'))}",
        "",
        f"One evaluation of J over the horizon: {_fmt(sol.get('eval_us_per_vehicle'))} µs per "
        f"vehicle at n={max(plan_us, default='?')}, so plan() costs "
        f"{_fmt(sol.get('plan_in_evaluations'))} evaluations' worth",
        "",
        f"Targets (issue 3) at 1000 vehicles: plan() at most {SOLVER_TARGET_US:g} µs per vehicle: "
        f"{_verdict(at_1000, lambda x: x <= SOLVER_TARGET_US)}; SLSQP / plan at least "
        f"{SLSQP_TARGET_RATIO:g}: {_verdict(ratio_1000, lambda x: x >= SLSQP_TARGET_RATIO)}",
        "",
        f"J on {summary.get('states', 0)} FOLLOW states: SLSQP worse on "
        f"{_fmt(100 * sol.get('slsqp_worse_share', math.nan))} % "
        f"(infeasible {_fmt(100 * summary.get('slsqp_infeasible_share', math.nan))} %, "
        f"median excess {_fmt(summary.get('slsqp_median_excess_rel'))}, max "
        f"{_fmt(summary.get('slsqp_max_excess_rel'))} relative); plan worse than the "
        f"{_fmt(sol.get('grid_step_mps2'))} m/s^2 grid on "
        f"{_fmt(100 * sol.get('plan_worse_than_grid_share', math.nan))} % "
        f"(max {_fmt(summary.get('plan_vs_grid_max_rel'))} relative)",
        "",
        "## Closed loop: simulated seconds per wall second",
        "",
        "| run | controlled | sim s | wall s | sim s / wall s | controller share | collisions |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, p in out["closed_loop"]["paper"].items():
        lines.append(
            f"| {name} | 1 | {_fmt(p['sim_s'])} | {_fmt(p['wall_s'])} | "
            f"{_fmt(p['sim_s_per_wall_s'])} | - | {p['collisions']} |"
        )
    for c in out["closed_loop"]["many"].values():
        lines.append(
            f"| multi-vehicle co-sim ({c['vehicles']} vehicles) | {c['n']} | {_fmt(c['sim_s'])} | "
            f"{_fmt(c['wall_s'])} | {_fmt(c['sim_s_per_wall_s'])} | "
            f"{_fmt(100 * c['controller_share'])} % | {c['collisions']} |"
        )
    lines += ["", f"bench wall time: {_fmt(out['wall_s'])} s"]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Output helpers


def _finite(data: Any) -> Any:
    """``data`` with non-finite floats as None (JSON has no inf/NaN) and NumPy values as Python."""
    if isinstance(data, dict):
        return {str(k): _finite(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_finite(v) for v in data]
    if isinstance(data, np.ndarray):
        return _finite(data.tolist())
    if isinstance(data, np.generic):
        data = data.item()
    if isinstance(data, float) and not math.isfinite(data):
        return None
    return data
