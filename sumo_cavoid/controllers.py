"""The controller plug-in interface: arrays of vehicle states in, commanded accelerations out.

A controller drives many vehicles at once. Each step the loop hands it an :class:`Observation` (the
ground truth of every vehicle, which a controller may sense as it likes) and takes back a
:class:`Command`: the acceleration each controlled vehicle has over the next step, plus any
per-vehicle columns it wants in the time series. SUMO's safety guard is off for these vehicles, so
a bad controller really crashes.

A scenario names its controller as ``"cavoid"`` (this package's), a name registered with
:func:`register`, or ``"package.module:factory"`` for a controller of the user's own.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from sumo_cavoid.scenario import Scenario
    from sumo_cavoid.sim import World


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

    @property
    def speed_mps(self) -> np.ndarray:
        return self.world.speed_mps[self.index]


@dataclass(frozen=True)
class Command:
    """The acceleration of each controlled vehicle over the next step, and optional log columns."""

    accel_mps2: np.ndarray
    log: Mapping[str, np.ndarray] = field(default_factory=dict)


class Controller(Protocol):
    def step(self, obs: Observation) -> Command: ...


Factory = Callable[["Scenario", tuple[str, ...]], Controller]
_REGISTRY: dict[str, Factory] = {}


def register(name: str, factory: Factory) -> None:
    """Make ``factory(scenario, ids) -> Controller`` available to scenarios as ``name``."""
    _REGISTRY[name] = factory


def registered() -> dict[str, Factory]:
    return dict(_REGISTRY)


def resolve(name: str) -> Factory:
    """The factory of a controller name: registered, ``cavoid``, or ``module:attribute``."""
    if name == "cavoid":
        from sumo_cavoid.cavoid import CavoidController

        return CavoidController
    if name in _REGISTRY:
        return _REGISTRY[name]
    if ":" in name:
        module, _, attr = name.partition(":")
        return getattr(importlib.import_module(module), attr)
    raise KeyError(name)


def is_plugin_name(name: str) -> bool:
    """Whether ``name`` resolves to a callable factory (checked when a scenario is loaded)."""
    try:
        factory = resolve(name)
    except (KeyError, ImportError, AttributeError, ValueError):
        return False
    return callable(factory)


class ConstantSpeed:
    """A controller that never brakes (test and demonstration: it runs into a slower leader)."""

    def __init__(self, scenario: Scenario, ids: tuple[str, ...]) -> None:
        self.n = len(ids)

    def step(self, obs: Observation) -> Command:
        return Command(np.zeros(self.n))


register("never_brake", ConstantSpeed)
