"""Test-only controllers, loaded by scenarios as ``tests.plugins:NAME`` (the plug-in interface)."""

from __future__ import annotations

import numpy as np

from sumo_cavoid.controllers import Command, Observation  # the plug-in import path


class Sine:
    """Commands a(t) = 2 sin(t) + 0.5 m/s^2 and logs it, to check what SUMO delivers."""

    def __init__(self, scenario, ids) -> None:
        self.n = len(ids)

    def step(self, obs: Observation) -> Command:
        a = np.full(self.n, 2.0 * np.sin(obs.time_s) + 0.5)
        return Command(a, {"a_des_mps2": a})


class Dying:
    """Kills its worker process in its first step: a run whose process dies inside a batch."""

    def __init__(self, scenario, ids) -> None:
        pass

    def step(self, obs: Observation) -> Command:
        import os

        os._exit(3)


class Exploding:
    """Raises in its first step: a run that fails inside a batch."""

    def __init__(self, scenario, ids) -> None:
        pass

    def step(self, obs: Observation) -> Command:
        raise RuntimeError("boom")


class ExplodingLater:
    """Holds its speed, then raises at t = 0.3 s (its fourth step): a run that fails mid-way."""

    def __init__(self, scenario, ids) -> None:
        self.n = len(ids)

    def step(self, obs: Observation) -> Command:
        if obs.time_s > 0.25:  # steps at 0.0, 0.1, 0.2, 0.3 s: half a step from either
            raise RuntimeError("boom")
        return Command(np.zeros(self.n))


class KillsItself:
    """SIGKILLs its own process in its first step: no cleanup of any kind runs after it."""

    def __init__(self, scenario, ids) -> None:
        pass

    def step(self, obs: Observation) -> Command:
        import os
        import signal

        os.kill(os.getpid(), signal.SIGKILL)
