"""Shared helpers: scenario files written on the fly."""

from __future__ import annotations

import textwrap
from pathlib import Path

BASE = """\
duration_s = {duration_s}
step_s = {step_s}
mu = {mu}

[road]
kind = "straight"
lanes = 2
lane_width_m = 4.0
length_m = 3000.0

[ego]
speed_kmh = {ego_kmh}
lane = 0
controller = "{controller}"
actuation = "{actuation}"

[[vehicle]]
id = "lead"
lane = 0
gap_m = {gap_m}
speed_kmh = {lead_kmh}
"""


DEFAULTS = dict(
    duration_s=40.0,
    step_s=0.1,
    mu=0.9,
    ego_kmh=72.0,
    controller="cavoid",
    actuation="ideal",
    gap_m=65.0,
    lead_kmh=36.0,
)


def straight_scenario(tmp_path: Path, name: str = "case", **fields) -> Path:
    """Write the straight-road following scenario with ``fields`` overriding its values."""
    values = {**DEFAULTS, **fields}
    path = tmp_path / f"{name}.toml"
    path.write_text(BASE.format(**values))
    return path


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(text))
    return path
