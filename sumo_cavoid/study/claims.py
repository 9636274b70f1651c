"""The paper's claims (its section 5) measured on runs (docs/reproduction.md section 2).

One function, :func:`claims`, computes them for the report and for the tests. Each claim states
its measure and tolerance in its text; where the paper's wording admits several measures, the one
chosen is the simplest that tests what the paper says, and it is not tuned to pass. Each claim
also has a margin, how far it is from failing (docs/reproduction.md section 2): positive when it
holds, 1 at best for most claims; the smallest over the claim's runs.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from sumo_cavoid.common.units import G_MPS2
from sumo_cavoid.study import metrics

# all four of the paper's scenario families use mu = 0.9 (docs/reproduction.md section 1)
PAPER_MU = 0.9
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


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims, as measured on the runs.

    ``values`` holds the raw numbers behind ``measured`` (None where a run is missing or the
    quantity is undefined), so tests and readers can check them without parsing text.
    ``margin`` is the distance to the threshold as a fraction (docs/reproduction.md section 2):
    ``(T - x) / T`` for an upper bound ``x < T``; None when a run is missing or a quantity is
    undefined (the claim then fails). ``evaluated`` is False when the claim's runs are missing
    (a directory of some of the paper's runs): it is not passed, and reported as not run.
    """

    id: str
    text: str
    measured: str
    passed: bool
    margin: float | None
    values: dict[str, float | int | None] = field(default_factory=dict)
    evaluated: bool = True

    @property
    def result(self) -> str:
        """``pass``, ``FAIL`` or ``not run`` (its runs are missing)."""
        return "pass" if self.passed else ("FAIL" if self.evaluated else "not run")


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


# Margins (docs/reproduction.md section 2); each is the smallest over its runs.


def _below(xs: Iterable[float | None], limit: float) -> float | None:
    """``x < limit`` for every x: ``(limit - x) / limit`` (1 at x = 0, 0 at the threshold)."""
    ms = [None if x is None or not math.isfinite(x) else (limit - x) / limit for x in xs]
    return None if any(m is None for m in ms) else min(ms)


def _within(xs: Iterable[float | None], centre: float, half_width: float) -> float | None:
    """``|x - centre| <= half_width`` for every x: distance to the nearer edge over the
    half-width (1 at the centre, 0 at an edge)."""
    return _below((None if x is None else abs(x - centre) for x in xs), half_width)


def _more(pairs: Iterable[tuple[float | None, float | None]]) -> float | None:
    """``a > b`` (both >= 0) for every pair: ``(a - b) / a``, the relative difference to the
    quantity that must be the larger (1 when b = 0, 0 when they are equal)."""
    ms = []
    for a, b in pairs:
        if a is None or b is None:
            return None
        ms.append((a - b) / a if a > 0 else -1.0)  # a = 0 is never the larger of the two
    return min(ms)


def _count(ok: bool) -> float:
    """A count claim (no collision, no switch, a switch) has no distance: 1 held, -1 not."""
    return 1.0 if ok else -1.0


def claims(
    summaries: Mapping[str, Mapping[str, Any]], timeseries: Mapping[str, pd.DataFrame]
) -> list[Claim]:
    """The paper's claims (docs/reproduction.md section 2) measured on the runs, in its order.

    Parameters
    ----------
    summaries : mapping of run name -> summary dict (``summary.json``)
    timeseries : mapping of run name -> time series (``timeseries.csv`` or ``.parquet``)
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
            measured = f"missing run(s): {', '.join(absent)}"
            out.append(Claim(cid, text, measured, False, None, {}, evaluated=False))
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
            ok = total == 0
            values = {f"collisions.{n}": c for n, c in counts.items()}
            return Claim(cid, text, measured, ok, _count(ok), values)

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
            margin = min((limit[n] - peak[n]) / limit[n] for n in names)
            return Claim(cid, text, measured, ok, _num(margin), values)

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
            _below((None if d is None else abs(d) for d in dv.values()), SETTLED_DIFF_MPS),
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
            _more([(t72, t108)]),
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
        margin = _within(gap.values(), PAPER_FINAL_GAP_M, FINAL_GAP_TOL_M)
        values = {f"final_gap_m.{n}": g for n, g in gap.items()}
        return Claim("5.2-final-gap", text, measured, ok, margin, values)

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
            _below((None if d is None else abs(d) for d in dv.values()), SETTLED_DIFF_MPS),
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
        ok = all(s == 0 for s in sw.values())
        return Claim(
            "5.3-no-switch-with-compensation",
            text,
            measured,
            ok,
            _count(ok),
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
        ok = all(s >= 1 for s in sw.values())
        return Claim(
            "5.3-switch-without-compensation",
            text,
            measured,
            ok,
            _count(ok),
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
            _below(map(_num, std.values()), SMOOTH_STD_MPS),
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
            _more((_num(std[p[1]]), _num(std[p[0]])) for p in S53.values()),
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
        margins = (
            _below((None if d is None else abs(d) for d in dv.values()), SETTLED_DIFF_MPS),
            _below(map(_num, std.values()), SMOOTH_STD_MPS),
        )
        margin = None if None in margins else min(margins)
        return Claim("5.4-stable-tracking", text, measured, ok, margin, values)

    add("5.4-stable-tracking", text, names, stable)


def claim_records(claim_list: list[Claim]) -> list[dict[str, Any]]:
    """Claims as JSON-ready dicts (non-finite numbers as null)."""
    recs = []
    for c in claim_list:
        d = dataclasses.asdict(c)
        d["margin"] = _num(c.margin)
        d["values"] = {k: (v if isinstance(v, int) else _num(v)) for k, v in c.values.items()}
        recs.append(d)
    return recs
