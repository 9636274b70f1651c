"""The controller's cost per controlled vehicle per step, by stage, on synthetic worlds."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from sumo_cavoid import scenario
from sumo_cavoid.bench.worlds import SyntheticTraffic
from sumo_cavoid.control import cavoid
from sumo_cavoid.control.cavoid import STAGES


class StageClock:
    """A :class:`~sumo_cavoid.control.cavoid.StageTimer`: wall time per stage, summed until
    :meth:`take`."""

    def __init__(self) -> None:
        self.seconds = dict.fromkeys((*STAGES, "other"), 0.0)
        self._mark = 0.0

    def start(self) -> None:
        self._mark = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] += now - self._mark
        self._mark = now

    def take(self) -> dict[str, float]:
        """The seconds per stage since the last take, and start again from zero."""
        done, self.seconds = self.seconds, dict.fromkeys(self.seconds, 0.0)
        return done


def controller_cost(
    base: scenario.Scenario, n: int, steps: int, warmup_steps: int
) -> dict[str, Any]:
    """µs per controlled vehicle per step of ``CavoidController.step``, total and by stage.

    The total is the step as a run takes it (fused where it can be, docs/performance.md
    section 1); a twin with a stage timer, which takes the staged step, is handed the same
    observations for the breakdown (``staged_us_per_vehicle_step``; ``other`` is its median
    step less the stages' medians: the yaw-rate sensor, the leader-acceleration filter and the
    log columns).
    """
    traffic = SyntheticTraffic.build(n, np.random.default_rng(n))
    clock = StageClock()
    config, ids = cavoid.config_of(base), traffic.ids[:n]
    controller = cavoid.CavoidController(config, ids)
    timed = cavoid.CavoidController(config, ids, timer=clock)
    for _ in range(warmup_steps):  # builds the actuator, fills the filters and tracker
        obs = traffic.observation(base)
        cmd = controller.step(obs)
        timed.step(obs)
        traffic.advance(cmd.accel_mps2, base.step_s)
    clock.take()
    totals, staged, stages = [], [], []
    for _ in range(steps):
        obs = traffic.observation(base)
        t0 = time.perf_counter()
        cmd = controller.step(obs)
        t1 = time.perf_counter()
        timed.step(obs)
        staged.append(time.perf_counter() - t1)
        totals.append(t1 - t0)
        stages.append(clock.take())
        traffic.advance(cmd.accel_mps2, base.step_s)
    per_vehicle = 1e6 / n
    by_stage = {s: float(np.median([st[s] for st in stages])) * per_vehicle for s in STAGES}
    staged_total = float(np.median(staged)) * per_vehicle
    by_stage["other"] = max(staged_total - sum(by_stage.values()), 0.0)
    return {
        "n": n,
        "objects": traffic.x_m.size,
        "steps": len(totals),
        "us_per_vehicle_step": float(np.median(totals)) * per_vehicle,
        "staged_us_per_vehicle_step": staged_total,
        "stage_us_per_vehicle_step": by_stage,
        "ms_per_step": float(np.median(totals)) * 1e3,
    }
