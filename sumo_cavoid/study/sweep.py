"""Penetration sweeps of study runs (docs/studies.md section 5): their rows in a batch's
``summary.csv`` and, in ``report``, every main measure against the swept value with the spread
over seeds.

A sweep is read from its runs' own files alone (``NAME/summary.json`` and ``NAME/study.json``):
the swept fields are the resolved study fields whose values differ between the runs, so
``report`` needs no grid file. The x axis is ``control.share`` when it varies (else the first
varying numeric field); every other varying field but the seed makes one line. Each point is the
mean over the seeds with its 95 % interval (Student's t; none with a single seed).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

CLASSES = ("controlled", "other", "all")
SEED_FIELD = "control.seed"
# (summary key, axis label): the measures drawn by class
MEASURES = (
    ("collisions", "collisions (as follower)"),
    ("tet_s", "TET [s]"),
    ("hard_brakes_per_1000_vkm", "hard brakes per 1000 veh-km"),
    ("mean_speed_mps", "mean speed [m/s]"),
    ("mean_travel_time_s", "mean travel time [s]"),
)
# Student's t, two-sided 95 %, by degrees of freedom (beyond the table: the normal's 1.96)
_T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
        2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086)  # fmt: skip


def flat_row(summary: Mapping[str, Any]) -> dict[str, Any]:
    """A study summary as one ``summary.csv`` row: ``by_class`` as ``CLASS.FIELD`` columns, the
    collision list and the headway histogram left out (they are in the run's summary.json)."""
    left_out = ("by_class", "collision_list", "headway_histogram")
    row = {k: v for k, v in summary.items() if k not in left_out}
    for cls, fields in (summary.get("by_class") or {}).items():
        row.update({f"{cls}.{k}": v for k, v in fields.items()})
    return row


def class_value(summary: Mapping[str, Any], key: str, cls: str) -> float:
    """A measure of one class (``all``: both classes together, weighted as the measure is
    defined); NaN when the class has none (no vehicle, no trip)."""
    by = summary.get("by_class") or {}
    if cls != "all":
        if not by.get(cls, {}).get("vehicles"):  # an empty class (share 0 or 1) is no point
            return math.nan
        if key == "collisions":
            key = "collisions_as_follower"
        return _num(by.get(cls, {}).get(key))
    if key == "collisions":
        return _num(summary.get("collisions"))
    parts = [by.get(c, {}) for c in ("controlled", "other")]
    if key == "tet_s":
        return sum(_num(p.get("tet_s"), 0.0) for p in parts)
    vkm = sum(_num(p.get("vkm"), 0.0) for p in parts)
    if key == "hard_brakes_per_1000_vkm":
        brakes = sum(_num(p.get("hard_brakes"), 0.0) for p in parts)
        return brakes / vkm * 1000.0 if vkm > 0 else math.nan
    if key == "mean_speed_mps":  # distance over time on the road: time = vkm / mean speed
        times = [_num(p.get("vkm"), 0.0) / _num(p.get("mean_speed_mps")) for p in parts
                 if _num(p.get("vkm"), 0.0) > 0 and _num(p.get("mean_speed_mps")) > 0]  # fmt: skip
        return vkm / sum(times) if times else math.nan
    if key == "mean_travel_time_s":  # weighted by the trips (the vehicles that arrived)
        pairs = [(_num(p.get("arrived"), 0.0), _num(p.get(key))) for p in parts]
        pairs = [(n, t) for n, t in pairs if n > 0 and math.isfinite(t)]
        total = sum(n for n, _ in pairs)
        return sum(n * t for n, t in pairs) / total if total else math.nan
    raise KeyError(key)


def _num(value: Any, default: float = math.nan) -> float:
    if value is None:
        return default
    try:
        return float(value)
    except (TypeError, ValueError):
        return default


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested mapping as dotted keys (lists as tuples, so they compare and hash)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, f"{key}."))
        else:
            out[key] = tuple(v) if isinstance(v, list) else v
    return out


def swept_fields(resolved: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The dotted fields whose values differ between the runs' resolved studies (the name and the
    tool's version left out), in the order of the first run's study."""
    flats = [flatten(r) for r in resolved.values()]
    if len(flats) < 2:
        return []
    keys = [k for k in flats[0] if k not in ("name", "version")]
    return [k for k in keys if len({repr(f.get(k)) for f in flats}) > 1]


def mean_ci95(values: Iterable[float]) -> tuple[float, float, int]:
    """(mean, half-width of its 95 % interval, n) of the finite values; the half-width is NaN
    with fewer than two."""
    v = np.array([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan, 0
    if v.size == 1:
        return float(v[0]), math.nan, 1
    t = _T95[v.size - 2] if v.size - 2 < len(_T95) else 1.96
    return float(v.mean()), float(t * v.std(ddof=1) / math.sqrt(v.size)), int(v.size)


def points(
    summaries: Mapping[str, Mapping[str, Any]],
    resolved: Mapping[str, Mapping[str, Any]],
) -> tuple[str | None, list[str], list[dict[str, Any]]]:
    """The sweep's x field, its line fields, and one record per (line, x, measure, class) with
    the mean over seeds, the 95 % half-width and the number of seeds."""
    swept = swept_fields(resolved)
    flats = {n: flatten(r) for n, r in resolved.items()}
    numeric = [k for k in swept if k != SEED_FIELD
               and all(isinstance(f.get(k), (int, float)) for f in flats.values())]  # fmt: skip
    x_field = "control.share" if "control.share" in swept else (numeric[0] if numeric else None)
    if x_field is None:
        return None, [], []
    lines = [k for k in swept if k not in (x_field, SEED_FIELD)]
    groups: dict[tuple, list[str]] = {}
    for name in summaries:
        f = flats[name]
        groups.setdefault((tuple(f.get(k) for k in lines), f.get(x_field)), []).append(name)
    records = []
    for (line, x), names in sorted(groups.items(), key=lambda g: (repr(g[0][0]), g[0][1])):
        for key, _ in MEASURES:
            for cls in CLASSES:
                mean, half, n = mean_ci95(class_value(summaries[m], key, cls) for m in names)
                records.append({"line": line, "x": x, "measure": key, "class": cls,
                                "mean": mean, "ci95": half, "seeds": n})  # fmt: skip
    return x_field, lines, records


def band(records: list[dict[str, Any]]) -> tuple[np.ndarray, ...]:
    """x, the mean and the 95 % interval's ends of one line's points, as drawn: every measure is
    a count, a time, a rate or a speed, never below 0, so the interval is cut at 0 (the
    symmetric t interval of a few seeds would reach below it); no interval: both ends at the
    mean."""
    x = np.array([r["x"] for r in records], dtype=float)
    y = np.array([r["mean"] for r in records], dtype=float)
    h = np.nan_to_num(np.array([r["ci95"] for r in records], dtype=float))
    return x, y, np.maximum(y - h, 0.0), y + h


def sweep_figure(x_field: str, lines: list[str], records: list[dict[str, Any]],
                 title: str, path: Path) -> Path:  # fmt: skip
    """One row of panels per measure, one column per class; a line per combination of the
    line fields, with its 95 % band over seeds."""
    from sumo_cavoid.study.figures import _save

    fig = Figure(figsize=(4.2 * len(CLASSES), 2.6 * len(MEASURES)), layout="constrained")
    axes = fig.subplots(len(MEASURES), len(CLASSES), squeeze=False)
    keys = sorted({r["line"] for r in records}, key=repr)
    for i, (measure, label) in enumerate(MEASURES):
        for j, cls in enumerate(CLASSES):
            ax = axes[i][j]
            for line in keys:
                sel = [
                    r
                    for r in records
                    if (r["line"], r["measure"], r["class"]) == (line, measure, cls)
                ]
                x, y, low, high = band(sel)
                name = ", ".join(f"{k}={v}" for k, v in zip(lines, line, strict=True))
                yerr = np.array([y - low, high - y])
                drawn = ax.errorbar(x, y, yerr=yerr, marker="o", capsize=3, label=name or "mean")
                color = drawn.lines[0].get_color()
                ax.fill_between(x, low, high, color=color, alpha=0.15, lw=0)
            ax.set_title(f"{cls}", fontsize=9)
            ax.set_ylabel(label, fontsize=8)
            ax.set_xlabel(x_field, fontsize=8)
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def write_sweep(
    summaries: Mapping[str, Mapping[str, Any]],
    resolved: Mapping[str, Mapping[str, Any]],
    fig_dir: Path,
) -> tuple[list[dict[str, Any]], list[tuple[str, Path]]]:
    """The sweep's records and its figure (caption, path); both empty without a swept field."""
    x_field, lines, records = points(summaries, resolved)
    if x_field is None:
        return [], []
    by = f", one line per {', '.join(lines)}" if lines else ""
    caption = (
        f"Every main measure by class (controlled, other, all) against {x_field}{by}: the mean "
        "over seeds, shaded by its 95 % interval (Student's t), cut at 0."
    )
    path = sweep_figure(x_field, lines, records, f"Sweep over {x_field}", fig_dir / "sweep.png")
    return records, [(caption, path)]


def records_frame(records: list[dict[str, Any]]):
    """``sweep.csv``: one row per (line, x, measure, class), the line as its own columns."""
    import pandas as pd

    return pd.DataFrame([{**r, "line": ", ".join(map(str, r["line"]))} for r in records])
