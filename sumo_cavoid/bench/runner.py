"""Performance benchmark (``sumo-cavoid bench``): the controller beside SUMO's own ACC, in one run.

docs/performance.md section 1. Everything is measured in the same process and run, so the figures
are comparable as ratios on whatever machine runs them:

- **controller** (:mod:`sumo_cavoid.bench.controller`): ``CavoidController.step`` per controlled
  vehicle per step, for 1, 10, 100 and 1000 controlled vehicles, on synthetic ground-truth
  snapshots (:mod:`sumo_cavoid.bench.worlds`: each ego with a leader ahead in its lane and a
  neighbour in the next lane, on a straight two-lane road), advanced kinematically between steps
  so that the tracker, the filters and the plant see a moving scene. It is broken down by the
  stages the controller reports to its timer: radar, tracking (target selection and
  compensation), planner, actuation, and the rest (yaw-rate sensor, leader-acceleration filter,
  log columns).
- **sumo** (:mod:`sumo_cavoid.bench.sumo`): SUMO's step per vehicle for ``N`` vehicles driven by
  its built-in ``carFollowModel="ACC"``, and for the same ``N`` vehicles commanded by
  ``setSpeed`` (what the co-simulation loop pays on top of the controller).
- **solver**: :func:`sumo_cavoid.bench.solver.solver_benchmark` (``plan()`` per vehicle against
  SciPy SLSQP per solve and a dense-grid reference).
- **closed loop** (:mod:`sumo_cavoid.bench.closed_loop`): simulated seconds per wall second of
  every shipped paper scenario through :func:`sumo_cavoid.run.loop.run`, and of one scenario with
  many cavoid-driven vehicles through the same loop (logging included: the path a user's run
  takes).
- **long run** and **study** (:mod:`sumo_cavoid.bench.traffic`): steady traffic through the
  study loop with its memory sampled, and the shipped example study's files run as a study
  (share 0 and 0.3) against SUMO alone on them.

libsumo runs one simulation at a time per process: the SUMO parts start and close their
simulations one after another. Times are wall-clock (``time.perf_counter``); per-step figures are
medians over the timed steps (robust to other load on a shared machine), totals are sums.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np

from sumo_cavoid.bench.closed_loop import many_closed_loop, paper_closed_loop
from sumo_cavoid.bench.controller import controller_cost
from sumo_cavoid.bench.plot import PLOT_FILE, scaling_plot
from sumo_cavoid.bench.sumo import sumo_cost
from sumo_cavoid.bench.tables import format_table, growth, ratios, targets
from sumo_cavoid.bench.traffic import long_run, study_cost
from sumo_cavoid.bench.worlds import load_base_scenario


@dataclasses.dataclass(frozen=True)
class Sizes:
    """How much to measure: the full bench, or the smoke test's few seconds."""

    controller_n: tuple[int, ...] = (1, 10, 100, 1000)
    controller_steps_small: int = 200  # timed steps for n <= 10
    controller_steps_large: int = 40  # timed steps for n > 10 (each step costs more)
    sumo_n: tuple[int, ...] = (10, 100, 1000)
    sumo_steps: int = 200
    solver: dict[str, Any] = dataclasses.field(default_factory=dict)
    paper_duration_s: float | None = None  # None: each scenario's own duration
    paper_scenarios: int | None = None  # None: all shipped scenarios
    paper_repeats: int = 3  # each paper run's figure: the fastest of this many
    loop_n: tuple[int, ...] = (100, 1000)
    loop_duration_s: float = 20.0
    warmup_steps: int = 5
    # long run: (sim s, lanes, road length m, veh/h): about 400 vehicles on the road at once
    long_run: tuple[float, int, float, float] = (300.0, 4, 6000.0, 7200.0)
    study_end_s: float = 120.0  # the example study's files, to this time
    study_repeats: int = 3  # each of its three runs: the fastest of this many


FULL = Sizes()
QUICK = Sizes(
    controller_n=(1, 10),
    controller_steps_small=4,
    controller_steps_large=4,
    sumo_n=(10,),
    sumo_steps=5,
    solver={"sizes": (1, 10), "repeats": 1, "slsqp_states": 3, "grid_step_mps2": 1e-2},
    paper_duration_s=1.0,
    paper_scenarios=1,
    paper_repeats=1,
    loop_n=(2, 3),
    loop_duration_s=0.5,
    warmup_steps=2,
    long_run=(10.0, 1, 500.0, 1800.0),
    study_end_s=10.0,
    study_repeats=1,
)


def run_bench(out_dir: Path | None = None, quick: bool = False) -> dict[str, Any]:
    """Measure everything of docs/performance.md section 1 in one run; print it as a table.

    Parameters
    ----------
    out_dir
        When given, ``out_dir/bench.json`` (all figures), ``out_dir/bench.md`` (the table) and
        ``out_dir/bench_scaling.png`` (cost per vehicle against vehicles) are written, each
        atomically.
    quick
        Tiny sizes and repeats (seconds, not minutes): for the smoke test, not for figures.

    Returns
    -------
    dict
        ``machine``, ``controller`` (per ``n``: µs per vehicle step, total and by stage),
        ``controller_threads`` (the largest ``n`` with plan() in a thread per CPU),
        ``sumo`` (per ``N``: µs per vehicle step, ACC and setSpeed), ``solver``,
        ``closed_loop`` (``paper`` per scenario and ``many`` per ``n``: simulated s per wall s),
        ``long_run`` (steady traffic through the study loop: speed and memory), ``study`` (the
        example study's files against SUMO alone), ``ratios``, ``growth`` (per-vehicle cost at
        1000 over that at 100), ``targets`` (every target the issues set, its value and
        verdict), ``quick`` and ``wall_s``.
    """
    sizes = QUICK if quick else FULL
    wall = time.perf_counter()
    base = load_base_scenario()
    out: dict[str, Any] = {"quick": quick, "machine": machine()}
    out["controller"] = {
        str(n): controller_cost(
            base,
            n,
            steps=sizes.controller_steps_small if n <= 10 else sizes.controller_steps_large,
            warmup_steps=sizes.warmup_steps,
        )
        for n in sizes.controller_n
    }
    out["controller_threads"] = threaded_controller_cost(base, sizes)
    out["sumo"] = {
        str(n): sumo_cost(n, steps=sizes.sumo_steps, warmup_steps=sizes.warmup_steps)
        for n in sizes.sumo_n
    }
    out["machine"]["sumo_runtime"] = _sumo_runtime_version()
    out["solver"] = solver_cost(sizes.solver)
    out["closed_loop"] = {
        "paper": paper_closed_loop(
            sizes.paper_duration_s, sizes.paper_scenarios, sizes.paper_repeats
        ),
        "many": {str(n): many_closed_loop(base, n, sizes.loop_duration_s) for n in sizes.loop_n},
    }
    out["long_run"] = long_run(*sizes.long_run)
    out["study"] = study_cost(sizes.study_end_s, repeats=sizes.study_repeats)
    out["ratios"] = ratios(out)
    out["growth"] = growth(out)
    out["targets"] = targets(out)
    out["wall_s"] = time.perf_counter() - wall
    table = format_table(out)
    print(table)
    if out_dir is not None:
        from sumo_cavoid.study.results import write_json, write_text  # pandas only when writing

        write_json(Path(out_dir) / "bench.json", _finite(out))
        write_text(Path(out_dir) / "bench.md", table + "\n")
        scaling_plot(out, Path(out_dir) / PLOT_FILE)
    return out


def threaded_controller_cost(base, sizes: Sizes) -> dict[str, Any]:
    """:func:`controller_cost` at the largest size with plan() in one thread per CPU, as
    ``sumo-cavoid run`` plans (docs/performance.md, "Threads"); the other figures are of one
    thread, the library's default."""
    from sumo_cavoid.control import planner
    from sumo_cavoid.run.process import cpus

    n = max(sizes.controller_n)
    steps = sizes.controller_steps_small if n <= 10 else sizes.controller_steps_large
    with planner.using_threads(cpus()):
        figures = controller_cost(base, n, steps=steps, warmup_steps=sizes.warmup_steps)
    return {"threads": cpus(), **figures}


def machine() -> dict[str, Any]:
    """What ran the bench: CPU count, platform, Python, NumPy, Numba, SciPy and SUMO versions."""

    def version(dist: str) -> str | None:
        try:
            return importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            return None

    return {
        "cpu_count": os.cpu_count(),
        "affinity_cpus": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": version("numba"),
        "scipy": version("scipy"),
        "eclipse_sumo": version("eclipse-sumo"),
        "libsumo": version("libsumo"),
    }


def _sumo_runtime_version() -> str | None:
    """SUMO's own version string, from a libsumo that has run (``getVersion`` needs no sim)."""
    try:
        from sumo_cavoid import sim

        return str(sim.libsumo().getVersion()[1])
    except Exception:  # informational only: the bench goes on without it
        return None


def solver_cost(options: dict[str, Any]) -> dict[str, Any]:
    """:func:`sumo_cavoid.bench.solver.solver_benchmark` with ``options``, and a summary of its
    per-state J."""
    from sumo_cavoid.bench.solver import solver_benchmark  # imports SciPy when called

    result = dict(solver_benchmark(**options))
    j_plan = np.asarray(result.get("j_plan", []), dtype=float)
    j_slsqp = np.asarray(result.get("j_slsqp", []), dtype=float)
    j_grid = np.asarray(result.get("j_grid", []), dtype=float)
    summary: dict[str, Any] = {"states": int(j_plan.size)}
    if j_plan.size:
        with np.errstate(invalid="ignore", divide="ignore"):
            summary["slsqp_infeasible_share"] = float(np.mean(~np.isfinite(j_slsqp)))
            feasible = np.isfinite(j_slsqp)
            excess = (j_slsqp[feasible] - j_plan[feasible]) / np.abs(j_plan[feasible])
            summary["slsqp_median_excess_rel"] = float(np.median(excess)) if excess.size else 0.0
            summary["slsqp_max_excess_rel"] = float(np.max(excess)) if excess.size else 0.0
            summary["plan_vs_grid_max_rel"] = float(np.max((j_plan - j_grid) / np.abs(j_grid)))
    result["summary"] = summary
    return result


def _finite(data: Any) -> Any:
    """``data`` with non-finite floats as None (JSON has no inf/NaN) and NumPy values as Python."""
    if isinstance(data, dict):
        return {str(k): _finite(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_finite(v) for v in data]
    if isinstance(data, np.ndarray):
        return _finite(data.tolist())
    if isinstance(data, np.generic):
        data = data.item()
    if isinstance(data, float) and not math.isfinite(data):
        return None
    return data
