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


class ScalarHold:
    """Commands one scalar 0 for every vehicle (a Command may broadcast)."""

    def __init__(self, scenario, ids) -> None:
        pass

    def step(self, obs: Observation) -> Command:
        return Command(np.float64(0.0))


class NaNLater:
    """Holds its speed, then commands NaN at t = 0.3 s: a broken plug-in, not a speed."""

    def __init__(self, scenario, ids) -> None:
        self.n = len(ids)

    def step(self, obs: Observation) -> Command:
        return Command(np.full(self.n, np.nan if obs.time_s > 0.25 else 0.0))


class KillsItself:
    """SIGKILLs its own process in its first step: no cleanup of any kind runs after it."""

    def __init__(self, scenario, ids) -> None:
        pass

    def step(self, obs: Observation) -> Command:
        import os
        import signal

        os.kill(os.getpid(), signal.SIGKILL)


KILL_ONCE_DIR = "SUMO_CAVOID_TEST_KILL_ONCE_DIR"


class KillsItsWorkerOnce:
    """Holds its speed. In its fifth step, the first run of it anywhere (the one that creates
    ``$KILL_ONCE_DIR/killed``, holding its pid) SIGKILLs its own process; every later run goes
    to its end and leaves ``ran-PID-NAME``: a worker lost mid-run, then the run done again."""

    def __init__(self, scenario, ids) -> None:
        self.n, self.k, self.name = len(ids), 0, scenario.name

    def step(self, obs: Observation) -> Command:
        import os
        import signal
        from pathlib import Path

        self.k += 1
        if self.k == 5:
            folder = Path(os.environ[KILL_ONCE_DIR])
            try:
                fd = os.open(folder / "killed", os.O_WRONLY | os.O_CREAT | os.O_EXCL)
            except FileExistsError:
                (folder / f"ran-{os.getpid()}-{self.name}").touch()
            else:
                os.write(fd, str(os.getpid()).encode())
                os.close(fd)
                os.kill(os.getpid(), signal.SIGKILL)
        return Command(np.zeros(self.n))
