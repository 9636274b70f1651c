"""The cavoid controller without SUMO: sensor faults in the world it reads (DESIGN section 8)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sumo_cavoid import scenario
from sumo_cavoid.cavoid import CavoidController
from sumo_cavoid.controllers import Observation
from sumo_cavoid.planner import PlannerParams
from sumo_cavoid.sim import World
from tests.conftest import straight_scenario

MU = 0.9


def world(t: float, ego_x: float, lead_x: float, **faults: tuple[float, float]) -> World:
    """Ego and leader on a straight road (x along it); ``faults`` replace a field's values."""
    fields = {
        "x_m": (ego_x, lead_x),
        "y_m": (-2.0, -2.0),
        "heading_rad": (0.0, 0.0),
        "speed_mps": (20.0, 10.0),
        "accel_mps2": (0.0, 0.0),
        **faults,
    }
    return World(
        time_s=t,
        ids=("ego", "lead"),
        lane=np.array([0, 0]),
        lane_pos_m=np.array(fields["x_m"], dtype=float),
        length_m=np.array([4.5, 4.5]),
        width_m=np.array([1.8, 1.8]),
        **{k: np.array(v, dtype=float) for k, v in fields.items()},
    )


@pytest.mark.parametrize("actuation", ["plant", "lag", "ideal"])
def test_nan_readings_never_give_a_non_finite_or_out_of_range_command(tmp_path, actuation):
    sc = scenario.load(straight_scenario(tmp_path, "s", actuation=actuation, mu=MU))
    sc = dataclasses.replace(sc, planner=PlannerParams(leader_model="constant_accel"))
    ctrl = CavoidController(sc, ("ego",))
    nan = float("nan")
    faults = [
        {},
        {"heading_rad": (nan, 0.0)},  # the yaw-rate sensor's input
        {"speed_mps": (nan, 10.0)},  # the ego's own speed
        {"x_m": (20.0, nan)},  # the leader's position: no detection
        {"speed_mps": (20.0, nan)},  # the leader's speed: no range rate
        {"accel_mps2": (nan, nan)},
        {},
    ]
    for k, fault in enumerate(faults * 5):
        t = 0.1 * k
        w = world(t, 20.0 + 20.0 * t, 89.5 + 10.0 * t, **fault)
        obs = Observation(
            time_s=t, step_s=0.1, mu=MU, ids=("ego",), index=np.array([0]), world=w,
            set_speed_mps=np.array([20.0]), leader_gap_m=np.array([np.nan]),
            leader_speed_mps=np.array([np.nan]),
        )  # fmt: skip
        cmd = ctrl.step(obs)
        a = np.asarray(cmd.accel_mps2)
        assert np.isfinite(a).all(), (k, fault)
        assert np.abs(a).max() <= MU * 9.81 + 1e-9, (k, fault)
        assert np.isfinite(cmd.log["a_des_mps2"]).all(), (k, fault)
    # with clean readings the leader 65 m ahead is the target again
    assert cmd.log["target"][0] == "lead"
