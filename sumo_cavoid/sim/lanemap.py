"""The lane map of a route (``control.lanemap``), read from the network with sumolib once.

Every lane of the route's edges, and the junction internal lanes between consecutive edges,
with each lane's successor along the route: a lane of edge ``k`` continues onto the lane of edge
``k + 1`` whose index is nearest its own among those it connects to, through the connection's
internal lanes (docs/design.md section 5); the internal lanes of its other connections to that
edge are on the map too, each leading on to its own lane. A lane with no connection to the next
edge ends its chain (a vehicle in it would have to change lanes to stay on the route).
"""

from __future__ import annotations

import functools
import itertools
from pathlib import Path

import numpy as np

from sumo_cavoid.control.lanemap import Lane, LaneMap, route_lanes


@functools.lru_cache(maxsize=4)
def _read(path: str, mtime_ns: int):
    import sumolib

    return sumolib.net.readNet(path, withInternal=True)


def _lane(lane, next_id: str = "") -> Lane:
    return Lane(
        id=lane.getID(),
        shape_m=np.asarray(lane.getShape(), dtype=float),
        width_m=float(lane.getWidth()),
        length_m=float(lane.getLength()),
        next_id=next_id,
    )


def _via(net, connection) -> list:
    """The internal lanes a connection passes, in order (a junction may split them)."""
    lanes, via = [], connection.getViaLaneID()
    while via:
        lane = net.getLane(via)
        lanes.append(lane)
        out = lane.getOutgoing()
        via = out[0].getViaLaneID() if out else ""
    return lanes


def lanes_of_route(net, route: tuple[str, ...]) -> list[Lane]:
    """The :class:`Lane` records of ``route`` on a sumolib network read with internal lanes."""
    out: list[Lane] = []
    for k, edge_id in enumerate(route):
        edge = net.getEdge(edge_id)
        to = route[k + 1] if k + 1 < len(route) else None
        for lane in edge.getLanes():
            conns = [c for c in lane.getOutgoing() if to and c.getTo().getID() == to]
            if not conns:
                out.append(_lane(lane))
                continue
            conns.sort(key=lambda c: abs(c.getToLane().getIndex() - lane.getIndex()))
            for rank, c in enumerate(conns):  # the nearest index first: this lane's successor
                chain = [*([lane] if rank == 0 else []), *_via(net, c), c.getToLane()]
                # the last is listed with its edge; the other connections' internal lanes
                # (SUMO may take one) lead on to their own lanes
                out += [_lane(a, b.getID()) for a, b in itertools.pairwise(chain)]
    seen: dict[str, Lane] = {}
    for lane in out:  # an internal lane two lanes share is listed once
        seen.setdefault(lane.id, lane)
    return list(seen.values())


@functools.lru_cache(maxsize=16)
def _cached(path: str, mtime_ns: int, route: tuple[str, ...]) -> LaneMap:
    return LaneMap.from_lanes(lanes_of_route(_read(path, mtime_ns), route))


@functools.lru_cache(maxsize=256)
def _route_lanes(path: str, mtime_ns: int, route: tuple[str, ...]) -> tuple[Lane, ...]:
    return tuple(lanes_of_route(_read(path, mtime_ns), route))


def routes_lane_map(
    net_path: Path, routes: tuple[tuple[str, ...], ...], first_key: int = 0
) -> LaneMap:
    """One map of several routes on ``net_path`` (``control.lanemap.route_lanes``): route
    ``k`` of ``routes`` has key ``first_key + k``."""
    net_path = Path(net_path).resolve()
    stamp = net_path.stat().st_mtime_ns
    lanes = [_route_lanes(str(net_path), stamp, tuple(r)) for r in routes]
    return route_lanes(lanes, first_key)


def lane_map(net_path: Path, route: tuple[str, ...]) -> LaneMap:
    """The lane map of ``route`` on the network ``net_path`` (cached by path and mtime)."""
    net_path = Path(net_path).resolve()
    return _cached(str(net_path), net_path.stat().st_mtime_ns, tuple(route))


@functools.lru_cache(maxsize=4)
def _exits(path: str, mtime_ns: int) -> dict[str, str]:
    net, out = _read(path, mtime_ns), {}
    for edge in net.getEdges(withInternal=True):
        if not edge.getFunction() == "internal":
            continue
        for lane in edge.getLanes():
            nxt = lane
            while nxt is not None and nxt.getEdge().getFunction() == "internal":
                conns = nxt.getOutgoing()
                nxt = conns[0].getToLane() if conns else None
            if nxt is not None:
                out[lane.getID()] = nxt.getID()
    return out


def junction_exits(net_path: Path) -> dict[str, str]:
    """Each junction internal lane of ``net_path`` and the lane beyond the junction it leads
    into (through the junction's other internal lanes, where a connection is split)."""
    net_path = Path(net_path).resolve()
    return _exits(str(net_path), net_path.stat().st_mtime_ns)
