"""Smoke test of the benchmark: it runs at tiny sizes and returns what `sumo-cavoid bench` prints.

Not a timed test: no figure is checked against a threshold (the machine may be busy).
"""

from __future__ import annotations

import json

import pytest

from sumo_cavoid.bench.core import STAGES, run_bench

pytestmark = pytest.mark.sumo


def test_quick_bench_returns_every_section_and_writes_json_and_markdown(tmp_path, capsys):
    out = run_bench(tmp_path, quick=True)
    assert {"machine", "controller", "sumo", "solver", "closed_loop", "ratios", "quick"} <= set(out)
    assert out["quick"] is True
    assert out["machine"]["cpu_count"] >= 1 and out["machine"]["numpy"]
    for c in out["controller"].values():
        assert set(c["stage_us_per_vehicle_step"]) == {*STAGES, "other"}
        assert c["us_per_vehicle_step"] > 0
    for s in out["sumo"].values():
        assert s["acc_vehicles"] == s["setspeed_vehicles"] == s["n"]
        assert s["acc_us_per_vehicle_step"] > 0 and s["setspeed_us_per_vehicle_step"] > 0
    solver = out["solver"]
    assert {"plan_us_per_vehicle", "slsqp_us_per_solve", "slsqp_worse_share"} <= set(solver)
    # the one result of the solver section that is not a timing: never worse than the grid
    assert solver["plan_worse_than_grid_share"] == 0.0
    assert 0.0 <= solver["slsqp_worse_share"] <= 1.0
    paper = out["closed_loop"]["paper"]
    assert paper and all(p["sim_s_per_wall_s"] > 0 and p["collisions"] == 0 for p in paper.values())
    many = out["closed_loop"]["many"]
    assert many and all(m["sim_s"] > 0 for m in many.values())
    assert set(out["ratios"]["controller_per_acc"]) == set(out["sumo"]) & set(out["controller"])

    saved = json.loads((tmp_path / "bench.json").read_text())
    assert set(saved) == set(out)
    table = (tmp_path / "bench.md").read_text()
    assert "Controller cost" in table and "simulated seconds per wall second" in table
    assert "evaluations' worth" in table
    assert "plan() at most 5 µs per vehicle: not measured" in table  # quick: no 1000 vehicles
    assert "Controller cost" in capsys.readouterr().out
