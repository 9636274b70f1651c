"""The bench's one figure: cost per vehicle per step against the number of vehicles."""

from __future__ import annotations

from pathlib import Path
from typing import Any

PLOT_FILE = "bench_scaling.png"  # beside bench.md, and in docs/ for docs/performance.md


def scaling_plot(out: dict[str, Any], path: Path) -> Path:
    """Per-vehicle cost [µs per vehicle step] against vehicles, log-log: the controller alone,
    SUMO's ACC, setSpeed-driven vehicles (SUMO's step and the I/O) and the closed loop."""
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

    from sumo_cavoid.study.figures import _save

    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()

    def line(figures: dict[str, Any], key: str, label: str, style: str) -> None:
        points = sorted((int(n), f[key]) for n, f in figures.items())
        if points:
            ax.plot(*zip(*points, strict=True), style, label=label)

    line(out["controller"], "us_per_vehicle_step", "controller alone (synthetic worlds)", "o-")
    line(out["sumo"], "acc_us_per_vehicle_step", "SUMO's own ACC", "s-")
    line(out["sumo"], "setspeed_us_per_vehicle_step", "setSpeed: SUMO step + I/O", "^-")
    line(out["sumo"], "setspeed_io_us_per_vehicle_step", "setSpeed: I/O alone", "v--")
    line(out["closed_loop"]["many"], "us_per_vehicle_step",
         "closed loop, per controlled vehicle (3x as many on the road)", "D-")  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("vehicles (controlled, or SUMO's)")
    ax.set_ylabel("µs per vehicle per step")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    return _save(fig, path)
