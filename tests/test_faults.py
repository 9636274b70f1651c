"""Faults injected on purpose (issue 16): SUMO failing or dying mid-run, and the disk failing
under the writer. Each run fails with one clear line, exit status 1, and leaves no half-written
run folder or temporary file behind (docs/outputs.md section 5)."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sumo_cavoid import cli, sim
from sumo_cavoid.controllers import Command, Observation
from sumo_cavoid.run import loop
from sumo_cavoid.scenario import load
from tests.conftest import straight_scenario

ROOT = Path(__file__).resolve().parents[1]
FAULT_STEP = 5  # the step at which a fault strikes: well inside the run
CHMOD_DIR = "SUMO_CAVOID_TEST_CHMOD_DIR"


def _children(name: str) -> list[int]:
    """The process ids of this process's children whose command is ``name``."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)
        except OSError:
            continue
        comm = fields[0].split("(", 1)[1]
        if comm == name and int(fields[1].split()[1]) == os.getpid():
            out.append(int(stat.parent.name))
    return out


class KillsSumo:
    """Holds its speed; at step FAULT_STEP it kills the SUMO process this process started."""

    def __init__(self, scenario, ids) -> None:
        self.n, self.k = len(ids), 0

    def step(self, obs: Observation) -> Command:
        self.k += 1
        if self.k == FAULT_STEP:
            pids = _children("sumo")
            assert len(pids) == 1, pids
            os.kill(pids[0], signal.SIGKILL)
        return Command(np.zeros(self.n))


def lock_out(folder: str) -> None:
    """Make ``folder`` unwritable: read-only for a user; immutable for root, whom permissions do
    not stop (``chattr +i``, where the file system has the attribute)."""
    if os.geteuid() == 0:
        subprocess.run(["chattr", "+i", folder], check=True, capture_output=True)
    else:
        os.chmod(folder, 0o500)


def let_in(folder: str) -> None:
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", folder], check=True, capture_output=True)
    os.chmod(folder, 0o700)


def _can_lock_out(tmp_path: Path) -> bool:
    probe = tmp_path / "probe"
    probe.mkdir()
    try:
        lock_out(str(probe))
    except (OSError, subprocess.CalledProcessError):  # no chattr, or not on this file system
        return False
    try:
        (probe / "x").touch()
        return False
    except PermissionError:
        return True
    finally:
        let_in(str(probe))


class LocksOut:
    """Holds its speed; at step FAULT_STEP it makes ``$CHMOD_DIR`` unwritable."""

    def __init__(self, scenario, ids) -> None:
        self.n, self.k = len(ids), 0

    def step(self, obs: Observation) -> Command:
        self.k += 1
        if self.k == FAULT_STEP:
            lock_out(os.environ[CHMOD_DIR])
        return Command(np.zeros(self.n))


def _scenario(tmp_path: Path, controller: str = "cavoid") -> Path:
    return straight_scenario(tmp_path, "case", duration_s=2.0, controller=controller)


def _run_cli(scenario: Path, out: Path, capsys, *extra: str) -> tuple[int, str, str]:
    status = cli.main(["run", str(scenario), "--out", str(out), "--no-figures", *extra])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _left(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir()) if out.exists() else []


def test_libsumo_raising_mid_run(tmp_path, monkeypatch, capsys):
    """SUMO itself refuses a command at step FAULT_STEP (a real libsumo error, not a mock)."""
    path = _scenario(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    step, calls = sim.Simulation.step, []

    def failing_step(self) -> None:
        calls.append(None)
        if len(calls) == FAULT_STEP:
            self.api.vehicle.setSpeed("nobody", 1.0)  # no such vehicle: SUMO raises
        step(self)

    launch, started = sim.launch, []

    def launch_and_note(*args, **kwargs):
        started.append(launch(*args, **kwargs))
        return started[-1]

    monkeypatch.setattr(sim, "launch", launch_and_note)
    monkeypatch.setattr(sim.Simulation, "step", failing_step)
    status, stdout, stderr = _run_cli(path, out, capsys)
    assert status == 1 and stdout == ""
    assert stderr.count("\n") == 1, stderr
    assert stderr.startswith("case: failed: ") and "nobody" in stderr, stderr
    assert f"(at t = {(FAULT_STEP - 2) * 0.1:g} s)" in stderr, stderr  # the first step is t = 0
    assert _left(out) == []
    assert not Path(started[0]._tmp.name).exists()  # SUMO's temporary files went with it

    monkeypatch.undo()  # libsumo was closed cleanly: the next run in this process works
    result = loop.run(load(path))
    assert len(result.timeseries) == 2 * (round(2.0 / 0.1) + 1)


def test_a_controller_raising_mid_run(tmp_path, capsys):
    path = _scenario(tmp_path, controller="tests.plugins:Exploding")
    out = tmp_path / "out"
    status, stdout, stderr = _run_cli(path, out, capsys)
    assert status == 1 and stdout == ""
    assert stderr == "case: failed: RuntimeError: boom (at t = 0 s)\n", stderr
    assert _left(out) == []


def test_sumo_killed_mid_traci_run(tmp_path):
    """The SUMO process of a TraCI run dies (SIGKILL) at step FAULT_STEP: the run fails within
    seconds, with one line, and writes nothing."""
    path = _scenario(tmp_path, controller="tests.test_faults:KillsSumo")
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "sumo_cavoid.cli", "run", str(path), "--out", str(out),
         "--no-figures", "--backend", "traci"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("case: failed: ") and "SUMO" in lines[0], lines
    assert _left(out) == []


def test_a_full_disk_while_writing_the_time_series(tmp_path, monkeypatch, capsys):
    """The disk fills halfway through timeseries.csv: no run folder, no temporary file."""
    path = _scenario(tmp_path)
    out = tmp_path / "out"
    to_csv = pd.DataFrame.to_csv

    def full(self, target, *args, **kwargs):
        to_csv(self.head(len(self) // 2), target, *args, **kwargs)  # half of it reached disk
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    status, stdout, stderr = _run_cli(path, out, capsys)
    assert status == 1 and stdout == ""
    assert stderr.count("\n") == 1 and "No space left on device" in stderr, stderr
    assert _left(out) == []


def test_a_full_disk_keeps_the_previous_results(tmp_path, monkeypatch, capsys):
    """A rerun whose summary.json cannot be written leaves the earlier, complete run as it was."""
    path = _scenario(tmp_path)
    out = tmp_path / "out"
    assert _run_cli(path, out, capsys)[0] == 0
    before = {p.name: p.read_bytes() for p in (out / "case").iterdir()}
    write_text = Path.write_text

    def full(self, text, *args, **kwargs):
        if "summary.json" in self.name:
            write_text(self, text[: len(text) // 2], *args, **kwargs)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return write_text(self, text, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", full)
    status, stdout, stderr = _run_cli(path, out, capsys)
    assert status == 1 and stdout == ""
    assert stderr.count("\n") == 1 and "No space left on device" in stderr, stderr
    assert _left(out) == ["case"]
    assert {p.name: p.read_bytes() for p in (out / "case").iterdir()} == before


def test_write_text_and_csv_leave_no_partial_file(tmp_path, monkeypatch):
    """A file written beside the run folders (summary.csv, report.md) fails whole."""
    from sumo_cavoid.study import results

    open_ = open

    def full(self, target, *args, **kwargs):
        with open_(target, "w") as f:  # a start reached the disk, then it filled
            f.write("a,")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    with pytest.raises(OSError, match="No space"):
        results.write_csv(tmp_path / "summary.csv", pd.DataFrame({"a": [1]}))
    monkeypatch.setattr(Path, "write_text", lambda self, text, **kw: full(None, self))
    with pytest.raises(OSError, match="No space"):
        results.write_text(tmp_path / "summary.json", "{}")
    assert _left(tmp_path) == []


def test_the_output_folder_made_unwritable_mid_run(tmp_path, monkeypatch, capsys):
    from sumo_cavoid.study import lock

    if not _can_lock_out(tmp_path):
        pytest.skip("root, and chattr +i is not available here: root may write anywhere")
    path = _scenario(tmp_path, controller="tests.test_faults:LocksOut")
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.setenv(CHMOD_DIR, str(out))
    try:
        status, stdout, stderr = _run_cli(path, out, capsys)
    finally:
        let_in(str(out))
    assert status == 1 and stdout == ""
    why = os.strerror(errno.EPERM if os.geteuid() == 0 else errno.EACCES)
    assert stderr.count("\n") == 1 and why in stderr, stderr
    # nothing of the run; the lock file it could not remove is held by nobody: stale
    assert _left(out) == [lock.LOCK_FILE]
    with lock.hold(out, "run") as stale:
        assert stale["pid"] == os.getpid() and stale["command"] == "run"


def test_sumo_killed_leaves_no_process_or_connection(tmp_path):
    """In process: the dead SUMO is reaped (no zombie), its TraCI connection dropped, and
    the error says when."""
    import traci

    path = _scenario(tmp_path, controller="tests.test_faults:KillsSumo")
    with pytest.raises(traci.FatalTraCIError) as e:
        loop.run(load(path), backend="traci")
    assert e.value.__notes__ == [f"at t = {(FAULT_STEP - 1) * 0.1:g} s"]  # its next command
    assert _children("sumo") == []
    assert not any(label.startswith("sumo_cavoid-") for label in traci.connection._connections)
