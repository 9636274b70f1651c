"""The benchmark's derived figures and its Markdown tables: ratios, the targets' verdicts."""

from __future__ import annotations

import math
from typing import Any

from sumo_cavoid.control.cavoid import STAGES

GROWTH_SIZES = (100, 1000)  # growth: per-vehicle cost at the second over that at the first
TARGET_N = "1000"  # the size the per-vehicle targets are set at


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


def targets(out: dict[str, Any]) -> list[dict[str, Any]]:
    """Every target the issues set for the bench's figures, with this run's value and whether
    it is met (None: not measured, as in a quick run without the size)."""
    ctrl, sumo = out["controller"].get(TARGET_N, {}), out["ratios"]["loop_per_acc"]
    threaded = out.get("controller_threads") or {}
    many = out["closed_loop"]["many"].get(TARGET_N, {})
    paper = [p["sim_s_per_wall_s"] for p in out["closed_loop"]["paper"].values()]
    g, study, sol = out["growth"], out["study"], out["solver"]
    rows = [  # issue, figure, value, "max" or "min", bound
        (3, "plan() per vehicle at 1000 vehicles [µs]",
         sol.get("plan_us_per_vehicle", {}).get(1000), "max", 5.0),
        (3, "SciPy SLSQP per solve / plan() per vehicle", sol.get("speedup"), "min", 100.0),
        (15, "controller per vehicle step at 1000 vehicles [µs]",
         ctrl.get("us_per_vehicle_step"), "max", 5.0),
        (15, f"the same, plan() in {threaded.get('threads', '?')} threads [µs]",
         threaded.get("us_per_vehicle_step") if str(threaded.get("n")) == TARGET_N else None,
         "max", 5.0),
        (15, "co-simulated vehicle / SUMO's ACC, at 1000", sumo.get(TARGET_N), "max", 5.0),
        (15, "one-vehicle paper runs, sim s / wall s (the slowest)", min(paper, default=None),
         "min", 300.0),
        (15, "1000 cavoid among 3000, sim s / wall s", many.get("sim_s_per_wall_s"), "min", 8.0),
        (15, "per-vehicle cost at 1000 / at 100, controller alone",
         (g.get("controller") or {}).get("ratio"), "max", 1.2),
        (15, "per-vehicle cost at 1000 / at 100, closed loop",
         (g.get("closed_loop") or {}).get("ratio"), "max", 1.2),
        (14, "study at share 0.3 / SUMO alone", study.get("share30_per_sumo"), "max", 3.0),
    ]  # fmt: skip
    return [
        {"issue": issue, "figure": figure, "value": value,
         "target": f"at {'most' if kind == 'max' else 'least'} {bound:g}",
         "met": None if value is None or not math.isfinite(value)
         else (value <= bound if kind == "max" else value >= bound)}
        for issue, figure, value, kind, bound in rows
    ]  # fmt: skip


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
        "## Targets",
        "",
        "| issue | figure | this run | target | |",
        "|---:|---|---:|---|---|",
    ]
    verdict = {True: "met", False: "not met", None: "not measured"}
    for t in out["targets"]:
        lines.append(
            f"| {t['issue']} | {t['figure']} | {_fmt(t['value'])} | {t['target']} "
            f"| {verdict[t['met']]} |"
        )
    lines += [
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
                f"{_fmt(g['ratio'])} (flat scaling: 1)"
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
            f"{st['share30_controlled']} under cavoid)",
        ]
    return lines
