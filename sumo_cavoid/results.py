"""Writing a run's outputs atomically: a run directory appears whole or not at all."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sumo_cavoid import metrics
from sumo_cavoid.loop import RunResult


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to a temporary name, then rename (readers never see half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON, atomically (:func:`write_text`)."""
    write_text(path, json.dumps(data, indent=2, default=_json_default, allow_nan=False) + "\n")


def write_csv(path: Path, frame: pd.DataFrame) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    frame.to_csv(tmp, index=False, float_format="%.10g")
    os.replace(tmp, path)


def publish_dir(final: Path, fill: Callable[[Path], None]) -> Path:
    """Fill a temporary sibling of ``final`` with ``fill(tmp)``, then move it into place."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-", dir=final.parent))
    try:
        fill(tmp)
        if final.exists():
            old = final.with_name(f".{final.name}.old-{os.getpid()}")
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def write_run(result: RunResult, out_dir: Path, figures: bool = True) -> dict[str, Any]:
    """``out_dir/NAME/{timeseries.csv, summary.json, *.png}``; returns the summary."""
    summary = metrics.summary(result)

    def fill(tmp: Path) -> None:
        write_csv(tmp / "timeseries.csv", result.timeseries)
        write_json(tmp / "summary.json", summary)
        if figures:
            from sumo_cavoid.figures import run_figure

            run_figure(result.timeseries, result.scenario.name, tmp / "run.png")

    publish_dir(out_dir / result.scenario.name, fill)
    return summary
