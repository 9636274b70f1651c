"""Penetration sweeps of study files (docs/studies.md section 5): ``batch`` on a grid of study
variants, ``report`` on its folder, on a motorway merge built here by netconvert."""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from sumo_cavoid import cli
from sumo_cavoid.study import batch, sweep
from sumo_cavoid.study.rundir import load_dir

pytestmark = pytest.mark.sumo

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
from test_study_sumo import MERGE, _build  # noqa: E402  (the same merge network)

SHARES = (0.0, 0.5, 1.0)
MODELS = ("sumo:ACC", "sumo:IDM")
SEEDS = (0, 1)


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory) -> tuple[Path, Path]:
    root = _build(tmp_path_factory.mktemp("sweep"), MERGE, "m")
    (root / "ramp.toml").write_text(
        textwrap.dedent("""
        name = "ramp"
        [sumo]
        config = "m.sumocfg"
        end_s = 30.0
        [control]
        vtypes = ["car"]
    """)
    )
    grid = root / "grid.toml"
    grid.write_text(
        textwrap.dedent(f"""
        scenarios = ["ramp.toml"]
        seeds = {list(SEEDS)}
        [grid]
        "control.share" = {list(SHARES)}
        "control.controller" = {json.dumps(list(MODELS))}
    """)
    )
    out = root / "out"
    assert cli.main(["batch", str(grid), "--out", str(out), "--workers", "2"]) == 0
    return grid, out


def test_sweep_table_has_a_column_per_swept_field_and_the_seed(sweep_dir):
    _, out = sweep_dir
    table = pd.read_csv(out / "summary.csv", keep_default_na=False)
    assert list(table.columns[:7]) == [
        "scenario", "status", "resumed", "error", "control.share", "control.controller", "seed",
    ]  # fmt: skip
    assert len(table) == len(SHARES) * len(MODELS) * len(SEEDS)
    assert set(table["status"]) == {"ok"}
    combos = {(float(r["control.share"]), r["control.controller"], int(r["seed"]))
              for _, r in table.iterrows()}  # fmt: skip
    assert combos == {(s, m, k) for s in SHARES for m in MODELS for k in SEEDS}
    for _, r in table.iterrows():
        # the classes partition the vehicles; only cars (vtypes filter) are ever controlled
        assert r["controlled.vehicles"] + r["other.vehicles"] == r["vehicles"]
        assert r["controlled"] == r["controlled.vehicles"]
        assert r["controller"] == r["control.controller"] and r["share"] == r["control.share"]
        if r["control.share"] == 0:
            assert r["controlled"] == 0
        if r["control.share"] == 1:  # every car, and the trucks (flow "t") stay SUMO's
            assert 0 < r["controlled"] < r["vehicles"]
    # share 0 is SUMO alone: the same traffic whatever the controller and the seed
    zero = table[table["control.share"] == 0]
    for column in ("vehicles", "arrived", "vkm", "other.tet_s", "other.mean_speed_mps"):
        assert zero[column].nunique() == 1, column
    # each run keeps the batch's record of what it ran, beside the study's own files
    for name in table["scenario"]:
        meta = json.loads((out / name / batch.RUN_META).read_text())
        assert meta["version"] == batch.tool_version()


def test_resume_skips_finished_study_runs(sweep_dir, capsys):
    grid, out = sweep_dir
    capsys.readouterr()
    assert cli.main(["batch", str(grid), "--out", str(out), "--resume"]) == 0
    table = pd.read_csv(out / "summary.csv")
    assert table["resumed"].all()
    assert "runs again" not in capsys.readouterr().err


def test_report_draws_the_measures_against_the_share(sweep_dir):
    _, out = sweep_dir
    table = (out / "summary.csv").read_bytes()
    assert cli.main(["report", str(out)]) == 0
    assert (out / "summary.csv").read_bytes() == table  # the batch's own table, resumed included
    runs = load_dir(out)
    assert not runs.failed and len(runs.studies) == len(SHARES) * len(MODELS) * len(SEEDS)
    html = (out / "report.html").read_text()
    assert "Study runs" in html and "data:image/png;base64," in html
    assert (out / "figures" / "sweep.png").stat().st_size > 10_000
    points = pd.read_csv(out / "sweep.csv")
    # one point per (controller, share, measure, class), each over both seeds
    assert len(points) == len(MODELS) * len(SHARES) * len(sweep.MEASURES) * len(sweep.CLASSES)
    # the point of sumo:ACC at share 0.5: mean and 95 % half-width (t with 1 degree of freedom
    # = 12.706) of the two seeds' values, taken here from the runs' own summaries
    summaries = [json.loads((out / f"ramp__share=0.5__controller=sumo-ACC__seed={k}"
                             / "summary.json").read_text()) for k in SEEDS]  # fmt: skip
    sel = points[(points["line"] == "sumo:ACC") & (points["x"] == 0.5)].set_index(
        ["measure", "class"]
    )
    speeds = [s["by_class"]["other"]["mean_speed_mps"] for s in summaries]
    got = sel.loc[("mean_speed_mps", "other")]
    assert got["mean"] == pytest.approx(statistics.mean(speeds))
    assert got["ci95"] == pytest.approx(12.706 * statistics.stdev(speeds) / math.sqrt(2))
    # "all": the whole traffic's distance over its time on the road; with every class weighted
    # the mean lies between the classes' own means
    for s in summaries:
        c, o = (s["by_class"][k]["mean_speed_mps"] for k in ("controlled", "other"))
        assert min(c, o) <= sweep.class_value(s, "mean_speed_mps", "all") <= max(c, o)
    collisions = [float(s["collisions"]) for s in summaries]
    assert sel.loc[("collisions", "all")]["mean"] == pytest.approx(statistics.mean(collisions))
    # summary.csv, rewritten by report, keeps the swept columns
    table = pd.read_csv(out / "summary.csv")
    assert {"control.share", "control.controller", "seed"} <= set(table.columns)


def test_mean_ci95_is_students_t():
    stats = pytest.importorskip("scipy.stats")
    for n in (2, 3, 5, 21, 40):
        values = [math.sin(i) for i in range(n)]
        mean, half, k = sweep.mean_ci95(values)
        sem = statistics.stdev(values) / math.sqrt(n)
        expect = stats.t.ppf(0.975, n - 1) * sem if n <= 21 else 1.96 * sem
        assert (mean, k) == (pytest.approx(statistics.mean(values)), n)
        assert half == pytest.approx(expect, rel=1e-3)
    assert math.isnan(sweep.mean_ci95([1.0, math.nan])[1])


def test_the_drawn_band_of_a_measure_never_goes_below_zero():
    """Collisions over three seeds, 0, 0 and 3: the t interval's half-width (3.73) exceeds the
    mean (1); a count cannot be negative, so the band starts at 0, and ends at mean + half."""
    mean, half, _ = sweep.mean_ci95([0.0, 0.0, 3.0])
    assert half > mean
    records = [
        {"x": 0.0, "mean": mean, "ci95": half},
        {"x": 1.0, "mean": 5.0, "ci95": 1.0},
        {"x": 2.0, "mean": 2.0, "ci95": math.nan},  # one seed: no interval
    ]
    x, y, low, high = sweep.band(records)
    assert list(x) == [0.0, 1.0, 2.0] and list(y) == [mean, 5.0, 2.0]
    assert list(low) == [0.0, 4.0, 2.0]
    assert list(high) == pytest.approx([mean + half, 6.0, 2.0])


def test_study_digest_is_the_same_in_every_process(sweep_dir):
    """The vType filter is a set: its digest must not depend on the process's hash seed."""
    grid, _ = sweep_dir
    code = ("import sys; from pathlib import Path; from sumo_cavoid.study import batch; "
            "print(*[j.digest for j in batch.expand(Path(sys.argv[1]))])")  # fmt: skip
    digests = {
        subprocess.run([sys.executable, "-c", code, str(grid)], check=True, text=True,
                       capture_output=True, env={**os.environ, "PYTHONHASHSEED": seed}).stdout
        for seed in ("1", "2", "3")
    }  # fmt: skip
    assert len(digests) == 1


def test_shipped_example_study_runs_end_to_end_at_reduced_size(tmp_path):
    """scripts/example_study: its network built by netconvert, its grid valid as shipped, and a
    reduced grid of it (40 s, shares 0 and 1, both controllers, one seed) run and reported."""
    import runpy
    import shutil

    folder = tmp_path / "example_study"
    shipped = HERE.parent / "scripts" / "example_study"
    shutil.copytree(shipped, folder, ignore=shutil.ignore_patterns("*.net.xml", "__pycache__"))
    script = runpy.run_path(str(folder / "run.py"))
    script["build"](folder)
    jobs = batch.expand(folder / "grid.toml")  # as shipped: 5 shares x 2 controllers x 3 seeds
    assert len(jobs) == 30 and len({j.digest for j in jobs}) == 30
    small = folder / "small.toml"
    small.write_text(
        textwrap.dedent("""
        scenarios = ["study.toml"]
        seeds = [0]
        [grid]
        "sumo.end_s" = [40.0]
        "control.share" = [0.0, 1.0]
        "control.controller" = ["cavoid", "sumo:ACC"]
    """)
    )
    out = tmp_path / "out"
    assert script["main"](["--grid", str(small), "--out", str(out), "--workers", "2"]) == 0
    table = pd.read_csv(out / "summary.csv").set_index(["control.share", "control.controller"])
    assert set(table["status"]) == {"ok"}
    for model in ("cavoid", "sumo:ACC"):
        full = table.loc[(1.0, model)]
        assert full["vehicles"] > 10 and full["controlled"] == full["vehicles"]
        # the acceleration lane and the dropped lane end: controlled vehicles change lanes
        assert full["controlled.lane_changes"] > 0
        assert table.loc[(0.0, model)]["controlled"] == 0
    assert (out / "figures" / "sweep.png").exists() and (out / "report.html").exists()
