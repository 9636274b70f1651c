"""The co-simulation foundation in real SUMO (libsumo and TraCI) on networks built by netconvert."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sumo_cavoid import cli, loop, metrics, scenario
from tests.conftest import straight_scenario

pytestmark = pytest.mark.sumo


def run(path, **kw):
    return loop.run(scenario.load(path), **kw)


def test_sumo_acc_baseline_follows_a_36_kmh_leader(tmp_path):
    result = run(straight_scenario(tmp_path, controller="sumo:ACC", duration_s=60.0))
    s = metrics.summary(result)
    assert s["collisions"] == 0
    assert abs(s["final_speed_diff_mps"]) < 0.5
    assert s["min_gap_m"] > 5.0


def test_a_controller_that_never_brakes_really_crashes(tmp_path):
    result = run(straight_scenario(tmp_path, controller="never_brake", duration_s=20.0))
    s = metrics.summary(result)
    # 65 m closed at 10 m/s: contact after 6.5 s, which SUMO's disabled guard does not prevent
    assert s["collisions"] == 1
    assert s["first_collision_s"] == pytest.approx(6.5, abs=0.15)
    assert result.collisions[0].collider == "ego" and result.collisions[0].victim == "lead"


@pytest.mark.parametrize("step_s", [0.1, 0.05])
def test_commanded_acceleration_is_what_sumo_delivers(tmp_path, step_s):
    path = straight_scenario(tmp_path, controller="tests.plugins:Sine", step_s=step_s,
                             duration_s=10.0, gap_m=500.0)
    ego = metrics.ego_series(run(path).timeseries)
    commanded = ego["a_des_mps2"].to_numpy()[:-1]  # chosen at step k, realised over step k
    delivered = ego["accel_mps2"].to_numpy()[1:]  # SUMO reports it at step k + 1
    assert len(delivered) == round(10.0 / step_s)
    np.testing.assert_allclose(delivered, commanded, atol=1e-6)
    speed = ego["speed_mps"].to_numpy()
    np.testing.assert_allclose(np.diff(speed) / step_s, commanded, atol=1e-6)


def test_libsumo_and_traci_give_the_same_time_series(tmp_path):
    path = straight_scenario(tmp_path, controller="sumo:ACC", duration_s=15.0)
    a = run(path, backend="libsumo").timeseries
    b = run(path, backend="traci").timeseries
    assert a.shape == b.shape
    num = ["time_s", "x_m", "y_m", "speed_mps", "accel_mps2", "gap_m"]
    np.testing.assert_allclose(a[num].to_numpy(float), b[num].to_numpy(float), atol=1e-6)


def test_cli_run_writes_timeseries_and_summary(tmp_path, capsys):
    path = straight_scenario(tmp_path, "cli_case", controller="sumo:ACC", duration_s=5.0)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out)]) == 0
    summary = json.loads((out / "cli_case" / "summary.json").read_text())
    assert summary["scenario"] == "cli_case" and summary["collisions"] == 0
    header = (out / "cli_case" / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert header[:7] == ["time_s", "vehicle", "lane", "x_m", "y_m", "speed_mps", "accel_mps2"]
    assert {"target", "gap_m", "d_des_m", "ttc_s", "mode"} <= set(header)
    assert (out / "cli_case" / "run.png").stat().st_size > 0
    assert not list(out.glob(".*"))  # no temporary leftovers
    assert "cli_case: collisions 0" in capsys.readouterr().out
