"""The ``sumo-cavoid`` command line (docs/outputs.md section 5).

Exit status: 0 done; 2 bad input (one line ``error: FILE: FIELD: what is wrong``, nothing written);
1 a run failed (the others still finish); 130 interrupted (finished runs are kept).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from collections.abc import Callable
from pathlib import Path

from sumo_cavoid.common import config
from sumo_cavoid.scenario import ScenarioError

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse exits with 2 already; keep its one-line form
        self.exit(EXIT_BAD_INPUT, f"error: {message}\n")


class Progress:
    """A one-line progress indicator on a terminal; silent when output is a file or a pipe."""

    def __init__(self, label: str, stream=sys.stderr) -> None:
        self.label, self.stream = label, stream
        self.live = stream.isatty()
        self.start = time.perf_counter()
        self.shown = -1

    def __call__(self, fraction: float) -> None:
        pct = int(fraction * 100)
        if self.live and pct != self.shown and time.perf_counter() - self.start > 0.5:
            self.shown = pct
            self.stream.write(f"\r{self.label}: {pct:3d} %")
            self.stream.flush()

    def done(self) -> None:
        if self.live and self.shown >= 0:
            self.stream.write("\r" + " " * (len(self.label) + 8) + "\r")


def _workers(text: str) -> int:
    """argparse type of ``--workers``: a whole number of processes, at least 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return value


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def cmd_run(args: argparse.Namespace) -> int:
    from sumo_cavoid import scenario as scenario_mod
    from sumo_cavoid.scenario import study as study_mod

    try:  # a file with a [sumo] table is a study (docs/studies.md section 5)
        scenarios = [
            study_mod.load(p) if study_mod.is_study(study_mod.read_toml(Path(p)))
            else scenario_mod.load(p)
            for p in args.scenarios
        ]  # fmt: skip
    except ScenarioError as e:
        return _fail(str(e))
    names = [s.name for s in scenarios]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        return _fail(f"{', '.join(sorted(dup))}: name: two scenarios would write the same output")
    from sumo_cavoid.study import results

    problem = results.out_dir_problem(Path(args.out), names)
    if not problem and args.gui:
        from sumo_cavoid.sim import display_problem

        if gui := display_problem():
            problem = f"--gui: {gui}"
    if problem:
        return _fail(problem)
    out = Path(args.out)
    fresh = not out.exists()
    status = _locked(out, "run", lambda: _run_scenarios(scenarios, args))
    if fresh:  # the lock made it: a folder left empty (nothing written) goes again
        with contextlib.suppress(OSError):
            out.rmdir()
    return status


def _locked(out: Path, command: str, work: Callable[[], int]) -> int:
    """``work()`` while holding the lock of ``out`` (``study.lock``): one writer per folder."""
    from sumo_cavoid.study import lock

    with contextlib.ExitStack() as stack:
        try:
            stale = stack.enter_context(lock.hold(out, command))
        except ScenarioError as e:
            return _fail(str(e))
        if stale:
            print(lock.took_over(out, stale), file=sys.stderr)
        return work()


def _run_scenarios(scenarios: list, args: argparse.Namespace) -> int:
    from sumo_cavoid.control import planner
    from sumo_cavoid.run.process import cpus

    # `run` has the machine to itself: plan() solves in one thread per CPU, unless
    # SUMO_CAVOID_THREADS says how many (docs/performance.md, "Threads")
    with planner.using_threads(config.threads_from_environment() or cpus()):
        return _run_each(scenarios, args)


def _run_each(scenarios: list, args: argparse.Namespace) -> int:
    from sumo_cavoid.scenario import study as study_mod
    from sumo_cavoid.study import results

    status = EXIT_OK
    backend = "traci" if args.gui else args.backend
    for sc in scenarios:
        progress = Progress(sc.name)
        try:
            if isinstance(sc, study_mod.Study):
                _run_study(sc, Path(args.out), backend, progress)
                continue
            summary, result = results.run_to_dir(
                sc, Path(args.out), backend=backend, gui=args.gui, progress=progress,
                figures=not args.no_figures,
            )  # fmt: skip
        except KeyboardInterrupt:  # outputs are published whole or not at all
            progress.done()
            print(f"{sc.name}: interrupted; its outputs were not written", file=sys.stderr)
            return 130
        except ScenarioError as e:  # SUMO refused a study's files (docs/studies.md section 5)
            progress.done()
            return _fail(str(e))
        except Exception as e:  # one failed run must not stop the others
            progress.done()
            notes = "".join(f" ({n})" for n in getattr(e, "__notes__", ()))
            print(f"{sc.name}: failed: {type(e).__name__}: {e}{notes}", file=sys.stderr)
            status = EXIT_FAILED
            continue
        progress.done()
        s = summary
        print(
            f"{sc.name}: collisions {s['collisions']}, min gap {_fmt(s['min_gap_m'])} m, "
            f"final gap {_fmt(s['final_gap_m'])} m, max decel {s['max_decel_mps2']:.2f} m/s², "
            f"target switches {s['target_switches']} ({result.wall_s:.1f} s)"
            + (f"; ended early at {_end_s(result)} s" if result.ended_early else "")
        )
    return status


def _run_study(study, out: Path, backend: str, progress: Progress) -> None:
    from sumo_cavoid.study import traffic

    s, outcome = traffic.run_study(study, out, backend=backend, progress=progress)
    progress.done()
    print(
        f"{study.name}: vehicles {s['vehicles']} ({s['controlled']} controlled), arrived "
        f"{s['arrived']}, collisions {s['collisions']}, teleports {s['teleports']}, to "
        f"{outcome.end_s:g} s ({outcome.wall_s:.1f} s)"
    )


def cmd_batch(args: argparse.Namespace) -> int:
    from sumo_cavoid.study import batch, results

    try:
        jobs = batch.expand(Path(args.grid))
    except ScenarioError as e:
        return _fail(str(e))
    out = Path(args.out)
    problem = results.out_dir_problem(out, [j.name for j in jobs])
    problem = problem or results.own_file_problem(out / "summary.csv")
    if problem:
        return _fail(problem)
    done = total = 0

    def on_plan(plan: batch.Plan) -> None:
        nonlocal total
        total = plan.todo
        if plan.stale_lock:
            from sumo_cavoid.study.lock import took_over

            print(took_over(out, plan.stale_lock), file=sys.stderr)
        for name, why in plan.redo.items():
            print(f"{name}: runs again: {why}", file=sys.stderr)

    def on_row(row: dict) -> None:
        nonlocal done
        done += 1
        state = row["status"] if row["status"] != "ok" else f"collisions {row['collisions']}"
        print(f"[{done}/{total}] {row['scenario']}: {state} {row.get('error', '')}".rstrip())

    try:
        table = batch.run_batch(
            jobs, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
            on_row=on_row, on_plan=on_plan,
        )  # fmt: skip
    except ScenarioError as e:  # no scheduler, or another batch's lock: nothing was written
        return _fail(str(e))
    except KeyboardInterrupt:
        print("interrupted: finished runs are kept; --resume runs the rest", file=sys.stderr)
        return 130
    failed = int((table["status"] != "ok").sum())
    print(f"{len(table)} runs, {failed} failed: {out / 'summary.csv'}")
    return EXIT_FAILED if failed else EXIT_OK


def cmd_reproduce(args: argparse.Namespace) -> int:
    from sumo_cavoid.study import report, results
    from sumo_cavoid.study.claims import PAPER_RUNS
    from sumo_cavoid.study.rundir import META_FILE

    problem = results.out_dir_problem(Path(args.out), PAPER_RUNS)
    problem = problem or results.own_files_problem(Path(args.out), (META_FILE, *report.PAPER_FILES))
    if not problem and args.docs:
        from sumo_cavoid.study import docblock

        problem = docblock.problem(Path(args.docs), "claims")
    if problem:
        return _fail(problem)
    return _locked(Path(args.out), "reproduce", lambda: _reproduce(args))


def _reproduce(args: argparse.Namespace) -> int:
    from sumo_cavoid.study import docblock, reproduce
    from sumo_cavoid.study.render import claims_markdown

    def progress(outcome, done: int, total: int) -> None:
        state = "ok" if outcome.ok else f"failed: {outcome.error}"
        print(f"[{done}/{total}] {outcome.name}: {state} ({outcome.wall_s:.1f} s)", flush=True)

    result = reproduce.run_all(Path(args.out), workers=args.workers, progress=progress)
    print(claims_markdown(result.claims))
    held = sum(c.passed for c in result.claims)
    print(f"{held}/{len(result.claims)} claims hold; report: {Path(args.out) / 'report.html'}")
    if args.docs:
        docblock.replace_block(Path(args.docs), "claims", claims_markdown(result.claims))
        print(f"{args.docs}: claims table rewritten")
    return result.exit_status


def cmd_report(args: argparse.Namespace) -> int:
    from sumo_cavoid.study import render, report

    out = Path(args.dir)
    if not out.is_dir():
        return _fail(f"{out}: not a directory of run outputs")
    if not any((p / "summary.json").is_file() for p in out.iterdir() if p.is_dir()):
        return _fail(f"{out}: holds no run outputs (no NAME/summary.json); nothing was written")
    try:
        claims = report.write_report(out)
    except FileExistsError as e:  # a file of the user's where the report would go
        return _fail(str(e))
    if claims:
        print(f"{out / 'report.html'}: {render.claims_held_text(claims)}")
    else:  # not the paper's runs: a report of the runs themselves
        print(f"{out / 'report.html'}: the runs' table (not the paper's runs: no claims)")
    return EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    from sumo_cavoid.bench import runner as bench
    from sumo_cavoid.study import results

    problem = results.out_dir_problem(Path(args.out)) if args.out else None
    if not problem and args.docs:
        from sumo_cavoid.study import docblock

        problem = docblock.problem(Path(args.docs), "bench")
    if problem:
        return _fail(problem)
    out = bench.run_bench(Path(args.out) if args.out else None, quick=args.quick)
    if args.docs:
        from sumo_cavoid.bench.plot import PLOT_FILE, scaling_plot

        docblock.replace_block(Path(args.docs), "bench", bench.format_table(out))
        scaling_plot(out, Path(args.docs).with_name(PLOT_FILE))
        print(f"{args.docs}: benchmark tables and {PLOT_FILE} rewritten")
    return EXIT_OK


def _end_s(result) -> str:
    return f"{result.end_s:.1f}"


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sumo-cavoid")
    except PackageNotFoundError:
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="sumo-cavoid",
        description="Longitudinal predictive collision avoidance (Yin et al. 2022) in SUMO.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", help="run scenario files and write time series and summaries")
    run.add_argument("scenarios", nargs="+", metavar="SCENARIO.toml", help="scenario files")
    run.add_argument("--out", required=True, metavar="DIR", help="writes DIR/NAME/ per scenario")
    run.add_argument(
        "--backend",
        choices=("libsumo", "traci"),
        default="libsumo",
        help="libsumo (in process, default) or traci (a SUMO process over a socket)",
    )
    run.add_argument("--gui", action="store_true", help="watch the run in sumo-gui (TraCI)")
    run.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    run.set_defaults(func=cmd_run)

    rep = sub.add_parser("reproduce", help="run the paper's scenarios; write figures and claims")
    rep.add_argument("--out", default="results", metavar="DIR", help="output (default: results)")
    rep.add_argument(
        "--workers", type=_workers, default=None, help="parallel processes (default: CPUs)"
    )
    rep.add_argument(
        "--docs",
        metavar="FILE",
        help="also rewrite the claims table in FILE (docs/reproduction.md)",
    )
    rep.set_defaults(func=cmd_reproduce)

    bat = sub.add_parser("batch", help="run a grid of scenario variants (local processes or Dask)")
    bat.add_argument("grid", metavar="GRID.toml", help="base scenarios, seeds and a [grid]")
    bat.add_argument("--out", required=True, metavar="DIR", help="DIR/NAME/ per run, summary.csv")
    bat.add_argument(
        "--workers", type=_workers, default=None, help="local processes (default: CPUs)"
    )
    bat.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler, e.g. tcp://h:8786")
    bat.add_argument(
        "--resume", action="store_true", help="skip runs that finished before with the same inputs"
    )
    bat.set_defaults(func=cmd_batch)

    ben = sub.add_parser("bench", help="measure speed against SUMO's models and SciPy")
    ben.add_argument("--out", metavar="DIR", help="also write bench.json and bench.md here")
    ben.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    ben.add_argument(
        "--docs", metavar="FILE", help="also rewrite the tables in FILE (docs/performance.md)"
    )
    ben.set_defaults(func=cmd_bench)

    rpt = sub.add_parser("report", help="rebuild figures, claims and report from a DIR")
    rpt.add_argument("dir", metavar="DIR", help="an output directory of run, batch or reproduce")
    rpt.set_defaults(func=cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:  # before anything imports the planner, which reads it
        config.threads_from_environment()
    except config.ConfigError as e:
        return _fail(str(e))
    try:
        return args.func(args)
    except KeyboardInterrupt:  # every output is published whole or not at all
        print("interrupted: finished outputs are kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
