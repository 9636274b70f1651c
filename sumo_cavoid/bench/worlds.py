"""Synthetic ground truth for the benchmark: groups of ego, leader and neighbour on a straight road.

The controller's parameters come from one shipped scenario (:func:`load_base_scenario`).
"""

from __future__ import annotations

import dataclasses
from importlib import resources

import numpy as np

from sumo_cavoid import scenario
from sumo_cavoid.control.interface import Observation, World

STEP_S = 0.1  # [s] the paper scenarios' SUMO step
LANE_WIDTH_M = 4.0  # [m] as the paper's road
VEHICLE_LENGTH_M = 5.0  # [m]
VEHICLE_WIDTH_M = 1.8  # [m]
GROUP_SPACING_M = 120.0  # [m] between consecutive (ego, leader, neighbour) groups
BASE_SCENARIO = "s51_straight_const_ego72.toml"  # the controller's parameters come from here


def load_base_scenario() -> scenario.Scenario:
    """The shipped scenario whose controller, sensor and actuation parameters the bench uses."""
    folder = resources.files("sumo_cavoid") / "data" / "scenarios"
    with resources.as_file(folder / BASE_SCENARIO) as path:
        return scenario.load(path)


@dataclasses.dataclass
class SyntheticTraffic:
    """``n`` groups along a straight two-lane road along +x: ego and leader in lane 0 (y = -2 m),
    a neighbour in lane 1 (y = +2 m) beside or just ahead of the ego.

    Rows ``0..n-1`` are the egos, ``n..2n-1`` their leaders, ``2n..3n-1`` the neighbours. Leaders
    and neighbours keep their speed; egos move with the controller's acceleration.
    """

    ids: tuple[str, ...]
    x_m: np.ndarray
    y_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    n: int
    time_s: float = 0.0

    @classmethod
    def build(cls, n: int, rng: np.random.Generator) -> SyntheticTraffic:
        start = np.arange(n) * GROUP_SPACING_M
        ego_v = rng.uniform(15.0, 30.0, n)  # 54-108 km/h: the paper's speed range
        gap = rng.uniform(20.0, 70.0, n)  # bumper to bumper
        leader_v = np.maximum(ego_v + rng.normal(0.0, 3.0, n), 0.0)
        x = np.concatenate([start, start + gap + VEHICLE_LENGTH_M, start + rng.uniform(-20, 40, n)])
        half = LANE_WIDTH_M / 2
        y = np.concatenate([np.full(2 * n, -half), np.full(n, half)])
        ids = tuple(
            [f"ego{i}" for i in range(n)]
            + [f"lead{i}" for i in range(n)]
            + [f"side{i}" for i in range(n)]
        )
        speed = np.concatenate([ego_v, leader_v, rng.uniform(15.0, 30.0, n)])
        return cls(ids, x, y, speed, np.zeros(3 * n), n)

    def world(self) -> World:
        m = self.x_m.size
        return World(
            time_s=self.time_s,
            ids=self.ids,
            x_m=self.x_m.copy(),
            y_m=self.y_m.copy(),
            heading_rad=np.zeros(m),
            speed_mps=self.speed_mps.copy(),
            accel_mps2=self.accel_mps2.copy(),
            lane=(self.y_m > 0).astype(int),
            lane_pos_m=self.x_m.copy(),
            length_m=np.full(m, VEHICLE_LENGTH_M),
            width_m=np.full(m, VEHICLE_WIDTH_M),
        )

    def observation(self, base: scenario.Scenario) -> Observation:
        """What the loop would hand the egos' controller now, with ``base``'s step, mu and v_des."""
        n = self.n
        return Observation(
            time_s=self.time_s,
            step_s=base.step_s,
            mu=base.mu,
            ids=self.ids[:n],
            index=np.arange(n),
            world=self.world(),
            set_speed_mps=np.full(n, base.ego.set_speed_mps),
            # Ground truth the loop reads only for its logs; the controller senses for itself.
            leader_gap_m=np.full(n, np.nan),
            leader_speed_mps=np.full(n, np.nan),
        )

    def advance(self, ego_accel_mps2: np.ndarray, dt_s: float) -> None:
        """One step: egos under the commanded acceleration (stopping at 0), others constant."""
        n = self.n
        v0 = self.speed_mps[:n]
        v1 = np.maximum(v0 + ego_accel_mps2 * dt_s, 0.0)
        self.accel_mps2[:n] = (v1 - v0) / dt_s
        self.x_m[:n] += 0.5 * (v0 + v1) * dt_s
        self.x_m[n:] += self.speed_mps[n:] * dt_s
        self.speed_mps[:n] = v1
        self.time_s += dt_s
