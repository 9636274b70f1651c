"""Following-target selection and tracking from radar detections (paper section 2.2, eqs. 5-8).

Each step, every ego's detections are placed relative to its predicted path by the chosen
distance compensation (``geometry.path_coordinates``, or the lane map's path given as a
:class:`Placement`); an object is a candidate when it is ahead and its nearest point is in the
corridor of half a lane width either side of the path (on the lane map's path, given its
:class:`Bodies`, also when any part of its body is in the ego's own way, and an object moving
against the path only then); docs/method.md section 2. The target is the nearest candidate by
along-path distance, chosen as an argmin over the stacked candidates (data, not branches, as
openpilot's lead selection). A :class:`TargetTracker` holds a target through a short dropout by
predicting its gap forward. Also here: the summary figures ``target_switches`` and
``target_agreement`` of docs/outputs.md section 2.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from sumo_cavoid.control.geometry import (
    COMPENSATION_MODES,
    Compensation,
    ego_frame,
    path_coordinates,
    path_point,
)
from sumo_cavoid.control.sensors import Detections, SensorParams


def candidate_mask(
    along_m: ArrayLike, lateral_m: ArrayLike, valid: ArrayLike, lane_width_m: ArrayLike
) -> NDArray[np.bool_]:
    """Following-target candidates: detected, ``|lateral| <= w/2``, ``along > 0``.

    The rule of docs/method.md section 2. For ``(n, m)`` coordinates ``lane_width_m`` is a
    scalar or one width per ego row ``(n,)``; for coordinates of single detections, one width
    per detection (or a scalar). NaN coordinates (``"paper"`` mode without a chord, a point
    the lane map did not place, a faulty reading) are never candidates.
    """
    along = np.asarray(along_m, dtype=float)
    lateral = np.asarray(lateral_m, dtype=float)
    w = np.asarray(lane_width_m, dtype=float)
    half_w = (w[:, None] if w.ndim == 1 and along.ndim == 2 else w) / 2.0
    return np.asarray(valid, dtype=bool) & (np.abs(lateral) <= half_w) & (along > 0.0)


def nearest_per_row(rows: ArrayLike, score: ArrayLike, n: int) -> NDArray[np.int64]:
    """For each of ``n`` rows, the position in ``rows`` of its smallest ``score`` (-1: none).

    ``rows`` and ``score`` describe entries of a sparse ``(n, m)`` table in row-major order;
    ties go to the earlier entry (the lower column), as ``argmin`` along a dense row does.
    """
    rows = np.asarray(rows, dtype=np.intp)
    order = np.lexsort((np.asarray(score, dtype=float), rows))  # stable: ties keep their order
    first = np.ones(order.size, dtype=bool)
    first[1:] = rows[order][1:] != rows[order][:-1]
    out = np.full(n, -1, dtype=np.int64)
    out[rows[order[first]]] = order[first]
    return out


def select_targets(
    along_m: ArrayLike, lateral_m: ArrayLike, valid: ArrayLike, lane_width_m: ArrayLike
) -> NDArray[np.int64]:
    """Index of each ego's target: the nearest candidate by along-path distance, or -1.

    Parameters
    ----------
    along_m, lateral_m : (n, m) arrays
        Path coordinates of every object for every ego (``geometry.path_coordinates``).
    valid : (n, m) bool array
        Detected this step.
    lane_width_m : float or (n,) array
        The corridor is ``|lateral| <= lane_width_m / 2`` (the paper's 4 m road: +-2 m).

    Returns
    -------
    (n,) int array
        Column of the target in the object arrays, -1 where there is no candidate. Ties go to
        the lower column.
    """
    along = np.asarray(along_m, dtype=float)
    i, j = np.nonzero(candidate_mask(along, lateral_m, valid, lane_width_m))
    best = nearest_per_row(i, along[i, j], along.shape[0])
    return np.append(j, -1)[best].astype(np.int64)  # -1 picks the appended "none"


class Placement(NamedTuple):
    """Detections placed by the lane map (``lanemap.LaneMap.place``), one entry per detection.

    Where ``mapped`` the along distance, lateral offset and corridor width replace the
    yaw-rate compensation's (an ego not on the map keeps the yaw-rate placement).
    """

    along_m: NDArray[np.float64]
    lateral_m: NDArray[np.float64]
    width_m: NDArray[np.float64]
    mapped: NDArray[np.bool_]
    heading_rad: NDArray[np.float64] = np.zeros(0)  # the path's direction at the foot
    ego_lateral_m: NDArray[np.float64] = np.zeros(0)  # (n,) each ego's own offset from its path


class Bodies(NamedTuple):
    """The radar's pose per ego and every object's box, network frame (``sim.World``'s
    columns): with them, on the lane map's path, an object any part of whose body is in the
    ego's own way is a candidate, and one moving against the path only there (docs/method.md
    section 2); the yaw-rate modes keep the paper's nearest point."""

    radar_x_m: NDArray[np.float64]  # (n,) the ego's front bumper, where the radar sits
    radar_y_m: NDArray[np.float64]
    radar_heading_rad: NDArray[np.float64]  # (n,) the direction the detections' bearings are from
    ego_width_m: NDArray[np.float64]  # (n,)
    x_m: NDArray[np.float64]  # (m,) each object's front bumper centre
    y_m: NDArray[np.float64]
    heading_rad: NDArray[np.float64]
    length_m: NDArray[np.float64]
    width_m: NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class Selection:
    """Each ego's following target this step: ``(n,)`` arrays.

    Attributes
    ----------
    index : int array
        Column of the target in the object arrays, -1 for none.
    gap_m : float array
        The target's along-path distance ``s0`` [m] (bumper to bumper; NaN if none).
    range_rate_mps : float array
        Its range rate [m/s], negative while closing (NaN if none).
    lateral_m : float array
        Its lateral offset from the ego's path, left positive [m] (NaN if none): logged with
        the compensation mode, it says why this object won.
    held : bool array
        True where the target was not measured this step and its gap is a prediction.
    same : bool array
        True where the target is the one selected in the last step (False for a new target,
        after a switch, and without one): what a filter of the target's motion may carry over.
    """

    index: NDArray[np.int64]
    gap_m: NDArray[np.float64]
    range_rate_mps: NDArray[np.float64]
    lateral_m: NDArray[np.float64]
    held: NDArray[np.bool_]
    same: NDArray[np.bool_]

    @property
    def has_target(self) -> NDArray[np.bool_]:
        return self.index >= 0


_NONE = np.zeros(0)
_NO_PLACEMENT = Placement(_NONE, _NONE, _NONE, np.zeros(0, dtype=bool))
_NO_BODIES = Bodies(*(_NONE,) * 9)
# The ego's own way: its half width and this much either side of it. Any part of a body in it
# makes a candidate (a truck turned toward the path at a lane drop); an object moving against the
# path is a candidate only there (a car turning across the path, one standing in it), not when it
# will pass alongside.
PASSING_CLEARANCE_M = 0.3


class TargetTracker:
    """Target selection with a short hold through dropouts, for ``n`` egos.

    Each :meth:`update`:

    1. converts the detections to path coordinates with the chosen compensation
       (``x = rho cos(theta)``, ``y = rho sin(theta)``, then eqs. 6-8 or the exact form);
    2. stacks the measured candidates and, for an ego whose previous target is *not detected*
       this step (a dropout or a momentary miss), that target's predicted gap as one more
       candidate, and takes the nearest (an argmin): a nearer measured vehicle, e.g. a cut-in,
       still wins, but a farther one does not steal the target during a dropout;
    3. predicts a held target's gap forward by its closing speed: with ``ego_speed_mps`` given,
       the target keeps the speed it had when last measured (``v_ego + range_rate``, the
       paper's constant-speed leader, eq. 13) while the ego's own current speed is used; without
       it, the last range rate is held. The gap is clipped at 0. After ``target_hold_s`` without
       a measurement the target is dropped.

    A previous target that is detected but no longer a candidate (it left the corridor: a
    cut-out, or the curve's compensation placed it in the next lane) is let go at once; holding
    is for targets that are not seen.

    Identity: with ``object_ids`` (the ``(m,)`` vehicle ids of the object columns) a target is
    followed by id, so the caller may reorder or resize the object arrays between steps; a held
    target whose id is absent from this step's arrays is dropped. Without ids, a column is
    assumed to be the same object from step to step.
    """

    VEHICLE_STATE = ("_index", "_id", "_gap", "_rate", "_lateral", "_target_speed", "_unseen_s")

    def __init__(self, n: int, params: SensorParams, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.n = int(n)
        self.params = params
        self.dt_s = float(dt_s)
        self._index = np.full(self.n, -1, dtype=np.int64)
        self._id: NDArray[np.str_] = np.full(
            self.n, ""
        )  # "" = no target (SUMO ids are never empty)
        self._gap = np.full(self.n, np.nan)
        self._rate = np.full(self.n, np.nan)
        self._lateral = np.full(self.n, np.nan)
        self._target_speed = np.full(self.n, np.nan)
        self._unseen_s = np.zeros(self.n)
        # the last object ids, as an array and sorted: the same world gives the same ids
        self._ids_of: tuple[str, ...] | None = None
        self._ids: tuple[NDArray[np.str_], ...] | None = None
        self._index_of: tuple[str, ...] | None = None  # the ids ``_index`` is a column of

    def _object_ids(self, object_ids: Sequence[str]):
        """The ids as an array, its sort order, the sorted array, and the ids with a trailing
        "" (column -1: no target); cached while unchanged."""
        key = object_ids if isinstance(object_ids, tuple) else tuple(object_ids)
        if self._ids is None or key != self._ids_of:
            ids = np.asarray(key, dtype=str) if key else np.zeros(0, dtype=str)
            order = np.argsort(ids, kind="stable")
            self._ids_of, self._ids = key, (ids, order, ids[order], np.append(ids, ""))
        return self._ids

    def begin(self, m: int, object_ids: Sequence[str] | None):
        """A step's start: the ids' lookup (:meth:`_object_ids`, None without ids) and the
        column of each ego's previous target (``_track_kernel``'s ``prev``)."""
        known = None if object_ids is None else self._object_ids(object_ids)
        if known is not None and known[0].shape != (m,):
            raise ValueError(f"object_ids has {known[0].shape[0]} entries for {m} object columns")
        return known, self._previous_column(m, known)

    def end(self, col, known, last, target_speed, unseen_s) -> None:
        """A step's end: keep ``_track_kernel``'s selection as the state the next step holds
        and predicts from (``last``: copies of the gap, rate and lateral rows, since the
        selection's own are the caller's)."""
        self._index = col
        self._id = known[3][col] if known is not None else np.full(self.n, "")
        self._index_of = None if known is None else self._ids_of
        self._gap, self._rate, self._lateral = last
        self._target_speed, self._unseen_s = target_speed, unseen_s

    def reset(self, mask: ArrayLike | None = None) -> None:
        """Forget the targets of the egos in ``mask`` (all if None)."""
        sel = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self._index[sel] = -1
        self._id[sel] = ""
        for arr in (self._gap, self._rate, self._lateral, self._target_speed):
            arr[sel] = np.nan
        self._unseen_s[sel] = 0.0

    def _previous_column(self, m: int, known) -> NDArray[np.int64]:
        """This step's column of each ego's previous target (-1: none or no longer present);
        ``known`` is :meth:`_object_ids`' triple, or None without ids."""
        if known is None:
            return np.where(self._index < m, self._index, -1)
        if m == 0:
            return np.full(self.n, -1, dtype=np.int64)
        if self._index_of is not None and self._index_of is self._ids_of:
            return self._index  # the same ids as last step: the same columns
        # Look the previous ids up in this step's ids: a sorted search, no loop over vehicles.
        _, order, ordered, _ = known
        pos = np.minimum(np.searchsorted(ordered, self._id), m - 1)
        present = (ordered[pos] == self._id) & (self._id != "")
        return np.where(present, order[pos], -1).astype(np.int64)

    def update(
        self,
        detections: Detections,
        curvature_1pm: ArrayLike,
        mode: Compensation,
        lane_width_m: ArrayLike,
        ego_speed_mps: ArrayLike | None = None,
        object_ids: Sequence[str] | None = None,
        placement: Placement | None = None,
        compiled: bool = True,
        bodies: Bodies | None = None,
    ) -> Selection:
        """Select this step's targets.

        Parameters
        ----------
        detections : Detections
            ``(n, m)`` radar scan.
        curvature_1pm : float or (n,) array
            Path curvature of each ego (``sensors.curvature``), left positive.
        mode : {"none", "paper", "exact"}
            Distance compensation (``geometry.path_coordinates``).
        lane_width_m : float or (n,) array
        ego_speed_mps : (n,) array, optional
            For the held-target prediction (see the class docstring).
        object_ids : sequence of str, optional
            Ids of the ``m`` object columns, for identity across steps.
        placement : Placement, optional
            The lane map's placement of the detections (compensation ``"map"``), which replaces
            the yaw-rate one (``mode``) where it is ``mapped``.
        bodies : Bodies, optional
            The radar's pose and the objects' boxes: the corridor test takes the whole body
            and leaves out objects moving against the path (without: the nearest point only).
        compiled : bool
            False: the NumPy reference of the compiled selection (for tests).

        Returns
        -------
        Selection
        """
        n, m = detections.shape
        if n != self.n:
            raise ValueError(f"detections have {n} egos, tracker has {self.n}")
        known, prev = self.begin(m, object_ids)
        c, w = _per_ego(curvature_1pm, n), _per_ego(lane_width_m, n)
        v_ego = None if ego_speed_mps is None else _per_ego(ego_speed_mps, n)
        if compiled:
            d, p = detections, placement or _NO_PLACEMENT
            col, held, (gap, rate, lat, target_speed, unseen_s, *last) = _track_kernel(
                d.ego, d.obj, d.rho_m, d.theta_rad, d.rho_rate_mps, c,
                COMPENSATION_MODES.index(mode), w, p.along_m,
                p.lateral_m, p.width_m, p.mapped, p.heading_rad, p.ego_lateral_m,
                *(bodies or _NO_BODIES), prev,
                self._gap, self._rate, self._lateral, self._target_speed, self._unseen_s,
                _NONE if v_ego is None else v_ego, self.dt_s,
                self.params.target_hold_s,
            )  # fmt: skip
        else:
            col, gap, rate, lat, held, target_speed, unseen_s = self._select_numpy(
                detections, c, mode, w, v_ego, placement, prev, bodies
            )
            last = np.array((gap, rate, lat))

        # Remember for the next step.
        self.end(col, known, last, target_speed, unseen_s)
        same = col >= 0
        same &= col == prev
        return Selection(
            index=col, gap_m=gap, range_rate_mps=rate, lateral_m=lat, held=held, same=same
        )

    def _select_numpy(self, detections, c, mode, w, v_ego, placement, prev, bodies=None):
        """The NumPy reference of ``_track_kernel`` (tests/test_targeting_compiled.py)."""
        n = self.n
        # Path coordinates of the detections (the scan's pairs, row-major).
        i, j = detections.ego, detections.obj
        x, y = ego_frame(detections.rho_m, detections.theta_rad)
        c = np.where(np.isfinite(c), c, 0.0)  # a bad curvature reads as a straight road
        along_f, lat_f = path_coordinates(x, y, c[i], mode)
        w = w[i]
        mapped = np.zeros(i.size, dtype=bool)
        if placement is not None:
            mapped = placement.mapped
            along_f = np.where(mapped, placement.along_m, along_f)
            lat_f = np.where(mapped, placement.lateral_m, lat_f)
            w = np.where(mapped, placement.width_m, w)
        ok = np.isfinite(along_f) & np.isfinite(lat_f)
        inside = candidate_mask(along_f, lat_f, ok, w)
        spanned = bodies is not None and bodies.x_m.size > 0 and placement is not None
        if spanned and placement.heading_rad.size:  # the lane map's path: the ego's way
            b, psi = bodies, placement.heading_rad
            bearing = b.radar_heading_rad[i] + detections.theta_rad
            lo, hi = _body_span(
                lat_f, psi, b.radar_x_m[i] + detections.rho_m * np.cos(bearing),
                b.radar_y_m[i] + detections.rho_m * np.sin(bearing), b.x_m[j], b.y_m[j],
                b.heading_rad[j], b.length_m[j], b.width_m[j],
            )  # fmt: skip
            centre = np.zeros(i.size)
            if placement.ego_lateral_m.size:
                own = placement.ego_lateral_m[i]
                centre = np.where(np.isfinite(own), own, 0.0)
            way = np.minimum(w / 2.0, b.ego_width_m[i] / 2.0 + PASSING_CLEARANCE_M)
            in_way = ok & (lo <= centre + way) & (hi >= centre - way) & (along_f > 0.0)
            along_path = np.cos(b.heading_rad[j] - psi) >= 0.0
            inside = np.where(mapped, (inside & along_path) | in_way, inside)
        cand = np.flatnonzero(inside)

        # The held target's predicted gap: a candidate only if it is not seen this step.
        has_prev = prev >= 0
        prev_seen = np.zeros(n, dtype=bool)
        prev_seen[i[ok & (j == prev[i])]] = True
        unseen_s = self._unseen_s + self.dt_s
        # A small tolerance so that hold / dt steps are allowed despite float summation.
        can_hold = has_prev & ~prev_seen & (unseen_s <= self.params.target_hold_s + 1e-9)
        if v_ego is not None:
            # The target keeps its last measured speed; the ego's speed is known now.
            pred_rate = self._target_speed - v_ego
            pred_rate = np.where(np.isfinite(pred_rate), pred_rate, self._rate)
        else:
            pred_rate = self._rate
        pred_rate = np.where(np.isfinite(pred_rate), pred_rate, 0.0)
        pred_gap = np.maximum(self._gap + pred_rate * self.dt_s, 0.0)
        can_hold &= np.isfinite(pred_gap)

        # The nearest of the measured candidates and the held prediction (a measured candidate
        # wins a tie). ``best`` is each ego's nearest candidate pair, or -1: the NaN appended.
        k = nearest_per_row(i[cand], along_f[cand], n)
        found = k >= 0
        best = np.append(cand, -1)[k]
        nan = np.float64(np.nan)

        def pick(values: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.append(values, nan)[best]

        meas_gap = np.where(found, pick(along_f), np.inf)
        held = can_hold & (pred_gap < meas_gap)
        measured = ~held & found
        col = np.where(held, prev, np.where(measured, np.append(j, -1)[best], -1))
        col = col.astype(np.int64)
        gap = np.where(held, pred_gap, np.where(measured, meas_gap, nan))
        rate = np.where(held, pred_rate, np.where(measured, pick(detections.rho_rate_mps), nan))
        lat = np.where(held, self._lateral, np.where(measured, pick(lat_f), nan))

        if v_ego is not None:
            speed = np.maximum(v_ego + rate, 0.0)  # vehicles do not reverse
            target_speed = np.where(measured, speed, np.where(held, self._target_speed, nan))
        else:
            target_speed = np.full(n, nan)
        return col, gap, rate, lat, held, target_speed, np.where(held, unseen_s, 0.0)


def _no_target(value: object) -> bool:
    """None, NaN and the empty string all mean "no target" (a CSV round trip yields any)."""
    if value is None:
        return True
    if isinstance(value, float) and math.isnan(value):
        return True
    return isinstance(value, str) and value == ""


def _normalise(ids: Sequence[object]) -> list[object]:
    return [None if _no_target(v) else v for v in ids]


def count_target_switches(target_ids: Sequence[str | None]) -> int:
    """How often the target changes to another vehicle (docs/outputs.md section 2's
    ``target_switches``).

    A step counts when its target is a vehicle different from the last vehicle that was the
    target. Acquiring a first target is not a switch, nor is losing one (a step without a
    target), nor re-acquiring the *same* vehicle after a gap; losing a target and then acquiring
    a *different* one counts as one switch (the ego did change whom it follows, which is what
    the paper's Fig. 15 failure looks like when the adjacent-lane vehicle is picked up after the
    leader fell out of the corridor). ``None``, NaN and ``""`` mean no target.
    """
    switches = 0
    last: object = None
    for tid in _normalise(target_ids):
        if tid is None:
            continue
        if last is not None and tid != last:
            switches += 1
        last = tid
    return switches


def target_agreement(selected_ids: Sequence[str | None], truth_ids: Sequence[str | None]) -> float:
    """``target_agreement`` of docs/outputs.md section 2: share of steps with the right target.

    The truth is SUMO's own lane leader within radar range (None when there is none). A step
    agrees when the selected target is that vehicle, or when both are None (no leader and no
    target is right; a target where there is no leader is wrong). ``None``, NaN and ``""`` mean
    none. NaN for an empty sequence.

    Raises
    ------
    ValueError
        If the sequences differ in length.
    """
    sel = _normalise(selected_ids)
    truth = _normalise(truth_ids)
    if len(sel) != len(truth):
        raise ValueError(f"{len(sel)} selected ids but {len(truth)} truth ids")
    if not sel:
        return math.nan
    return sum(s == t for s, t in zip(sel, truth, strict=True)) / len(sel)


def _body_span(lateral, psi, near_x, near_y, x, y, heading, length, width):
    """The lateral offsets from the path that a body spans, ``(lo, hi)``: its corners' offsets
    measured across the path's direction ``psi`` at the foot of its nearest point (whose offset
    is ``lateral``), so a body turned toward the path (a car merging, a truck at a lane drop)
    is in the corridor as soon as a corner is, while its nearest point may still be outside.
    The nearest point is on the body, so the span holds ``lateral``. NumPy or scalars (the
    kernel calls it per detection)."""
    nx, ny = -np.sin(psi), np.cos(psi)  # the path's left normal
    front = (x - near_x) * nx + (y - near_y) * ny  # the front bumper centre, across the path
    back = -length * (np.cos(heading) * nx + np.sin(heading) * ny)  # front to back, across
    side = width / 2.0 * np.abs(np.cos(heading) * ny - np.sin(heading) * nx)  # half width, across
    lo = lateral + front + np.minimum(back, 0.0) - side
    hi = lateral + front + np.maximum(back, 0.0) + side
    return np.minimum(lo, lateral), np.maximum(hi, lateral)


_body_span_one = njit(cache=True, nogil=True, error_model="numpy", inline="always")(_body_span)


@njit(cache=True, nogil=True, error_model="numpy")
def _track_kernel(
    ego, obj, rho, theta, rho_rate, c, mode, w, map_along, map_lateral, map_width, mapped,
    map_heading, ego_lateral, rx, ry, rh, ew, bx, by, bh, blen, bwid, prev,
    last_gap, last_rate, last_lateral, last_speed, last_unseen, v_ego, dt, hold_s,
):  # pragma: no cover (compiled)  # fmt: skip
    """:meth:`TargetTracker._select_numpy` detection by detection, then ego by ego (``rx``
    to ``bwid``: the :class:`Bodies`, empty for the nearest point's test alone)."""
    n, k = c.size, ego.size
    whole = bx.size > 0
    nan = np.nan
    best = np.full(n, -1, dtype=np.intp)  # each ego's nearest candidate detection
    best_along = np.full(n, np.inf)
    best_lat = np.full(n, nan)
    prev_seen = np.zeros(n, dtype=np.bool_)
    for p in range(k):
        e = ego[p]
        ce = c[e] if np.isfinite(c[e]) else 0.0  # a bad curvature reads as a straight road
        along, lateral = path_point(rho[p] * np.cos(theta[p]), rho[p] * np.sin(theta[p]), ce, mode)
        width = w[e]
        on_map = mapped.size > 0 and mapped[p]
        if on_map:
            along, lateral, width = map_along[p], map_lateral[p], map_width[p]
        if not (np.isfinite(along) and np.isfinite(lateral)):
            continue
        if obj[p] == prev[e]:
            prev_seen[e] = True
        inside = abs(lateral) <= width / 2.0
        if whole and on_map and map_heading.size:  # the lane map's path: the ego's way
            o, psi = obj[p], map_heading[p]
            bearing = rh[e] + theta[p]
            lo, hi = _body_span_one(
                lateral, psi, rx[e] + rho[p] * np.cos(bearing),
                ry[e] + rho[p] * np.sin(bearing), bx[o], by[o], bh[o], blen[o], bwid[o],
            )  # fmt: skip
            centre = 0.0
            if ego_lateral.size and np.isfinite(ego_lateral[e]):
                centre = ego_lateral[e]
            way = min(width / 2.0, ew[e] / 2.0 + PASSING_CLEARANCE_M)
            in_way = lo <= centre + way and hi >= centre - way
            inside = (inside and np.cos(bh[o] - psi) >= 0.0) or in_way
        if inside and along > 0.0 and along < best_along[e]:
            best[e], best_along[e], best_lat[e] = p, along, lateral
    col = np.full(n, -1, dtype=np.int64)
    held = np.zeros(n, dtype=np.bool_)
    # gap, rate, lateral, target speed, unseen time; then the tracker's copies of the first three
    out = np.full((8, n), nan)
    out[4] = 0.0
    gap, rate, lat, speed, unseen = out[0], out[1], out[2], out[3], out[4]
    for e in range(n):
        unseen_s = last_unseen[e] + dt
        # a small tolerance so that hold / dt steps are allowed despite float summation
        can_hold = prev[e] >= 0 and not prev_seen[e] and unseen_s <= hold_s + 1e-9
        pred_rate = last_rate[e]
        if v_ego.size:
            pred_rate = last_speed[e] - v_ego[e]
            if not np.isfinite(pred_rate):
                pred_rate = last_rate[e]
        if not np.isfinite(pred_rate):
            pred_rate = 0.0
        pred_gap = last_gap[e] + pred_rate * dt
        if pred_gap < 0.0:
            pred_gap = 0.0
        can_hold = can_hold and np.isfinite(pred_gap)
        if can_hold and pred_gap < best_along[e]:
            held[e] = True
            col[e], gap[e], rate[e], lat[e] = prev[e], pred_gap, pred_rate, last_lateral[e]
            speed[e] = last_speed[e] if v_ego.size else nan
            unseen[e] = unseen_s
        elif best[e] >= 0:
            p = best[e]
            col[e], gap[e], rate[e], lat[e] = obj[p], best_along[e], rho_rate[p], best_lat[e]
            if v_ego.size:
                s = v_ego[e] + rate[e]
                speed[e] = s if (s >= 0.0 or s != s) else 0.0  # vehicles do not reverse
    out[5:] = out[:3]
    return col, held, out


def _per_ego(values: ArrayLike, n: int) -> NDArray[np.float64]:
    """A scalar or ``(n,)`` array as a contiguous float ``(n,)`` array (no copy if it is one)."""
    if type(values) is np.ndarray and values.dtype == np.float64 and values.shape == (n,):
        if values.flags.c_contiguous:
            return values
    if type(values) is float or np.ndim(values) == 0:
        return np.full(n, float(values))  # type: ignore[arg-type]
    return np.ascontiguousarray(np.broadcast_to(np.asarray(values, dtype=float), (n,)))
