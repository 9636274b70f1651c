"""Streamed outputs: the files a run writes as it goes, the online summary, flat memory."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from sumo_cavoid import cli, scenario
from sumo_cavoid.run import loop, stream
from sumo_cavoid.study import results
from sumo_cavoid.study.rundir import load_dir
from tests.conftest import write

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.sumo

# An ego with pedals behind a leader that brakes hard and then speeds up, traffic in both lanes
# driven by cavoid and by SUMO's Krauss; the leader then leaves the lane for a slower one ahead.
SCENARIO = """\
name = "{name}"
duration_s = 12.0
step_s = 0.1

[road]
kind = "straight"
lanes = 2
length_m = 1500.0

[ego]
speed_kmh = 72.0
actuation = "plant"
start_m = 200.0

[[vehicle]]
id = "lead"
gap_m = 35.0
speed_kmh = 60.0
speed_profile = [[0, 60], [3, 60], [4.5, 15], [8, 15], [10, 40]]
lane_changes = [[8.0, 1]]

[[vehicle]]
id = "side"
gap_m = 120.0
speed_kmh = 45.0

[traffic]
flow_veh_h = 400
cavoid_share = 0.5
{output}
"""


def _scenario(tmp_path: Path, name: str, output: str = "") -> scenario.Scenario:
    text = SCENARIO.format(name=name, output=output)
    return scenario.load(write(tmp_path, name, text))


@pytest.fixture(scope="module")
def memory(tmp_path_factory):
    """The run kept in memory (loop.run without sinks) and its summary."""
    sc = _scenario(tmp_path_factory.mktemp("mem"), "s")
    result = loop.run(sc)
    return result


def _published(tmp_path: Path, fmt: str, output: str = "") -> tuple[dict, Path]:
    tmp_path.mkdir(parents=True, exist_ok=True)
    sc = _scenario(tmp_path, "s", f'[output]\nformat = "{fmt}"\n{output}')
    summary, outcome = results.run_to_dir(sc, tmp_path / "out", figures=False)
    assert outcome.timeseries is None  # nothing was kept in memory
    return summary, tmp_path / "out" / "s"


def test_the_run_has_what_the_comparison_needs(memory):
    ts = memory.timeseries
    assert ts["vehicle"].nunique() >= 6  # ego, lead, side and traffic
    assert (ts["mode"] == "risk").any() or (ts["mode"] == "follow").any()
    assert ts["throttle_pct"].notna().any() and ts["target"].notna().any()
    assert len(ts) > 600


def test_streamed_csv_is_the_in_memory_frame_row_for_row(memory, tmp_path, monkeypatch):
    monkeypatch.setattr(stream, "CHUNK_ROWS", 97)  # appended in many chunks
    _, folder = _published(tmp_path, "csv")
    assert sorted(p.name for p in folder.iterdir()) == ["summary.json", "timeseries.csv"]
    # the same text as the whole frame written at once (write_csv's format)
    whole = memory.timeseries.to_csv(index=False, float_format="%.10g")
    assert (folder / "timeseries.csv").read_text() == whole
    back = pd.read_csv(folder / "timeseries.csv")
    assert list(back.columns) == list(memory.timeseries.columns)
    assert len(back) == len(memory.timeseries)


def test_streamed_parquet_is_the_in_memory_frame_row_for_row(memory, tmp_path, monkeypatch):
    monkeypatch.setattr(stream, "CHUNK_ROWS", 97)
    _, folder = _published(tmp_path, "parquet")
    assert pq.ParquetFile(folder / "timeseries.parquet").num_row_groups > 5
    assert sorted(p.name for p in folder.iterdir()) == ["summary.json", "timeseries.parquet"]
    back = pd.read_parquet(folder / "timeseries.parquet")
    ts = memory.timeseries
    assert list(back.columns) == list(ts.columns) and len(back) == len(ts)
    for c in ts.columns:
        mine, theirs = ts[c].to_numpy(), back[c].to_numpy()
        if c in ("vehicle", "target", "mode", "leader"):
            assert (pd.Series(mine).fillna("-") == pd.Series(theirs).fillna("-")).all(), c
        elif c == "lane":
            assert back[c].dtype == np.int64 and (mine == theirs).all()
        else:  # exact floats: NaN where NaN, inf where inf
            assert np.array_equal(mine.astype(float), theirs, equal_nan=True), c


def _switches(targets: list) -> int:
    """target_switches by its definition: a change to a different vehicle; gaps do not count."""
    last, n = None, 0
    for t in targets:
        if t is None:
            continue
        n += last is not None and t != last
        last = t
    return n


def _comfort(v: np.ndarray, a: np.ndarray, dt: float) -> float:
    """ISO 15622 limits of docs/method.md section 9: 4 / 5 / 5 below 5 m/s, 2 / 3.5 / 2.5
    above 20 m/s (accel, decel, jerk), linear between; a sample beyond any counts."""

    def lim(lo, hi):
        return np.interp(v, [5.0, 20.0], [lo, hi])

    jerk = np.r_[0.0, np.abs(np.diff(a)) / dt]
    out = (a > lim(4, 2) + 1e-9) | (-a > lim(5, 3.5) + 1e-9) | (jerk > lim(5, 2.5) + 1e-9)
    return out.mean()


def test_the_online_summary_equals_figures_from_the_written_file(tmp_path):
    s, folder = _published(tmp_path, "parquet")
    ts = pd.read_parquet(folder / "timeseries.parquet")
    ts = ts.astype({c: object for c in ("target", "leader")})
    ts[["target", "leader"]] = ts[["target", "leader"]].where(ts[["target", "leader"]].notna())
    speed = ts.set_index(["time_s", "vehicle"])["speed_mps"]
    lead = ts[["time_s", "leader"]].dropna()
    ts["leader_v"] = np.nan
    ts.loc[lead.index, "leader_v"] = speed.reindex(pd.MultiIndex.from_frame(lead)).to_numpy()
    ego = ts[ts["vehicle"] == "ego"].reset_index(drop=True)
    closing = ego["speed_mps"] - ego["leader_v"]
    ttc = (ego["leader_gap_m"].clip(lower=0) / closing)[closing > 0]
    dt = 0.1
    a = ego["accel_mps2"].to_numpy()
    pedal = np.where(ego["brake_mpa"].fillna(0) > 0, 1,
                     np.where(ego["throttle_pct"].fillna(0) > 0, 0, -1))  # fmt: skip
    pedal = pedal[pedal >= 0]
    err = ego["a_des_mps2"].to_numpy()[:-1] - a[1:]
    expected = {
        "min_gap_m": ego["leader_gap_m"].min(),
        "min_ttc_s": ttc.min(),
        "max_decel_mps2": max(0.0, -a.min()),
        "max_accel_mps2": max(0.0, a.max()),
        "max_jerk_mps3": np.abs(np.diff(a)).max() / dt,
        "target_switches": _switches(list(ego["target"])),
        "target_agreement": np.mean(ego["target"].to_numpy() == ego["leader"].to_numpy()),
        "final_gap_m": ego["leader_gap_m"].iloc[-1],
        "final_speed_diff_mps": ego["leader_v"].iloc[-1] - ego["speed_mps"].iloc[-1],
        "final_speed_mps": ego["speed_mps"].iloc[-1],
        "comfort_exceed_share": _comfort(ego["speed_mps"].to_numpy(), a, dt),
        "pedal_switches": int(np.count_nonzero(np.diff(pedal))),
        "rms_accel_error_mps2": np.sqrt(np.nanmean(err**2)),
    }
    # every vehicle a controller or Krauss drives: not the profile-driven lead and side
    fleet = ts[~ts["vehicle"].isin(["lead", "side"])]
    closing = fleet["speed_mps"] - fleet["leader_v"]
    ttc = (fleet["leader_gap_m"].clip(lower=0) / closing)[closing > 0]
    expected |= {
        "fleet_vehicles": fleet["vehicle"].nunique(),
        "fleet_min_gap_m": fleet["leader_gap_m"].min(),
        "fleet_min_ttc_s": ttc.min(),
        "fleet_tet_s": (ttc < 3.0).sum() * dt,
        "fleet_max_decel_mps2": max(0.0, -fleet["accel_mps2"].min()),
    }
    assert expected["target_switches"] >= 1 and expected["pedal_switches"] >= 1
    assert 0 < expected["comfort_exceed_share"] < 1 and expected["fleet_tet_s"] > 0
    for key, value in expected.items():
        assert s[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
    assert json.loads((folder / "summary.json").read_text()) == s


def test_period_and_vehicles_change_what_is_written(memory, tmp_path):
    ts = memory.timeseries
    traffic = sorted(v for v in ts["vehicle"].unique() if v.startswith("traffic"))
    cases = {
        "every_second": ('period_s = 1.0\n', ts[np.round(ts["time_s"] / 0.1) % 10 == 0]),
        "two": (f'vehicles = ["lead", "{traffic[0]}"]\n',
                ts[ts["vehicle"].isin(["lead", traffic[0]])]),
        "none": ('vehicles = "none"\n', ts.iloc[:0]),
    }  # fmt: skip
    # controlled: the ego and the traffic the cavoid controller drives (mode is logged for those)
    cavoid = ts.loc[ts["mode"].notna(), "vehicle"].unique()
    cases["controlled"] = ('vehicles = "controlled"\n', ts[ts["vehicle"].isin(cavoid)])
    full, _ = _published(tmp_path / "full", "parquet")
    for name, (output, want) in cases.items():
        summary, folder = _published(tmp_path / name, "parquet", output)
        got = pd.read_parquet(folder / "timeseries.parquet")
        assert len(got) == len(want) and len(got) < len(ts), name
        assert list(got["vehicle"]) == list(want["vehicle"]), name
        assert np.array_equal(got["time_s"], want["time_s"]), name
        assert np.array_equal(got["x_m"], want["x_m"]), name
        # what is logged does not change the figures (wall_s aside)
        assert {k: v for k, v in summary.items() if k != "wall_s"} == {
            k: v for k, v in full.items() if k != "wall_s"
        }, name
    assert set(cases["controlled"][1]["vehicle"]) >= {"ego"}
    assert len(set(cases["controlled"][1]["vehicle"])) < ts["vehicle"].nunique() - 2


def test_a_run_dir_in_parquet_reads_back_for_the_report(tmp_path):
    summary, _ = _published(tmp_path, "parquet")
    runs = load_dir(tmp_path / "out")
    assert runs.summaries["s"] == summary and not runs.failed
    ts = runs.timeseries["s"]
    assert {"time_s", "vehicle", "speed_mps"} <= set(ts.columns) and len(ts) > 600
    assert cli.main(["report", str(tmp_path / "out")]) == 0
    table = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert list(table["scenario"]) == ["s"] and list(table["status"]) == ["ok"]
    assert table.loc[0, "min_gap_m"] == pytest.approx(summary["min_gap_m"])


def test_a_damaged_parquet_file_fails_its_run_in_the_report(tmp_path):
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "summary.json").write_text("{}")
    (tmp_path / "bad" / "timeseries.parquet").write_bytes(b"PAR1 not really")
    assert load_dir(tmp_path).failed["bad"].startswith("unreadable output")


# The same steady traffic, 200 s and 2000 s: an ego and its leader, ten Krauss cars in the
# other lane, all at 36 km/h on a road long enough for the long run.
STEADY = """\
name = "steady"
duration_s = {duration_s}
step_s = 0.2

[road]
kind = "straight"
lanes = 2
length_m = 24000.0

[ego]
speed_kmh = 36.0
actuation = "ideal"

[[vehicle]]
id = "lead"
gap_m = 40.0
speed_kmh = 36.0

[output]
period_s = 10.0
{others}
"""

CHILD = """\
import sys
from pathlib import Path
from sumo_cavoid import cli, scenario
from sumo_cavoid.study import results

results.run_to_dir(scenario.load(sys.argv[1]), Path(sys.argv[2]), figures=False)
status = Path("/proc/self/status").read_text()
print(next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmHWM")))
"""


def _peak_rss_mb(tmp_path: Path, duration_s: float) -> float:
    tmp_path.mkdir()
    others = "".join(
        f'\n[[vehicle]]\nid = "k{i}"\nlane = 1\ngap_m = {30.0 * i - 10.0}\nspeed_kmh = 36.0\n'
        f'controller = "sumo:Krauss"\n'
        for i in range(10)
    )
    path = write(tmp_path, f"steady{int(duration_s)}",
                 STEADY.format(duration_s=duration_s, others=others))  # fmt: skip
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(CHILD), str(path), str(tmp_path / "out")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    ts = pd.read_csv(tmp_path / "out" / "steady" / "timeseries.csv")
    assert ts["time_s"].max() == duration_s and ts["vehicle"].nunique() == 12  # all the way
    return int(proc.stdout.split()[-1]) / 1024


def test_memory_does_not_grow_with_duration(tmp_path):
    short = _peak_rss_mb(tmp_path / "short", 200.0)
    long = _peak_rss_mb(tmp_path / "long", 2000.0)
    # 12 vehicles x 10 001 steps kept in memory add about 90 MB here; streamed, the growth is
    # SUMO's own (about 16 MB, the same with no sink at all)
    assert long - short < 50.0, (short, long)
