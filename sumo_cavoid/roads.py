"""Road geometry as SUMO plain XML, built into networks with the pip package's netconvert.

A road is one edge from node ``start`` to node ``end`` (so every vehicle stays on one edge and lane
positions are continuous): ``straight`` runs along +x; ``curved`` is a straight lead-in along +x, a
constant-radius arc (left for positive radius, right for negative), and a straight run-out. The arc
is sampled every ``ARC_STEP_M`` so that a heading derived from SUMO's polyline is smooth enough for
a yaw-rate sensor (SUMO has no curvature of its own).

Built networks are cached by their parameters (a hash of the plain XML), so a batch builds each road
once; the build writes to a temporary name and renames, so parallel processes never read a half
file.
"""

from __future__ import annotations

import hashlib
import math
import os
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from sumo_cavoid import config

EDGE_ID = "road"
ARC_STEP_M = 1.0  # shape-point spacing on arcs: the heading changes by ARC_STEP_M / R per point
NETCONVERT_OPTIONS = (
    "--offset.disable-normalization", "true",  # keep the coordinates the geometry was written in
    "--no-turnarounds", "true",
    "--geometry.min-dist", "0.1",
    "--precision", "4",  # 0.1 mm shape points: the default 1 cm rounding makes the heading jitter
    "--no-warnings", "true",
)  # fmt: skip
SPEED_LIMIT_MPS = 50.0  # high enough that no lane limit caps a vehicle of the paper's scenarios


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
        if self.kind == "curved":
            if abs(self.radius_m) < 20.0:
                out.append(
                    ("radius_m", f"must be at least 20 m in magnitude, got {self.radius_m!r}")
                )
            elif abs(self.radius_m) <= self.lanes * self.lane_width_m:
                out.append(("radius_m", "must exceed the road's total width"))
            out += config.within(self, "arc_deg", 0.0, 350.0)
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


def plain_xml(road: Road) -> tuple[str, str]:
    """The plain-XML node and edge files of a built-in road."""
    shape = centreline(road)
    (x0, y0), (x1, y1) = shape[0], shape[-1]
    nodes = (
        "<nodes>\n"
        f'    <node id="start" x="{x0:.6f}" y="{y0:.6f}"/>\n'
        f'    <node id="end" x="{x1:.6f}" y="{y1:.6f}"/>\n'
        "</nodes>\n"
    )
    shape_text = " ".join(f"{x:.6f},{y:.6f}" for x, y in shape)
    edges = (
        "<edges>\n"
        f'    <edge id="{EDGE_ID}" from="start" to="end" numLanes="{road.lanes}" '
        f'width="{road.lane_width_m:g}" speed="{SPEED_LIMIT_MPS:g}" spreadType="center"\n'
        f'          shape="{shape_text}"/>\n'
        "</edges>\n"
    )
    return nodes, edges


def sumo_home() -> str:
    """SUMO's installation root: ``SUMO_HOME`` if it holds binaries, else the pip package's.

    Found lazily, never at import. (Importing libsumo sets ``SUMO_HOME`` to its data-only
    package, which has no ``bin/``: such a value is passed over.)
    """
    env = os.environ.get("SUMO_HOME")
    if env and (Path(env) / "bin").is_dir():
        return env
    import sumo  # the eclipse-sumo wheel's module

    return sumo.SUMO_HOME


def sumo_binary(name: str) -> str:
    """Path of a SUMO binary (``sumo``, ``sumo-gui``, ``netconvert``) from the pip package."""
    path = Path(sumo_home()) / "bin" / name
    return str(path) if path.exists() else name


def sumo_env() -> dict[str, str]:
    return {**os.environ, "SUMO_HOME": sumo_home()}


def cache_dir() -> Path:
    root = os.environ.get("SUMO_CAVOID_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "sumo_cavoid"
    )
    return Path(root) / "networks"


def build_network(road: Road, out_dir: Path | None = None, name: str | None = None) -> Path:
    """Return the path of the built ``.net.xml`` for ``road``, building it once if needed."""
    nodes, edges = plain_xml(road)
    key = hashlib.sha256("\n".join([nodes, edges, *NETCONVERT_OPTIONS]).encode()).hexdigest()[:16]
    out_dir = cache_dir() if out_dir is None else out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = name or f"{road.kind}-{key}"
    net = out_dir / f"{stem}.net.xml"
    if net.exists() and name is None:
        return net
    nod, edg = out_dir / f"{stem}.nod.xml", out_dir / f"{stem}.edg.xml"
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        tmp_nod, tmp_edg, tmp_net = (Path(tmp) / p.name for p in (nod, edg, net))
        tmp_nod.write_text(nodes)
        tmp_edg.write_text(edges)
        cmd = [
            sumo_binary("netconvert"),
            "--node-files", str(tmp_nod),
            "--edge-files", str(tmp_edg),
            "--output-file", str(tmp_net),
            *NETCONVERT_OPTIONS,
        ]  # fmt: skip
        done = subprocess.run(cmd, capture_output=True, text=True, env=sumo_env(), check=False)
        if done.returncode != 0:
            raise RuntimeError(f"netconvert failed: {done.stderr.strip() or done.stdout.strip()}")
        for tmp_path, final in ((tmp_nod, nod), (tmp_edg, edg), (tmp_net, net)):
            os.replace(tmp_path, final)
    return net
