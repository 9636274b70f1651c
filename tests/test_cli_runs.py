"""``sumo-cavoid run`` and ``reproduce`` as writers of a folder: one at a time (the lock of
``study.lock``, a dead writer's taken over), one failing scenario of several, and Ctrl-C
(docs/outputs.md section 5). No fixed sleeps: every wait is on a file or an output line, with a
deadline."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sumo_cavoid import cli
from sumo_cavoid.study import lock
from tests.conftest import straight_scenario

ROOT = Path(__file__).resolve().parents[1]
RUN_FILES = ["summary.json", "timeseries.csv"]  # a run's outputs with --no-figures


def _left(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir()) if out.exists() else []


def _dead_writer(out: Path, command: str) -> int:
    """A process that takes the lock of ``out`` as ``command`` and is killed holding it: the
    lock file it leaves is stale. Returns its pid."""
    code = (
        "import os, signal, sys; from pathlib import Path; from sumo_cavoid.study import lock\n"
        f"with lock.hold(Path(sys.argv[1]), {command!r}):\n"
        "    os.kill(os.getpid(), signal.SIGKILL)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code, str(out)], cwd=ROOT, timeout=60)
    assert proc.returncode == -signal.SIGKILL
    holder = json.loads((out / lock.LOCK_FILE).read_text())
    assert holder["command"] == command
    return holder["pid"]


@pytest.mark.parametrize("holder", ["batch", "run", "reproduce"])
@pytest.mark.parametrize("command", ["run", "reproduce"])
def test_run_and_reproduce_on_a_locked_folder_are_refused_in_one_line(
    tmp_path, capsys, command, holder
):
    out = tmp_path / "out"
    path = straight_scenario(tmp_path, "case", duration_s=2.0)
    argv = ["run", str(path)] if command == "run" else ["reproduce"]
    noun = {"batch": "batch", "run": "run", "reproduce": "reproduction"}[holder]
    with lock.hold(out, holder):
        host = json.loads((out / lock.LOCK_FILE).read_text())["host"]
        assert cli.main([*argv, "--out", str(out)]) == 2
        captured = capsys.readouterr()
        assert captured.out == ""
        assert captured.err.startswith(
            f"error: {out}: lock: another {noun} is writing here (pid {os.getpid()} on {host}, "
        )
        assert captured.err.endswith("; wait for it to end or stop it\n")
        assert captured.err.count("\n") == 1
        assert _left(out) == [lock.LOCK_FILE]  # nothing was written, no SUMO started
    assert _left(out) == []


@pytest.mark.sumo
def test_run_takes_over_the_lock_of_a_dead_writer(tmp_path, capsys):
    out = tmp_path / "out"
    dead = _dead_writer(out, "batch")
    path = straight_scenario(tmp_path, "case", duration_s=2.0, controller="sumo:ACC")
    assert cli.main(["run", str(path), "--out", str(out), "--no-figures"]) == 0
    captured = capsys.readouterr()
    assert captured.err.startswith(
        f"note: {out}: lock: took over the lock of a batch that is no longer running (pid {dead} "
    )
    assert captured.err.count("\n") == 1
    assert captured.out.startswith("case: collisions 0, ")
    assert _left(out) == ["case"]  # the lock went with the run
    assert _left(out / "case") == RUN_FILES


@pytest.mark.sumo
def test_one_failing_scenario_of_three_exits_1_and_the_others_are_written_whole(tmp_path, capsys):
    """The middle one raises at t = 0.3 s: its outputs are not written, the others' are, whole
    (a row per vehicle and step to the end: duration / step + 1 steps of 2 vehicles)."""
    duration_s, step_s = 2.0, 0.1
    paths = [
        straight_scenario(tmp_path, name, duration_s=duration_s, step_s=step_s, controller=c)
        for name, c in (
            ("first", "sumo:ACC"), ("bad", "tests.plugins:ExplodingLater"), ("last", "cavoid")
        )
    ]  # fmt: skip
    out = tmp_path / "out"
    assert cli.main(["run", *map(str, paths), "--out", str(out), "--no-figures"]) == 1
    captured = capsys.readouterr()
    assert captured.err == "bad: failed: RuntimeError: boom (at t = 0.3 s)\n"
    assert [line.split(":")[0] for line in captured.out.splitlines()] == ["first", "last"]
    assert _left(out) == ["first", "last"]
    import pandas as pd

    for name in ("first", "last"):
        assert _left(out / name) == RUN_FILES
        ts = pd.read_csv(out / name / "timeseries.csv")
        assert len(ts) == 2 * (round(duration_s / step_s) + 1)
        assert ts["time_s"].max() == pytest.approx(duration_s)
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["collisions"] == 0
