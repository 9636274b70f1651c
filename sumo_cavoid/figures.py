"""Figures as PNG: one overview per run, and the paper's figure layouts for the reproduction."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: batches run without a display
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from sumo_cavoid.loop import EGO_ID  # noqa: E402


def run_figure(ts: pd.DataFrame, title: str, path: Path) -> None:
    """Speed of every vehicle, the ego's gap, acceleration (with a_des) and target over time."""
    ego = ts[ts["vehicle"] == EGO_ID]
    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    for vid, g in ts.groupby("vehicle", sort=False):
        axes[0].plot(g["time_s"], g["speed_mps"] * 3.6, label=vid)
    axes[0].set_ylabel("speed [km/h]")
    axes[0].legend(loc="best", fontsize=8)
    axes[1].plot(ego["time_s"], ego["leader_gap_m"], label="gap to lane leader (truth)")
    axes[1].plot(ego["time_s"], ego["gap_m"], "--", label="gap to target (perceived)")
    if ego["d_des_m"].notna().any():
        axes[1].plot(ego["time_s"], ego["d_des_m"], ":", label="d_des")
    axes[1].set_ylabel("distance [m]")
    axes[1].legend(loc="best", fontsize=8)
    axes[2].plot(ego["time_s"], ego["accel_mps2"], label="a (SUMO)")
    if ego["a_des_mps2"].notna().any():
        axes[2].plot(ego["time_s"], ego["a_des_mps2"], "--", label="a_des")
    axes[2].set_ylabel("accel [m/s²]")
    axes[2].legend(loc="best", fontsize=8)
    codes, names = pd.factorize(ego["target"].fillna("none"))
    axes[3].step(ego["time_s"], codes, where="post")
    axes[3].set_yticks(range(len(names)), list(names))
    axes[3].set_ylabel("target")
    axes[3].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
