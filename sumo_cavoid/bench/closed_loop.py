"""The closed loop's speed in simulated seconds per wall second, through
:func:`sumo_cavoid.run.loop.run`: every shipped paper scenario, and one scenario with many
cavoid-driven vehicles (logging included: the path a user's run takes)."""

from __future__ import annotations

import dataclasses
import math
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from sumo_cavoid import scenario, sim
from sumo_cavoid.bench.controller import StageClock
from sumo_cavoid.bench.worlds import (
    LANE_WIDTH_M,
    STEP_S,
    VEHICLE_LENGTH_M,
    VEHICLE_WIDTH_M,
    SyntheticTraffic,
)
from sumo_cavoid.control import cavoid, registry
from sumo_cavoid.sim import roads

TIMED_CONTROLLER = "bench_timed_cavoid"  # the registry name of cavoid with a StageClock


def paper_scenario_paths() -> list[Path]:
    folder = Path(str(resources.files("sumo_cavoid") / "data" / "scenarios"))
    return sorted(folder.glob("*.toml"))


def paper_closed_loop(
    duration_s: float | None, scenarios: int | None, repeats: int = 1
) -> dict[str, Any]:
    """Simulated s per wall s of the first ``scenarios`` shipped scenarios (None: all), each for
    ``duration_s`` (None: its own duration), the fastest of ``repeats`` runs.

    ``wall_s`` is the run's whole wall time (SUMO start, the loop with its logging, SUMO close):
    what a user waits for. A run of a fraction of a second is at the mercy of whatever else the
    machine does, so the fastest of a few (as ``timeit`` reports) is the run's own cost. The
    network is built (and cached) before the clock starts.
    """
    from sumo_cavoid.run import loop  # pandas: only when the closed loop is measured

    out: dict[str, Any] = {}
    for path in paper_scenario_paths()[:scenarios]:
        sc = scenario.load(path)
        if duration_s is not None:
            sc = dataclasses.replace(sc, duration_s=duration_s)
        if sc.net_path is None:
            roads.build_network(sc.road)  # built and cached outside the timed run
        result = min((loop.run(sc) for _ in range(repeats)), key=lambda r: r.wall_s)
        sim_s = sc.steps * sc.step_s
        out[sc.name] = {
            "sim_s": sim_s,
            "wall_s": result.wall_s,
            "sim_s_per_wall_s": sim_s / result.wall_s,
            "collisions": len(result.collisions),
            "repeats": repeats,
        }
    return out


def many_closed_loop(base: scenario.Scenario, n: int, duration_s: float) -> dict[str, Any]:
    """``n`` cavoid-driven vehicles in one :func:`sumo_cavoid.run.loop.run`: simulated s per wall s.

    ``n`` groups as in :class:`~sumo_cavoid.bench.worlds.SyntheticTraffic` (ego and leader in
    lane 0, a neighbour in lane 1), written as one scenario: the first ego is the scenario's
    ego, the others are ``[[vehicle]]`` entries of the same controller (one vectorised
    controller for all: cavoid with a :class:`~sumo_cavoid.bench.controller.StageClock`, for the
    controller's share of the wall time), leaders and neighbours are SUMO's Krauss drivers at
    their speeds with SUMO's checks on (so they never run into the controlled vehicle of the
    group ahead). The whole user path is timed: the reads, ground-truth leaders, the
    controller, setSpeed and the logging. ``sumo_alone_sim_s_per_wall_s`` is SUMO stepping the
    same route file by itself for as long (every vehicle driven by SUMO, nothing read): what
    no loop around SUMO can beat.
    """
    traffic = SyntheticTraffic.build(n, np.random.default_rng(n))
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
            "controller": TIMED_CONTROLLER if k < n else "sumo:Krauss",
        })  # fmt: skip
    clock = StageClock()
    registry.register(
        TIMED_CONTROLLER,
        lambda sc, ids: cavoid.CavoidController(cavoid.config_of(sc), ids, timer=clock),
    )
    data = {
        "name": f"bench_many_{n}", "duration_s": duration_s, "step_s": STEP_S, "mu": base.mu,
        "road": {"kind": "straight", "lanes": 2, "lane_width_m": LANE_WIDTH_M, "length_m": length},
        "ego": {"speed_kmh": float(traffic.speed_mps[0]) * 3.6, "start_m": start_m,
                "length_m": VEHICLE_LENGTH_M, "width_m": VEHICLE_WIDTH_M,
                "controller": TIMED_CONTROLLER,
                "actuation": base.ego.actuation, "compensation": base.ego.compensation},
        "vehicle": vehicles,
    }  # fmt: skip
    from sumo_cavoid.run import loop  # pandas: only when the closed loop is measured

    try:
        sc = scenario.from_mapping(data, Path(f"bench_many_{n}.toml"))
        roads.build_network(sc.road)  # built and cached outside the timed run
        result = loop.run(sc)
        alone_s = _sumo_alone_s(sc)
    finally:  # the timed name must not outlive the measurement (nor show in error messages)
        registry.unregister(TIMED_CONTROLLER)
    wall = result.wall_s
    control_s = sum(clock.take().values())
    sim_s = float(result.timeseries["time_s"].max())
    steps = round(sim_s / STEP_S)
    return {
        "n": n,
        "vehicles": len(traffic.ids),
        "sim_s": sim_s,
        "wall_s": wall,
        "sim_s_per_wall_s": sim_s / wall if wall > 0 else math.inf,
        "sumo_alone_sim_s_per_wall_s": sc.duration_s / alone_s if alone_s > 0 else math.inf,
        "controller_share": control_s / wall if wall > 0 else 0.0,
        "us_per_vehicle_step": wall / max(steps, 1) / n * 1e6,
        "collisions": len(result.collisions),
        "ended_early": result.ended_early,
    }


def _sumo_alone_s(sc: scenario.Scenario) -> float:
    """Wall seconds of SUMO stepping ``sc``'s files by itself (started as a run starts it)."""
    simulation = sim.start(sc)
    try:
        t0 = time.perf_counter()
        for _ in range(sc.steps + 1):
            simulation.step()
        return time.perf_counter() - t0
    finally:
        simulation.close()
        simulation.cleanup()
