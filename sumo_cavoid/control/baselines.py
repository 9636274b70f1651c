"""Reference controllers that are not the paper's method."""

from __future__ import annotations

from typing import Any

import numpy as np

from sumo_cavoid.control.interface import Command, Observation


class ConstantSpeed:
    """``never_brake``: holds its speed whatever is ahead (it runs into a slower leader; the test
    that collisions are real outcomes)."""

    def __init__(self, scenario: Any, ids: tuple[str, ...]) -> None:
        self.n = len(ids)

    def step(self, obs: Observation) -> Command:
        return Command(np.zeros(self.n))

    def reindex(self, ids: tuple[str, ...], speed_mps: np.ndarray) -> None:
        self.n = len(ids)  # no state: any set of vehicles
