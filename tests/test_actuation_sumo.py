"""The cavoid controller with the full plant actuation in real SUMO (issue 5; paper section 4).

The shipped section 5.1 scenarios (``sumo_cavoid/data/scenarios/s51_*.toml``, actuation =
"plant"): PID compensation, calibration tables and pedal switching drive the longitudinal model,
and the model's speed is what SUMO is told.
"""

from __future__ import annotations

import dataclasses
from importlib import resources

import numpy as np
import pytest

from sumo_cavoid import controllers, scenario
from sumo_cavoid.control.cavoid import CavoidController, config_of
from sumo_cavoid.control.vehicle import G_MPS2
from sumo_cavoid.run import loop
from sumo_cavoid.study import metrics

pytestmark = pytest.mark.sumo

S51 = ["s51_straight_const_ego72.toml", "s51_straight_const_ego108.toml"]
RECORDER = "tests.test_actuation_sumo.recorder"  # registered name, not an import path


def paper_scenario(name: str) -> scenario.Scenario:
    return scenario.load(resources.files("sumo_cavoid") / "data" / "scenarios" / name)


@pytest.fixture(scope="module")
def plant_run():
    cache = {}

    def run(name: str) -> loop.RunResult:
        if name not in cache:
            sc = paper_scenario(name)
            assert sc.ego.controller == "cavoid" and sc.ego.actuation == "plant"
            cache[name] = loop.run(sc)
        return cache[name]

    return run


@pytest.mark.parametrize("name", S51)
def test_plant_actuation_follows_without_collision_and_without_pedal_overlap(plant_run, name):
    result = plant_run(name)
    sc = result.scenario
    s = metrics.summary(result)
    ego = metrics.ego_series(result.timeseries)
    assert not result.ended_early
    assert s["collisions"] == 0
    assert abs(s["final_speed_diff_mps"]) < 0.5
    assert np.abs(ego["accel_mps2"].to_numpy()).max() <= sc.mu * G_MPS2 + 1e-9
    throttle = ego["throttle_pct"].to_numpy(dtype=float)
    brake = ego["brake_mpa"].to_numpy(dtype=float)
    assert np.isfinite(throttle).all() and np.isfinite(brake).all()
    assert not ((throttle > 0) & (brake > 0)).any()
    # Exactly one switch, brake -> throttle. The demand has one deceleration phase (from 72 or
    # 108 km/h down to 36 km/h: a_des -1.3 or -4.4 m/s^2 at its peak, far below the coasting
    # acceleration of -0.15 to -0.36 m/s^2, so the brake is on from the first step), then it
    # rises through the coasting line to the small throttle that holds 36 km/h against the road
    # loads. Back to the brake would take a demand 0.3 m/s^2 (hysteresis_mps2) below coasting,
    # and after the switch a_des stays above coasting (measured: by -0.006 m/s^2 at worst from
    # 72 km/h, +0.017 from 108), so the band is never crossed twice.
    assert s["pedal_switches"] == 1
    assert brake[0] > 0 and throttle[-1] > 0


@pytest.fixture(scope="module")
def recorded_run():
    """The 108 km/h paper scenario driven by the cavoid controller, recording its actuator.

    The recorder is the cavoid controller unchanged; it keeps, per step, the actuator's realised
    acceleration over the step and the plant's speed at its end (the loop logs neither).
    """
    records: list[tuple[float, float]] = []

    class Recorder(CavoidController):
        def step(self, obs):
            command = super().step(obs)
            records.append((float(command.accel_mps2[0]), float(self.actuator.speed_mps[0])))
            return command

    controllers.register(RECORDER, lambda s, ids: Recorder(config_of(s), ids))
    sc = paper_scenario("s51_straight_const_ego108.toml")
    sc = dataclasses.replace(sc, ego=dataclasses.replace(sc.ego, controller=RECORDER))
    result = loop.run(sc)
    return result, np.array(records)


def test_plant_speed_is_what_sumo_delivers(recorded_run):
    result, records = recorded_run
    dt = result.scenario.step_s
    ego = metrics.ego_series(result.timeseries)
    speed = ego["speed_mps"].to_numpy()
    sumo_accel = ego["accel_mps2"].to_numpy()
    realised, plant_speed = records[:, 0], records[:, 1]
    assert len(records) == len(ego) == result.scenario.steps + 1
    assert np.abs(realised).max() > 4.0  # a real braking manoeuvre, not a cruise
    # Chosen at step k, realised over step k, reported by SUMO at step k + 1.
    np.testing.assert_allclose(speed[1:], plant_speed[:-1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(sumo_accel[1:], realised[:-1], rtol=0, atol=1e-6)
    # and SUMO's speed is the integral of the plant's realised acceleration from the start
    integrated = speed[0] + np.concatenate(([0.0], np.cumsum(realised[:-1] * dt)))
    np.testing.assert_allclose(speed, integrated, rtol=0, atol=1e-6)
