"""SUMO's own cost per vehicle per step: its ACC driving, and vehicles commanded by ``setSpeed``.

The setSpeed case is what the co-simulation loop pays on top of the controller: SUMO's step plus
the world read and one ``setSpeed`` per vehicle. Both start SUMO exactly as a run does
(:func:`sumo_cavoid.sim.launch`, :mod:`sumo_cavoid.sim.routes`).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Iterator
from typing import Any

import numpy as np

from sumo_cavoid import sim
from sumo_cavoid.bench.worlds import LANE_WIDTH_M, STEP_S, VEHICLE_LENGTH_M, VEHICLE_WIDTH_M
from sumo_cavoid.scenario.road import Road
from sumo_cavoid.sim import roads, routes

ACC_SPACING_M = 50.0  # [m] between consecutive vehicles of one lane
ACC_MAX_SPEED_MPS = 36.0  # [m/s] v_des of SUMO's ACC: above every start speed
SETSPEED_MPS = 25.0  # [m/s] the setSpeed baseline's common speed: nobody closes on anybody


def platoons(n: int, vtype: str, duration_s: float) -> tuple[Road, list[routes.Departure]]:
    """``n`` vehicles of type ``vtype`` in two lanes, ``ACC_SPACING_M`` apart, at 20-30 m/s, and
    a straight road long enough for ``duration_s``."""
    per_lane = math.ceil(n / 2)
    rng = np.random.default_rng(n)
    rows = []
    for k in range(n):
        lane, rank = k % 2, k // 2
        pos = 50.0 + (per_lane - 1 - rank) * ACC_SPACING_M  # rank 0 leads its lane
        rows.append(routes.Departure(f"v{k}", vtype, lane, pos, float(rng.uniform(20.0, 30.0))))
    length = 50.0 + per_lane * ACC_SPACING_M + 40.0 * duration_s + 500.0
    return Road(kind="straight", lanes=2, lane_width_m=LANE_WIDTH_M, length_m=length), rows


@contextlib.contextmanager
def platoon_simulation(n: int, controller: str, duration_s: float) -> Iterator[sim.Simulation]:
    """A libsumo simulation of :func:`platoons` whose vehicles' type is ``controller``'s (a
    ``sumo:*`` model, or any other name for a commanded vehicle), closed on exit."""
    road, rows = platoons(n, "t", duration_s)
    vtype = routes.vtype("t", controller, VEHICLE_LENGTH_M, VEHICLE_WIDTH_M, ACC_MAX_SPEED_MPS)
    xml = routes.route_file([vtype], road.route_edges, rows)
    simulation = sim.launch(roads.build_network(road), lambda _ssm_file: xml, STEP_S)
    try:
        yield simulation
    finally:
        simulation.close()
        simulation.cleanup()


def sumo_cost(n: int, steps: int, warmup_steps: int) -> dict[str, Any]:
    """µs per vehicle per step: SUMO's ACC, and setSpeed-driven vehicles (step + I/O).

    The same placements for both: two lanes of vehicles ``ACC_SPACING_M`` apart. Under ACC they
    start at 20-30 m/s and settle into following; under setSpeed (SUMO's checks off, as for the
    controller's vehicles) all are held at ``SETSPEED_MPS``.
    """
    duration = (steps + warmup_steps + 1) * STEP_S
    out: dict[str, Any] = {"n": n, "steps": steps}

    with platoon_simulation(n, "sumo:ACC", duration) as simulation:
        for _ in range(warmup_steps + 1):  # the first step inserts the vehicles
            simulation.step()
        present = len(simulation.api.vehicle.getIDList())
        times = []
        for _ in range(steps):
            t0 = time.perf_counter()
            simulation.step()
            times.append(time.perf_counter() - t0)
    out["acc_vehicles"] = present
    out["acc_us_per_vehicle_step"] = float(np.median(times)) * 1e6 / n

    with platoon_simulation(n, "cavoid", duration) as simulation:
        simulation.step()
        ids = tuple(f"v{k}" for k in range(n))
        for vid in ids:
            simulation.take_control(vid)
        # One common speed: with SUMO's checks off, different speeds would drive vehicles through
        # each other, and collision handling is not what this measures.
        speeds = np.full(len(ids), SETSPEED_MPS)
        step_t, read_t, write_t = [], [], []
        for k in range(warmup_steps + steps):
            t0 = time.perf_counter()
            world = simulation.world()  # as the loop reads it
            t1 = time.perf_counter()
            simulation.set_speeds(ids, speeds)
            t2 = time.perf_counter()
            simulation.step()
            t3 = time.perf_counter()
            if k >= warmup_steps:
                read_t.append(t1 - t0)
                write_t.append(t2 - t1)
                step_t.append(t3 - t2)
    per = 1e6 / n
    out["setspeed_vehicles"] = len(world.ids)
    out["setspeed_step_us_per_vehicle_step"] = float(np.median(step_t)) * per
    # reading the world (the getters of sim.Simulation.world) and writing speeds (one setSpeed per
    # vehicle, the call SUMO's API forces), each on its own
    out["setspeed_read_us_per_vehicle_step"] = float(np.median(read_t)) * per
    out["setspeed_write_us_per_vehicle_step"] = float(np.median(write_t)) * per
    out["setspeed_io_us_per_vehicle_step"] = (
        out["setspeed_read_us_per_vehicle_step"] + out["setspeed_write_us_per_vehicle_step"]
    )
    out["setspeed_us_per_vehicle_step"] = (
        out["setspeed_step_us_per_vehicle_step"] + out["setspeed_io_us_per_vehicle_step"]
    )
    return out
