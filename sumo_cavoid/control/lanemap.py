"""The lane map: the lanes along a route as plain arrays, and radar objects placed on them.

The ``"map"`` compensation (docs/method.md section 2) predicts an ego's path as the centre line
of the lanes it will drive, from its lane along the route's successors (junction internal lanes
included), rather than as the yaw-rate circle of eqs. 5-8. NumPy and Numba only: the sim layer
reads the network with sumolib and hands over :class:`Lane` records; nothing here knows of SUMO
or files.

Each chain of successors (a lane, its successor, that one's, ... to the route's end) is one
polyline resampled every ``SPACING_M`` along its arc, so that an ego's path ahead is a contiguous
slice of flat arrays, and placing every detection of every ego is one compiled loop.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

SPACING_M = 1.0  # resampling step: on a 250 m radius a 1 m chord is 0.5 mm off the arc
COARSE_EVERY = 8  # the coarse search looks at every 8th sample, the fine one at the 16 segments
# The longest arc to a chord: the half circle's (a path of radius >= chord / 2 is searched far
# enough; road radii are hundreds of metres, junction lanes' ten or more).
ARC_PER_CHORD = math.pi / 2.0


@njit(cache=True, nogil=True, error_model="numpy")
def _place(
    xs, ys, ss, ws, first, chain, start_s, scale, ds, half_w, lane, lane_pos, ego, qx, qy, rho,
    step,
):  # pragma: no cover (compiled)  # fmt: skip
    """:meth:`LaneMap.place` for the map's arrays (:attr:`LaneMap._arrays`, as arguments of
    their own: Numba's dispatcher types a tuple in Python, some 15 us): per point, the stretch
    of its ego's chain to search, then the nearest of every ``step``-th sample there and the
    nearest point of the ``2 step`` segments around it (a path's radius is far more than
    ``step`` samples, so the foot is among them). NaN where a point is not placed."""
    k = qx.size
    out = np.full((4, k), np.nan)  # along, lateral, width, the path's direction at the foot
    along, lateral, width, heading = out[0], out[1], out[2], out[3]
    for p in range(k):
        e = ego[p]
        px, py, r = qx[p], qy[p], rho[p]
        if lane[e] < 0 or not (np.isfinite(px) and np.isfinite(py) and np.isfinite(r)):
            continue
        c = chain[lane[e]]
        front = start_s[lane[e]] + lane_pos[e] * scale[lane[e]]
        base, last = first[c], first[c + 1] - 1
        a = min(max(base + int(np.floor((front + r - half_w) / ds)), base), last)
        b = min(max(base + int(np.ceil((front + ARC_PER_CHORD * (r + half_w)) / ds)), base), last)
        if b == a:  # a stretch of one sample, at the chain's end: nothing lies ahead
            continue
        near, best = a, np.inf
        for j in range(a, b + 1, step):
            d = (xs[j] - px) ** 2 + (ys[j] - py) ** 2
            if d < best:
                near, best = j, d
        best, jb, tb, rt, cross, hx, hy = np.inf, a, 0.0, 0.0, 0.0, 1.0, 0.0
        for j in range(max(a, near - step), min(b, near + step)):
            dx, dy = xs[j + 1] - xs[j], ys[j + 1] - ys[j]
            rx, ry = px - xs[j], py - ys[j]
            len2 = dx * dx + dy * dy
            raw = (rx * dx + ry * dy) / len2 if len2 > 0.0 else 0.0
            t = min(max(raw, 0.0), 1.0)
            ox, oy = rx - t * dx, ry - t * dy
            d = ox * ox + oy * oy
            if d < best:
                best, jb, tb, rt, cross, hx, hy = d, j, t, raw, dx * ry - dy * rx, dx, dy
        j1 = jb + 1
        if (j1 == b and rt > 1.0) or (jb == a and rt < 0.0):
            continue  # the foot lies outside the stretch
        along[p] = ss[jb] + tb * (ss[j1] - ss[jb]) - front
        lateral[p] = np.sqrt(best) if cross >= 0.0 else -np.sqrt(best)
        width[p] = ws[jb] if tb < 0.5 else ws[j1]
        heading[p] = np.arctan2(hy, hx)
    return out


@dataclass(frozen=True)
class Lane:
    """One lane of the map, as the sim layer reads it from the network.

    ``shape_m`` is the centre line (k, 2) in the network frame; ``length_m`` is SUMO's lane
    length, in which lane positions are measured (it may differ from the shape's length);
    ``next_id`` is the lane a vehicle on this one drives onto along the route ("" at its end).
    """

    id: str
    shape_m: NDArray[np.float64]
    width_m: float
    length_m: float
    next_id: str = ""


def _polyline_arc(xy: NDArray[np.float64]) -> NDArray[np.float64]:
    seg = np.hypot(*np.diff(xy, axis=0).T)
    return np.concatenate(([0.0], np.cumsum(seg)))


def _concatenate(
    shapes: Sequence[ArrayLike],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One polyline of consecutive lane shapes: its points, their arc, and each shape's start arc.

    Consecutive lanes share their end point (an internal lane starts where its lane ends); a
    repeated point is dropped, and a gap, if any, is bridged by a straight segment.
    """
    parts, at = [], []
    for shape in shapes:
        pts = np.asarray(shape, dtype=float).reshape(-1, 2)
        if parts and np.array_equal(pts[0], parts[-1][-1]):
            pts = pts[1:]
            at.append(sum(len(p) for p in parts) - 1)
        else:
            at.append(sum(len(p) for p in parts))
        parts.append(pts)
    xy = np.vstack(parts)
    keep = np.concatenate(([True], np.hypot(*np.diff(xy, axis=0).T) > 0.0))
    arc = _polyline_arc(xy)
    return xy[keep], arc[keep], arc[np.array(at)]


def _chains(lanes: Sequence[Lane]) -> list[list[int]]:
    """Lane chains along the successors: one from every lane nothing leads to (and, for a
    route that loops, from a lane left over), each to the route's end or the loop's closing."""
    index = {lane.id: k for k, lane in enumerate(lanes)}
    succ = [index.get(lane.next_id, -1) for lane in lanes]
    has_pred = np.zeros(len(lanes), dtype=bool)
    for s in succ:
        if s >= 0:
            has_pred[s] = True
    covered = np.zeros(len(lanes), dtype=bool)
    chains = []
    for root in [*np.flatnonzero(~has_pred), *range(len(lanes))]:
        if covered[root]:
            continue
        chain, seen, k = [], set(), int(root)
        while k >= 0 and k not in seen:
            chain.append(k)
            seen.add(k)
            k = succ[k]
        covered[chain] = True
        chains.append(chain)
    return chains


@dataclass(frozen=True, eq=False)
class LaneMap:
    """Lanes along a route, with each lane's path ahead as a slice of resampled chains.

    Attributes
    ----------
    lane_ids : tuple of str
        The lanes (SUMO ids); positions in it are the map's lane indices.
    chain, start_s, scale : (L,) arrays
        The chain each lane's path lies on, the arc there at which the lane starts [m], and
        shape length / SUMO length (a lane position times it is the arc along the shape).
    x, y, s, width : (P,) arrays
        Every chain's samples, one chain after another: position, arc from the chain's start,
        and the width of the lane the sample lies on.
    first : (C + 1,) int array
        Where each chain's samples start in ``x``, ``y``, ``s``, ``width`` (and the total at
        the end).
    """

    lane_ids: tuple[str, ...]
    chain: NDArray[np.int64]
    start_s: NDArray[np.float64]
    scale: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    s: NDArray[np.float64]
    width: NDArray[np.float64]
    first: NDArray[np.int64]
    spacing_m: float = SPACING_M
    _index: dict[str, int] = field(default_factory=dict, repr=False)
    _pairs: dict[tuple[int, str], int] = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_lanes(cls, lanes: Sequence[Lane], spacing_m: float = SPACING_M) -> LaneMap:
        """The map of ``lanes`` (their successors by ``next_id``; ids not among them end a
        chain)."""
        n = len(lanes)
        chain_of = np.full(n, -1, dtype=np.int64)
        start_s = np.zeros(n)
        xys, ss, widths, first = [], [], [], [0]
        for c, members in enumerate(_chains(lanes)):
            xy, arc, starts = _concatenate([lanes[k].shape_m for k in members])
            for k, a in zip(members, starts, strict=True):
                if chain_of[k] < 0:  # a lane on two chains (where lanes merge) keeps its first
                    chain_of[k], start_s[k] = c, a
            total = arc[-1]
            grid = np.append(np.arange(0.0, total, spacing_m), total)
            xys.append(np.column_stack([np.interp(grid, arc, xy[:, d]) for d in (0, 1)]))
            ss.append(grid)
            lane_w = np.array([lanes[k].width_m for k in members])
            widths.append(lane_w[np.searchsorted(starts, grid, side="right") - 1])
            first.append(first[-1] + grid.size)
        scale = np.ones(n)
        for k, lane in enumerate(lanes):
            shape_len = _polyline_arc(np.asarray(lane.shape_m, dtype=float).reshape(-1, 2))[-1]
            if lane.length_m > 0:
                scale[k] = shape_len / lane.length_m
        xy = np.vstack(xys) if xys else np.zeros((0, 2))
        return cls(
            lane_ids=tuple(lane.id for lane in lanes),
            chain=chain_of,
            start_s=start_s,
            scale=scale,
            x=np.ascontiguousarray(xy[:, 0]),
            y=np.ascontiguousarray(xy[:, 1]),
            s=np.concatenate(ss) if ss else np.zeros(0),
            width=np.concatenate(widths) if widths else np.zeros(0),
            first=np.array(first, dtype=np.int64),
            spacing_m=spacing_m,
            _index={lane.id: k for k, lane in enumerate(lanes)},
        )

    @functools.cached_property
    def _arrays(self) -> tuple:
        """What the compiled search reads, in its order (``half_w``: the widest lane's half)."""
        half_w = float(self.width.max()) / 2.0 if self.width.size else 0.0
        return (
            self.x, self.y, self.s, self.width, self.first, self.chain, self.start_s,
            self.scale, float(self.spacing_m), half_w,
        )  # fmt: skip

    def lookup(self, lane_ids: Sequence[str]) -> NDArray[np.int64]:
        """Map indices of SUMO lane ids (-1 for a lane not on the map)."""
        index = self._index
        return np.array([index.get(lane, -1) for lane in lane_ids], dtype=np.int64)

    def place(
        self,
        lane: ArrayLike,
        lane_pos_m: ArrayLike,
        ego: ArrayLike,
        x_m: ArrayLike,
        y_m: ArrayLike,
        range_m: ArrayLike,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Points placed on their ego's lane path: along-path distance, lateral offset, width
        and the path's direction there.

        The foot of a point at straight-line range ``rho`` from the front bumper and within
        ``w / 2`` of the path lies at an arc between ``rho - w / 2`` (no arc is shorter than its
        chord) and ``ARC_PER_CHORD (rho + w / 2)`` ahead; only that stretch of the path is
        searched (``w`` the widest lane of the map). So every point that can be a candidate is
        placed exactly, and a point found nowhere in it is not placed.

        Parameters
        ----------
        lane, lane_pos_m : (n,) arrays
            Each ego's map lane (``lookup``; -1: not on the map) and SUMO lane position (its
            front bumper's, as SUMO reports it).
        ego : (k,) int array
            The ego of each point.
        x_m, y_m, range_m : (k,) arrays
            The points, network frame, and their range from their ego's front bumper.

        Returns
        -------
        along_m, lateral_m, width_m, heading_rad : (k,) arrays
            Arc from the ego's front bumper to the point's foot on the path, signed distance from
            the path (left positive), the width of the lane at the foot, and the direction of
            the path there (network frame, counter-clockwise from +x). NaN for an ego not on the
            map and for a point with no foot in the stretch searched (beyond the route's end,
            too far off the path).
        """
        along, lateral, width, heading = _place(
            *self._arrays,
            np.asarray(lane, dtype=np.int64),
            np.asarray(lane_pos_m, dtype=float),
            np.asarray(ego, dtype=np.int64),
            np.asarray(x_m, dtype=float),
            np.asarray(y_m, dtype=float),
            np.asarray(range_m, dtype=float),
            COARSE_EVERY,
        )
        return along, lateral, width, heading


ROUTE_SEP = "\0"  # between a route's key and a lane id in a map of several routes


def route_lanes(lanes_by_route: Sequence[Sequence[Lane]], first_key: int = 0) -> LaneMap:
    """One map of several routes' lanes: each route's lanes under their own ids
    (``"KEY\\0LANE"``, the route's position from ``first_key`` as key), so a lane two routes
    leave by different edges has each route's successor. :class:`BoundLaneMap` reads it for one
    step's egos; :func:`merged` adds the routes of another such map."""
    keyed = [
        Lane(f"{r}{ROUTE_SEP}{lane.id}", lane.shape_m, lane.width_m, lane.length_m,
             f"{r}{ROUTE_SEP}{lane.next_id}" if lane.next_id else "")
        for r, lanes in enumerate(lanes_by_route, start=first_key) for lane in lanes
    ]  # fmt: skip
    return LaneMap.from_lanes(keyed)


def merged(a: LaneMap, b: LaneMap) -> LaneMap:
    """The lanes of ``a`` and ``b`` (no lane id in both) as one map: their chains side by side,
    so adding a route costs its own lanes and a copy of the arrays, not a rebuild of them all."""
    chains = a.first.size - 1
    return LaneMap(
        lane_ids=a.lane_ids + b.lane_ids,
        chain=np.concatenate((a.chain, b.chain + chains)),
        start_s=np.concatenate((a.start_s, b.start_s)),
        scale=np.concatenate((a.scale, b.scale)),
        x=np.concatenate((a.x, b.x)),
        y=np.concatenate((a.y, b.y)),
        s=np.concatenate((a.s, b.s)),
        width=np.concatenate((a.width, b.width)),
        first=np.concatenate((a.first[:-1], b.first + a.first[-1])),
        spacing_m=a.spacing_m,
        _index=a._index | {lane: k + len(a.lane_ids) for lane, k in b._index.items()},
    )


@dataclass(frozen=True, eq=False)
class BoundLaneMap:
    """A map of several routes (:func:`route_lanes`) bound to the egos of one observation, in
    their order: ``lookup`` finds each ego's lane on its own route's chains."""

    lane_map: LaneMap
    routes: tuple[int, ...]  # each ego's route key

    def lookup(self, lane_ids: Sequence[str]) -> NDArray[np.int64]:
        pairs = self.lane_map._pairs  # (route, lane) -> index, filled as pairs are met
        found = [pairs.get(key, None) for key in zip(self.routes, lane_ids, strict=True)]
        if None in found:
            found = [self.lookup_one(k, lane) if f is None else f
                     for k, (f, lane) in enumerate(zip(found, lane_ids, strict=True))]  # fmt: skip
        return np.array(found, dtype=np.int64)

    def on_route(self, k: int, lane_id: str) -> bool:
        """Whether ego ``k``'s route takes the lane ``lane_id`` (its map holds it)."""
        return bool(self.lookup_one(k, lane_id) >= 0)

    def lookup_one(self, k: int, lane_id: str) -> int:
        """:meth:`lookup` of one ego's lane."""
        key = (self.routes[k], lane_id)
        found = self.lane_map._pairs.get(key)
        if found is None:
            found = self.lane_map._index.get(f"{key[0]}{ROUTE_SEP}{key[1]}", -1)
            self.lane_map._pairs[key] = found
        return found

    def place(self, *args, **kwargs):
        """:meth:`LaneMap.place`."""
        return self.lane_map.place(*args, **kwargs)
