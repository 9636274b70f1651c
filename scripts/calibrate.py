"""Calibrate the weights the paper leaves free on its own twelve runs (docs/reproduction.md
section 4).

Usage: ``python scripts/calibrate.py --out DIR [--workers N] [--resume] [--docs FILE]
[--plot FILE]``.

Each stage is a batch grid (docs/studies.md section 1) of ``[controller]`` overrides over the
twelve shipped paper scenarios, run with the batch runner on local processes; a grid point's
twelve runs are scored with :func:`sumo_cavoid.study.claims.claims`, and the point whose
smallest claim margin (docs/reproduction.md section 2) is largest wins. ``--docs`` rewrites the
``calibration`` block of the document with the table of every point, ``--plot`` writes the
smallest margin against each swept weight. ``--resume`` reuses runs already in ``DIR``.

Only the ratio ``k_v / k_s`` matters (J = k_v J1 + k_s J2 has the same minimiser when both
are scaled, and the centre of S_j depends on their ratio alone: docs/method.md section 4), so
``k_v`` stays 1 and ``k_s`` is swept. The sigmoid slope ``n`` is a constant of the planner, not
a scenario key, and is not swept.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import pandas as pd

from sumo_cavoid.study import batch, docblock, reproduce
from sumo_cavoid.study.claims import PAPER_RUNS, claims

# The stages: coarse over the ratio of the weights and the gap recovery, then refined around
# the best coarse point, then the smallest gap d_s at the refined best. Every stage names every
# key, in the same order, so a point two stages share is one set of runs.
STAGES: tuple[dict[str, list[float]], ...] = (
    {
        "controller.k_s": [0.5, 1.0, 2.0],
        "controller.gap_recovery_s": [0.0, 3.0, 6.0],
        "controller.d_s_m": [5.0],
    },
    # refined: the gap recovery between off and 3 s
    {
        "controller.k_s": [1.0],
        "controller.gap_recovery_s": [0.5, 1.0, 1.5, 2.0, 2.5],
        "controller.d_s_m": [5.0],
    },
    # the ratio of the weights further out, and the smallest gap d_s, without gap recovery
    {"controller.k_s": [0.2, 5.0], "controller.gap_recovery_s": [0.0], "controller.d_s_m": [5.0]},
    {"controller.k_s": [1.0], "controller.gap_recovery_s": [0.0], "controller.d_s_m": [3.0, 8.0]},
)
BLOCK = "calibration"


def grid_toml(scenarios: list[Path], grid: dict[str, list[float]]) -> str:
    """A batch grid file (docs/studies.md section 1) of ``grid`` over ``scenarios``."""
    lines = ["scenarios = [" + ", ".join(json.dumps(str(p)) for p in scenarios) + "]", ""]
    lines.append("[grid]")
    lines += [f"{json.dumps(k)} = {json.dumps(v)}" for k, v in grid.items()]
    return "\n".join(lines) + "\n"


def _key(job: batch.Job) -> tuple[tuple[str, float], ...]:
    return tuple((k, float(v)) for k, v in job.overrides if k.startswith("controller."))


def score(jobs: list[batch.Job], out_dir: Path) -> list[dict]:
    """One row per grid point: its overrides, every claim's margin, the smallest, the binding
    claim and how many claims hold."""
    points: dict[tuple, dict[str, str]] = {}
    for job in jobs:
        points.setdefault(_key(job), {})[job.path.stem] = job.name
    rows = []
    for key, names in points.items():
        summaries, series = {}, {}
        for base, name in names.items():
            run = out_dir / name
            if (run / "summary.json").exists() and (run / "timeseries.csv").exists():
                summaries[base] = json.loads((run / "summary.json").read_text())
                series[base] = pd.read_csv(run / "timeseries.csv", low_memory=False)
        found = claims(summaries, series)
        margins = {c.id: (-math.inf if c.margin is None else c.margin) for c in found}
        worst = min(margins, key=margins.get)
        rows.append(
            {
                **{k.split(".", 1)[1]: v for k, v in key},
                "held": sum(c.passed for c in found),
                "smallest": margins[worst],
                "binding": worst,
                **margins,
            }
        )
    return rows


def table_markdown(rows: list[dict], swept: list[str], best: dict) -> str:
    """The docs block: every point, best first, with its smallest margin and the claims that
    come closest to their thresholds."""
    accel = [c for c in rows[0] if c.endswith("accel-bound")]
    cols = ["5.3-fluctuation-without-compensation", "5.1-earlier-response", "5.2-in-step"]
    head = [*swept, "held", "smallest margin", "binding claim", "accel (min of 4)",
            "fluctuation", "earlier response", "in step"]  # fmt: skip
    out = ["| " + " | ".join(f"`{h}`" if h in swept else h for h in head) + " |"]
    out.append("|---" * len(head) + "|")

    def pct(x: float) -> str:
        return "n/a" if not math.isfinite(x) else f"{100 * x:.1f} %"

    for r in sorted(rows, key=lambda r: -r["smallest"]):
        mark = "**" if r is best else ""
        cells = [f"{r[k]:g}" for k in swept] + [f"{r['held']}/17"]
        cells += [f"{mark}{pct(r['smallest'])}{mark}", r["binding"]]
        cells += [pct(min(r[c] for c in accel))] + [pct(r[c]) for c in cols]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def plot(rows: list[dict], swept: list[str], best: dict, path: Path) -> None:
    """Per swept key, the longest slice of the grid along it (the other keys fixed; of equal
    ones, the best): the smallest margin and the margins of the claims that bind; every other
    point in grey, the chosen one a star. The axis is cut at -30 % (a point below it is drawn
    on the edge)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lo = -30.0
    accel = [c for c in rows[0] if c.endswith("accel-bound")]
    curves = {
        "smallest": ("smallest of 17", "k", "o-"),
        "accel": ("|a| <= mu g (smallest of 4)", "tab:red", "s--"),
        "5.3-fluctuation-without-compensation": ("5.3 fluctuation", "tab:blue", "^--"),
        "5.2-final-gap": ("5.2 final gap", "tab:green", "v--"),
    }

    def y(r: dict, c: str) -> float:
        v = min(r[a] for a in accel) if c == "accel" else r[c]
        return max(lo, 100 * v)

    fig, axes = plt.subplots(1, len(swept), figsize=(4.2 * len(swept), 3.8), squeeze=False)
    for ax, key in zip(axes[0], swept, strict=True):
        slices: dict[tuple, list[dict]] = {}
        for r in rows:
            slices.setdefault(tuple(r[k] for k in swept if k != key), []).append(r)
        line = max(slices.values(), key=lambda g: (len(g), max(r["smallest"] for r in g)))
        line.sort(key=lambda r: r[key])
        fixed = {k: line[0][k] for k in swept if k != key}
        rest = [r for r in rows if r not in line]
        ax.plot([r[key] for r in rest], [y(r, "smallest") for r in rest], ".", color="0.7",
                label="other points (smallest)")  # fmt: skip
        for c, (label, color, style) in curves.items():
            ax.plot([r[key] for r in line], [y(r, c) for r in line], style, color=color,
                    ms=4, lw=1, label=label)  # fmt: skip
        ax.plot(best[key], 100 * best["smallest"], "*", ms=14, color="gold", mec="k",
                label="chosen")  # fmt: skip
        ax.axhline(10, color="0.5", ls=":", lw=1)
        ax.set_ylim(lo - 3, 65)
        if key == "k_s":
            ax.set_xscale("log")
            ax.set_xticks(
                sorted({r[key] for r in rows}), [f"{v:g}" for v in sorted({r[key] for r in rows})]
            )
            ax.minorticks_off()
        others = ", ".join(f"{k} = {v:g}" for k, v in fixed.items())
        ax.set_xlabel(f"{key} ({others})", fontsize=8)
        ax.set_ylabel("claim margin [%]")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=6, loc="lower left")
    fig.suptitle("Paper runs: claim margins per grid point (dotted: 10 %)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="batch output directory")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--resume", action="store_true", help="reuse finished runs in --out")
    parser.add_argument("--docs", type=Path, help=f"rewrite the {BLOCK} block of this file")
    parser.add_argument("--plot", type=Path, help="write the margin plot here (PNG)")
    args = parser.parse_args(argv)
    if args.docs and (problem := docblock.problem(args.docs, BLOCK)):
        print(f"error: {problem}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    jobs: dict[str, batch.Job] = {}
    with reproduce.scenario_files() as paths:
        assert sorted(p.stem for p in paths) == sorted(PAPER_RUNS)
        for i, grid in enumerate(STAGES):
            assert list(grid) == list(STAGES[0]), "every stage names every key, in one order"
            grid_file = args.out / f"stage{i + 1}.toml"
            grid_file.write_text(grid_toml(paths, grid), encoding="utf-8")
            jobs |= {j.name: j for j in batch.expand(grid_file)}
        todo = list(jobs.values())
        print(f"{len(todo) // len(paths)} points, {len(todo)} runs", flush=True)

        def progress(row: dict) -> None:
            print(f"  {row['scenario']}: {row['status']} {row['error']}", flush=True)

        batch.run_batch(todo, args.out, args.workers, resume=args.resume, on_row=progress)
    rows = score(todo, args.out)
    swept = [k.split(".", 1)[1] for k in STAGES[0]]
    best = max(rows, key=lambda r: r["smallest"])
    pd.DataFrame(rows).to_csv(args.out / "calibration.csv", index=False)
    text = table_markdown(rows, swept, best)
    print(text)
    print("best: " + ", ".join(f"{k} = {best[k]:g}" for k in swept)
          + f": smallest margin {100 * best['smallest']:.1f} % ({best['binding']})")  # fmt: skip
    if args.docs:
        docblock.replace_block(args.docs, BLOCK, text)
    if args.plot:
        plot(rows, swept, best, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
