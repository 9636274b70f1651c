"""The benchmark: a smoke test at tiny sizes, and the two things it must share with a real run (the
SUMO it starts, the controller it times).

No figure is checked against a threshold (the machine may be busy).
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from sumo_cavoid import scenario, sim
from sumo_cavoid.bench.controller import StageClock
from sumo_cavoid.bench.runner import run_bench
from sumo_cavoid.bench.sumo import platoon_simulation
from sumo_cavoid.bench.worlds import SyntheticTraffic, load_base_scenario
from sumo_cavoid.control import cavoid
from sumo_cavoid.control.cavoid import STAGES
from tests.conftest import straight_scenario


@pytest.mark.sumo
def test_quick_bench_returns_every_section_and_writes_json_and_markdown(tmp_path, capsys):
    out = run_bench(tmp_path, quick=True)
    assert {"machine", "controller", "sumo", "solver", "closed_loop", "ratios", "quick",
            "long_run", "study", "growth"} <= set(out)  # fmt: skip
    assert out["quick"] is True
    assert {t["issue"] for t in out["targets"]} == {3, 14, 15}
    assert "## Targets" in (tmp_path / "bench.md").read_text()
    assert out["machine"]["cpu_count"] >= 1 and out["machine"]["numpy"]
    for c in out["controller"].values():
        assert set(c["stage_us_per_vehicle_step"]) == {*STAGES, "other"}
        assert c["us_per_vehicle_step"] > 0 and c["staged_us_per_vehicle_step"] > 0
    threaded = out["controller_threads"]  # the largest size again, planned as `run` plans
    assert threaded["n"] == max(int(n) for n in out["controller"])
    assert threaded["threads"] == len(os.sched_getaffinity(0))
    assert f"With plan() in {threaded['threads']} threads" in (tmp_path / "bench.md").read_text()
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
    # the controller runs inside the timed loop, which also starts SUMO and logs
    assert all(0.0 < m["controller_share"] < 1.0 for m in many.values())
    # SUMO alone on the same route file: SUMO's steps without anything around them, so faster
    # than the loop that contains them (the loop also starts SUMO and runs the controller)
    assert all(m["sumo_alone_sim_s_per_wall_s"] > m["sim_s_per_wall_s"] for m in many.values())
    assert set(out["ratios"]["controller_per_acc"]) == set(out["sumo"]) & set(out["controller"])

    for s in out["sumo"].values():  # the SUMO I/O on its own: reading plus writing
        assert s["setspeed_read_us_per_vehicle_step"] > 0
        assert s["setspeed_write_us_per_vehicle_step"] > 0
        assert s["setspeed_io_us_per_vehicle_step"] == pytest.approx(
            s["setspeed_read_us_per_vehicle_step"] + s["setspeed_write_us_per_vehicle_step"]
        )
    long_run = out["long_run"]
    assert {"sim_s", "vehicles", "controlled", "peak_rss_mb", "rss_growth_mb",
            "sim_s_per_wall_s"} <= set(long_run)  # fmt: skip
    assert long_run["sim_s"] == pytest.approx(10.0)  # QUICK's long run, run to its end
    assert long_run["sim_s_per_wall_s"] == pytest.approx(long_run["sim_s"] / long_run["wall_s"])
    # a third of the vehicles is drawn (a seeded hash), so some but not all are controlled
    assert 0 < long_run["controlled"] < long_run["vehicles"]
    assert long_run["peak_vehicles"] <= long_run["vehicles"]
    # resident memory: positive, the peak above every sample, growth within the peak
    assert long_run["peak_rss_mb"] > 0 and long_run["rss_samples"] > 0
    assert abs(long_run["rss_growth_mb"]) < long_run["peak_rss_mb"]
    study = out["study"]
    assert study["sumo_alone_s"] > 0 and study["share0_s"] > 0 and study["share30_s"] > 0
    for key in ("share0", "share30"):
        assert study[f"{key}_per_sumo"] == pytest.approx(study[f"{key}_s"] / study["sumo_alone_s"])
    assert study["share0_controlled"] == 0 and study["share30_vehicles"] > 0
    growth = out["growth"]
    g = growth["controller"]  # quick: between its two sizes, 1 and 10
    assert (g["from_n"], g["to_n"]) == (1, 10)
    at = out["controller"]
    assert g["ratio"] == pytest.approx(
        at["10"]["us_per_vehicle_step"] / at["1"]["us_per_vehicle_step"]
    )
    g = growth["closed_loop"]
    many = out["closed_loop"]["many"]
    assert (g["from_n"], g["to_n"]) == (2, 3)
    assert g["ratio"] == pytest.approx(
        many["3"]["us_per_vehicle_step"] / many["2"]["us_per_vehicle_step"]
    )

    saved = json.loads((tmp_path / "bench.json").read_text())
    assert set(saved) == set(out)
    table = (tmp_path / "bench.md").read_text()
    assert "Controller cost" in table and "simulated seconds per wall second" in table
    assert "evaluations' worth" in table
    assert "Long run" in table and "Study against SUMO alone" in table
    assert "(bench_scaling.png)" in table  # the plot written beside it
    assert (tmp_path / "bench_scaling.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # quick: no 1000 vehicles
    assert "| plan() per vehicle at 1000 vehicles [µs] | - | at most 5 | not measured |" in table
    assert "Controller cost" in capsys.readouterr().out


# what a run's SUMO is started with, read back from SUMO itself
OPTIONS = (
    "step-length", "seed", "collision.action", "collision.mingap-factor",
    "collision.check-junctions", "time-to-teleport",
)  # fmt: skip


def _options(simulation: sim.Simulation) -> dict[str, str]:
    return {o: simulation.api.simulation.getOption(o) for o in OPTIONS}


def _limits(simulation: sim.Simulation, type_id: str) -> tuple[float, ...]:
    t = simulation.api.vehicletype
    return t.getAccel(type_id), t.getDecel(type_id), t.getEmergencyDecel(type_id)


@pytest.mark.sumo
def test_the_benchs_sumo_is_started_as_a_runs(tmp_path):
    """The bench's platoons run in a SUMO with a run's options, and its commanded vehicles have
    the type a run gives a cavoid-driven ego (decel 4.5 m/s^2, a passenger car's)."""
    sc = scenario.load(straight_scenario(tmp_path, step_s=0.1, duration_s=1.0))
    run_sim = sim.start(sc)
    try:
        run_sim.step()
        expected, ego_limits = _options(run_sim), _limits(run_sim, "ego")
    finally:
        run_sim.close()
        run_sim.cleanup()
    assert expected["collision.check-junctions"] == "true"
    assert ego_limits == (20.0, 4.5, 20.0)
    with platoon_simulation(4, "cavoid", duration_s=1.0) as bench_sim:
        bench_sim.step()
        assert _options(bench_sim) == expected
        assert _limits(bench_sim, "t") == ego_limits


def test_stage_timing_covers_the_step_and_changes_nothing():
    """The stages the controller reports add up to (nearly) the step's whole wall time, and a
    timed controller commands what an untimed one does."""
    base = load_base_scenario()
    n, steps = 10, 30
    timed_traffic = SyntheticTraffic.build(n, np.random.default_rng(0))
    plain_traffic = SyntheticTraffic.build(n, np.random.default_rng(0))
    clock = StageClock()
    config = cavoid.config_of(base)
    timed = cavoid.CavoidController(config, timed_traffic.ids[:n], timer=clock)
    plain = cavoid.CavoidController(config, plain_traffic.ids[:n])
    whole_s, staged_s = 0.0, 0.0
    for _ in range(steps):
        obs = timed_traffic.observation(base)
        t0 = time.perf_counter()
        cmd = timed.step(obs)
        whole_s += time.perf_counter() - t0
        laps = clock.take()
        assert set(laps) == {*STAGES, "other"} and all(s > 0.0 for s in laps.values())
        staged_s += sum(laps.values())
        reference = plain.step(plain_traffic.observation(base))
        np.testing.assert_array_equal(cmd.accel_mps2, reference.accel_mps2)
        timed_traffic.advance(cmd.accel_mps2, base.step_s)
        plain_traffic.advance(reference.accel_mps2, base.step_s)
    # the laps lie inside the timed call; only its entry and return fall outside them
    assert 0.9 * whole_s <= staged_s <= whole_s


def test_targets_take_the_figure_each_issue_sets_and_judge_it_by_its_bound():
    """The targets table: each figure from where the bench keeps it (the slowest paper run, the
    1000-vehicle sizes), met against its bound, and "not measured" where a size is missing."""
    from sumo_cavoid.bench.tables import targets

    out = {
        "controller": {"100": {"us_per_vehicle_step": 9.0}, "1000": {"us_per_vehicle_step": 4.0}},
        "controller_threads": {"n": 1000, "threads": 2, "us_per_vehicle_step": 3.0},
        "ratios": {"loop_per_acc": {"1000": 6.0}},
        "closed_loop": {
            "paper": {"a": {"sim_s_per_wall_s": 350.0}, "b": {"sim_s_per_wall_s": 290.0}},
            "many": {"100": {"sim_s_per_wall_s": 30.0}},  # no 1000-vehicle run
        },
        "growth": {"controller": {"ratio": 1.1}, "closed_loop": None},
        "study": {"share30_per_sumo": 2.5},
        "solver": {"plan_us_per_vehicle": {1000: 5.5}, "speedup": 700.0},
    }
    got = {t["figure"]: t for t in targets(out)}
    assert len(got) == 10
    assert got["controller per vehicle step at 1000 vehicles [µs]"]["met"] is True
    assert got["the same, plan() in 2 threads [µs]"]["value"] == 3.0
    assert got["co-simulated vehicle / SUMO's ACC, at 1000"]["met"] is False
    slowest = got["one-vehicle paper runs, sim s / wall s (the slowest)"]
    assert slowest["value"] == 290.0 and slowest["met"] is False
    assert got["1000 cavoid among 3000, sim s / wall s"]["met"] is None
    assert got["per-vehicle cost at 1000 / at 100, closed loop"]["met"] is None
    assert got["study at share 0.3 / SUMO alone"]["met"] is True
    assert got["plan() per vehicle at 1000 vehicles [µs]"]["met"] is False
    assert got["SciPy SLSQP per solve / plan() per vehicle"]["met"] is True
