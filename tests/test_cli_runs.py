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
import time
from pathlib import Path

import pytest

from sumo_cavoid import cli
from sumo_cavoid.study import lock
from tests.conftest import straight_scenario

ROOT = Path(__file__).resolve().parents[1]
RUN_FILES = {"summary.json", "timeseries.csv"}  # a run's outputs with --no-figures, at least


def _whole(run: Path) -> bool:
    """A published run folder: its outputs there, nothing half-written (no temporary name)."""
    names = _left(run)
    return RUN_FILES <= set(names) and not any(n.startswith(".") for n in names)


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
    assert _whole(out / "case")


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
        assert _whole(out / name)
        ts = pd.read_csv(out / name / "timeseries.csv")
        assert len(ts) == 2 * (round(duration_s / step_s) + 1)
        assert ts["time_s"].max() == pytest.approx(duration_s)
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["collisions"] == 0


def test_run_plans_in_a_thread_per_cpu_unless_the_environment_says(tmp_path, monkeypatch):
    """``run`` has the machine to itself: plan() in one thread per CPU the process may use;
    ``SUMO_CAVOID_THREADS``, when set, is what it says (docs/performance.md, "Threads"); the
    library's count comes back after."""
    from sumo_cavoid.control import cavoid, planner
    from sumo_cavoid.run.process import cpus

    seen = set()
    plan = cavoid.plan

    def spy(*args, **kwargs):
        seen.add(planner._THREADS[0])
        return plan(*args, **kwargs)

    monkeypatch.setattr(cavoid, "plan", spy)
    monkeypatch.setattr(planner, "_THREADS", [5])
    path = straight_scenario(tmp_path, "one", duration_s=0.5, step_s=0.1, controller="cavoid")
    for env, expected in ((None, cpus()), ("1", 1), ("3", 3), ("  ", cpus())):
        seen.clear()
        if env is None:
            monkeypatch.delenv("SUMO_CAVOID_THREADS", raising=False)
        else:
            monkeypatch.setenv("SUMO_CAVOID_THREADS", env)
        out = tmp_path / f"out{len(env or '')}{env}"
        assert cli.main(["run", str(path), "--out", str(out), "--no-figures"]) == 0
        assert seen == {expected}
        assert planner._THREADS[0] == 5


# Ctrl-C: SIGINT to the command's process group, as a terminal sends it.


def _start(argv: list[str], env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sumo_cavoid.cli", *argv], cwd=ROOT, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, start_new_session=True, env={**os.environ, **env},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip


def _read_until(proc: subprocess.Popen, done, timeout_s: float) -> str:
    """What ``proc`` printed to stdout up to the first line that ``done(line)``, read as it
    comes; kills it and raises after ``timeout_s``."""
    import selectors

    deadline = time.monotonic() + timeout_s
    text = b""
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while not any(done(line) for line in text.decode().splitlines(keepends=True)
                      if line.endswith("\n")):  # fmt: skip
            left = deadline - time.monotonic()
            chunk = os.read(proc.stdout.fileno(), 65536) if left > 0 and sel.select(left) else b""
            if not chunk:
                proc.kill()
                proc.communicate()
                raise TimeoutError(f"waited {timeout_s:g} s for a line; got {text!r}")
            text += chunk
    return text.decode()


def _sumo_temporaries(tmp: Path) -> list[str]:
    return sorted(p.name for p in tmp.glob("sumo_cavoid-*"))


@pytest.mark.sumo
def test_an_interrupted_run_exits_130_and_writes_nothing_of_the_run_in_flight(tmp_path):
    """The first scenario finished, the second is in flight (a plug-in waits in its first step
    until the test releases it, which it never does): Ctrl-C ends the run at once."""
    from tests.test_reliability import HOLD_DIR, wait_for

    hold, tmp = tmp_path / "hold", tmp_path / "tmp"
    hold.mkdir(), tmp.mkdir()
    done = straight_scenario(tmp_path, "done", duration_s=2.0, controller="sumo:ACC")
    held = straight_scenario(
        tmp_path, "held", duration_s=2.0, controller="tests.test_reliability:Holding"
    )
    out = tmp_path / "out"
    proc = _start(
        ["run", str(done), str(held), "--out", str(out), "--no-figures"],
        {HOLD_DIR: str(hold), "TMPDIR": str(tmp)},
    )
    try:
        wait_for(lambda: (hold / "held.started").exists(), 60.0, "the second run to start")
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    assert _left(out) == [lock.LOCK_FILE, "done"]
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert stderr.decode() == "held: interrupted; its outputs were not written\n"
    assert stdout.decode().startswith("done: collisions 0, ") and stdout.count(b"\n") == 1
    assert _left(out) == ["done"]  # no lock, no temporary folder of the run in flight
    assert _whole(out / "done")
    assert _sumo_temporaries(tmp) == []  # SUMO's files of both runs went with them


@pytest.mark.sumo
def test_an_interrupted_reproduce_exits_130_and_keeps_only_whole_runs(tmp_path):
    """Interrupted once its first run is done (its progress line printed), on a folder whose
    lock a dead reproduction left: the lock is taken over, and after Ctrl-C the folder holds
    the finished runs, whole, and nothing else (no lock, no report, no temporary folder)."""
    out, tmp = tmp_path / "out", tmp_path / "tmp"
    tmp.mkdir()
    dead = _dead_writer(out, "reproduce")
    proc = _start(["reproduce", "--out", str(out), "--workers", "2"], {"TMPDIR": str(tmp)})
    printed = _read_until(proc, lambda line: line.startswith("[1/12] "), 300.0)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    note, *rest = stderr.decode().splitlines()
    assert note.startswith(
        f"note: {out}: lock: took over the lock of a reproduction that is no longer running "
        f"(pid {dead} "
    )
    assert rest == ["interrupted: finished outputs are kept"]
    finished = [
        line.split("] ")[1].split(":")[0] for line in (printed + stdout.decode()).splitlines()
    ]
    assert 1 <= len(finished) < 12 and all(": ok (" in line for line in printed.splitlines())
    # a run that ended as Ctrl-C came is whole, whether its line was printed or not
    kept = _left(out)
    assert set(finished) <= set(kept) and len(kept) < 12
    for name in kept:
        assert _whole(out / name)
    assert _sumo_temporaries(tmp) == []


@pytest.mark.sumo
def test_a_non_finite_command_fails_the_run_instead_of_handing_the_vehicle_to_sumo(
    tmp_path, capsys
):
    """SUMO ignores a NaN setSpeed and drives the vehicle with its own model: the run would
    look fine. It fails at the step the plug-in's NaN came, and writes nothing."""
    path = straight_scenario(tmp_path, "nan", duration_s=2.0, controller="tests.plugins:NaNLater")
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--no-figures"]) == 1
    err = capsys.readouterr().err
    assert err == (
        "nan: failed: ValueError: the controller commanded a non-finite acceleration (nan) "
        "for 'ego' (at t = 0.3 s)\n"
    )
    assert _left(out) == []


@pytest.mark.sumo
def test_a_scalar_command_drives_every_vehicle_alike(tmp_path):
    """A plug-in's Command may be one value for all its vehicles: the ego holds its speed."""
    path = straight_scenario(
        tmp_path, "scalar", duration_s=2.0, controller="tests.plugins:ScalarHold"
    )
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--no-figures"]) == 0
    import pandas as pd

    ts = pd.read_csv(out / "scalar" / "timeseries.csv")
    ego = ts[ts["vehicle"] == "ego"]
    assert ego["speed_mps"].max() - ego["speed_mps"].min() < 1e-6
