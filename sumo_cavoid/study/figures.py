"""Figures as PNG: one overview per run, and the paper's figure layouts for the reproduction.

The paper-layout functions take time series (frames of ``timeseries.csv`` or ``.parquet``,
docs/outputs.md section 1) keyed by a legend label, so they neither know scenario names nor read
files; ``report`` picks the runs. A run that is missing (it failed) is passed as ``None`` and
drawn as an empty panel that says so, so a figure never silently drops a case. Every PNG is
written to a temporary name and renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from sumo_cavoid.common.units import G_MPS2, KMH_PER_MPS
from sumo_cavoid.run.loop import EGO_ID
from sumo_cavoid.scenario import VEHICLE_LENGTH_M

DPI = 90


def _save(fig: Figure, path: Path) -> Path:
    """Save ``fig`` as PNG under a temporary name, then rename it into place, and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}.png")
    try:
        fig.savefig(tmp, dpi=DPI)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _ego(ts: pd.DataFrame) -> pd.DataFrame:
    return ts[ts["vehicle"] == EGO_ID]


def _missing(ax: Axes, label: str) -> None:
    ax.text(
        0.5,
        0.5,
        f"{label}: no run (failed or missing)",
        ha="center",
        va="center",
        transform=ax.transAxes,
        color="tab:red",
    )


def _label_pair(vel: Axes, dist: Axes, vel_title: str, dist_title: str) -> None:
    """Titles, axis labels and legends of a (velocity, relative distance) pair of panels."""
    vel.set_title(vel_title, fontsize=10)
    vel.set_ylabel("velocity [km/h]")
    dist.set_title(dist_title, fontsize=10)
    dist.set_ylabel("distance [m]")
    for ax in (vel, dist):
        ax.legend(loc="best", fontsize=8)


def _finish_pairs(fig: Figure, axes, title: str, path: Path) -> Path:
    """Time labels on the bottom row, panel letters, the title; save."""
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    _letters(axes)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def run_figure(ts: pd.DataFrame, title: str, path: Path) -> None:
    """Speed of every vehicle, the ego's gap, acceleration (with a_des) and target over time."""
    ego = _ego(ts)
    fig = Figure(figsize=(8, 10))
    axes = fig.subplots(4, 1, sharex=True)
    # In traffic, name only the ego and the vehicles it followed; the rest are grey context.
    named = {EGO_ID, *ego["target"].dropna(), *ego["leader"].dropna()}
    crowded = ts["vehicle"].nunique() > 8
    for vid, g in ts.groupby("vehicle", sort=False):
        if crowded and vid not in named:
            axes[0].plot(g["time_s"], g["speed_mps"] * KMH_PER_MPS, color="0.8", lw=0.6)
        else:
            axes[0].plot(g["time_s"], g["speed_mps"] * KMH_PER_MPS, label=vid)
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
    _target_panel(axes[3], ego)
    axes[3].set_xlabel("time [s]")
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)


def _velocity_panel(ax: Axes, ts: pd.DataFrame, title: str) -> None:
    """Every vehicle's speed over time, the ego drawn last and thickest (the paper's panels)."""
    for vid, g in ts.groupby("vehicle", sort=False):
        if vid != EGO_ID:
            ax.plot(g["time_s"], g["speed_mps"] * KMH_PER_MPS, "--", label=str(vid))
    ego = _ego(ts)
    ax.plot(ego["time_s"], ego["speed_mps"] * KMH_PER_MPS, lw=2, label="ego")
    ax.set_title(title, fontsize=10)
    ax.set_ylabel("velocity [km/h]")
    ax.legend(loc="best", fontsize=8)


def _target_panel(ax: Axes, ego: pd.DataFrame) -> None:
    """The selected target's id as a step plot over categorical levels ('none' = no target)."""
    ids = ego["target"].fillna("none").astype(str)
    # 'none' at the bottom, vehicles in name order, so panels side by side read alike
    names = ["none", *sorted(set(ids) - {"none"})]
    codes = ids.map({n: i for i, n in enumerate(names)}).to_numpy()
    ax.step(ego["time_s"], codes, where="post")
    ax.set_yticks(range(len(names)), list(names))
    ax.set_ylim(-0.5, max(len(names) - 0.5, 0.5))
    ax.set_ylabel("target")


def _letters(axes) -> None:
    """Prefix the panels' titles with (a), (b), ... in reading order, as the paper labels them."""
    for letter, ax in zip("abcdefghij", np.ravel(axes), strict=False):
        ax.set_title(f"({letter}) {ax.get_title()}", fontsize=10)


def following_figure(runs: Mapping[str, pd.DataFrame | None], title: str, path: Path) -> Path:
    """Paper Figs. 12 and 16: a velocity panel per run (ego and leader), then relative distance.

    Parameters
    ----------
    runs : mapping of label -> time series or None
        In panel order, e.g. ``{"72 km/h": ts72, "108 km/h": ts108}``.
    title : str
        The figure's title.
    path : Path
        Where the PNG goes.

    Notes
    -----
    The relative distance is SUMO's along-lane bumper-to-bumper gap to the ego's lane leader
    (``leader_gap_m``, ground truth), what the paper's CarSim plots show.
    """
    n = len(runs)
    fig = Figure(figsize=(8, 3 * (n + 1)))
    axes = fig.subplots(n + 1, 1, sharex=True)
    for ax, (label, ts) in zip(axes, runs.items(), strict=False):
        if ts is None:
            _missing(ax, label)
            ax.set_title(f"velocity (ego {label})", fontsize=10)
            continue
        _velocity_panel(ax, ts, f"velocity (ego {label})")
    dist = axes[-1]
    for label, ts in runs.items():
        if ts is not None:
            ego = _ego(ts)
            dist.plot(ego["time_s"], ego["leader_gap_m"], label=f"ego {label}")
    dist.set_title("relative distance", fontsize=10)
    dist.set_ylabel("distance [m]")
    dist.set_xlabel("time [s]")
    if dist.lines:
        dist.legend(loc="best", fontsize=8)
    else:
        _missing(dist, "all runs")
    _letters(axes)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def profiles_figure(
    profiles: Mapping[str, Mapping[str, pd.DataFrame | None]], title: str, path: Path
) -> Path:
    """Paper Fig. 13: a row per leader speed profile; velocities of all runs, relative distance.

    Parameters
    ----------
    profiles : mapping of profile label -> (mapping of ego label -> time series or None)
        E.g. ``{"two decelerations": {"72 km/h": ts, "108 km/h": ts}, ...}``. Runs of one
        profile share the leader, which is drawn once, from the first run present.
    title : str
        The figure's title.
    path : Path
        Where the PNG goes.
    """
    fig = Figure(figsize=(12, 3.6 * len(profiles)))
    axes = fig.subplots(len(profiles), 2, squeeze=False)
    for row, (profile, runs) in enumerate(profiles.items()):
        vel, dist = axes[row]
        present = {k: v for k, v in runs.items() if v is not None}
        if not present:
            _missing(vel, profile)
            _missing(dist, profile)
            continue
        first = next(iter(present.values()))
        for vid, g in first.groupby("vehicle", sort=False):
            if vid != EGO_ID:
                vel.plot(g["time_s"], g["speed_mps"] * KMH_PER_MPS, "k--", label=f"{vid} (leader)")
        for label, ts in runs.items():
            if ts is None:
                vel.plot([], [], label=f"ego {label}: no run")
                continue
            ego = _ego(ts)
            vel.plot(ego["time_s"], ego["speed_mps"] * KMH_PER_MPS, label=f"ego {label}")
            dist.plot(ego["time_s"], ego["leader_gap_m"], label=f"ego {label}")
        dist.axhline(25.0, color="0.6", lw=0.8, ls=":", label="25 m (paper's final gap)")
        _label_pair(
            vel, dist, f"velocity, leader {profile}", f"relative distance, leader {profile}"
        )
    return _finish_pairs(fig, axes, title, path)


def straight_line_range_m(
    ts: pd.DataFrame, other: str, other_length_m: float = VEHICLE_LENGTH_M
) -> pd.DataFrame:
    """Straight-line range from the ego's front bumper to ``other``'s rear, per time step.

    This is what a forward radar measures (no road geometry), so it is the distance a controller
    without curve compensation reasons with. Positions are front-bumper centres (``x_m, y_m``);
    the other's rear is taken ``other_length_m`` behind its front, which on a 500 m radius is off
    by well under a centimetre. Once the other vehicle is no longer ahead of the ego (the ego has
    drawn level with it, or passed it, in the next lane), the range is NaN: a forward radar does
    not see it, and a distance to a car alongside is not a following distance.

    Returns
    -------
    DataFrame with columns ``time_s, range_m`` over the steps where both vehicles exist.
    """
    ego = _ego(ts)[["time_s", "x_m", "y_m"]]
    them = ts[ts["vehicle"] == other][["time_s", "x_m", "y_m"]]
    both = ego.merge(them, on="time_s", suffixes=("_e", "_o"))
    dx = (both["x_m_o"] - both["x_m_e"]).to_numpy()
    dy = (both["y_m_o"] - both["y_m_e"]).to_numpy()
    # The ego's heading from its own track (SUMO's angle is not logged); the first step repeats
    # the second's heading.
    hx = np.gradient(both["x_m_e"].to_numpy()) if len(both) > 1 else np.ones(len(both))
    hy = np.gradient(both["y_m_e"].to_numpy()) if len(both) > 1 else np.zeros(len(both))
    ahead = (dx * hx + dy * hy) > other_length_m * np.hypot(hx, hy)
    rng = np.where(ahead, np.hypot(dx, dy) - other_length_m, np.nan)
    return pd.DataFrame({"time_s": both["time_s"].to_numpy(), "range_m": rng})


def curve_compensation_figure(
    pairs: Mapping[str, tuple[pd.DataFrame | None, pd.DataFrame | None]],
    leaders: tuple[str, str],
    title: str,
    path: Path,
) -> Path:
    """Paper Fig. 15: per ego speed, velocity with ('ego 1') and without ('ego 2') compensation,
    and the distances to both leaders without compensation.

    Parameters
    ----------
    pairs : mapping of ego label -> (with compensation, without compensation)
        Time series of the two runs, e.g. ``{"72 km/h": (ts_exact, ts_none), ...}``.
    leaders : (str, str)
        Ids of leader 1 (ego's lane) and leader 2 (adjacent lane).
    title : str
        The figure's title.
    path : Path
        Where the PNG goes.

    Notes
    -----
    'before compensation 1/2' are straight-line radar ranges (:func:`straight_line_range_m`) in
    the run without compensation; the along-lane gap to leader 1 with compensation is drawn
    thin for comparison. Shading marks where the run without compensation followed leader 2.
    """
    fig = Figure(figsize=(12, 3.8 * len(pairs)))
    axes = fig.subplots(len(pairs), 2, squeeze=False)
    lead1, lead2 = leaders
    for row, (label, (with_c, without_c)) in enumerate(pairs.items()):
        vel, dist = axes[row]
        if with_c is None and without_c is None:
            _missing(vel, label)
            _missing(dist, label)
            continue
        base = with_c if with_c is not None else without_c
        for vid, style in ((lead1, "k--"), (lead2, "k:")):
            g = base[base["vehicle"] == vid]
            vel.plot(g["time_s"], g["speed_mps"] * KMH_PER_MPS, style, label=f"{vid}")
        for ts, name in (
            (with_c, "ego 1 (with compensation)"),
            (without_c, "ego 2 (without compensation)"),
        ):
            if ts is None:
                vel.plot([], [], label=f"{name}: no run")
                continue
            ego = _ego(ts)
            vel.plot(ego["time_s"], ego["speed_mps"] * KMH_PER_MPS, lw=1.8, label=name)
        if without_c is not None:
            for i, vid in enumerate(leaders, start=1):
                r = straight_line_range_m(without_c, vid)
                dist.plot(r["time_s"], r["range_m"], label=f"before compensation {i} (to {vid})")
            ego = _ego(without_c)
            on2 = (ego["target"].astype(str) == lead2).to_numpy()
            if on2.any():
                t = ego["time_s"].to_numpy()
                dist.fill_between(
                    t,
                    0,
                    1,
                    where=on2,
                    step="post",
                    color="tab:orange",
                    alpha=0.12,
                    transform=dist.get_xaxis_transform(),
                    label=f"target = {lead2} (no compensation)",
                )
        else:
            _missing(dist, f"{label} without compensation")
        if with_c is not None:
            ego = _ego(with_c)
            dist.plot(
                ego["time_s"],
                ego["leader_gap_m"],
                color="0.5",
                lw=0.8,
                label=f"with compensation: gap to {lead1}",
            )
        _label_pair(vel, dist, f"velocity (ego {label})", f"relative distance (ego {label})")
    # The paper's order is (a) velocity 72, (b) distance 72, (c) velocity 108, (d) distance 108.
    return _finish_pairs(fig, axes, title, path)


def controls_figure(
    runs: Mapping[str, pd.DataFrame | None], mu: float, title: str, path: Path
) -> Path:
    """Panels the paper did not show: a and a_des, throttle and brake, target id; a column per run.

    Parameters
    ----------
    runs : mapping of label -> time series or None
        One column each.
    mu : float
        Road adhesion: the +-mu g bound is drawn on the acceleration panels.
    title : str
        The figure's title.
    path : Path
        Where the PNG goes.
    """
    n = len(runs)
    fig = Figure(figsize=(4.2 * n, 8))
    axes = fig.subplots(3, n, sharex="col", squeeze=False)
    mu_g = mu * G_MPS2
    for col, (label, ts) in enumerate(runs.items()):
        acc, ped, tgt = axes[:, col]
        acc.set_title(label, fontsize=10)
        if ts is None:
            for ax in (acc, ped, tgt):
                _missing(ax, label)
            continue
        ego = _ego(ts)
        t = ego["time_s"]
        acc.plot(t, ego["accel_mps2"], label="a (SUMO)")
        acc.plot(t, ego["a_des_mps2"], "--", label="a_des")
        for sign in (1, -1):
            acc.axhline(sign * mu_g, color="tab:red", lw=0.8, ls=":")
        acc.plot([], [], color="tab:red", lw=0.8, ls=":", label="±mu g")
        ped.plot(t, ego["throttle_pct"], color="tab:green", label="throttle [%]")
        ped.set_ylim(-5, 105)
        brake = ped.twinx()
        brake.plot(t, ego["brake_mpa"], color="tab:purple", label="brake [MPa]")
        brake.set_ylabel("brake [MPa]", color="tab:purple")
        ped.plot([], [], color="tab:purple", label="brake [MPa]")
        _target_panel(tgt, ego)
        tgt.set_xlabel("time [s]")
        if col == 0:
            acc.set_ylabel("acceleration [m/s²]")
            ped.set_ylabel("throttle [%]", color="tab:green")
        acc.legend(loc="lower right", fontsize=7)
        ped.legend(loc="upper right", fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
