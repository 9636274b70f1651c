"""Reproduce the paper: run all shipped paper scenarios in parallel, then write figures and report.

libsumo holds one simulation per process, so runs go to worker processes
(:func:`sumo_cavoid.run.process.run_isolated`). A worker runs its scenarios one after another,
each a fresh ``libsumo.start`` closed by ``loop.run`` (as ``sumo-cavoid run`` does in one
process), writes each run's outputs itself as it goes (``results.run_to_dir``:
``NAME/timeseries.csv``, ``summary.json``, ``run.png``) and sends back only the summary.

A run that raises is reported with its error and the others still finish; a run whose worker
dies outright (libsumo aborting the process) fails alone, and a fresh worker takes the rest.

``run_all`` = the runs + ``report.write_report`` on the directory, so ``sumo-cavoid report DIR``
rebuilds the same report from the files.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from sumo_cavoid.run.process import Finished, run_isolated
from sumo_cavoid.study import report, results
from sumo_cavoid.study.claims import Claim
from sumo_cavoid.study.rundir import META_FILE

SCENARIO_PACKAGE = "sumo_cavoid"
SCENARIO_DIR = ("data", "scenarios")


@dataclass(frozen=True)
class RunOutcome:
    """One finished run: its summary, or the error that stopped it."""

    name: str
    summary: dict[str, Any] | None
    error: str | None
    wall_s: float

    @property
    def ok(self) -> bool:
        return self.error is None


@dataclass(frozen=True)
class ReproduceResult:
    """What ``run_all`` did: every run's outcome, the claims, where it all went, and how long."""

    out_dir: Path
    outcomes: dict[str, RunOutcome]
    claims: list[Claim]
    wall_s: float  # the whole set: runs, figures and report
    runs_wall_s: float  # the runs alone (in parallel)
    workers: int

    @property
    def failed(self) -> dict[str, str]:
        return {n: o.error for n, o in self.outcomes.items() if o.error is not None}

    @property
    def exit_status(self) -> int:
        """docs/outputs.md section 5: 1 when a run failed, else 0 (a failed claim is a finding,
        not an error of the tool: it is in the report)."""
        return 1 if self.failed else 0


@contextmanager
def scenario_files() -> Iterator[list[Path]]:
    """The shipped paper scenarios as real file paths, sorted by name.

    Found through ``importlib.resources`` so an installed copy (even a zipped one, which
    ``as_file`` unpacks for the duration) works as well as a source checkout.
    """
    root = resources.files(SCENARIO_PACKAGE).joinpath(*SCENARIO_DIR)
    with resources.as_file(root) as folder:
        yield sorted(Path(folder).glob("*.toml"))


def _run_one(path: str, out_dir: str) -> RunOutcome:
    """Worker: load, run and write one scenario; never raises (errors come back as text)."""
    t0 = time.perf_counter()
    name = Path(path).stem
    try:
        from sumo_cavoid import scenario

        sc = scenario.load(path)
        name = sc.name
        summary, _ = results.run_to_dir(sc, Path(out_dir))
    except Exception as e:  # a failed run is reported, the others go on
        return RunOutcome(name, None, f"{type(e).__name__}: {e}", time.perf_counter() - t0)
    return RunOutcome(name, summary, None, time.perf_counter() - t0)


def run_all(
    out_dir: Path,
    workers: int | None = None,
    progress: Callable[[RunOutcome, int, int], None] | None = None,
) -> ReproduceResult:
    """Run every shipped paper scenario, then write the figures, claims and report.

    Parameters
    ----------
    out_dir : Path
        Output directory: ``NAME/`` per run, ``figures/``, ``claims.json``, ``summary.csv``,
        ``report.md``, ``report.html`` and ``reproduce.json`` (wall time, workers, failures).
    workers : int, optional
        Worker processes; default: the CPU count, at most the number of scenarios.
    progress : callable, optional
        Called in the parent as ``progress(outcome, done, total)`` when each run finishes.

    Returns
    -------
    ReproduceResult
        Its ``exit_status`` is 1 when any run failed, else 0.

    Raises
    ------
    FileExistsError
        Before any run, when a file of the user's has the name of one written beside the runs.
    """
    out_dir = Path(out_dir)
    problem = results.own_files_problem(out_dir, (META_FILE, *report.PAPER_FILES))
    if problem:
        raise FileExistsError(problem)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    outcomes: dict[str, RunOutcome] = {}
    with scenario_files() as paths:
        total = len(paths)
        n_workers = max(1, min(workers or os.cpu_count() or 1, total))

        def done(end: Finished[str, RunOutcome]) -> None:
            name = Path(end.job).stem
            outcome = end.result if end.ok else RunOutcome(name, None, end.error, math.nan)
            outcomes[outcome.name] = outcome
            if progress is not None:
                progress(outcome, len(outcomes), total)

        run_isolated(
            functools.partial(_run_one, out_dir=str(out_dir)),
            [str(p) for p in paths],
            n_workers,
            done,
            on_abandon=lambda path: results.discard_partial(out_dir / Path(path).stem),
        )
    runs_wall = time.perf_counter() - t0
    failed = {n: o.error for n, o in outcomes.items() if o.error is not None}
    meta = {
        "runs": sorted(outcomes),
        "workers": n_workers,
        "wall_s": round(runs_wall, 3),
        "failed": failed,
    }
    results.write_json(out_dir / META_FILE, meta)
    claims = report.write_report(out_dir)
    return ReproduceResult(
        out_dir=out_dir,
        outcomes=dict(sorted(outcomes.items())),
        claims=claims,
        wall_s=time.perf_counter() - t0,
        runs_wall_s=runs_wall,
        workers=n_workers,
    )
