"""Traffic-level runs through the study loop (:func:`sumo_cavoid.study.traffic.run_study`, the path
a user's study takes): a long run of steady traffic with its memory sampled, and a study on the
shipped example's files against SUMO alone on the same files (docs/performance.md section 1)."""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from sumo_cavoid import sim
from sumo_cavoid.scenario import study as study_file
from sumo_cavoid.scenario.road import EDGE_ID, Road
from sumo_cavoid.sim import roads

EXAMPLE_STUDY = Path(__file__).resolve().parents[2] / "scripts" / "example_study" / "study.toml"
RSS_EVERY_STEPS = 10  # a /proc read every second of a 0.1 s run: a few µs per step on average
FILL_SPEED_MPS = 30.0  # [m/s] about the cars' mean speed (maxSpeed 33, speed factor 0.8-1.2)
_PAGE_MB = os.sysconf("SC_PAGE_SIZE") / 2**20 if hasattr(os, "sysconf") else 0.0


def rss_mb() -> float:
    """This process's resident memory now [MB] (Linux /proc; else the peak so far)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * _PAGE_MB
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def steady_traffic_files(
    folder: Path, lanes: int, length_m: float, veh_per_hour: float, end_s: float
) -> Path:
    """A straight road of ``lanes`` lanes (built by netconvert), cars entering it at
    ``veh_per_hour`` until ``end_s``, and the SUMO config naming both; returns the config.

    The road starts as full as the flow keeps it (its density at the cars' mean desired speed,
    placed at random along it in the first second), so the vehicle count is steady from the
    start and memory growth is not the road filling up.
    """
    net = roads.build_network(Road(kind="straight", lanes=lanes, length_m=length_m))
    fill = round(veh_per_hour / 3600.0 * length_m / FILL_SPEED_MPS)
    (folder / "steady.rou.xml").write_text(
        "<routes>\n"
        '  <vType id="car" vClass="passenger" length="4.5" maxSpeed="33" '
        'speedFactor="normc(1,0.1,0.8,1.2)"/>\n'
        f'  <flow id="fill" type="car" begin="0" end="1" number="{fill}" from="{EDGE_ID}" '
        f'to="{EDGE_ID}" departLane="random" departPos="random" departSpeed="desired"/>\n'
        f'  <flow id="f" type="car" begin="0" end="{end_s:g}" vehsPerHour="{veh_per_hour:g}" '
        f'from="{EDGE_ID}" to="{EDGE_ID}" departLane="random" departSpeed="desired"/>\n'
        "</routes>\n"
    )
    config = folder / "steady.sumocfg"
    config.write_text(
        "<configuration>\n"
        f'  <input><net-file value="{net}"/><route-files value="steady.rou.xml"/></input>\n'
        f'  <time><begin value="0"/><end value="{end_s:g}"/><step-length value="0.1"/></time>\n'
        "</configuration>\n"
    )
    return config


def _study(config: Path, name: str, share: float, end_s: float | None = None):
    sumo: dict[str, Any] = {"config": str(config)}
    if end_s is not None:
        sumo["end_s"] = end_s
    data = {"name": name, "sumo": sumo, "control": {"controller": "cavoid", "share": share}}
    return study_file.from_mapping(data, config.parent / f"{name}.toml")


def long_run(
    sim_s: float, lanes: int, length_m: float, veh_per_hour: float, share: float = 1 / 3
) -> dict[str, Any]:
    """A study run of ``sim_s`` of steady traffic, ``share`` of it under cavoid, with this
    process's resident memory sampled as it goes.

    ``rss_growth_mb`` is the median of the samples in the last tenth of the run less the median
    of those in the first tenth (flat memory: near 0); ``vehicles`` counts every vehicle SUMO
    inserted, ``peak_vehicles`` the most on the road at once.
    """
    from sumo_cavoid.study.traffic import run_study  # pandas and the measures: only when run

    samples: list[float] = []
    on_road = [0]
    with tempfile.TemporaryDirectory(prefix="sumo_cavoid-bench-") as tmp:
        folder = Path(tmp)
        study = _study(steady_traffic_files(folder, lanes, length_m, veh_per_hour, sim_s),
                       "long_run", share)  # fmt: skip
        api = sim.libsumo()
        steps = [0]

        def sample() -> None:
            steps[0] += 1
            if steps[0] % RSS_EVERY_STEPS == 0:
                samples.append(rss_mb())
                on_road[0] = max(on_road[0], api.vehicle.getIDCount())

        summary, outcome = run_study(study, folder / "out", on_step=sample)
    tenth = max(len(samples) // 10, 1)
    end_s = outcome.end_s
    return {
        "sim_s": end_s,
        "wall_s": outcome.wall_s,
        "sim_s_per_wall_s": end_s / outcome.wall_s if outcome.wall_s > 0 else 0.0,
        "vehicles": summary["vehicles"],
        "peak_vehicles": on_road[0],
        "controlled": summary["controlled"],
        "collisions": summary["collisions"],
        "peak_rss_mb": max(samples, default=rss_mb()),
        "rss_growth_mb": float(np.median(samples[-tenth:]) - np.median(samples[:tenth]))
        if samples
        else 0.0,
        "rss_samples": len(samples),
    }


def sumo_alone_s(config: Path, end_s: float) -> float:
    """Wall seconds of SUMO alone on ``config`` to ``end_s``, stepped through libsumo one step at
    a time as the study loop steps it, with no device or output added."""
    api = sim.libsumo()
    wall = time.perf_counter()
    api.start([roads.sumo_binary("sumo"), "-c", str(config), "--end", f"{end_s:g}",
               "--no-step-log", "true", "--no-warnings", "true"])  # fmt: skip
    try:
        while api.simulation.getTime() < end_s - 1e-9 and api.simulation.getMinExpectedNumber():
            api.simulationStep()
    finally:
        api.close()
    return time.perf_counter() - wall


def study_cost(end_s: float, path: Path = EXAMPLE_STUDY, repeats: int = 1) -> dict[str, Any]:
    """The example study's files to ``end_s``: SUMO alone, and study runs at share 0 and 0.3
    with the default measures; wall seconds (each the fastest of ``repeats`` runs, as for the
    paper runs) and their ratios to SUMO alone."""
    from sumo_cavoid.study.traffic import run_study

    if not path.exists():
        return {"skipped": f"{path} not found (the bench runs it from a source checkout)"}
    with tempfile.TemporaryDirectory(prefix="sumo_cavoid-bench-") as tmp:
        # a copy, with its network built there: the bench writes nothing into the checkout
        files = Path(tmp) / "files"
        shutil.copytree(
            path.parent, files, ignore=shutil.ignore_patterns("*.net.xml", "*.py", "__pycache__")
        )
        roads.build_plain(files, "motorway")
        config = study_file.load(files / path.name).config_file
        out: dict[str, Any] = {"files": str(path.parent / config.name), "end_s": end_s}
        out["sumo_alone_s"] = min(sumo_alone_s(config, end_s) for _ in range(repeats))
        for key, share in (("share0", 0.0), ("share30", 0.3)):
            runs = [run_study(_study(config, key, share, end_s), Path(tmp)) for _ in range(repeats)]
            summary, outcome = min(runs, key=lambda run: run[1].wall_s)
            out[f"{key}_s"] = outcome.wall_s
            out[f"{key}_vehicles"] = summary["vehicles"]
            out[f"{key}_controlled"] = summary["controlled"]
    out["repeats"] = repeats
    alone = out["sumo_alone_s"]
    out["share0_per_sumo"] = out["share0_s"] / alone
    out["share30_per_sumo"] = out["share30_s"] / alone
    return out
