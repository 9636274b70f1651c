"""The benchmark's derived figures and its Markdown tables: ratios, the targets' verdicts."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sumo_cavoid.control.cavoid import STAGES

SOLVER_TARGET_US = 5.0  # plan() per vehicle at 1000 vehicles
SLSQP_TARGET_RATIO = 100.0  # SLSQP per solve / plan() per vehicle
GROWTH_SIZES = (100, 1000)  # growth: per-vehicle cost at the second over that at the first
GROWTH_TARGET = 1.2  # issue 15: at most this
STUDY_TARGET = 3.0  # issue 14: a share-0.3 study at most this times SUMO alone


def ratios(out: dict[str, Any]) -> dict[str, Any]:
    """The comparisons docs/performance.md section 1 names, at the sizes both sides were measured
    at."""
    r: dict[str, Any] = {"controller_per_acc": {}, "loop_per_acc": {}}
    for key, sumo in out["sumo"].items():
        acc = sumo["acc_us_per_vehicle_step"]
        ctrl = out["controller"].get(key)
        if ctrl is not None and acc > 0:
            r["controller_per_acc"][key] = ctrl["us_per_vehicle_step"] / acc
            # What one controlled vehicle costs in the co-simulation (controller + SUMO step +
            # the reads + setSpeed) against one vehicle SUMO drives itself with its ACC.
            r["loop_per_acc"][key] = (
                ctrl["us_per_vehicle_step"] + sumo["setspeed_us_per_vehicle_step"]
            ) / acc
    solver = out["solver"]
    if "speedup" in solver:
        r["slsqp_per_plan"] = solver["speedup"]
    return r


def growth(out: dict[str, Any]) -> dict[str, Any]:
    """Per-vehicle cost at 1000 vehicles over that at 100, for the controller alone and the
    closed loop (when a size is missing, as in a quick run: between the two largest measured)."""

    def of(figures: dict[str, Any]) -> dict[str, Any] | None:
        sizes = sorted(int(k) for k in figures)
        pair = GROWTH_SIZES if set(GROWTH_SIZES) <= set(sizes) else tuple(sizes[-2:])
        if len(pair) < 2:
            return None
        small, large = (figures[str(n)]["us_per_vehicle_step"] for n in pair)
        return {"from_n": pair[0], "to_n": pair[1], "ratio": large / small if small > 0 else None}

    return {"controller": of(out["controller"]), "closed_loop": of(out["closed_loop"]["many"])}


def _verdict(x: float | None, ok: Callable[[float], bool]) -> str:
    if x is None or not math.isfinite(x):
        return "not measured"
    return f"{_fmt(x)}, {'met' if ok(x) else 'not met'}"


def _fmt(x: float | None, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}" if abs(x) < 1e4 else f"{x:.0f}"


def format_table(out: dict[str, Any]) -> str:
    """The bench as Markdown tables (readable as plain text)."""
    m = out["machine"]
    lines = [
        "# sumo-cavoid bench" + (" (quick: sizes too small for figures)" if out["quick"] else ""),
        "",
        f"machine: {m['cpu_count']} CPUs ({m['processor']}), {m['platform']}; Python "
        f"{m['python']}, NumPy {m['numpy']}, Numba {m.get('numba')}, SciPy {m['scipy']}, "
        f"{m.get('sumo_runtime') or 'SUMO ' + str(m['eclipse_sumo'])}",
        "",
        "## Controller cost per controlled vehicle per step [µs] (synthetic worlds)",
        "",
        "Total: the step as a run takes it (fused where it can be); staged: the step stage by "
        "stage, with the stages' breakdown (docs/performance.md section 1).",
        "",
        "| n | objects | total | staged | radar | tracking | planner | actuation | other "
        "| ms/step |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in out["controller"].values():
        s = c["stage_us_per_vehicle_step"]
        lines.append(
            f"| {c['n']} | {c['objects']} | {_fmt(c['us_per_vehicle_step'])} | "
            f"{_fmt(c['staged_us_per_vehicle_step'])} | "
            + " | ".join(_fmt(s[k]) for k in (*STAGES, "other"))
            + f" | {_fmt(c['ms_per_step'])} |"
        )
    if (t := out.get("controller_threads")) is not None:
        lines += [
            "",
            f"With plan() in {t['threads']} threads (one per CPU, as `sumo-cavoid run` plans): "
            f"n = {t['n']}: {_fmt(t['us_per_vehicle_step'])} µs per vehicle step, planner "
            f"{_fmt(t['stage_us_per_vehicle_step']['planner'])}",
        ]
    lines += [
        "",
        "## SUMO per vehicle per step [µs]",
        "",
        "| N | ACC (SUMO's model) | setSpeed: SUMO step | read (world) | write (setSpeed) "
        "| setSpeed total | controller / ACC | co-sim vehicle / ACC |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    r = out["ratios"]
    for key, s in out["sumo"].items():
        lines.append(
            f"| {s['n']} | {_fmt(s['acc_us_per_vehicle_step'])} | "
            f"{_fmt(s['setspeed_step_us_per_vehicle_step'])} | "
            f"{_fmt(s['setspeed_read_us_per_vehicle_step'])} | "
            f"{_fmt(s['setspeed_write_us_per_vehicle_step'])} | "
            f"{_fmt(s['setspeed_us_per_vehicle_step'])} | "
            f"{_fmt(r['controller_per_acc'].get(key))} | {_fmt(r['loop_per_acc'].get(key))} |"
        )
    sol = out["solver"]
    summary = sol.get("summary", {})
    plan_us = sol.get("plan_us_per_vehicle", {})
    at_1000 = plan_us.get(1000)
    ratio_1000 = sol.get("speedup") if at_1000 is not None else None  # speedup is at the largest
    lines += [
        "",
        "## Solver",
        "",
        "plan() per vehicle [µs]: "
        + ", ".join(f"n={k}: {_fmt(v)}" for k, v in plan_us.items())
        + f"; SciPy SLSQP per solve: {_fmt(sol.get('slsqp_us_per_solve'))} µs; "
        f"SLSQP / plan: {_fmt(sol.get('speedup'))}",
        "",
        f"One evaluation of J over the horizon: {_fmt(sol.get('eval_us_per_vehicle'))} µs per "
        f"vehicle at n={max(plan_us, default='?')}, so plan() costs "
        f"{_fmt(sol.get('plan_in_evaluations'))} evaluations' worth",
        "",
        f"Targets (issue 3) at 1000 vehicles: plan() at most {SOLVER_TARGET_US:g} µs per vehicle: "
        f"{_verdict(at_1000, lambda x: x <= SOLVER_TARGET_US)}; SLSQP / plan at least "
        f"{SLSQP_TARGET_RATIO:g}: {_verdict(ratio_1000, lambda x: x >= SLSQP_TARGET_RATIO)}",
        "",
        f"J on {summary.get('states', 0)} FOLLOW states: SLSQP worse on "
        f"{_fmt(100 * sol.get('slsqp_worse_share', math.nan))} % "
        f"(infeasible {_fmt(100 * summary.get('slsqp_infeasible_share', math.nan))} %, "
        f"median excess {_fmt(summary.get('slsqp_median_excess_rel'))}, max "
        f"{_fmt(summary.get('slsqp_max_excess_rel'))} relative); plan worse than the "
        f"{_fmt(sol.get('grid_step_mps2'))} m/s^2 grid on "
        f"{_fmt(100 * sol.get('plan_worse_than_grid_share', math.nan))} % "
        f"(max {_fmt(summary.get('plan_vs_grid_max_rel'))} relative)",
        "",
        "## Closed loop: simulated seconds per wall second",
        "",
        "| run | controlled | sim s | wall s | sim s / wall s | SUMO alone: sim s / wall s "
        "| controller share | collisions |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, p in out["closed_loop"]["paper"].items():
        lines.append(
            f"| {name} | 1 | {_fmt(p['sim_s'])} | {_fmt(p['wall_s'])} | "
            f"{_fmt(p['sim_s_per_wall_s'])} | - | - | {p['collisions']} |"
        )
    for c in out["closed_loop"]["many"].values():
        lines.append(
            f"| multi-vehicle co-sim ({c['vehicles']} vehicles) | {c['n']} | {_fmt(c['sim_s'])} | "
            f"{_fmt(c['wall_s'])} | {_fmt(c['sim_s_per_wall_s'])} | "
            f"{_fmt(c.get('sumo_alone_sim_s_per_wall_s'))} | "
            f"{_fmt(100 * c['controller_share'])} % | {c['collisions']} |"
        )
    lines += _traffic_lines(out)
    lines += ["", "![cost per vehicle step against vehicles](bench_scaling.png)"]
    lines += ["", f"bench wall time: {_fmt(out['wall_s'])} s"]
    return "\n".join(lines)


def _traffic_lines(out: dict[str, Any]) -> list[str]:
    """Growth, the long run and the study against SUMO alone."""
    lines = ["", "## Growth, long run, study", ""]
    for key, label in (("controller", "controller alone"), ("closed_loop", "closed loop")):
        g = out["growth"].get(key)
        if g is not None:
            lines.append(
                f"Per-vehicle cost at {g['to_n']} over that at {g['from_n']} ({label}): "
                + _verdict(g["ratio"], lambda x: x <= GROWTH_TARGET)
                + f" (target at most {GROWTH_TARGET:g} from 100 to 1000)"
            )
    lr = out["long_run"]
    lines += [
        "",
        f"Long run (steady traffic, study loop): {_fmt(lr['sim_s'])} sim s, {lr['vehicles']} "
        f"vehicles ({lr['peak_vehicles']} on the road at most), {lr['controlled']} under cavoid; "
        f"{_fmt(lr['sim_s_per_wall_s'])} sim s / wall s; peak RSS {_fmt(lr['peak_rss_mb'])} MB, "
        f"growth from the first to the last tenth {_fmt(lr['rss_growth_mb'])} MB; "
        f"{lr['collisions']} collisions",
    ]
    st = out["study"]
    if "skipped" in st:
        lines += ["", f"Study against SUMO alone: skipped ({st['skipped']})"]
    else:
        lines += [
            "",
            f"Study against SUMO alone (the example study's files to {_fmt(st['end_s'])} s, "
            f"{st['share30_vehicles']} vehicles): SUMO alone {_fmt(st['sumo_alone_s'])} s, "
            f"share 0 {_fmt(st['share0_s'])} s ({_fmt(st['share0_per_sumo'])}x), share 0.3 "
            f"{_fmt(st['share30_s'])} s ({_fmt(st['share30_per_sumo'])}x, "
            f"{st['share30_controlled']} under cavoid); target at most {STUDY_TARGET:g}x: "
            + _verdict(st["share30_per_sumo"], lambda x: x <= STUDY_TARGET),
        ]
    return lines
