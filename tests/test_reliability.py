"""Batches that survive ``kill -9``, one writer per output folder, and resume that notices changed
inputs (docs/studies.md section 4). No fixed sleeps: every wait is on a file or a process, with a
deadline."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sumo_cavoid import cli
from sumo_cavoid.controllers import Command, Observation
from sumo_cavoid.scenario import load
from sumo_cavoid.study import batch, lock
from tests.conftest import straight_scenario, write

ROOT = Path(__file__).resolve().parents[1]
NETWORKS = ROOT / "networks"
HOLD_DIR = "SUMO_CAVOID_TEST_HOLD_DIR"


class Holding:
    """A plug-in that, in its first step, writes its process id to ``$HOLD_DIR/NAME.started``
    and waits until ``$HOLD_DIR/release`` exists: a run that is surely in flight when the test
    kills its batch. Then it holds its speed."""

    def __init__(self, scenario, ids) -> None:
        self.n, self.name, self.held = len(ids), scenario.name, False

    def step(self, obs: Observation) -> Command:
        if not self.held:
            hold = Path(os.environ[HOLD_DIR])
            tmp = hold / f".{self.name}.{os.getpid()}"
            tmp.write_text(str(os.getpid()))
            os.replace(tmp, hold / f"{self.name}.started")
            wait_for(lambda: (hold / "release").exists(), 60.0, "the test to release the run")
            self.held = True
        return Command(np.zeros(self.n))


def wait_for(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited {timeout_s:g} s for {what}")
        time.sleep(0.02)


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie no longer does)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def grid(tmp_path: Path, controllers: list[str], seeds=(0, 1), base_fields=None) -> Path:
    fields = {"duration_s": 3.0, "controller": "sumo:ACC", "actuation": "ideal"}
    straight_scenario(tmp_path, "base", **{**fields, **(base_fields or {})})
    values = ", ".join(f'"{c}"' for c in controllers)
    text = (
        f'scenarios = ["base.toml"]\nseeds = {list(seeds)}\n[grid]\n"ego.controller" = [{values}]\n'
    )
    return write(tmp_path, "grid", text)


@pytest.mark.sumo
def test_a_batch_killed_with_sigkill_takes_its_workers_and_resumes_exactly_the_rest(
    tmp_path, monkeypatch, capsys
):
    import tempfile

    hold, tmp = tmp_path / "hold", tmp_path / "tmp"
    hold.mkdir(), tmp.mkdir()
    monkeypatch.setenv(HOLD_DIR, str(hold))
    monkeypatch.setenv("TMPDIR", str(tmp))  # the killed batch's temporary folder
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))  # and the resuming one's
    g = grid(tmp_path, ["sumo:ACC", "tests.test_reliability:Holding", "never_brake"])
    jobs = batch.expand(g)
    names = [j.name for j in jobs]
    acc, holding, rest = names[:2], names[2:4], names[4:]
    assert all("ACC" in n for n in acc) and all("Holding" in n for n in holding)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "sumo_cavoid.cli", "batch", str(g), "--out", str(out),
           "--workers", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        # the two ACC runs finished, both workers are in a Holding run, two runs wait
        started = [hold / f"{n}.started" for n in holding]
        wait_for(lambda: all(p.exists() for p in started), 60.0, "both Holding runs to start")
    except BaseException:
        proc.kill()
        raise
    workers = [int(p.read_text()) for p in started]
    assert proc.pid not in workers and all(alive(w) for w in workers)
    done = {n: (out / n / "summary.json").stat().st_mtime_ns for n in acc}
    proc.send_signal(signal.SIGKILL)
    # the workers hold the batch's stderr too: it ends only when they are gone
    _, err = proc.communicate(timeout=15)
    wait_for(lambda: not any(alive(w) for w in workers), 10.0, "the workers to end")
    assert proc.returncode == -signal.SIGKILL
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
    assert not (out / "summary.csv").exists()  # the batch never got to write it
    assert (out / lock.LOCK_FILE).exists()  # left by the dead batch: stale
    assert len(list(tmp.glob("sumo_cavoid-workers-*/*/sumo_cavoid-*"))) == 2  # its runs' SUMO files
    # what a kill in the middle of publishing a run (or the table) leaves behind
    (out / f".{rest[0]}.tmp-k9").mkdir()
    (out / f".{rest[0]}.tmp-k9" / "summary.json").write_text("{}")
    (out / ".summary.csv.tmp-99999").write_text("scenario\n")

    (hold / "release").touch()
    capsys.readouterr()
    assert cli.main(["batch", str(g), "--out", str(out), "--workers", "2", "--resume"]) == 0
    captured = capsys.readouterr()
    printed = captured.out.splitlines()
    assert sorted(line.split("]")[0] for line in printed[:-1]) == [f"[{i}/4" for i in (1, 2, 3, 4)]
    assert {line.split("] ")[1].split(":")[0] for line in printed[:-1]} == {*holding, *rest}
    assert printed[-1] == f"6 runs, 0 failed: {out / 'summary.csv'}"
    assert captured.err.startswith(f"note: {out}: lock: took over the lock of a batch that is no")
    assert f"pid {proc.pid} " in captured.err and captured.err.count("\n") == 1
    table = pd.read_csv(out / "summary.csv")
    assert list(table["scenario"]) == names  # every run once, in the grid's order
    assert list(table["status"]) == ["ok"] * 6
    assert list(table["resumed"]) == [True, True, False, False, False, False]
    assert {n: (out / n / "summary.json").stat().st_mtime_ns for n in acc} == done
    # nothing else: no lock, no temporary file or directory, here or in the temporary folder
    assert sorted(p.name for p in out.iterdir()) == sorted([*names, "summary.csv"])
    assert list(tmp.iterdir()) == []
    for n in names:
        assert sorted(p.name for p in (out / n).iterdir()) == [
            "run.json", "summary.json", "timeseries.csv"
        ]  # fmt: skip


def test_a_second_batch_on_a_locked_folder_is_refused_in_one_line(tmp_path, capsys):
    g = grid(tmp_path, ["sumo:ACC"], seeds=[0])
    out = tmp_path / "out"
    with lock.hold(out) as stale:
        assert stale is None
        assert cli.main(["batch", str(g), "--out", str(out)]) == 2
        captured = capsys.readouterr()
        host = json.loads((out / lock.LOCK_FILE).read_text())["host"]
        assert captured.err.startswith(
            f"error: {out}: lock: another batch is writing here (pid {os.getpid()} on {host}, "
        )
        assert captured.err.count("\n") == 1 and captured.out == ""
        assert sorted(p.name for p in out.iterdir()) == [lock.LOCK_FILE]
    assert not out.exists() or not any(out.iterdir())  # the lock goes with its holder


def test_a_lock_nobody_holds_is_taken_over(tmp_path):
    dead = {"pid": 2**22 + 1, "host": "elsewhere", "started": 0.0}
    (tmp_path / lock.LOCK_FILE).write_text(json.dumps(dead))
    with lock.hold(tmp_path) as stale:
        assert stale == dead
        mine = json.loads((tmp_path / lock.LOCK_FILE).read_text())
        assert mine["pid"] == os.getpid()
    assert not (tmp_path / lock.LOCK_FILE).exists()


def test_the_digest_is_of_the_resolved_scenario_and_the_files_it_reads(tmp_path):
    explicit = straight_scenario(tmp_path, "a", duration_s=3.0)
    implicit = tmp_path / "b.toml"
    # the same scenario with mu and step_s left to their defaults (0.9, 0.1), and a comment
    implicit.write_text(
        "# the same run\n" + explicit.read_text().replace("step_s = 0.1\n", "").replace(
            "mu = 0.9\n", ""
        )
    )  # fmt: skip
    a, b = load(explicit), load(implicit, {"name": "a"})
    assert batch.digest(a) == batch.digest(b)
    assert batch.digest(load(explicit, {"mu": 0.4})) != batch.digest(a)
    assert batch.digest(load(explicit, {"controller.t_h_s": 1.7})) != batch.digest(a)

    net = tmp_path / "my.net.xml"
    shutil.copy(NETWORKS / "straight.net.xml", net)
    text = explicit.read_text().replace(
        'kind = "straight"\nlanes = 2\nlane_width_m = 4.0\nlength_m = 3000.0',
        'kind = "net"\nnet_file = "my.net.xml"\nroute = ["road"]',
    )
    assert 'kind = "net"' in text
    on_net = write(tmp_path, "n", text)
    before = batch.digest(load(on_net))
    net.write_text(net.read_text() + "<!-- touched -->\n")
    assert batch.digest(load(on_net)) != before


@pytest.mark.sumo
def test_resume_reruns_and_names_the_runs_whose_inputs_changed(tmp_path, capsys):
    g = grid(tmp_path, ["sumo:ACC"], seeds=[0, 1])
    out = tmp_path / "out"
    names = [j.name for j in batch.expand(g)]
    assert cli.main(["batch", str(g), "--out", str(out), "--workers", "1"]) == 0
    meta = json.loads((out / names[0] / "run.json").read_text())
    assert meta == {"scenario_digest": batch.expand(g)[0].digest, "version": batch.tool_version()}
    # nothing changed: nothing runs
    capsys.readouterr()
    assert cli.main(["batch", str(g), "--out", str(out), "--resume"]) == 0
    captured = capsys.readouterr()
    assert captured.out == f"2 runs, 0 failed: {out / 'summary.csv'}\n" and captured.err == ""
    # mu 0.9 -> 0.4 in the base scenario: both runs are stale
    base = tmp_path / "base.toml"
    base.write_text(base.read_text().replace("mu = 0.9", "mu = 0.4"))
    # and one ran with another version of the tool (after the edit: its digest is current)
    assert cli.main(["batch", str(g), "--out", str(out), "--resume", "--workers", "1"]) == 0
    captured = capsys.readouterr()
    assert captured.err.splitlines() == [
        f"{n}: runs again: its scenario changed since it ran (or a file it reads did)"
        for n in names
    ]
    assert [line.split("]")[0] for line in captured.out.splitlines()[:-1]] == ["[1/2", "[2/2"]
    table = pd.read_csv(out / "summary.csv")
    assert list(table["status"]) == ["ok", "ok"] and not table["resumed"].any()
    assert table["mu"].tolist() == [0.4, 0.4]
    run_json = out / names[1] / "run.json"
    run_json.write_text(json.dumps({**json.loads(run_json.read_text()), "version": "0.0.1"}))
    assert cli.main(["batch", str(g), "--out", str(out), "--resume", "--workers", "1"]) == 0
    captured = capsys.readouterr()
    assert captured.err == (
        f"{names[1]}: runs again: it ran with sumo-cavoid 0.0.1, this is {batch.tool_version()}\n"
    )
    assert list(pd.read_csv(out / "summary.csv")["resumed"]) == [True, False]


# Fail fast: each bad input is one line on stderr, exit 2, nothing on stdout, nothing written.


def fail_fast(capsys, argv: list[str], out: Path) -> str:
    start = time.monotonic()
    assert cli.main(argv) == 2
    assert time.monotonic() - start < 10.0
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1, captured
    assert not out.exists()
    return captured.err


ROUTES = '<routes>\n  <vType id="car"/>\n</routes>\n'
NET_ROAD = 'kind = "net"\nnet_file = "{net}"\nroute = ["road"]'
STRAIGHT_ROAD = 'kind = "straight"\nlanes = 2\nlane_width_m = 4.0\nlength_m = 3000.0'


@pytest.mark.parametrize(
    ("case", "expected"),
    [
        ("empty", "file: is empty"),
        ("comments_only", "file: is empty"),
        (
            "os.path:join",
            "ego.controller: controller 'os.path:join' is a function that does not "
            "declare it returns a controller; annotate it",
        ),
        ("os:path", "ego.controller: controller 'os:path' is a module, not a controller class"),
        (
            "sumo_cavoid.control.interface:Command",
            "ego.controller: controller 'sumo_cavoid.control.interface:Command' is a class "
            "without a step method",
        ),
        (
            "builtins:len",
            "ego.controller: controller 'builtins:len' cannot be called as factory(scenario, ids)",
        ),
        (
            "routes_as_net",
            "road.net_file: not a SUMO network (its root element is <routes>, not <net>)",
        ),
        (
            "empty_net",
            "road.net_file: not a SUMO network (unreadable XML: no element found: line 1, "
            "column 0)",
        ),
    ],
)
def test_bad_inputs_fail_fast_in_one_line(tmp_path, capsys, case, expected):
    path = straight_scenario(tmp_path, "s", duration_s=3.0)
    if case == "empty":
        path.write_text("")
    elif case == "comments_only":
        path.write_text("# a scenario, one day\n\n")
    elif ":" in case:
        path.write_text(path.read_text().replace('controller = "cavoid"', f'controller = "{case}"'))
    else:
        (tmp_path / "my.net.xml").write_text(ROUTES if case == "routes_as_net" else "")
        path.write_text(path.read_text().replace(STRAIGHT_ROAD, NET_ROAD.format(net="my.net.xml")))
    out = tmp_path / "out"
    err = fail_fast(capsys, ["run", str(path), "--out", str(out)], out)
    assert err.startswith(f"error: {path}: {expected}"), err


def test_controller_factories_are_inspected_not_called():
    from sumo_cavoid.control import registry

    assert registry.plugin_problem("sumo_cavoid.control.cavoid:from_scenario") is None  # -> Cavoid
    assert registry.plugin_problem("tests.test_reliability:Holding") is None  # a class with step
    assert registry.plugin_problem("tests.test_reliability:annotated") is None
    assert "does not declare" in registry.plugin_problem("tests.test_reliability:unannotated")


def annotated(scenario, ids) -> Holding:
    raise AssertionError("a factory is not called when the file is loaded")


def unannotated(scenario, ids):
    raise AssertionError("a factory is not called when the file is loaded")


def test_gui_without_a_display_fails_at_once(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    path = straight_scenario(tmp_path, "s", duration_s=3.0)
    out = tmp_path / "out"
    err = fail_fast(capsys, ["run", str(path), "--gui", "--out", str(out)], out)
    assert err == (
        "error: --gui: no display to open sumo-gui on (DISPLAY and WAYLAND_DISPLAY are unset); "
        "run without --gui\n"
    )


def test_a_port_where_no_scheduler_answers_fails_within_the_timeout(tmp_path, capsys):
    """Something listens but says nothing: a Dask Client would wait for ever."""
    pytest.importorskip("distributed")
    import socket
    import threading

    from sumo_cavoid.scenario import ScenarioError

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(8)
        accepted = []
        threading.Thread(target=lambda: accepted.append(server.accept()), daemon=True).start()
        address = f"tcp://127.0.0.1:{server.getsockname()[1]}"
        start = time.monotonic()
        with pytest.raises(ScenarioError) as e:
            batch.connect(address, timeout_s=1.0)
        assert time.monotonic() - start < 5.0
    assert str(e.value) == (
        f"{address}: --scheduler: cannot connect: no Dask scheduler answered within 1 s"
    )


@pytest.mark.sumo
def test_a_worker_killed_with_sigkill_leaves_no_sumo_temporary_folder(tmp_path, monkeypatch):
    """SUMO's route and SSM files of the killed run are in a folder the batch removes."""
    import tempfile

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))  # the batch's, and so its workers'
    g = grid(tmp_path, ["sumo:ACC", "tests.plugins:KillsItself"], seeds=[0])
    table = batch.run_batch(batch.expand(g), tmp_path / "out", workers=1)
    assert list(table["status"]) == ["ok", "failed"]
    assert table["error"].iloc[1] == f"worker died: exit code {-signal.SIGKILL}"
    assert list(tmp.iterdir()) == []
