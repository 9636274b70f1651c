"""The reproduction report: the paper's claims checked on real runs, figures, tables
(docs/reproduction.md section 2).

Everything here works from an output directory's files alone (``NAME/summary.json`` and
``NAME/timeseries.csv`` of each run, plus ``reproduce.json`` if ``reproduce.run_all`` wrote it),
so ``sumo-cavoid report DIR`` rebuilds exactly what ``sumo-cavoid reproduce`` wrote.

Written into the directory (each file atomically: temporary name, then rename):
``figures/*.png`` (the paper's Figs. 12, 13, 15, 16 laid out as in the paper, plus control
panels per section), ``claims.json``, ``summary.csv`` (one row per run, failed runs included with
their error), ``report.md`` and a self-contained ``report.html`` (figures embedded as data URIs).

The claims are computed by one function, :func:`claims`, which the tests use too. Each claim
states its measure and tolerance in its text; where the paper's wording admits several measures,
the one chosen is the simplest that tests what the paper says, and it is not tuned to pass.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sumo_cavoid.common.units import G_MPS2
from sumo_cavoid.study import figures, metrics, results

PAPER_MU = 0.9  # all four of the paper's scenario families use mu = 0.9 (docs/reproduction.md section 1)
ACCEL_TOL_MPS2 = 1e-6  # float slack on |a| <= mu g
SETTLED_DIFF_MPS = 0.5  # "settled at the leader's speed": |leader - ego| at the end below this
REACH_TOL_MPS = 0.5  # time_to_speed tolerance: "reached the leader's speed"
PAPER_FINAL_GAP_M = 25.0  # paper 5.2: "the relative distance ... stabilizes at ... 25 m"
FINAL_GAP_TOL_M = 3.0
SETTLE_WINDOW_S = 10.0  # speed fluctuation is measured over the run's last 10 s
SMOOTH_STD_MPS = 0.2  # below this standard deviation the ego's speed counts as not fluctuating

# The shipped paper scenarios (sumo_cavoid/data/scenarios), by section.
S51 = {"72 km/h": "s51_straight_const_ego72", "108 km/h": "s51_straight_const_ego108"}
S52 = {
    "two decelerations": {
        "72 km/h": "s52_straight_twodecel_ego72",
        "108 km/h": "s52_straight_twodecel_ego108",
    },
    "deceleration then abrupt acceleration": {
        "72 km/h": "s52_straight_decelaccel_ego72",
        "108 km/h": "s52_straight_decelaccel_ego108",
    },
}
S53 = {  # (with compensation, without)
    "72 km/h": ("s53_curve_const_ego72_exact", "s53_curve_const_ego72_none"),
    "108 km/h": ("s53_curve_const_ego108_exact", "s53_curve_const_ego108_none"),
}
S53_LEADERS = ("lead1", "lead2")
S54 = {"72 km/h": "s54_curve_twodecel_ego72", "108 km/h": "s54_curve_twodecel_ego108"}
SECTIONS: dict[str, tuple[str, ...]] = {
    "5.1": tuple(S51.values()),
    "5.2": tuple(n for runs in S52.values() for n in runs.values()),
    "5.3": tuple(n for pair in S53.values() for n in pair),
    "5.4": tuple(S54.values()),
}
PAPER_RUNS = tuple(n for names in SECTIONS.values() for n in names)

# The columns of the per-run table in the report (all summary fields go to summary.csv).
TABLE_FIELDS = (
    ("collisions", "collisions", "{:d}"),
    ("min_gap_m", "min gap [m]", "{:.1f}"),
    ("min_ttc_s", "min TTC [s]", "{:.1f}"),
    ("max_decel_mps2", "max decel [m/s²]", "{:.2f}"),
    ("max_jerk_mps3", "max jerk [m/s³]", "{:.1f}"),
    ("target_switches", "target switches", "{:d}"),
    ("target_agreement", "target agreement", "{:.3f}"),
    ("final_gap_m", "final gap [m]", "{:.1f}"),
    ("final_speed_diff_mps", "final dv [m/s]", "{:+.2f}"),
    ("comfort_exceed_share", "beyond ISO 15622", "{:.3f}"),
    ("wall_s", "wall [s]", "{:.1f}"),
)
# ...and, in a report of runs other than the paper's (a batch, a traffic study), the fleet's
FLEET_FIELDS = (
    ("fleet_vehicles", "fleet vehicles", "{:d}"),
    ("fleet_min_gap_m", "fleet min gap [m]", "{:.1f}"),
    ("fleet_min_ttc_s", "fleet min TTC [s]", "{:.2f}"),
    ("fleet_tet_s", "fleet TET [s]", "{:.1f}"),
    ("fleet_max_decel_mps2", "fleet max decel [m/s²]", "{:.2f}"),
    ("ended_early", "ended early", "{:d}"),
)


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims, as measured on the runs.

    ``values`` holds the raw numbers behind ``measured`` (None where a run is missing or the
    quantity is undefined), so tests and readers can check them without parsing text.
    """

    id: str
    text: str
    measured: str
    passed: bool
    values: dict[str, float | int | None] = field(default_factory=dict)


@dataclass(frozen=True)
class RunSet:
    """What an output directory holds: the runs that produced files, and the ones that failed."""

    summaries: dict[str, dict[str, Any]]
    timeseries: dict[str, pd.DataFrame]
    failed: dict[str, str]  # name -> error
    meta: dict[str, Any]  # reproduce.json, or {} when the directory was not made by run_all


# ---------------------------------------------------------------------------------------------
# Measures


def _num(x: Any) -> float | None:
    """A JSON-safe number: NaN and infinities become None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _mu(summary: Mapping[str, Any]) -> float:
    # summary.json records mu; outputs of older versions did not (the paper's runs use 0.9)
    return float(summary["mu"]) if "mu" in summary else PAPER_MU


def max_abs_accel(ts: pd.DataFrame) -> float:
    """Largest |a| of the ego as SUMO reports it (``accel_mps2``)."""
    a = metrics.ego_series(ts)["accel_mps2"].to_numpy(dtype=float)
    return float(np.nanmax(np.abs(a))) if a.size else math.nan


def settled_speed_std(ts: pd.DataFrame, window_s: float = SETTLE_WINDOW_S) -> float:
    """Standard deviation of the ego's speed over the run's last ``window_s`` seconds."""
    ego = metrics.ego_series(ts)
    if ego.empty:
        return math.nan
    t = ego["time_s"].to_numpy(dtype=float)
    v = ego["speed_mps"].to_numpy(dtype=float)
    return float(np.std(v[t >= t[-1] - window_s + 1e-9]))


def final_leader_speed(ts: pd.DataFrame) -> float:
    """The speed of the ego's lane leader (SUMO's truth) at the run's last step."""
    ego = metrics.ego_series(ts)
    if ego.empty:
        return math.nan
    last = ego.iloc[-1]
    lead = ts[(ts["time_s"] == last["time_s"]) & (ts["vehicle"] == last["leader"])]
    return float(lead["speed_mps"].iloc[0]) if len(lead) else math.nan


def seconds_on_target(ts: pd.DataFrame, vehicle: str) -> float:
    """How long the ego's selected target was ``vehicle`` (steps times the step length)."""
    ego = metrics.ego_series(ts)
    if len(ego) < 2:
        return 0.0
    dt = float(np.median(np.diff(ego["time_s"].to_numpy(dtype=float))))
    return float((ego["target"].astype(str) == vehicle).sum() * dt)


# ---------------------------------------------------------------------------------------------
# Claims


def _fmt(x: float | None, spec: str = "{:.2f}") -> str:
    return "n/a" if x is None else spec.format(x)


def claims(
    summaries: Mapping[str, Mapping[str, Any]], timeseries: Mapping[str, pd.DataFrame]
) -> list[Claim]:
    """The paper's claims (docs/reproduction.md section 2) measured on the runs, in the paper's order.

    Parameters
    ----------
    summaries : mapping of run name -> summary dict (``summary.json``)
    timeseries : mapping of run name -> time series (``timeseries.csv``)
        Runs missing from either (a failed run) make the claims that need them fail, with
        "missing" in the measured text: a claim is never passed on absent evidence.

    Returns
    -------
    list of Claim
    """
    have = {n for n in summaries if n in timeseries}
    out: list[Claim] = []

    def missing(names: Iterable[str]) -> list[str]:
        return [n for n in names if n not in have]

    def add(cid: str, text: str, names: Iterable[str], measure: Callable[[], Claim]) -> None:
        absent = missing(names)
        if absent:
            out.append(Claim(cid, text, f"missing run(s): {', '.join(absent)}", False, {}))
        else:
            out.append(measure())

    for section, names in SECTIONS.items():
        cid = f"{section}-no-collision"
        text = "no collision (SUMO's collision detection, physical contact)"

        def no_collision(cid=cid, text=text, names=names) -> Claim:
            counts = {n: int(summaries[n]["collisions"]) for n in names}
            total = sum(counts.values())
            bad = [n for n, c in counts.items() if c]
            measured = f"{total} collisions in {len(names)} runs" + (
                f" ({', '.join(bad)})" if bad else ""
            )
            return Claim(
                cid, text, measured, total == 0, {f"collisions.{n}": c for n, c in counts.items()}
            )

        add(cid, text, names, no_collision)

        cid = f"{section}-accel-bound"
        text = f"|a| <= mu g throughout (ego's SUMO-reported acceleration, +{ACCEL_TOL_MPS2:g})"

        def accel_bound(cid=cid, text=text, names=names) -> Claim:
            peak = {n: max_abs_accel(timeseries[n]) for n in names}
            limit = {n: _mu(summaries[n]) * G_MPS2 for n in names}
            ok = all(peak[n] <= limit[n] + ACCEL_TOL_MPS2 for n in names)
            worst = max(names, key=lambda n: peak[n] / limit[n])
            measured = f"max |a| {peak[worst]:.2f} m/s² ({worst}) vs mu g = {limit[worst]:.2f} m/s²"
            values = {f"max_abs_accel_mps2.{n}": _num(peak[n]) for n in names}
            values |= {f"mu_g_mps2.{n}": limit[n] for n in names}
            return Claim(cid, text, measured, ok, values)

        add(cid, text, names, accel_bound)
        if section == "5.1":
            _claims_51(summaries, timeseries, add)
        elif section == "5.2":
            _claims_52(summaries, add)
        elif section == "5.3":
            _claims_53(summaries, timeseries, add)
        else:
            _claims_54(summaries, timeseries, add)
    return out


def _claims_51(summaries, timeseries, add) -> None:
    names = tuple(S51.values())
    text = (
        f"the ego settles at the leader's speed (|final leader - ego speed| < "
        f"{SETTLED_DIFF_MPS} m/s, both runs)"
    )

    def settles() -> Claim:
        dv = {n: _num(summaries[n]["final_speed_diff_mps"]) for n in names}
        ok = all(d is not None and abs(d) < SETTLED_DIFF_MPS for d in dv.values())
        measured = ", ".join(f"{k}: {_fmt(dv[n], '{:+.3f}')} m/s" for k, n in S51.items())
        return Claim(
            "5.1-settles",
            text,
            measured,
            ok,
            {f"final_speed_diff_mps.{n}": d for n, d in dv.items()},
        )

    add("5.1-settles", text, names, settles)
    text = (
        f"the 108 km/h run responds earlier: it reaches the leader's speed (within "
        f"{REACH_TOL_MPS} m/s) sooner than the 72 km/h run, though it has farther to go"
    )

    def earlier() -> Claim:
        t = {}
        for n in names:
            ego = metrics.ego_series(timeseries[n])
            lead_v = final_leader_speed(timeseries[n])
            t[n] = _num(metrics.time_to_speed(ego, lead_v, REACH_TOL_MPS))
        t72, t108 = t[S51["72 km/h"]], t[S51["108 km/h"]]
        ok = t72 is not None and t108 is not None and t108 < t72
        measured = f"108 km/h: {_fmt(t108, '{:.1f}')} s, 72 km/h: {_fmt(t72, '{:.1f}')} s"
        return Claim(
            "5.1-earlier-response",
            text,
            measured,
            ok,
            {f"time_to_speed_s.{n}": v for n, v in t.items()},
        )

    add("5.1-earlier-response", text, names, earlier)


def _claims_52(summaries, add) -> None:
    names = SECTIONS["5.2"]
    lo, hi = PAPER_FINAL_GAP_M - FINAL_GAP_TOL_M, PAPER_FINAL_GAP_M + FINAL_GAP_TOL_M
    text = f"final gap about 25 m at 36 km/h ({lo:g}-{hi:g} m, all four runs)"

    def final_gap() -> Claim:
        gap = {n: _num(summaries[n]["final_gap_m"]) for n in names}
        ok = all(g is not None and lo <= g <= hi for g in gap.values())
        measured = ", ".join(f"{_fmt(gap[n], '{:.1f}')}" for n in names) + " m"
        return Claim(
            "5.2-final-gap", text, measured, ok, {f"final_gap_m.{n}": g for n, g in gap.items()}
        )

    add("5.2-final-gap", text, names, final_gap)
    text = f"tracking in step: |final leader - ego speed| < {SETTLED_DIFF_MPS} m/s (all four runs)"

    def in_step() -> Claim:
        dv = {n: _num(summaries[n]["final_speed_diff_mps"]) for n in names}
        ok = all(d is not None and abs(d) < SETTLED_DIFF_MPS for d in dv.values())
        worst = max(names, key=lambda n: -1 if dv[n] is None else abs(dv[n]))
        measured = f"largest |dv| {_fmt(dv[worst] and abs(dv[worst]), '{:.3f}')} m/s ({worst})"
        return Claim(
            "5.2-in-step",
            text,
            measured,
            ok,
            {f"final_speed_diff_mps.{n}": d for n, d in dv.items()},
        )

    add("5.2-in-step", text, names, in_step)


def _claims_53(summaries, timeseries, add) -> None:
    with_c = tuple(p[0] for p in S53.values())
    without = tuple(p[1] for p in S53.values())
    lead2 = S53_LEADERS[1]
    text = "with compensation the ego keeps leader 1 as its target: zero target switches"

    def no_switch() -> Claim:
        sw = {n: int(summaries[n]["target_switches"]) for n in with_c}
        measured = ", ".join(f"{k}: {sw[p[0]]}" for k, p in S53.items())
        return Claim(
            "5.3-no-switch-with-compensation",
            text,
            measured,
            all(s == 0 for s in sw.values()),
            {f"target_switches.{n}": s for n, s in sw.items()},
        )

    add("5.3-no-switch-with-compensation", text, with_c, no_switch)
    text = "without compensation the ego switches target (at least one switch; time on leader 2)"

    def switch() -> Claim:
        sw = {n: int(summaries[n]["target_switches"]) for n in without}
        on2 = {n: seconds_on_target(timeseries[n], lead2) for n in without}
        measured = ", ".join(
            f"{k}: {sw[p[1]]} switch(es), {on2[p[1]]:.1f} s on {lead2}" for k, p in S53.items()
        )
        values: dict[str, float | int | None] = {f"target_switches.{n}": s for n, s in sw.items()}
        values |= {f"seconds_on_{lead2}.{n}": v for n, v in on2.items()}
        return Claim(
            "5.3-switch-without-compensation",
            text,
            measured,
            all(s >= 1 for s in sw.values()),
            values,
        )

    add("5.3-switch-without-compensation", text, without, switch)
    text = (
        f"with compensation the ego follows smoothly: speed std over the last "
        f"{SETTLE_WINDOW_S:g} s < {SMOOTH_STD_MPS} m/s"
    )

    def smooth() -> Claim:
        std = {n: settled_speed_std(timeseries[n]) for n in with_c}
        measured = ", ".join(f"{k}: {std[p[0]]:.3f} m/s" for k, p in S53.items())
        return Claim(
            "5.3-smooth-with-compensation",
            text,
            measured,
            all(s < SMOOTH_STD_MPS for s in std.values()),
            {f"speed_std_last_mps.{n}": _num(s) for n, s in std.items()},
        )

    add("5.3-smooth-with-compensation", text, with_c, smooth)
    text = (
        f"without compensation the ego's speed fluctuates more: larger speed std over the "
        f"last {SETTLE_WINDOW_S:g} s than with it, at both speeds"
    )

    def fluctuates() -> Claim:
        std = {n: settled_speed_std(timeseries[n]) for n in with_c + without}
        ok = all(std[p[1]] > std[p[0]] for p in S53.values())
        measured = "; ".join(
            f"{k}: without {std[p[1]]:.3f} vs with {std[p[0]]:.3f} m/s" for k, p in S53.items()
        )
        if ok and all(std[p[1]] < SMOOTH_STD_MPS for p in S53.values()):
            # Say so when the difference is real but small: the paper's plot shows a visible
            # fluctuation, which these numbers do not.
            measured += f" (both below {SMOOTH_STD_MPS} m/s: more, but not a visible fluctuation)"
        return Claim(
            "5.3-fluctuation-without-compensation",
            text,
            measured,
            ok,
            {f"speed_std_last_mps.{n}": _num(s) for n, s in std.items()},
        )

    add("5.3-fluctuation-without-compensation", text, with_c + without, fluctuates)


def _claims_54(summaries, timeseries, add) -> None:
    names = tuple(S54.values())
    text = (
        f"stable tracking: |final leader - ego speed| < {SETTLED_DIFF_MPS} m/s and speed std "
        f"over the last {SETTLE_WINDOW_S:g} s < {SMOOTH_STD_MPS} m/s (both runs)"
    )

    def stable() -> Claim:
        dv = {n: _num(summaries[n]["final_speed_diff_mps"]) for n in names}
        std = {n: settled_speed_std(timeseries[n]) for n in names}
        ok = all(
            dv[n] is not None and abs(dv[n]) < SETTLED_DIFF_MPS and std[n] < SMOOTH_STD_MPS
            for n in names
        )
        measured = ", ".join(
            f"{k}: dv {_fmt(dv[n], '{:+.3f}')} m/s, std {std[n]:.3f} m/s" for k, n in S54.items()
        )
        values: dict[str, float | int | None] = {
            f"final_speed_diff_mps.{n}": d for n, d in dv.items()
        }
        values |= {f"speed_std_last_mps.{n}": _num(s) for n, s in std.items()}
        return Claim("5.4-stable-tracking", text, measured, ok, values)

    add("5.4-stable-tracking", text, names, stable)


# ---------------------------------------------------------------------------------------------
# Reading a directory


META_FILE = "reproduce.json"


def load_dir(out_dir: Path) -> RunSet:
    """Read every run under ``out_dir`` (a subdirectory with summary.json and timeseries.csv).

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
    series: dict[str, pd.DataFrame] = {}
    for sub in sorted(p for p in out_dir.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if sub.name in failed or not (sub / "summary.json").exists():
            continue
        if not (sub / "timeseries.csv").exists():
            failed[sub.name] = "timeseries.csv missing"
            continue
        try:
            summary = json.loads((sub / "summary.json").read_text())
            frame = pd.read_csv(sub / "timeseries.csv", low_memory=False)
        except (ValueError, pd.errors.EmptyDataError) as e:  # a damaged file: that run fails
            failed[sub.name] = f"unreadable output ({type(e).__name__})"
            continue
        if not isinstance(summary, dict) or not {"time_s", "vehicle"} <= set(frame.columns):
            failed[sub.name] = "unreadable output (not this tool's files)"
            continue
        summaries[sub.name], series[sub.name] = summary, frame
    for name in meta.get("runs", ()):
        if name not in summaries and name not in failed:
            failed[name] = "no output found"
    return RunSet(summaries, series, failed, meta)


# ---------------------------------------------------------------------------------------------
# Writing


def draw_figures(runs: RunSet, fig_dir: Path) -> list[tuple[str, Path]]:
    """The paper-layout figures and the control panels; returns (caption, path) pairs."""
    ts = runs.timeseries.get
    out: list[tuple[str, Path]] = []
    mu = PAPER_MU

    def add(caption: str, path: Path) -> None:
        out.append((caption, path))

    add(
        "Fig. 12 (5.1): straight road, leader at a constant 36 km/h: (a) velocity, ego 72 km/h; "
        "(b) velocity, ego 108 km/h; (c) relative distance.",
        figures.following_figure(
            {k: ts(n) for k, n in S51.items()},
            "Fig. 12: straight road, leader at constant speed",
            fig_dir / "fig12_straight_const.png",
        ),
    )
    add(
        "Fig. 13 (5.2): straight road, leader changing speed (a, b: two decelerations; c, d: a "
        "deceleration then an abrupt acceleration): velocities of the leader and of the ego from "
        "72 and 108 km/h, and relative distance.",
        figures.profiles_figure(
            {p: {k: ts(n) for k, n in r.items()} for p, r in S52.items()},
            "Fig. 13: straight road, leader at various speeds",
            fig_dir / "fig13_straight_various.png",
        ),
    )
    add(
        "Fig. 15 (5.3): curved road (R = 500 m), leader 1 at 36 km/h in the ego's lane, leader 2 "
        "at 25 km/h in the adjacent lane: (a, c) velocity with ('ego 1') and without ('ego 2') "
        "distance compensation from 72 and 108 km/h; (b, d) straight-line ranges to both leaders "
        "without compensation, shaded where that run followed leader 2.",
        figures.curve_compensation_figure(
            {k: (ts(p[0]), ts(p[1])) for k, p in S53.items()},
            S53_LEADERS,
            "Fig. 15: curved road, leader at constant speed, adjacent-lane vehicle",
            fig_dir / "fig15_curve_compensation.png",
        ),
    )
    add(
        "Fig. 16 (5.4): curved road, leader decelerating twice to 36 km/h: (a) velocity, ego "
        "72 km/h; (b) velocity, ego 108 km/h; (c) relative distance.",
        figures.following_figure(
            {k: ts(n) for k, n in S54.items()},
            "Fig. 16: curved road, leader at various speeds",
            fig_dir / "fig16_curve_various.png",
        ),
    )
    short = {"two decelerations": "2 decel", "deceleration then abrupt acceleration": "decel+accel"}
    controls = {
        "5.1": {f"ego {k}": n for k, n in S51.items()},
        "5.2": {f"{short[p]}, ego {k}": n for p, r in S52.items() for k, n in r.items()},
        "5.3": {
            f"ego {k}, {('with', 'without')[i]} comp.": p[i] for k, p in S53.items() for i in (0, 1)
        },
        "5.4": {f"ego {k}": n for k, n in S54.items()},
    }
    for section, labelled in controls.items():
        slug = section.replace(".", "")
        add(
            f"Not in the paper ({section}): the ego's acceleration (SUMO-reported a and planned "
            "a_des, with the ±mu g bound), throttle and brake pressure, and the selected target.",
            figures.controls_figure(
                {k: ts(n) for k, n in labelled.items()},
                mu,
                f"Section {section}: acceleration, pedals, target",
                fig_dir / f"controls_{slug}.png",
            ),
        )
    return out


def summary_frame(runs: RunSet) -> pd.DataFrame:
    """One row per run (the summary fields), failed runs included with their error."""
    rows = [
        {
            "scenario": n,
            "status": "ok",
            "error": "",
            **{k: v for k, v in s.items() if k != "scenario"},
        }
        for n, s in runs.summaries.items()
    ]
    rows += [{"scenario": n, "status": "failed", "error": e} for n, e in runs.failed.items()]
    order = {n: i for i, n in enumerate(PAPER_RUNS)}
    rows.sort(key=lambda r: (order.get(r["scenario"], len(order)), r["scenario"]))
    return pd.DataFrame(rows)


def _cell(summary: Mapping[str, Any], key: str, spec: str) -> str:
    v = summary.get(key)
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "-"
    return spec.format(int(v) if spec.endswith("d}") else float(v))


def _timing_text(runs: RunSet) -> str:
    meta = runs.meta
    if "wall_s" not in meta:
        return "Wall time of the set: not recorded (this directory was not made by run_all)."
    cpu = sum(float(s.get("wall_s") or 0.0) for s in runs.summaries.values())
    return (
        f"Wall time of the whole set: {meta['wall_s']:.1f} s for {len(meta.get('runs', ()))} "
        f"runs on {meta.get('workers', '?')} worker processes (sum of the runs' own wall "
        f"times: {cpu:.1f} s)."
    )


def _md_escape(s: str) -> str:
    return s.replace("|", "\\|")


def render_markdown(
    claim_list: list[Claim], runs: RunSet, figs: list[tuple[str, Path]], out_dir: Path
) -> str:
    """report.md: claims table, run table, figures (linked by relative path).

    Without the paper's runs (``is_paper_set``): the run table alone, with the fleet's figures.
    """
    paper = is_paper_set(runs)
    fields = TABLE_FIELDS if paper else TABLE_FIELDS + FLEET_FIELDS
    lines = ["# " + _title(runs, out_dir.name), "", _intro(claim_list, runs), ""]
    if runs.failed:
        lines += ["**Failed runs:**", ""]
        lines += [f"- `{n}`: {_md_escape(e)}" for n, e in runs.failed.items()]
        lines.append("")
    if paper:
        lines += ["## Claims", "", "| id | claim | measured | result |", "|---|---|---|---|"]
        for c in claim_list:
            lines.append(
                f"| {c.id} | {_md_escape(c.text)} | {_md_escape(c.measured)} | "
                f"{'pass' if c.passed else '**FAIL**'} |"
            )
        lines.append("")
    lines += ["## Runs", ""]
    lines.append("| run | " + " | ".join(h for _, h, _ in fields) + " |")
    lines.append("|---" * (len(fields) + 1) + "|")
    for name in _ordered(runs.summaries):
        s = runs.summaries[name]
        lines.append(f"| {name} | " + " | ".join(_cell(s, k, f) for k, _, f in fields) + " |")
    if figs:
        lines += ["", "## Figures", ""]
    for caption, path in figs:
        rel = path.relative_to(out_dir).as_posix()
        lines += [f"![{_md_escape(caption)}]({rel})", "", caption, ""]
    return "\n".join(lines)


def _title(runs: RunSet, name: str) -> str:
    if is_paper_set(runs):
        return "Reproduction of Yin et al. (Sensors 2022), section 5"
    return f"Runs in {name}"


def _intro(claim_list: list[Claim], runs: RunSet) -> str:
    if is_paper_set(runs):
        passed = sum(c.passed for c in claim_list)
        return f"{passed} of {len(claim_list)} claims hold. {_timing_text(runs)}"
    return (
        f"{len(runs.summaries)} runs finished, {len(runs.failed)} failed. The fleet figures "
        "cover every driven vehicle (summary.json, fleet_*)."
    )


def _ordered(names: Iterable[str]) -> list[str]:
    order = {n: i for i, n in enumerate(PAPER_RUNS)}
    return sorted(names, key=lambda n: (order.get(n, len(order)), n))


_CSS = """
body { font-family: sans-serif; max-width: 1200px; margin: 2em auto; color: #222; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.6em; text-align: left; vertical-align: top; }
th { background: #f3f3f3; }
td.pass { color: #1a7f37; font-weight: bold; }
td.fail { color: #cf222e; font-weight: bold; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 2em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #444; }
"""


def render_html(claim_list: list[Claim], runs: RunSet, figs: list[tuple[str, Path]]) -> str:
    """report.html: the same content as report.md, self-contained (figures as data URIs)."""
    e = html.escape
    paper = is_paper_set(runs)
    fields = TABLE_FIELDS if paper else TABLE_FIELDS + FLEET_FIELDS
    title = _title(runs, "this directory")
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>sumo_cavoid: {e(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{e(title)}</h1>",
        f"<p>{e(_intro(claim_list, runs))}</p>",
    ]
    if runs.failed:
        parts.append("<p><strong>Failed runs:</strong></p><ul>")
        parts += [f"<li><code>{e(n)}</code>: {e(err)}</li>" for n, err in runs.failed.items()]
        parts.append("</ul>")
    if paper:
        parts += [
            "<h2>Claims</h2>",
            '<table class="claims">',
            "<tr><th>id</th><th>claim</th><th>measured</th><th>result</th></tr>",
        ]
        for c in claim_list:
            cls, word = ("pass", "pass") if c.passed else ("fail", "FAIL")
            parts.append(
                f"<tr><td>{e(c.id)}</td><td>{e(c.text)}</td><td>{e(c.measured)}</td>"
                f'<td class="{cls}">{word}</td></tr>'
            )
        parts.append("</table>")
    parts += [
        "<h2>Runs</h2>",
        '<table class="runs">',
        "<tr><th>run</th>" + "".join(f"<th>{e(h)}</th>" for _, h, _ in fields) + "</tr>",
    ]
    for name in _ordered(runs.summaries):
        s = runs.summaries[name]
        cells = "".join(f'<td class="num">{e(_cell(s, k, f))}</td>' for k, _, f in fields)
        parts.append(f"<tr><td>{e(name)}</td>{cells}</tr>")
    parts.append("</table>")
    if figs:
        parts.append("<h2>Figures</h2>")
    for caption, path in figs:
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        parts.append(
            f'<figure><img alt="{e(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{e(caption)}</figcaption></figure>"
        )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def claim_records(claim_list: list[Claim]) -> list[dict[str, Any]]:
    """Claims as JSON-ready dicts (non-finite numbers as null)."""
    recs = []
    for c in claim_list:
        d = dataclasses.asdict(c)
        d["values"] = {k: (v if isinstance(v, int) else _num(v)) for k, v in c.values.items()}
        recs.append(d)
    return recs


def write_report(out_dir: Path) -> list[Claim]:
    """Rebuild figures, claims and report of an output directory from its files alone.

    Parameters
    ----------
    out_dir : Path
        A directory with one ``NAME/`` per run (``summary.json``, ``timeseries.csv``), as
        ``reproduce.run_all`` or ``sumo-cavoid run`` write it.

    Returns
    -------
    list of Claim
        Also written to ``out_dir/claims.json``; with ``figures/*.png``, ``summary.csv``,
        ``report.md`` and ``report.html``.
    """
    out_dir = Path(out_dir)
    runs = load_dir(out_dir)
    if not is_paper_set(runs):  # a batch or a study: its runs and the fleet's figures
        results.write_csv(out_dir / "summary.csv", summary_frame(runs))
        results.write_text(out_dir / "report.md", render_markdown([], runs, [], out_dir))
        results.write_text(out_dir / "report.html", render_html([], runs, []))
        return []
    claim_list = claims(runs.summaries, runs.timeseries)
    figs = draw_figures(runs, out_dir / "figures")
    results.write_json(out_dir / "claims.json", claim_records(claim_list))
    results.write_csv(out_dir / "summary.csv", summary_frame(runs))
    results.write_text(out_dir / "report.md", render_markdown(claim_list, runs, figs, out_dir))
    results.write_text(out_dir / "report.html", render_html(claim_list, runs, figs))
    return claim_list


def is_paper_set(runs: RunSet) -> bool:
    """Whether a directory holds the paper's runs (or was made by ``reproduce``)."""
    return bool(runs.meta) or any(n in PAPER_RUNS for n in (*runs.summaries, *runs.failed))


def claims_markdown(claim_list: list[Claim]) -> str:
    """The claims as a markdown table (for a terminal or a commit message)."""
    rows = ["| id | measured | result |", "|---|---|---|"]
    rows += [
        f"| {c.id} | {_md_escape(c.measured)} | {'pass' if c.passed else 'FAIL'} |"
        for c in claim_list
    ]
    return "\n".join(rows)
