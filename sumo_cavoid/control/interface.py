"""The controller plug-in interface: arrays of vehicle states in, commanded accelerations out.

A controller drives many vehicles at once. Each step the loop hands it an :class:`Observation` (the
ground truth of every vehicle, which a controller may sense as it likes) and takes back a
:class:`Command`: the acceleration each controlled vehicle has over the next step, plus values
for the time series' control columns. SUMO's safety guard is off for these vehicles, so a bad
controller really crashes.

A scenario names its controller as ``"cavoid"`` (this package's), a name registered with
:func:`sumo_cavoid.control.registry.register`, or ``"package.module:factory"`` for a controller of
the user's own (docs/design.md section 5).
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:  # the interface imports without Numba
    from sumo_cavoid.control.lanemap import BoundLaneMap, LaneMap


@dataclass(frozen=True)
class World:
    """Ground truth of every vehicle at one instant (arrays in the order of ``ids``; read them,
    never write them: ``sim.Simulation`` shares the bodies' arrays between steps)."""

    time_s: float
    ids: tuple[str, ...]
    x_m: np.ndarray  # front bumper centre, network frame
    y_m: np.ndarray
    heading_rad: (
        np.ndarray
    )  # counter-clockwise from +x (SUMO's angle: degrees clockwise from north)
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    lane: np.ndarray
    lane_pos_m: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    lane_id: tuple[str, ...] = ()  # SUMO lane ids (internal lanes too); () if not read

    @functools.cached_property
    def id_set(self) -> frozenset[str]:
        return frozenset(self.ids)

    @functools.cached_property
    def _where(self) -> dict[str, int]:
        return {vid: i for i, vid in enumerate(self.ids)}

    def row(self, vid: str) -> int:
        """The row of one vehicle (-1 if it is not on the road)."""
        return self._where.get(vid, -1)

    def index(self, ids: Sequence[str | None]) -> np.ndarray:
        """Rows of ``ids`` (-1 where a vehicle is not on the road, or the id is None)."""
        return np.fromiter(map(self._where.get, ids, itertools.repeat(-1)), np.intp, len(ids))

    def speeds(self, ids: Sequence[str | None]) -> np.ndarray:
        """Speeds of ``ids`` (NaN where a vehicle is not on the road, or the id is None: no
        leader)."""
        index = self.index(ids)
        if not self.ids:
            return np.full(index.size, np.nan)
        speed = self.speed_mps[index]  # a -1 picks the last row: replaced
        speed[index < 0] = np.nan
        return speed


@dataclass(frozen=True)
class Observation:
    """What a controller is given each step (arrays of shape (n,) over the controlled vehicles)."""

    time_s: float
    step_s: float
    mu: float
    ids: tuple[str, ...]  # the controlled vehicles
    index: np.ndarray  # their rows in ``world``
    world: World  # ground truth of every vehicle
    set_speed_mps: np.ndarray  # v_des of each controlled vehicle
    leader_gap_m: np.ndarray  # SUMO's lane leader (ground truth; NaN: none within range)
    leader_speed_mps: np.ndarray
    # the route's lanes (``World.lane_id`` finds a vehicle's); a study's: each vehicle's own route
    lane_map: LaneMap | BoundLaneMap | None = None

    @property
    def speed_mps(self) -> np.ndarray:
        return self.world.speed_mps[self.index]


@dataclass(frozen=True)
class Command:
    """The acceleration of each controlled vehicle over the next step, and optional log columns.

    ``log`` fills the time series' control columns (``target, gap_m, range_rate_mps, d_des_m,
    a_des_mps2, throttle_pct, brake_mpa, mode, target_lateral_m``; loop.CONTROL_COLUMNS and
    EXTRA_COLUMNS), one value per controlled vehicle; other keys are not written.
    """

    accel_mps2: np.ndarray
    log: Mapping[str, np.ndarray] = field(default_factory=dict)


def command_accel(command: Command, ids: Sequence[str]) -> np.ndarray:
    """``command``'s accelerations as floats; one that is not finite is the controller's error
    (SUMO would be told a NaN speed and silently drive the vehicle itself)."""
    accel = np.asarray(command.accel_mps2, dtype=float)
    # a Python pass where NumPy's per-call cost (some 2.5 us) is more than the work; ravel: a
    # scalar command (one for every vehicle) is one value
    small = accel.size <= 64
    finite = all(map(math.isfinite, accel.ravel().tolist())) if small else np.isfinite(accel).all()
    if not finite:
        bad = np.broadcast_to(accel, (len(ids),))
        k = int(np.flatnonzero(~np.isfinite(bad))[0])
        raise ValueError(
            f"the controller commanded a non-finite acceleration ({bad[k]}) for {ids[k]!r}"
        )
    return accel


class Controller(Protocol):
    """Drives a set of vehicles; ``reindex`` (optional) lets the set change during a run."""

    def step(self, obs: Observation) -> Command: ...


def rows_of(among: Sequence[str], ids: Sequence[str]) -> np.ndarray:
    """The row of each of ``ids`` in ``among`` (-1 where absent): how per-vehicle arrays of one
    set of vehicles are carried over to another (``reindex_state``'s ``rows``)."""
    row = {vid: k for k, vid in enumerate(among)}
    return np.fromiter(map(row.get, ids, itertools.repeat(-1)), np.intp, len(ids))


def can_reindex(controller: Controller) -> bool:
    """Whether ``controller`` takes ``reindex(ids, speed_mps)``: vehicles joining and leaving.

    ``reindex`` gets the new ids (kept vehicles keep their state, new ones start fresh at the
    speeds given); a controller without it drives a fixed set, and a run ends when one of its
    vehicles leaves the road.
    """
    return callable(getattr(controller, "reindex", None))


def reindex_state(obj: object, rows: np.ndarray, fresh: object) -> None:
    """Re-form ``obj``'s per-vehicle state in place for a new set of vehicles.

    Vehicle ``i`` of the result is ``obj``'s vehicle ``rows[i]``, or, where ``rows[i] < 0``, the
    next vehicle of ``fresh`` (an object of the same class built for the new vehicles alone).
    Classes name their per-vehicle arrays in ``VEHICLE_STATE`` (the vehicle is the last axis)
    and their stateful parts in ``VEHICLE_PARTS``; everything else (parameters, the random
    generator, a ring buffer's head) is shared and kept.
    """
    rows = np.asarray(rows, dtype=np.intp)
    new = rows < 0
    for name in type(obj).VEHICLE_STATE:  # type: ignore[attr-defined]
        old, add = getattr(obj, name), getattr(fresh, name)
        out = np.empty(old.shape[:-1] + rows.shape, dtype=np.result_type(old, add))
        out[..., ~new] = old[..., rows[~new]]
        out[..., new] = add
        setattr(obj, name, out)
    for name in getattr(type(obj), "VEHICLE_PARTS", ()):
        part = getattr(obj, name)
        if part is not None:  # a part built lazily may not exist yet
            reindex_state(part, rows, getattr(fresh, name))
    if "n" in vars(obj):
        obj.n = rows.size  # type: ignore[attr-defined]
