"""Every error path of the command line (docs/outputs.md section 5): exit status 2, exactly one
line on stderr, nothing on standard output (file descriptor 1, so a library printing past
Python's sys.stdout would show too), and nothing written. One case per kind of bad input."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest

from sumo_cavoid import cli
from sumo_cavoid.study import lock
from tests.conftest import straight_scenario, write

GOOD = "good"  # a valid scenario file, written by the fixture below
THREADS_ERROR = "error: SUMO_CAVOID_THREADS: must be a whole number of threads, got "


def _cases() -> dict[str, tuple[list[str], str]]:
    """Case -> (argv, the start of its one stderr line); ``{t}`` is the test's folder, ``{o}`` the
    output folder, which must not exist afterwards unless the case made it."""
    scheduler = "tcp://127.0.0.1:{port}"
    return {
        # bad files of each kind: scenario, study, grid
        "scenario missing": (["run", "{t}/nope.toml", "--out", "{o}"], "error: {t}/nope.toml: "),
        "scenario empty": (["run", "{t}/empty.toml", "--out", "{o}"], "error: {t}/empty.toml: "),
        "scenario not TOML": (["run", "{t}/bad.toml", "--out", "{o}"], "error: {t}/bad.toml: "),
        "scenario not UTF-8": (["run", "{t}/bin.toml", "--out", "{o}"], "error: {t}/bin.toml: "),
        "scenario bad value": (["run", "{t}/mu.toml", "--out", "{o}"], "error: {t}/mu.toml: mu: "),
        "scenario unknown key": (["run", "{t}/key.toml", "--out", "{o}"], "error: {t}/key.toml: "),
        "scenario routes as net": (
            ["run", "{t}/rou.toml", "--out", "{o}"],
            "error: {t}/rou.toml: road.net_file: ",
        ),
        # a network that reads as one, but that SUMO refuses: SUMO's own message
        "scenario net SUMO refuses": (
            ["run", "{t}/refused.toml", "--out", "{o}"],
            "error: {t}/refused.toml: road.net_file: SUMO cannot load it: Attribute 'type' in "
            "definition of junction 'end' is not a valid node type.;",
        ),
        "scenario a directory": (["run", "{t}", "--out", "{o}"], "error: {t}: "),
        "two scenarios one name": (
            ["run", "{t}/good.toml", "{t}/good.toml", "--out", "{o}"],
            "error: good: name: ",
        ),
        "study bad": (["run", "{t}/study.toml", "--out", "{o}"], "error: {t}/study.toml: "),
        "grid given to run": (
            ["run", "{t}/grid_mu.toml", "--out", "{o}"],
            "error: {t}/grid_mu.toml: grid: this is a batch grid: sumo-cavoid batch FILE",
        ),
        "scenario net is a directory": (
            ["run", "{t}/dirnet.toml", "--out", "{o}"],
            "error: {t}/dirnet.toml: road.net_file: is a directory: empty_dir",
        ),
        "grid missing": (["batch", "{t}/nope.toml", "--out", "{o}"], "error: {t}/nope.toml: "),
        "grid bad key": (["batch", "{t}/grid_key.toml", "--out", "{o}"], "error: {t}/grid_key"),
        "grid with a seed twice": (
            ["batch", "{t}/grid_dup.toml", "--out", "{o}"],
            "error: {t}/grid_dup.toml: scenarios: two variants would write the same output name "
            "'good__seed=0'",
        ),
        "grid bad variant": (
            ["batch", "{t}/grid_mu.toml", "--out", "{o}"],
            "error: {t}/grid_mu.toml: grid: ",
        ),
        # bad options
        "no command": ([], "error: "),
        "unknown command": (["fly"], "error: "),
        "unknown option": (["run", "{t}/good.toml", "--out", "{o}", "--fast"], "error: "),
        "run without --out": (["run", "{t}/good.toml"], "error: "),
        "run without a file": (["run", "--out", "{o}"], "error: "),
        "bad backend": (["run", "{t}/good.toml", "--out", "{o}", "--backend", "x"], "error: "),
        "workers 0": (["batch", "{t}/grid.toml", "--out", "{o}", "--workers", "0"], "error: "),
        "workers text": (["reproduce", "--out", "{o}", "--workers", "two"], "error: "),
        # bad output folders and documents
        "out is a file": (["run", "{t}/good.toml", "--out", "{t}/good.toml"], "error: {t}/good"),
        "out under a file": (
            ["run", "{t}/good.toml", "--out", "{t}/good.toml/o"],
            "error: {t}/good.toml/o: --out: ",
        ),
        "out holds foreign files": (
            ["run", "{t}/good.toml", "--out", "{t}/mine"],
            "error: {t}/mine/good: name: ",
        ),
        "reproduce out is a file": (["reproduce", "--out", "{t}/good.toml"], "error: {t}/good"),
        "reproduce docs missing": (
            ["reproduce", "--out", "{o}", "--docs", "{t}/nope.md"],
            "error: {t}/nope.md: docs: ",
        ),
        "bench docs without block": (
            ["bench", "--docs", "{t}/good.toml"],
            "error: {t}/good.toml: docs: ",
        ),
        "report missing": (["report", "{o}"], "error: {o}: "),
        "report empty": (["report", "{t}/empty_dir"], "error: {t}/empty_dir: "),
        # a folder another writer holds
        "run locked": (["run", "{t}/good.toml", "--out", "{t}/locked"], "error: {t}/locked: lock"),
        "batch locked": (["batch", "{t}/grid.toml", "--out", "{t}/locked"], "error: {t}/locked"),
        "reproduce locked": (["reproduce", "--out", "{t}/locked"], "error: {t}/locked: lock: "),
        # no display, no scheduler
        "gui without display": (
            ["run", "{t}/good.toml", "--out", "{o}", "--gui"],
            "error: --gui: no display",
        ),
        "scheduler refused": (
            ["batch", "{t}/grid.toml", "--out", "{o}", "--scheduler", scheduler],
            f"error: {scheduler}: --scheduler: cannot connect: ",
        ),
        "scheduler bad address": (
            ["batch", "{t}/grid.toml", "--out", "{o}", "--scheduler", "nowhere"],
            "error: nowhere: --scheduler: ",
        ),
    }


CASES = _cases()


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    t = tmp_path_factory.mktemp("errors")
    good = straight_scenario(t, GOOD, duration_s=2.0)
    text = good.read_text()
    (t / "empty.toml").write_text("")
    (t / "bad.toml").write_text("duration_s = = 3\n")
    (t / "bin.toml").write_bytes(b"\xff\xfe\x00duration_s")
    (t / "mu.toml").write_text(text.replace("mu = 0.9", "mu = -1.0"))
    (t / "key.toml").write_text("speed_of_light = 3e8\n" + text)
    (t / "routes.net.xml").write_text('<routes>\n  <vType id="car"/>\n</routes>\n')
    (t / "rou.toml").write_text(
        text.replace(
            'kind = "straight"\nlanes = 2\nlane_width_m = 4.0\nlength_m = 3000.0',
            'kind = "net"\nnet_file = "routes.net.xml"\nroute = ["road"]',
        )
    )
    net = Path(__file__).resolve().parents[1] / "networks" / "straight.net.xml"
    (t / "refused.net.xml").write_text(net.read_text().replace('"dead_end"', '"garbage"'))
    (t / "refused.toml").write_text(
        text.replace(
            'kind = "straight"\nlanes = 2\nlane_width_m = 4.0\nlength_m = 3000.0',
            'kind = "net"\nnet_file = "refused.net.xml"\nroute = ["road"]',
        )
    )
    (t / "dirnet.toml").write_text(
        text.replace(
            'kind = "straight"\nlanes = 2\nlane_width_m = 4.0\nlength_m = 3000.0',
            'kind = "net"\nnet_file = "empty_dir"\nroute = ["road"]',
        )
    )
    write(t, "study", '[sumo]\nconfig = "nowhere.sumocfg"\n')
    write(t, "grid", f'scenarios = ["{GOOD}.toml"]\n')
    write(t, "grid_key", f'scenarios = ["{GOOD}.toml"]\nsweep = 1\n')
    write(t, "grid_dup", f'scenarios = ["{GOOD}.toml"]\nseeds = [0, 0]\n')
    write(t, "grid_mu", f'scenarios = ["{GOOD}.toml"]\n[grid]\nmu = [0.5, -3.0]\n')
    (t / "mine" / GOOD).mkdir(parents=True)
    (t / "mine" / GOOD / "notes.txt").write_text("mine\n")
    (t / "empty_dir").mkdir()
    return t


def _state(t: Path) -> dict[str, bytes | None]:
    return {
        str(p.relative_to(t)): (p.read_bytes() if p.is_file() else None)
        for p in sorted(t.rglob("*"))
    }


@pytest.mark.parametrize("case", list(CASES))
def test_an_error_is_one_line_on_stderr_and_nothing_on_stdout(folder, case, capfd, monkeypatch):
    argv, start = CASES[case]
    with socket.socket() as free:  # a port nobody listens on
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    fill = {"t": str(folder), "o": str(folder / "out"), "port": str(port)}
    argv = [a.format(**fill) for a in argv]
    start = start.format(**fill)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")  # where a display is needed at all
    if case == "scheduler refused" or case == "scheduler bad address":
        pytest.importorskip("distributed")
    before = _state(folder)
    holder = lock.hold(folder / "locked", "batch") if "locked" in case else None
    if holder is not None:
        holder.__enter__()
        before = _state(folder)
    capfd.readouterr()
    try:
        try:
            status = cli.main(argv)
        except SystemExit as e:  # argparse's errors
            status = e.code
        captured = capfd.readouterr()
        assert (status, captured.out) == (2, ""), captured
        assert captured.err.count("\n") == 1 and captured.err.endswith("\n"), captured.err
        assert captured.err.startswith(start), captured.err
        assert _state(folder) == before  # nothing written, nothing removed
    finally:
        if holder is not None:
            holder.__exit__(None, None, None)


@pytest.mark.parametrize("value", ["two", "0", "-1", "1.5"])
def test_a_bad_thread_count_in_the_environment_is_one_line(folder, value, capfd, monkeypatch):
    """``SUMO_CAVOID_THREADS`` (docs/performance.md, "Threads") is checked before anything runs."""
    monkeypatch.setenv("SUMO_CAVOID_THREADS", value)
    before = _state(folder)
    capfd.readouterr()
    status = cli.main(["run", str(folder / f"{GOOD}.toml"), "--out", str(folder / "out")])
    captured = capfd.readouterr()
    assert (status, captured.out) == (2, "")
    assert captured.err == f"{THREADS_ERROR}{value!r}\n"
    assert _state(folder) == before


@pytest.mark.parametrize(
    "case", ["scenario bad value", "gui without display", "run locked", "bad thread count"]
)
def test_the_same_through_a_process(folder, case):
    """A sample as a user meets it: the installed entry point's interpreter, a fresh process
    (where nothing is imported yet: the thread count is checked before the planner reads it)."""
    import os
    import subprocess

    argv, start = CASES.get(case, (["run", "{t}/good.toml", "--out", "{o}"], THREADS_ERROR))
    fill = {"t": str(folder), "o": str(folder / "out"), "port": "1"}
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    if case == "bad thread count":
        env["SUMO_CAVOID_THREADS"] = "two"
    root = Path(__file__).resolve().parents[1]
    with lock.hold(folder / "locked", "batch"):
        before = _state(folder)
        proc = subprocess.run(
            [sys.executable, "-m", "sumo_cavoid.cli", *(a.format(**fill) for a in argv)],
            cwd=root, env={**env, "PYTHONPATH": str(root)}, capture_output=True, text=True,
            timeout=120,
        )  # fmt: skip
        assert _state(folder) == before
    assert (proc.returncode, proc.stdout) == (2, ""), proc
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(start.format(**fill))
