"""Scenario batches: grids of scenario variants, on local processes (default) or a Dask cluster.

A grid file (TOML) names base scenarios and the fields to sweep; every combination is one run::

    scenarios = ["base.toml"]            # relative to the grid file
    seeds = [0, 1]                       # optional: each run once per seed

    [grid]                               # optional: dotted field -> values (cartesian product)
    "ego.speed_kmh" = [72.0, 108.0]
    "ego.controller" = ["cavoid", "sumo:ACC"]
    "controller.t_h_s" = [1.2, 1.6]

A base file may be a study file (a ``[sumo]`` table, docs/studies.md section 5): its variants
run through the study runner, ``seeds`` set ``control.seed``, and each ``summary.csv`` row has a
column per swept field and ``seed`` after the first four, then the summary with its classes as
``CLASS.FIELD`` columns (:mod:`.sweep`).

Every variant is validated before the first run starts (a bad one: exit 2, nothing written). Each
run writes ``DIR/NAME/`` atomically, with ``run.json``: the digest of its fully resolved scenario
and the tool's version; ``DIR/summary.csv`` has one row per run, failed runs included with their
error. A batch holds the lock of ``DIR`` while it writes there (``study.lock``). ``--resume``
skips the runs that finished with the same digest and version, so a batch cut short (an
interrupt, ``kill -9``, a killed worker) finishes where it stopped, and a run whose inputs
changed runs again (docs/studies.md section 4).

libsumo runs one simulation per process: local runs go to worker processes (one run at a time
each, a crash failing that run alone); on Dask, a per-process lock keeps a worker with several
threads to one simulation at a time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import itertools
import json
import os
import re
import shutil
import socket
import tempfile
import threading
import tomllib
import traceback
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from sumo_cavoid.common import config
from sumo_cavoid.common.config import ConfigError
from sumo_cavoid.scenario import NAME_MAX, Scenario, ScenarioError, load
from sumo_cavoid.scenario import study as study_file
from sumo_cavoid.scenario.load import read_toml
from sumo_cavoid.scenario.study import Study

GRID_KEYS = ("scenarios", "seeds", "grid")
RUN_META = "run.json"  # beside a run's summary.json: what it ran (digest) and with what (version)
SCRATCH = ".sumo-cavoid-scratch"  # in DIR during a Dask batch: its runs' temporary files
_LIBSUMO_LOCK = threading.Lock()


@dataclass(frozen=True)
class Job:
    """One run of a batch: a scenario file and the overrides that make this variant."""

    name: str
    path: Path
    overrides: tuple[tuple[str, Any], ...]
    digest: str = ""  # of the resolved scenario (:func:`digest`), when it was expanded
    kind: str = "scenario"  # or "study": a study file (docs/studies.md section 5)

    def swept(self) -> dict[str, Any]:
        """The grid's values of this variant (``summary.csv`` has a column per field)."""
        seed = "control.seed" if self.kind == "study" else "seed"
        return {("seed" if k == seed else k): v for k, v in self.overrides if k != "name"}


@functools.cache
def tool_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sumo-cavoid")
    except PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class Plan:
    """What a batch is about to do, once it holds its directory's lock."""

    todo: int  # runs to run
    redo: dict[str, str]  # finished runs that run again (``--resume``): name -> why
    stale_lock: dict[str, Any] | None  # the record of a dead batch's lock it took over


@functools.lru_cache(maxsize=64)
def _file_digest(path: str, mtime_ns: int, size: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _canonical(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (tuple, list)):
        return [_canonical(v) for v in value]
    if isinstance(value, (set, frozenset)):  # in a fixed order: its repr changes per process
        return sorted(_canonical(v) for v in value)
    if isinstance(value, Mapping):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, Path):  # a file it reads: what counts is what the file holds
        stat = value.stat()
        return {"sha256": _file_digest(str(value), stat.st_mtime_ns, stat.st_size)}
    if hasattr(value, "item"):  # a NumPy scalar
        return value.item()
    return value


def digest(sc: Scenario | Study) -> str:
    """The sha256 of the fully resolved scenario: every field with its defaults filled in, as
    canonical JSON, with the bytes of the files it reads (the network) in place of their paths.
    The scenario file's own path is left out: moving the files changes nothing."""
    fields = {f.name: _canonical(getattr(sc, f.name)) for f in dataclasses.fields(sc)
              if f.name != "path"}  # fmt: skip
    text = json.dumps(fields, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def _slug(value: Any) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]+", "-", str(value))


def _short(name: str) -> str:
    """``name`` if it is short enough for a run name, else its start and a digest of all of it."""
    if len(name) <= NAME_MAX:
        return name
    digest = hashlib.sha1(name.encode()).hexdigest()[:12]
    return f"{name[: NAME_MAX - 14]}__{digest}"


def expand(grid_file: Path) -> list[Job]:
    """The jobs of a grid file, each validated (raises :class:`ScenarioError`)."""
    where = str(grid_file)
    try:
        data = tomllib.loads(grid_file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(where, "file", "not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(where, "toml", f"not valid TOML ({e})") from None
    except UnicodeDecodeError as e:
        raise ScenarioError(where, "file", f"not UTF-8 text (byte {e.start})") from None
    except OSError as e:
        raise ScenarioError(where, "file", f"cannot be read ({e.strerror})") from None
    except ValueError as e:  # an integer of more digits than Python converts
        raise ScenarioError(where, "toml", f"not readable ({e})") from None
    except RecursionError:
        raise ScenarioError(where, "toml", "nested too deeply") from None
    try:
        config.check_keys(data, GRID_KEYS, "")
        files = data.get("scenarios")
        if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
            raise ConfigError("scenarios", "must be a non-empty list of scenario file paths")
        seeds = data.get("seeds", [None])
        if not isinstance(seeds, list) or not seeds:
            raise ConfigError("seeds", "must be a non-empty list of integers")
        for i, seed in enumerate(seeds):
            if seed is not None:
                config.coerce(seed, int, f"seeds[{i}]")
        grid = data.get("grid", {})
        if not isinstance(grid, Mapping):
            raise ConfigError("grid", "must be a table of field = [values]")
        for key, values in grid.items():
            if not isinstance(values, list) or not values:
                raise ConfigError(f"grid.{key}", "must be a non-empty list of values")
    except ConfigError as e:
        raise ScenarioError(where, e.field, e.message) from None

    jobs = []
    keys = list(grid)
    for file in files:
        path = (grid_file.parent / file).resolve()
        # a study file (a [sumo] table) sweeps its [control] seed (docs/studies.md section 5)
        is_study = study_file.is_study(read_toml(path))
        read, kind = (study_file.load, "study") if is_study else (load, "scenario")
        for combo in itertools.product(*(grid[k] for k in keys)):
            for seed in seeds:
                overrides = list(zip(keys, combo, strict=True))
                if seed is not None:
                    overrides.append(("control.seed" if is_study else "seed", seed))
                base = read(path).name  # validates the base file on its own first
                parts = [base, *(f"{_slug(k.split('.')[-1])}={_slug(v)}" for k, v in overrides)]
                name = _short("__".join(parts))
                try:
                    sc = read(path, {**dict(overrides), "name": name})
                except ScenarioError as e:
                    # The override came from the grid file: name it, and the variant it made.
                    raise ScenarioError(where, f"grid: {name}: {e.field}", e.message) from None
                jobs.append(Job(name, path, (*overrides, ("name", name)), digest(sc), kind))
    seen: set[str] = set()
    for j in jobs:
        if j.name in seen:  # a value or seed given twice, or one scenario listed twice
            raise ScenarioError(
                where, "scenarios", f"two variants would write the same output name {j.name!r}"
            )
        seen.add(j.name)
    return jobs


def run_job(job: Job, out_dir: str, scratch: str | None = None) -> dict[str, Any]:
    """Run one job and write its outputs (in a worker process); returns its summary row.
    Its temporary files go under ``scratch`` when given (:func:`_temporaries_in`)."""
    from sumo_cavoid.study import results

    with _LIBSUMO_LOCK, _temporaries_in(scratch):
        try:
            if job.kind == "study":
                summary = _run_study(job, Path(out_dir))
            else:
                sc = load(job.path, dict(job.overrides))
                meta = {"scenario_digest": digest(sc), "version": tool_version()}
                summary, _ = results.run_to_dir(
                    sc, Path(out_dir), figures=False, extra={RUN_META: meta}
                )
        except Exception as e:  # a failed run is a row of the summary, not the end of the batch
            return {**failed_row(job, f"{type(e).__name__}: {e}"),
                    "traceback": traceback.format_exc()}  # fmt: skip
    return _row(job, summary)


@contextlib.contextmanager
def _temporaries_in(scratch: str | None) -> Iterator[None]:
    """``tempfile``'s folder is a new one inside ``scratch`` for the block: where SUMO's route
    and SSM files go on a Dask worker. A worker killed mid-run cannot remove them; the batch
    removes ``scratch`` as it ends. (Local workers get theirs from :mod:`sumo_cavoid.run.process`.)
    """
    if scratch is None:
        yield
        return
    Path(scratch).mkdir(exist_ok=True)
    before, tempfile.tempdir = tempfile.tempdir, tempfile.mkdtemp(dir=scratch)
    try:
        yield
    finally:
        shutil.rmtree(tempfile.tempdir, ignore_errors=True)
        tempfile.tempdir = before


def _run_study(job: Job, out_dir: Path) -> dict[str, Any]:
    """A study variant's run (``study.traffic.run_study``), with the batch's record of it."""
    from sumo_cavoid.study import traffic
    from sumo_cavoid.study.results import write_json

    study = study_file.load(job.path, dict(job.overrides))
    meta = {"scenario_digest": digest(study), "version": tool_version()}
    summary, _ = traffic.run_study(study, out_dir)
    # Written after the run's folder is published: a batch killed in between finds no record
    # and runs it again with --resume.
    write_json(out_dir / job.name / RUN_META, meta)
    return summary


def _row(job: Job, summary: dict[str, Any]) -> dict[str, Any]:
    """A finished run's summary row; a study's with its swept values and its classes flat."""
    if job.kind != "study":
        return {"scenario": job.name, "status": "ok", "error": "", **summary}
    from sumo_cavoid.study.sweep import flat_row

    return {"scenario": job.name, "status": "ok", "error": "", **job.swept(), **flat_row(summary)}


def failed_row(job: Job, error: str) -> dict[str, Any]:
    """A failed run's summary row (a study's with its swept values)."""
    swept = job.swept() if job.kind == "study" else {}
    return {"scenario": job.name, "status": "failed", "error": error, **swept}


def previous(out_dir: Path, job: Job) -> tuple[dict[str, Any] | None, str | None]:
    """What ``--resume`` finds of ``job`` in ``out_dir``: (its summary row, None) when it
    finished with the same inputs and version, else (None, why it runs again; None when it
    never finished)."""
    run = out_dir / job.name
    try:
        summary = json.loads((run / "summary.json").read_text())
    except FileNotFoundError:
        return None, None
    except (OSError, ValueError):
        return None, "its summary.json cannot be read"
    try:
        meta = json.loads((run / RUN_META).read_text())
    except (OSError, ValueError):
        return None, f"it has no readable {RUN_META} (the record of what it ran)"
    if not isinstance(meta, dict) or meta.get("scenario_digest") != job.digest:
        return None, "its scenario changed since it ran (or a file it reads did)"
    if meta.get("version") != tool_version():
        return None, f"it ran with sumo-cavoid {meta.get('version')}, this is {tool_version()}"
    return _row(job, summary), None


def finished(out_dir: Path, job: Job) -> bool:
    """Whether ``job`` has finished outputs of its current inputs (``--resume`` skips it)."""
    return previous(out_dir, job)[0] is not None


def _discard_partials(out_dir: Path, jobs: list[Job]) -> None:
    """Remove what writers that were killed left half-done (only while holding the lock)."""
    from sumo_cavoid.study.results import discard_partial

    for job in jobs:
        discard_partial(out_dir / job.name)
    discard_partial(out_dir / "summary.csv")
    shutil.rmtree(out_dir / SCRATCH, ignore_errors=True)


def _table(rows: list[dict[str, Any]]) -> pd.DataFrame:
    first = ["scenario", "status", "resumed", "error"]
    frame = pd.DataFrame(rows, columns=None if rows else first)
    return frame[[*first, *(c for c in frame.columns if c not in first)]]


def run_batch(
    jobs: list[Job],
    out_dir: Path,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    on_plan: Callable[[Plan], None] | None = None,
) -> pd.DataFrame:
    """Run ``jobs`` and write ``out_dir/summary.csv``; rows in the order of ``jobs``.

    Raises :class:`ScenarioError` before anything is written when ``scheduler`` cannot be
    reached or another batch holds the lock of ``out_dir`` (:mod:`sumo_cavoid.study.lock`),
    and :class:`FileExistsError` when a ``summary.csv`` there is not this tool's.
    ``on_plan`` is told, before the first run starts, how many runs will run and which finished
    ones run again.
    """
    from sumo_cavoid.study import lock
    from sumo_cavoid.study.results import own_file_problem, run_dir_problem, write_csv

    problem = own_file_problem(out_dir / "summary.csv")
    if problem:  # the user's file: the batch would replace it as it ends
        raise FileExistsError(problem)
    with contextlib.ExitStack() as stack:
        client = stack.enter_context(connect(scheduler)) if scheduler else None
        stale_lock = stack.enter_context(lock.hold(out_dir))
        _discard_partials(out_dir, jobs)
        rows: dict[str, dict[str, Any]] = {}
        todo, redo = [], {}
        for job in jobs:
            row, why = previous(out_dir, job) if resume else (None, None)
            if row is not None:
                rows[job.name] = {**row, "resumed": True}
                continue
            todo.append(job)
            if why is not None:
                redo[job.name] = why
                if run_dir_problem(out_dir / job.name) is None:  # stale: must not stand in
                    shutil.rmtree(out_dir / job.name)
        if on_plan is not None:
            on_plan(Plan(len(todo), redo, stale_lock))

        def take(row: dict[str, Any]) -> None:
            row.pop("traceback", None)
            rows[row["scenario"]] = {**row, "resumed": False}
            if on_row is not None:
                on_row(row)

        try:
            if client is not None:
                _run_dask(todo, out_dir, client, take)
            else:
                _run_local(todo, out_dir, workers or os.cpu_count() or 1, take)
        finally:
            # a worker killed mid-run (or mid-publish) cannot clean up after itself
            _discard_partials(out_dir, jobs)
            # Written also after an interrupt: what finished is kept and listed, the rest is
            # missing.
            ordered = [rows[j.name] for j in jobs if j.name in rows]
            if ordered:
                write_csv(out_dir / "summary.csv", _table(ordered))
    return _table([rows[j.name] for j in jobs if j.name in rows])


def _run_local(jobs: list[Job], out_dir: Path, workers: int, take) -> None:
    """Run ``jobs`` on up to ``workers`` processes (:func:`sumo_cavoid.run.process.run_isolated`):
    a run whose process dies (a crash in SUMO or in a plug-in, or a kill) fails alone, with the
    exit code, and the batch goes on; after Ctrl-C the partial outputs of the runs in flight
    are dropped."""
    from sumo_cavoid.run.process import run_isolated
    from sumo_cavoid.study.results import discard_partial

    def finish(end) -> None:
        take(end.result if end.ok else failed_row(end.job, end.error))

    run_isolated(
        functools.partial(run_job, out_dir=str(out_dir)), jobs, workers, finish,
        on_abandon=lambda job: discard_partial(out_dir / job.name),
    )  # fmt: skip


def connect(scheduler: str, timeout_s: float = 10.0):
    """A Dask client of ``scheduler``; :class:`ScenarioError` when it cannot be had."""
    try:
        from distributed import Client
    except ImportError:
        raise ScenarioError(
            scheduler, "--scheduler", "needs Dask: pip install 'sumo-cavoid[dask]'"
        ) from None
    from distributed.comm import parse_address, parse_host_port

    try:
        scheme, location = parse_address(scheduler)
        if scheme in ("tcp", "tls"):
            # probe first: a Client that fails to connect complains again when it is collected
            socket.create_connection(parse_host_port(location), timeout=timeout_s).close()
        if scheme == "tcp":
            _ask_identity(scheduler, timeout_s)
        return Client(scheduler, timeout=timeout_s)
    except (OSError, ValueError, TypeError) as e:  # bad address, refused, timed out
        message = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ScenarioError(scheduler, "--scheduler", f"cannot connect: {message}") from None


def _ask_identity(scheduler: str, timeout_s: float) -> None:
    """Raise unless a Dask scheduler answers at ``scheduler`` within ``timeout_s``: a Client
    waits for ever on a port where something else listens."""
    import asyncio

    from distributed.core import rpc

    try:
        asyncio.get_running_loop()
        return  # inside an event loop (a notebook): the Client's own timeout has to do
    except RuntimeError:
        pass

    async def ask() -> dict:
        async with rpc(scheduler, timeout=timeout_s) as remote:
            return await remote.identity()

    try:
        identity = asyncio.run(asyncio.wait_for(ask(), timeout_s))
    except OSError:  # TimeoutError included
        raise OSError(f"no Dask scheduler answered within {timeout_s:g} s") from None
    kind = identity.get("type") if isinstance(identity, dict) else None
    if kind != "Scheduler":
        raise OSError(f"a Dask {kind or 'peer'} answered, not a scheduler")


def _run_dask(jobs: list[Job], out_dir: Path, client, take) -> None:
    """Run ``jobs`` on the Dask cluster of ``client``. A run whose worker dies is run again on
    another by the scheduler (up to its ``distributed.scheduler.allowed-failures`` deaths, 3 by
    default); after that it fails with ``KilledWorker`` and the batch goes on."""
    from distributed import as_completed

    scratch = str(out_dir / SCRATCH)
    futures = [
        client.submit(run_job, job, str(out_dir), scratch, key=f"run-{job.name}", pure=False)
        for job in jobs
    ]
    by_key = {f.key: j for f, j in zip(futures, jobs, strict=True)}
    try:
        for fut in as_completed(futures):
            try:
                take(fut.result())
            except Exception as e:  # a lost worker fails that run only
                take(failed_row(by_key[fut.key], f"{type(e).__name__}: {e}"))
    finally:  # after an interrupt: no run starts that nobody waits for
        client.cancel(futures)
