"""Shared helpers: scenario files written on the fly; the hypothesis profiles."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from sumo_cavoid.control.params import PlannerParams

# "ci" (the default): the same examples on every run and machine, so a failure reproduces and a
# pass means the same thing everywhere; no deadline and no speed health check, since Numba
# compiles on first call and the 2 cores are shared. "dev" explores new examples each run.
# Select one with HYPOTHESIS_PROFILE=dev or --hypothesis-profile=dev.
settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None)


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config):
    # In a hook, not at import: test modules import this file again as ``tests.conftest``,
    # which must not undo --hypothesis-profile (the hypothesis plugin loads it after this).
    profile = config.getoption("--hypothesis-profile", None)
    settings.load_profile(profile or os.environ.get("HYPOTHESIS_PROFILE", "ci"))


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


# The objective as first read (S_j centred at a fixed s_min = 15 m, t_h 1.6 s, v_max 1.1 v_des,
# no comfort profile, no gap recovery, constant-speed leader): the reading that the planner tests'
# hand values, named adversarial states and monotonicity counter-examples were found on.
S_MIN_PLANNER = PlannerParams(
    sigmoid_centre="s_min",
    t_h_s=1.6,
    v_max_factor=1.1,
    comfort="none",
    gap_recovery_s=0.0,
    leader_model="constant_speed",
)
