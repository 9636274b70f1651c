"""The built-in roads' geometry (the scenario's ``[road]`` table; docs/scenarios.md).

A road is one edge from node ``start`` to node ``end`` (so every vehicle stays on one edge and lane
positions are continuous): ``straight`` runs along +x; ``curved`` is a straight lead-in along +x, a
constant-radius arc (left for positive radius, right for negative), and a straight run-out. The arc
is sampled every ``ARC_STEP_M`` so that a heading derived from SUMO's polyline is smooth enough for
a yaw-rate sensor (SUMO has no curvature of its own). ``sim.roads`` builds it with netconvert.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from sumo_cavoid.common import config

EDGE_ID = "road"
ARC_STEP_M = 1.0  # shape-point spacing on arcs: the heading changes by ARC_STEP_M / R per point
# a built-in road's length along its centre line, at most: the road's geometry and the route's
# lane map are sampled along it (per metre), which beyond this no longer fits in memory
MAX_LENGTH_M = 1e6


@dataclass(frozen=True)
class Road:
    """The scenario's ``[road]`` table."""

    kind: Literal["straight", "curved", "net"] = "straight"
    lanes: int = 2
    lane_width_m: float = 4.0
    length_m: float = 3000.0  # straight: total length
    radius_m: float = 500.0  # curved: signed radius, left positive
    arc_deg: float = 180.0  # curved: central angle of the arc
    lead_in_m: float = 200.0  # curved: straight before the arc
    run_out_m: float = 500.0  # curved: straight after the arc
    net_file: str = ""  # net: path of an existing .net.xml (relative to the scenario file)
    route: tuple[str, ...] = ()  # net: the edges the scenario's vehicles drive along

    def problems(self) -> list[tuple[str, str]]:
        out = config.positive(self, "lanes", "lane_width_m", "length_m", "arc_deg")
        out += config.within(self, "lanes", 1, 8) + config.within(self, "lane_width_m", 2.0, 6.0)
        out += config.non_negative(self, "lead_in_m", "run_out_m")
        if self.kind == "straight" and not self.length_m <= MAX_LENGTH_M:
            out.append(("length_m", f"must be at most {MAX_LENGTH_M:.0f} m, got {self.length_m!r}"))
        if self.kind == "curved":
            if abs(self.radius_m) < 20.0:
                out.append(
                    ("radius_m", f"must be at least 20 m in magnitude, got {self.radius_m!r}")
                )
            elif abs(self.radius_m) <= self.lanes * self.lane_width_m:
                out.append(("radius_m", "must exceed the road's total width"))
            out += config.within(self, "arc_deg", 0.0, 350.0)
            if not out and not self.route_length_m <= MAX_LENGTH_M:
                parts = {"lead_in_m": self.lead_in_m, "run_out_m": self.run_out_m,
                         "radius_m": abs(self.radius_m) * math.radians(self.arc_deg)}  # fmt: skip
                out.append((
                    max(parts, key=parts.__getitem__),
                    f"makes the road {self.route_length_m:.0f} m long (lead_in_m + arc + "
                    f"run_out_m); it must be at most {MAX_LENGTH_M:.0f} m",
                ))  # fmt: skip
        if self.kind == "net":
            if not self.net_file:
                out.append(("net_file", "is required when kind = 'net'"))
            if not self.route:
                out.append(("route", "is required when kind = 'net' (a list of edge ids)"))
        return out

    @property
    def route_edges(self) -> tuple[str, ...]:
        return self.route if self.kind == "net" else (EDGE_ID,)

    @property
    def route_length_m(self) -> float:
        """Length of the built-in road along its centre line (net roads: unknown, inf)."""
        if self.kind == "straight":
            return self.length_m
        if self.kind == "curved":
            return self.lead_in_m + abs(self.radius_m) * math.radians(self.arc_deg) + self.run_out_m
        return math.inf


def centreline(road: Road) -> list[tuple[float, float]]:
    """Shape points of the road's centre line (the edge shape; lanes are offset from it)."""
    if road.kind == "straight":
        return [(0.0, 0.0), (road.length_m, 0.0)]
    if road.kind != "curved":
        raise ValueError(f"no built-in geometry for road kind {road.kind!r}")
    r = abs(road.radius_m)
    side = 1.0 if road.radius_m > 0 else -1.0  # centre of the circle: left (+y) or right (-y)
    x0 = road.lead_in_m
    arc = math.radians(road.arc_deg)
    n = max(2, math.ceil(r * arc / ARC_STEP_M))
    points = [(0.0, 0.0)] if road.lead_in_m > 0 else []
    for i in range(n + 1):
        a = arc * i / n
        points.append((x0 + r * math.sin(a), side * r * (1.0 - math.cos(a))))
    if road.run_out_m > 0:
        ex, ey = points[-1]
        heading = side * arc
        points.append(
            (ex + road.run_out_m * math.cos(heading), ey + road.run_out_m * math.sin(heading))
        )
    return points
