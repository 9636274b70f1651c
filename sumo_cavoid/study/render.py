"""The report's text: ``report.md``, a self-contained ``report.html`` (figures as data URIs), the
per-run table of ``summary.csv`` and the claims table for a terminal."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from sumo_cavoid.study.claims import PAPER_RUNS, Claim
from sumo_cavoid.study.results import OWN_MARK
from sumo_cavoid.study.rundir import RunSet, is_paper_set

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

# ...and of study runs (docs/studies.md section 5): the whole traffic, by class in summary.csv
STUDY_FIELDS = (
    ("controller", "controller", "{}"),
    ("share", "share", "{:.2f}"),
    ("seed", "seed", "{:d}"),
    ("vehicles", "vehicles", "{:d}"),
    ("controlled", "controlled", "{:d}"),
    ("arrived", "arrived", "{:d}"),
    ("collisions", "collisions", "{:d}"),
    ("teleports", "teleports", "{:d}"),
    ("vkm", "veh-km", "{:.1f}"),
    ("wall_s", "wall [s]", "{:.1f}"),
)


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
    if runs.studies:
        from sumo_cavoid.study.sweep import SEED_FIELD, flat_row, flatten, swept_fields

        swept = [k for k in swept_fields(runs.resolved) if k != SEED_FIELD]
        for n, s in runs.studies.items():
            flat = flatten(runs.resolved[n])
            rows.append({
                "scenario": n, "status": "ok", "error": "", **{k: flat.get(k) for k in swept},
                **{k: v for k, v in flat_row(s).items() if k != "scenario"},
            })  # fmt: skip
    rows += [{"scenario": n, "status": "failed", "error": e} for n, e in runs.failed.items()]
    order = {n: i for i, n in enumerate(PAPER_RUNS)}
    rows.sort(key=lambda r: (order.get(r["scenario"], len(order)), r["scenario"]))
    return pd.DataFrame(rows)


def _cell(summary: Mapping[str, Any], key: str, spec: str) -> str:
    v = summary.get(key)
    if v is None:
        return "-"
    if spec == "{}":
        return str(v)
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


def margin_text(c: Claim) -> str:
    """A claim's margin (docs/reproduction.md section 2) in per cent; "n/a" without one."""
    return "n/a" if c.margin is None else f"{100 * c.margin:.1f} %"


def render_markdown(
    claim_list: list[Claim], runs: RunSet, figs: list[tuple[str, Path]], out_dir: Path
) -> str:
    """report.md: claims table, run table, figures (linked by relative path).

    Without the paper's runs (``is_paper_set``): the run table alone, with the fleet's figures.
    """
    paper = is_paper_set(runs)
    fields = TABLE_FIELDS if paper else TABLE_FIELDS + FLEET_FIELDS
    lines = [OWN_MARK, "# " + _title(runs, out_dir.name), "", _intro(claim_list, runs), ""]
    if runs.failed:
        lines += ["**Failed runs:**", ""]
        lines += [f"- `{n}`: {_md_escape(e)}" for n, e in runs.failed.items()]
        lines.append("")
    if paper:
        lines += ["## Claims", "", "| id | claim | measured | margin | result |"]
        lines.append("|---|---|---|---|---|")
        for c in claim_list:
            lines.append(
                f"| {c.id} | {_md_escape(c.text)} | {_md_escape(c.measured)} | "
                f"{margin_text(c)} | {'**FAIL**' if c.result == 'FAIL' else c.result} |"
            )
        lines.append("")
    tables = [("Runs", fields, runs.summaries)] if runs.summaries or not runs.studies else []
    if runs.studies:
        tables.append(("Study runs", STUDY_FIELDS, runs.studies))
    for heading, columns, summaries in tables:
        lines += [f"## {heading}", ""]
        lines.append("| run | " + " | ".join(h for _, h, _ in columns) + " |")
        lines.append("|---" * (len(columns) + 1) + "|")
        for name in _ordered(summaries):
            s = summaries[name]
            lines.append(f"| {name} | " + " | ".join(_cell(s, k, f) for k, _, f in columns) + " |")
        lines.append("")
    if figs:
        lines += ["## Figures", ""]
    for caption, path in figs:
        rel = path.relative_to(out_dir).as_posix()
        lines += [f"![{_md_escape(caption)}]({rel})", "", caption, ""]
    return "\n".join(lines)


def _title(runs: RunSet, name: str) -> str:
    if is_paper_set(runs):
        return "Reproduction of Yin et al. (Sensors 2022), section 5"
    return f"Runs in {name}"


def claims_held_text(claim_list: list[Claim]) -> str:
    """``k of n claims hold`` and, where some claims' runs are missing, how many were not run."""
    held = sum(c.passed for c in claim_list)
    text = f"{held} of {len(claim_list)} claims hold"
    not_run = sum(not c.evaluated for c in claim_list)
    return text + (f" ({not_run} not run: their runs are missing)" if not_run else "")


def _intro(claim_list: list[Claim], runs: RunSet) -> str:
    if is_paper_set(runs):
        return f"{claims_held_text(claim_list)}. {_timing_text(runs)}"
    if runs.studies and not runs.summaries:
        return (
            f"{len(runs.studies)} study runs finished, {len(runs.failed)} failed. Measures by "
            "class are in summary.csv (CLASS.FIELD columns) and each run's summary.json."
        )
    return (
        f"{len(runs.summaries) + len(runs.studies)} runs finished, {len(runs.failed)} failed. "
        "The fleet figures cover every driven vehicle (summary.json, fleet_*)."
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
        OWN_MARK,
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
            "<tr><th>id</th><th>claim</th><th>measured</th><th>margin</th><th>result</th></tr>",
        ]
        for c in claim_list:
            cls, word = ("pass" if c.passed else "fail"), c.result
            parts.append(
                f"<tr><td>{e(c.id)}</td><td>{e(c.text)}</td><td>{e(c.measured)}</td>"
                f'<td class="num">{e(margin_text(c))}</td><td class="{cls}">{word}</td></tr>'
            )
        parts.append("</table>")
    tables = [("Runs", fields, runs.summaries)] if runs.summaries or not runs.studies else []
    if runs.studies:
        tables.append(("Study runs", STUDY_FIELDS, runs.studies))
    for heading, columns, summaries in tables:
        parts += [
            f"<h2>{heading}</h2>",
            '<table class="runs">',
            "<tr><th>run</th>" + "".join(f"<th>{e(h)}</th>" for _, h, _ in columns) + "</tr>",
        ]
        for name in _ordered(summaries):
            s = summaries[name]
            cells = "".join(f'<td class="num">{e(_cell(s, k, f))}</td>' for k, _, f in columns)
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


def claims_markdown(claim_list: list[Claim]) -> str:
    """The claims as a markdown table (for a terminal or a commit message)."""
    rows = ["| id | measured | margin | result |", "|---|---|---|---|"]
    rows += [
        f"| {c.id} | {_md_escape(c.measured)} | {margin_text(c)} | {c.result} |" for c in claim_list
    ]
    return "\n".join(rows)
