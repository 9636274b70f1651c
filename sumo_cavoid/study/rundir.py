"""Reading an output directory: the runs that left files, and the ones that failed.

Everything the report shows comes from the directory's files alone (``NAME/summary.json`` and
``NAME/timeseries.csv`` or ``NAME/timeseries.parquet`` of each run, plus ``reproduce.json`` if
``reproduce.run_all`` wrote it),
so ``sumo-cavoid report DIR`` rebuilds exactly what ``sumo-cavoid reproduce`` wrote. A study run
(docs/studies.md section 5) has no time series: its ``summary.json`` and ``study.json`` (the
resolved study) are read instead.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from sumo_cavoid.run import stream
from sumo_cavoid.study.claims import PAPER_RUNS

META_FILE = "reproduce.json"
STUDY_FILE = "study.json"  # beside a study run's summary.json: the study it ran, resolved


class Series(Mapping[str, pd.DataFrame]):
    """Run name -> time series, each file read when it is first asked for (and kept): a
    report of a batch reads none of them, the paper's claims read their twelve small ones."""

    def __init__(self, paths: Mapping[str, Path]) -> None:
        self.paths = dict(paths)
        self.read: dict[str, pd.DataFrame] = {}

    def __getitem__(self, name: str) -> pd.DataFrame:
        if name not in self.read:
            self.read[name] = stream.read(self.paths[name])
        return self.read[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.paths)

    def __len__(self) -> int:
        return len(self.paths)


@dataclass(frozen=True)
class RunSet:
    """What an output directory holds: the runs that produced files, and the ones that failed."""

    summaries: dict[str, dict[str, Any]]
    timeseries: Mapping[str, pd.DataFrame]
    failed: dict[str, str]  # name -> error
    meta: dict[str, Any]  # reproduce.json, or {} when the directory was not made by run_all
    studies: dict[str, dict[str, Any]] = field(default_factory=dict)  # study runs' summaries
    resolved: dict[str, dict[str, Any]] = field(default_factory=dict)  # and their study.json


def load_dir(out_dir: Path) -> RunSet:
    """Read every run under ``out_dir`` (a subdirectory with summary.json and a time series).

    A time series is checked here by its header (or Parquet schema) and read when used.

    Runs that ``reproduce.json`` lists as failed are reported failed even if an older directory
    of the same name is there: stale results must not stand in for a run that just failed.
    Without it (a batch's directory) the failed rows of the batch's ``summary.csv`` are kept.
    """
    out_dir = Path(out_dir)
    meta_path = out_dir / META_FILE
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    failed: dict[str, str] = dict(meta.get("failed", {}))
    table = out_dir / "summary.csv"
    if not meta and table.exists():
        try:
            rows = pd.read_csv(table, usecols=["scenario", "status", "error"], dtype=str,
                               keep_default_na=False)  # fmt: skip
        except (ValueError, pd.errors.ParserError):  # not a batch's table
            rows = pd.DataFrame(columns=["scenario", "status", "error"])
        for row in rows.itertuples():
            if not str(row.status).startswith("ok"):  # an older NAME/ must not stand in for it
                failed[str(row.scenario)] = str(row.error)
    summaries: dict[str, dict[str, Any]] = {}
    series: dict[str, Path] = {}
    studies: dict[str, dict[str, Any]] = {}
    resolved: dict[str, dict[str, Any]] = {}
    for sub in sorted(p for p in out_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if sub.name in failed or not (sub / "summary.json").exists():
            continue
        path = stream.timeseries_path(sub)
        if (sub / STUDY_FILE).exists():  # a study run: its time series is not the report's
            try:
                summary = json.loads((sub / "summary.json").read_text())
                study = json.loads((sub / STUDY_FILE).read_text())
            except ValueError as e:
                failed[sub.name] = f"unreadable output ({type(e).__name__})"
                continue
            if not isinstance(summary, dict) or not isinstance(summary.get("by_class"), dict) \
                    or not isinstance(study, dict):  # fmt: skip
                failed[sub.name] = "unreadable output (not this tool's files)"
                continue
            studies[sub.name], resolved[sub.name] = summary, study
            continue
        if path is None:
            failed[sub.name] = "no timeseries.csv or timeseries.parquet"
            continue
        try:
            summary = json.loads((sub / "summary.json").read_text())
            columns = stream.read_columns(path)
        except (ValueError, OSError, pd.errors.EmptyDataError) as e:  # a damaged file: it fails
            failed[sub.name] = f"unreadable output ({type(e).__name__})"
            continue
        if not isinstance(summary, dict) or not {"time_s", "vehicle"} <= set(columns):
            failed[sub.name] = "unreadable output (not this tool's files)"
            continue
        summaries[sub.name], series[sub.name] = summary, path
    for name in meta.get("runs", ()):
        if name not in summaries and name not in failed:
            failed[name] = "no output found"
    return RunSet(summaries, Series(series), failed, meta, studies, resolved)


def is_paper_set(runs: RunSet) -> bool:
    """Whether a directory holds the paper's runs (or was made by ``reproduce``)."""
    return bool(runs.meta) or any(n in PAPER_RUNS for n in (*runs.summaries, *runs.failed))
