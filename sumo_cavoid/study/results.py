"""Writing a run's outputs atomically: a run directory appears whole or not at all."""

from __future__ import annotations

import contextlib
import glob
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sumo_cavoid import sim
from sumo_cavoid.run import loop, stream
from sumo_cavoid.run.loop import RunResult
from sumo_cavoid.scenario import Scenario
from sumo_cavoid.study import metrics


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _replace(path: Path, write: Callable[[Path], None]) -> None:
    """``write(tmp)``, then rename ``tmp`` to ``path``: readers never see half a file, and a
    failed write (a full disk) leaves nothing, the old ``path`` included, changed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temporary name, then rename (:func:`_replace`)."""
    _replace(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON, atomically (:func:`write_text`)."""
    write_text(path, json.dumps(data, indent=2, default=_json_default, allow_nan=False) + "\n")


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    """Write ``frame`` as CSV, atomically (:func:`_replace`)."""
    _replace(path, lambda tmp: frame.to_csv(tmp, index=False, float_format=stream.FLOAT_FORMAT))


# what run_to_dir writes (one of the two time series files)
RUN_FILES = frozenset((*stream.TIMESERIES.values(), "summary.json", "run.png"))
BATCH_FILES = frozenset(("run.json",))  # a batch's record of what a run ran (study.batch)
# what a study run writes (study.traffic.run_study): a run directory may hold these too
STUDY_FILES = frozenset(
    ("summary.json", "study.json", "tripinfo.xml", "sumo.log", "model_types.add.xml", "ssm.xml",
     "sumo_outputs")
)  # fmt: skip


# A file a command writes beside the runs is this tool's when it opens as the tool writes it: a
# table with its first columns, a JSON file with its first key, report.md and report.html with
# OWN_MARK (a comment no reader shows). Any other file of such a name is the user's, and is left
# as it is (own_file_problem).
OWN_MARK = "<!-- written by sumo-cavoid: `sumo-cavoid report DIR` rewrites this file -->"
OPENINGS = {
    "summary.csv": ("scenario,status,",),
    "sweep.csv": ("line,x,measure,class,",),
    "claims.json": ('[\n  {\n    "id": ', "[]"),  # (no claim: an empty list)
    "reproduce.json": ('{\n  "runs": ',),
    "report.md": (OWN_MARK + "\n",),
    "report.html": ("<!DOCTYPE html>\n" + OWN_MARK + "\n",),
}


def own_file_problem(path: Path) -> str | None:
    """Why ``path``, a file of :data:`OPENINGS`, must not be replaced (one line), or None."""
    if not path.exists() and not path.is_symlink():
        return None
    openings = tuple(o.encode() for o in OPENINGS[path.name])
    if path.is_file() and not path.is_symlink():
        with contextlib.suppress(OSError), path.open("rb") as f:  # (CRLF: written on Windows)
            head = f.read(2 * max(map(len, openings))).replace(b"\r\n", b"\n")
            if head.startswith(openings):
                return None
    return (
        f"{path}: file: exists and was not written by this tool (it is left as it is); "
        "move it away and run again"
    )


def own_files_problem(out: Path, names: Iterable[str]) -> str | None:
    """The first of :func:`own_file_problem` for the files ``names`` under ``out``, or None."""
    return next(filter(None, (own_file_problem(out / name) for name in names)), None)


def out_dir_problem(out: Path, names: Iterable[str] = ()) -> str | None:
    """Why the runs ``names`` cannot be written under ``out`` (one line), or None.

    Checked before any run starts: ``out`` must be (or be creatable as) a writable directory,
    and an existing ``out/NAME`` may be replaced only if it is a run directory of this tool.
    """
    if (out.exists() or out.is_symlink()) and not out.is_dir():
        return f"{out}: --out: exists and is not a directory"
    base = out
    while not base.exists():
        base = base.parent
    if not base.is_dir():
        return f"{out}: --out: {base} is not a directory"
    if not os.access(base, os.W_OK | os.X_OK):
        return f"{out}: --out: {base} is not writable"
    for name in names:
        problem = run_dir_problem(out / name)
        if problem:
            return problem
    return None


def run_dir_problem(path: Path) -> str | None:
    """Why ``path`` must not be replaced by a run's outputs (one line), or None."""
    if not path.exists() and not path.is_symlink():
        return None
    if path.is_symlink() or not path.is_dir():
        return f"{path}: name: exists and is not a run directory (it is left as it is)"
    foreign = sorted(
        p.name for p in path.iterdir() if p.name not in RUN_FILES | STUDY_FILES | BATCH_FILES
    )
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        return (
            f"{path}: name: holds files this tool did not write ({shown}); "
            "move them or choose another --out"
        )
    return None


def _umask() -> int:
    mask = os.umask(0o22)
    os.umask(mask)
    return mask


_UMASK = _umask()  # read once: setting it to read it is not thread-safe


class Staging:
    """The temporary sibling of a run folder ``final``, made when it is first called for."""

    def __init__(self, final: Path) -> None:
        self.final = final
        self.path: Path | None = None

    def __call__(self) -> Path:
        if self.path is None:
            self.final.parent.mkdir(parents=True, exist_ok=True)
            prefix = f".{self.final.name}.tmp-"
            self.path = Path(tempfile.mkdtemp(prefix=prefix, dir=self.final.parent))
        return self.path

    def discard(self) -> None:
        if self.path is not None:
            shutil.rmtree(self.path, ignore_errors=True)


def publish_dir(final: Path, fill: Callable[[Path], None], staged: Staging | None = None) -> Path:
    """Fill a temporary sibling of ``final`` with ``fill(tmp)``, then move it into place.

    ``staged`` is that sibling when part of it was written before (a streamed run's time
    series). An existing ``final`` is replaced only if it is a run directory
    (:func:`run_dir_problem`): nothing the user put there is lost.
    """
    staged = staged or Staging(final)
    problem = run_dir_problem(final)
    if problem:
        staged.discard()
        raise FileExistsError(problem)
    try:
        tmp = staged()
        fill(tmp)
        os.chmod(tmp, 0o777 & ~_UMASK)  # mkdtemp's 0700 would hide the results from others
        if final.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{final.name}.old-", dir=final.parent))
            os.replace(final, old)  # onto the empty directory just made: a unique name
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        staged.discard()
        raise
    return final


def discard_partial(final: Path) -> None:
    """Remove what an interrupted :func:`publish_dir`, :func:`write_text` or :func:`write_csv`
    of ``final`` left: its temporary siblings (``.NAME.tmp-*``, ``.NAME.old-*``)."""
    for pattern in (".{}.tmp-*", ".{}.old-*"):
        for partial in final.parent.glob(pattern.format(glob.escape(final.name))):
            if partial.is_dir() and not partial.is_symlink():
                shutil.rmtree(partial, ignore_errors=True)
            else:
                partial.unlink(missing_ok=True)


# what run_figure reads of a time series (the whole file is not needed)
FIGURE_COLUMNS = ["time_s", "vehicle", "speed_mps", "target", "leader", "leader_gap_m", "gap_m",
                  "d_des_m", "accel_mps2", "a_des_mps2"]  # fmt: skip


def run_to_dir(
    scenario: Scenario,
    out_dir: Path,
    backend: sim.Backend = "libsumo",
    gui: bool = False,
    progress: Callable[[float], None] | None = None,
    figures: bool = True,
    extra: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], RunResult]:
    """Run ``scenario`` and publish ``out_dir/NAME/`` whole (:func:`publish_dir`).

    The time series is streamed into the run's temporary folder while it runs (``[output]``
    chooses the format, the steps and the vehicles), the summary is reduced as it goes
    (:class:`metrics.RunSummary`); then ``summary.json``, a JSON file per entry of ``extra``
    (one of :data:`BATCH_FILES`) and, with ``figures``, ``run.png`` drawn from the written file.
    Returns the summary and the run's outcome (its ``timeseries`` is None).
    """
    final = out_dir / scenario.name
    problem = run_dir_problem(final)
    if problem:
        raise FileExistsError(problem)
    discard_partial(final)  # a killed writer's leftovers: the caller holds the folder's lock
    # made when the first chunk is written: a run shorter than a chunk makes nothing in
    # out_dir until it has ended (an interrupted one leaves nothing there)
    staged = Staging(final)
    reducer = metrics.RunSummary(scenario)
    try:
        sinks = (stream.file_sink(scenario, staged), reducer)
        result = loop.run(scenario, backend, gui, progress, sinks=sinks)
    except BaseException:
        staged.discard()
        raise
    summary = reducer.figures(
        result.collisions, result.ssm, result.wall_s, result.ended_early, result.driven
    )

    def fill(tmp: Path) -> None:
        write_json(tmp / "summary.json", summary)
        for name, data in (extra or {}).items():
            write_json(tmp / name, data)
        if figures:
            from sumo_cavoid.study.figures import run_figure

            ts = stream.read(stream.timeseries_path(tmp), FIGURE_COLUMNS)
            if (ts["vehicle"] == loop.EGO_ID).any():  # nothing to draw when the ego is not logged
                run_figure(ts, scenario.name, tmp / "run.png")

    publish_dir(final, fill, staged)
    return summary, result
