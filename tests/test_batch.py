"""Batches: grid expansion and validation, local processes, resume, failed runs, and Dask."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd
import pytest

from sumo_cavoid import cli
from sumo_cavoid.study import batch
from tests.conftest import straight_scenario, write


def grid_file(tmp_path, base, grid: str = "", extra: str = ""):
    return write(tmp_path, "grid", f'scenarios = ["{base.name}"]\n{extra}\n[grid]\n{grid}\n')


def test_grid_expands_to_the_cartesian_product(tmp_path):
    base = straight_scenario(tmp_path, "base", duration_s=5.0)
    g = grid_file(
        tmp_path,
        base,
        '"ego.speed_kmh" = [72.0, 108.0]\n"controller.t_h_s" = [1.2, 2.0]',
        "seeds = [0, 1]",
    )
    jobs = batch.expand(g)
    assert len(jobs) == 8
    assert jobs[0].name == "base__speed_kmh=72.0__t_h_s=1.2__seed=0"
    assert len({j.name for j in jobs}) == 8
    # each job's overrides reach the scenario it runs
    from sumo_cavoid.scenario import load

    sc = load(jobs[-1].path, dict(jobs[-1].overrides))
    assert (sc.ego.speed_kmh, sc.planner.t_h_s, sc.seed) == (108.0, 2.0, 1)
    assert sc.name == jobs[-1].name == "base__speed_kmh=108.0__t_h_s=2.0__seed=1"


def test_a_bad_variant_is_named_before_anything_runs(tmp_path, capsys):
    base = straight_scenario(tmp_path, "base", duration_s=5.0)
    g = grid_file(tmp_path, base, '"ego.speed_kmh" = [72.0, -5.0]')
    out = tmp_path / "out"
    assert cli.main(["batch", str(g), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"error: {g}: grid: base__speed_kmh=-5.0: ego.speed_kmh: must be between")
    assert not out.exists()


@pytest.mark.sumo
def test_local_batch_keeps_failed_runs_and_resumes(tmp_path, capsys):
    base = straight_scenario(tmp_path, "base", duration_s=5.0, controller="sumo:ACC")
    # tests.plugins:Exploding raises in its first step: that run fails, the others finish.
    # tests.plugins:Dying kills its worker process: that run fails, and only that one.
    g = grid_file(
        tmp_path,
        base,
        '"ego.controller" = ["sumo:ACC", "never_brake", "tests.plugins:Exploding", '
        '"tests.plugins:Dying"]',
    )
    out = tmp_path / "out"
    assert cli.main(["batch", str(g), "--out", str(out), "--workers", "2"]) == 1
    table = pd.read_csv(out / "summary.csv")
    assert list(table["scenario"]) == [j.name for j in batch.expand(g)]
    assert list(table["status"]) == ["ok", "ok", "failed", "failed"]
    assert "RuntimeError: boom" in table["error"].iloc[2]
    assert "worker died" in table["error"].iloc[3]
    assert (
        json.loads((out / "base__controller=sumo-ACC" / "summary.json").read_text())["collisions"]
        == 0
    )
    # Resume: the finished runs are not run again (their outputs stay untouched).
    done = out / "base__controller=never_brake" / "summary.json"
    mtime = done.stat().st_mtime_ns
    capsys.readouterr()
    assert cli.main(["batch", str(g), "--out", str(out), "--resume"]) == 1
    assert done.stat().st_mtime_ns == mtime
    printed = capsys.readouterr().out.splitlines()
    assert [line.split("]")[0] for line in printed[:-1]] == ["[1/2", "[2/2"]  # 2 runs left
    table = pd.read_csv(out / "summary.csv")
    assert list(table["status"]) == ["ok", "ok", "failed", "failed"]
    assert list(table["resumed"]) == [True, True, False, False]
    assert list(table.columns[:4]) == ["scenario", "status", "resumed", "error"]
    # `report` on the batch's directory keeps the failed run and its error in summary.csv, and
    # (no paper runs here) reports the runs with the fleet's figures, without claims
    capsys.readouterr()
    assert cli.main(["report", str(out)]) == 0
    assert "no claims" in capsys.readouterr().out
    md = (out / "report.md").read_text()
    assert md.splitlines()[1] == "# Runs in out" and "## Claims" not in md and "fleet TET [s]" in md
    assert "2 runs finished, 2 failed" in md
    assert not (out / "claims.json").exists() and not (out / "figures").exists()
    assert (out / "report.html").read_text().count("<tr><td>base__controller=") == 2
    table = pd.read_csv(out / "summary.csv").set_index("scenario")
    assert table.loc["base__controller=tests.plugins-Exploding", "status"] == "failed"
    assert "RuntimeError: boom" in table.loc["base__controller=tests.plugins-Exploding", "error"]
    assert set(table.index) == {j.name for j in batch.expand(g)}


@pytest.mark.sumo
def test_dask_cluster_runs_the_batch(tmp_path):
    distributed = pytest.importorskip("distributed")
    base = straight_scenario(tmp_path, "base", duration_s=5.0, controller="sumo:ACC")
    jobs = batch.expand(grid_file(tmp_path, base, '"ego.speed_kmh" = [60.0, 72.0]'))
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=2, processes=True, dashboard_address=None
    ) as cluster:
        table = batch.run_batch(jobs, tmp_path / "out", scheduler=cluster.scheduler_address)
    assert list(table["status"]) == ["ok", "ok"]
    assert (table["collisions"] == 0).all()


@pytest.mark.parametrize(
    ("address", "message"),
    [
        ("not a url", "missing port number"),
        ("foo://x:1", "unknown address scheme 'foo'"),
        ("tcp://127.0.0.1:1", "Connection refused"),
    ],
)
def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(
    tmp_path, capsys, address, message
):
    pytest.importorskip("distributed")
    base = straight_scenario(tmp_path, "base", duration_s=5.0)
    g = grid_file(tmp_path, base)
    out = tmp_path / "out"
    assert cli.main(["batch", str(g), "--out", str(out), "--scheduler", address]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {address}: --scheduler: cannot connect: ") and message in err
    assert err.count("\n") == 1, err
    assert not out.exists()


@pytest.mark.parametrize(
    ("grid", "expected"),
    [
        ('"vehicle[x].gap_m" = [40.0]', "vehicle[x].gap_m: 'vehicle[x]': write an index as"),
        ('"vehicle[0.gap_m" = [40.0]', "vehicle[0.gap_m: 'vehicle[0': write an index as"),
    ],
)
def test_bad_grid_keys_are_one_line(tmp_path, capsys, grid, expected):
    base = straight_scenario(tmp_path, "base", duration_s=5.0)
    g = grid_file(tmp_path, base, grid)
    assert cli.main(["batch", str(g), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert expected in err and err.count("\n") == 1, err


def test_unreadable_grid_files_are_one_line(tmp_path, capsys):
    latin = tmp_path / "latin.toml"
    latin.write_bytes('scenarios = ["caf\u00e9.toml"]\n'.encode("latin-1"))
    for path, expected in ((latin, "file: not UTF-8 text"), (tmp_path, "file: cannot be read")):
        assert cli.main(["batch", str(path), "--out", str(tmp_path / "out")]) == 2
        assert capsys.readouterr().err.startswith(f"error: {path}: {expected}")


def test_workers_must_be_a_positive_whole_number(tmp_path, capsys):
    base = straight_scenario(tmp_path, "base", duration_s=5.0)
    g = grid_file(tmp_path, base)
    with pytest.raises(SystemExit) as stop:
        cli.main(["batch", str(g), "--out", str(tmp_path / "out"), "--workers", "0"])
    assert stop.value.code == 2
    assert "--workers: must be a whole number >= 1, got '0'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_grid_keys_that_index_a_table_and_long_names_give_valid_run_names(tmp_path):
    base = straight_scenario(tmp_path, "base", duration_s=5.0)
    g = grid_file(tmp_path, base, '"vehicle[0]" = [{id = "lead", gap_m = 40.0}]')
    (job,) = batch.expand(g)
    assert job.name.startswith("base__vehicle-0-=")
    long_base = straight_scenario(tmp_path, "b" * 190, duration_s=5.0)
    (job,) = batch.expand(grid_file(tmp_path, long_base, '"controller.t_h_s" = [2.0]'))
    assert len(job.name) == 200 and job.name.startswith("b" * 180)
    from sumo_cavoid.scenario import load

    assert load(job.path, dict(job.overrides)).planner.t_h_s == 2.0


def test_the_shipped_traffic_study_expands_and_validates():
    grid = Path(__file__).resolve().parents[1] / "scripts" / "traffic_study" / "grid.toml"
    jobs = batch.expand(grid)
    assert len(jobs) == 12  # 3 shares x 2 leader models x 2 seeds
    from sumo_cavoid.scenario import load

    sc = load(jobs[-1].path, dict(jobs[-1].overrides))
    assert sc.traffic.inflow and sc.traffic.cavoid_share == 1.0
    assert sc.planner.leader_model == "constant_accel"


@pytest.mark.sumo
def test_an_interrupted_batch_keeps_its_finished_runs_and_stops_the_others(tmp_path, monkeypatch):
    """Ctrl-C (SIGINT to the process group): one line, exit 130, finished runs listed, the runs
    in flight stopped and nothing half-written; --resume would finish the rest."""
    import signal
    import subprocess
    import sys

    from tests.test_reliability import HOLD_DIR, ROOT, alive, wait_for

    hold = tmp_path / "hold"
    hold.mkdir()
    monkeypatch.setenv(HOLD_DIR, str(hold))  # tests.test_reliability:Holding waits in its runs
    base = straight_scenario(tmp_path, "base", duration_s=3.0, controller="sumo:ACC")
    g = grid_file(
        tmp_path, base, '"ego.controller" = ["sumo:ACC", "tests.test_reliability:Holding"]',
        "seeds = [0, 1]",
    )  # fmt: skip
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "sumo_cavoid.cli", "batch", str(g), "--out", str(out),
           "--workers", "2"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL), cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip
    finished = [out / f"base__controller=sumo-ACC__seed={s}" / "summary.json" for s in (0, 1)]
    started = [hold / f"base__controller=tests.test_reliability-Holding__seed={s}.started"
               for s in (0, 1)]  # fmt: skip
    try:  # the ACC runs finished, the Holding runs are in flight
        wait_for(lambda: all(p.exists() for p in finished + started), 60.0, "the runs")
    except BaseException:
        proc.kill()
        raise
    workers = [int(p.read_text()) for p in started]
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err == "interrupted: finished runs are kept; --resume runs the rest\n"
    table = pd.read_csv(out / "summary.csv")
    assert sorted(table["scenario"]) == [p.parent.name for p in finished]
    assert sorted(p.name for p in out.iterdir()) == sorted([*(p.parent.name for p in finished),
                                                            "summary.csv"])  # fmt: skip
    wait_for(lambda: not any(alive(w) for w in workers), 10.0, "the workers to end")
    # multiprocessing's resource tracker ends a moment after the batch
    wait_for(
        lambda: not subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True).stdout,
        10.0, "every process of the batch to end",
    )  # fmt: skip


@pytest.mark.sumo
def test_a_dask_worker_killed_mid_run_is_retried_and_the_summary_equals_a_local_batch(
    tmp_path, monkeypatch
):
    """One of two workers SIGKILLs itself in a run (once: a marker file): the scheduler runs it
    again on a worker that lives, and summary.csv is the local batch's (wall times aside); the
    killed run's temporary files and partial outputs are gone."""
    distributed = pytest.importorskip("distributed")
    import tempfile

    from tests.plugins import KILL_ONCE_DIR

    marks, tmp = tmp_path / "marks", tmp_path / "tmp"
    marks.mkdir(), tmp.mkdir()
    monkeypatch.setenv(KILL_ONCE_DIR, str(marks))
    monkeypatch.setenv("TMPDIR", str(tmp))  # the workers' temporary folder
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))  # and this process's
    base = straight_scenario(tmp_path, "base", duration_s=3.0, controller="sumo:ACC")
    g = grid_file(
        tmp_path, base, '"ego.controller" = ["sumo:ACC", "tests.plugins:KillsItsWorkerOnce"]',
        "seeds = [0, 1]",
    )  # fmt: skip
    jobs = batch.expand(g)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        dask = batch.run_batch(jobs, tmp_path / "dask", scheduler=cluster.scheduler_address)
    killed = int((marks / "killed").read_text())
    ran = sorted(int(p.name.split("-")[1]) for p in marks.glob("ran-*"))
    assert len(ran) == 2 and killed not in ran  # both plug-in runs ended, elsewhere
    assert list(dask["status"]) == ["ok"] * 4, dask["error"].tolist()
    local = batch.run_batch(jobs, tmp_path / "local", workers=2)  # the marker is there: no kill
    assert list(local["status"]) == ["ok"] * 4 and len(list(marks.glob("ran-*"))) == 4

    def table(folder: str) -> pd.DataFrame:
        frame = pd.read_csv(tmp_path / folder / "summary.csv")
        return frame.drop(columns=[c for c in frame.columns if "wall" in c])

    assert len(table("dask")) == 4
    pd.testing.assert_frame_equal(table("dask"), table("local"))
    assert sorted(p.name for p in (tmp_path / "dask").iterdir()) == sorted(
        [*(j.name for j in jobs), "summary.csv"]
    )
    assert list(tmp.glob("sumo_cavoid-*")) == []


@pytest.mark.sumo
def test_a_run_whose_dask_workers_all_die_is_recorded_as_failed(tmp_path, monkeypatch):
    """A scheduler that allows no worker deaths per run (allowed-failures = 0): the run that
    kills its worker every time fails with KilledWorker, and the batch goes on."""
    distributed = pytest.importorskip("distributed")
    import dask

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setenv("TMPDIR", str(tmp))
    base = straight_scenario(tmp_path, "base", duration_s=3.0, controller="sumo:ACC")
    g = grid_file(tmp_path, base, '"ego.controller" = ["sumo:ACC", "tests.plugins:KillsItself"]')
    jobs = batch.expand(g)
    with (
        dask.config.set({"distributed.scheduler.allowed-failures": 0}),
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
    ):
        table = batch.run_batch(jobs, tmp_path / "out", scheduler=cluster.scheduler_address)
    assert list(table["status"]) == ["ok", "failed"]
    assert table["error"].iloc[1].startswith("KilledWorker: "), table["error"].iloc[1]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [jobs[0].name, "summary.csv"]
    assert list(tmp.glob("sumo_cavoid-*")) == []
