"""The reproduction report: the paper's claims checked on real runs, figures, tables
(docs/reproduction.md section 2).

:func:`write_report` rebuilds it all from an output directory's files (:mod:`.rundir`), so
``sumo-cavoid report DIR`` writes exactly what ``sumo-cavoid reproduce`` wrote. Written into the
directory (each file atomically: temporary name, then rename): ``figures/*.png`` (the paper's
Figs. 12, 13, 15, 16 laid out as in the paper, plus control panels per section), ``claims.json``
(:mod:`.claims`), ``summary.csv`` (one row per run, failed runs included with their error),
``report.md`` and a self-contained ``report.html`` (:mod:`.render`). On a sweep of study runs,
``figures/sweep.png`` and ``sweep.csv`` instead (:mod:`.sweep`).
"""

from __future__ import annotations

from pathlib import Path

from sumo_cavoid.study import figures, results, sweep
from sumo_cavoid.study.claims import (
    PAPER_MU,
    S51,
    S52,
    S53,
    S53_LEADERS,
    S54,
    Claim,
    claim_records,
    claims,
)
from sumo_cavoid.study.render import render_html, render_markdown, summary_frame
from sumo_cavoid.study.rundir import RunSet, is_paper_set, load_dir


def write_report(out_dir: Path) -> list[Claim]:
    """Rebuild figures, claims and report of an output directory from its files alone.

    Parameters
    ----------
    out_dir : Path
        A directory with one ``NAME/`` per run (``summary.json``, ``timeseries.csv`` or
        ``timeseries.parquet``), as ``reproduce.run_all`` or ``sumo-cavoid run`` write it.

    Returns
    -------
    list of Claim
        Also written to ``out_dir/claims.json``; with ``figures/*.png``, ``summary.csv``,
        ``report.md`` and ``report.html``.
    """
    out_dir = Path(out_dir)
    runs = load_dir(out_dir)
    problem = results.own_files_problem(out_dir, _written(runs))
    if problem:  # a user's file of one of these names: nothing is written
        raise FileExistsError(problem)
    if not is_paper_set(runs):  # a batch or a study: its runs and the fleet's figures
        figs = []
        if runs.studies:  # a sweep of study runs: its measures against the swept value
            records, figs = sweep.write_sweep(runs.studies, runs.resolved, out_dir / "figures")
            if records:
                results.write_csv(out_dir / "sweep.csv", sweep.records_frame(records))
        if not (out_dir / "summary.csv").exists():  # a batch's own table (its swept fields,
            results.write_csv(out_dir / "summary.csv", summary_frame(runs))  # resumed) stays
        results.write_text(out_dir / "report.md", render_markdown([], runs, figs, out_dir))
        results.write_text(out_dir / "report.html", render_html([], runs, figs))
        return []
    claim_list = claims(runs.summaries, runs.timeseries)
    figs = draw_figures(runs, out_dir / "figures")
    results.write_json(out_dir / "claims.json", claim_records(claim_list))
    results.write_csv(out_dir / "summary.csv", summary_frame(runs))
    results.write_text(out_dir / "report.md", render_markdown(claim_list, runs, figs, out_dir))
    results.write_text(out_dir / "report.html", render_html(claim_list, runs, figs))
    return claim_list


PAPER_FILES = ("claims.json", "summary.csv", "report.md", "report.html")  # beside the paper's runs


def _written(runs: RunSet) -> tuple[str, ...]:
    """The files of ``results.OPENINGS`` that :func:`write_report` replaces when they are there
    (beside other runs than the paper's, a ``summary.csv`` that is there is kept, not replaced)."""
    if is_paper_set(runs):
        return PAPER_FILES
    return (("sweep.csv",) if runs.studies else ()) + ("report.md", "report.html")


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
