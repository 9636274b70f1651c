"""The compiled radar and curvature estimate against their NumPy references, to 1e-9."""

from __future__ import annotations

import numpy as np
import pytest

from sumo_cavoid.control import sensors
from sumo_cavoid.control.sensors import SensorParams

NOISY = SensorParams(
    range_noise_m=0.3, bearing_noise_deg=0.2, range_rate_noise_mps=0.1, dropout=0.2
)


def scene(n: int, m: int, seed: int, spread_m: float = 300.0):
    """Egos among objects on a plane: random poses, a few NaN readings and a collision."""
    rng = np.random.default_rng(seed)
    ego = np.column_stack(
        (rng.uniform(0, spread_m, n), rng.uniform(-20, 20, n), rng.uniform(-0.3, 0.3, n))
    )
    obj = [
        rng.uniform(0, spread_m, m),
        rng.uniform(-20, 20, m),
        rng.uniform(-np.pi, np.pi, m),
        rng.uniform(0, 40, m),
        rng.uniform(3, 12, m),
        rng.uniform(1.6, 2.6, m),
    ]
    obj = np.column_stack(obj)
    if m > 3:
        obj[0, 0] = np.nan  # a faulty position
        obj[1, 2] = np.nan  # a faulty heading
        obj[2, 3] = np.nan  # a faulty speed
    if m > 4 and n > 1:  # ego 1's bumper inside object 4's body
        obj[4, :3] = ego[1, 0] + 1.0, ego[1, 1], ego[1, 2]
    speed = rng.uniform(0, 35, n)
    exclude = np.where(rng.random(n) < 0.5, rng.integers(0, m, n), -1) if m else np.full(n, -1)
    return ego, speed, obj, exclude


def both(n, m, params, seed=0, spread_m=300.0):
    ego, speed, obj, exclude = scene(n, m, seed, spread_m)
    args = (ego[:, :2], ego[:, 2], speed, obj[:, :2], obj[:, 2], obj[:, 3], obj[:, 4], obj[:, 5])
    fast = sensors.radar(*args, params, np.random.default_rng(seed), exclude=exclude)
    ref = sensors._radar_numpy(*args, params, np.random.default_rng(seed), exclude=exclude)
    return fast, ref


@pytest.mark.parametrize("params", [SensorParams(), NOISY, SensorParams(dropout=0.5)])
@pytest.mark.parametrize(("n", "m", "spread_m"), [(1, 3, 100.0), (5, 40, 300.0), (60, 200, 3000.0)])
def test_compiled_radar_equals_the_numpy_reference(params, n, m, spread_m):
    # (60, 200) is past the dense limit: the sorted search finds the pairs
    for seed in range(3):
        fast, ref = both(n, m, params, seed, spread_m)
        assert fast.shape == ref.shape
        assert ref.ego.size > 0 or n == 1
        np.testing.assert_array_equal(fast.ego, ref.ego)
        np.testing.assert_array_equal(fast.obj, ref.obj)
        for a, b in [
            (fast.rho_m, ref.rho_m),
            (fast.theta_rad, ref.theta_rad),
            (fast.rho_rate_mps, ref.rho_rate_mps),
        ]:
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


def test_compiled_radar_sees_nothing_without_objects_or_egos():
    for n, m in [(0, 5), (3, 0)]:
        fast, ref = both(n, m, NOISY)
        assert fast.shape == (n, m) and fast.ego.size == ref.ego.size == 0


@pytest.mark.parametrize(
    "params",
    [
        SensorParams(),
        SensorParams(yaw_filter_order=1, yaw_rate_noise_radps=0.01),
        SensorParams(yaw_filter_time_constant_s=0.0, min_speed_for_curvature_mps=0.0),
    ],
)
def test_compiled_curvature_equals_the_numpy_reference(params):
    n, steps, dt = 7, 60, 0.1
    rng = np.random.default_rng(3)
    fast = sensors.CurvatureEstimator(n, params, dt, np.random.default_rng(1))
    ref = sensors.CurvatureEstimator(n, params, dt, np.random.default_rng(1))
    omega = rng.uniform(-0.2, 0.2, n)  # each vehicle turns steadily, across +-pi
    heading = rng.uniform(-np.pi, np.pi, n)
    speed = np.array([30.0, 20.0, 0.0, 1.0, 25.0, 10.0, 3.0])
    for k in range(steps):
        h = np.pi - np.mod(np.pi - (heading + omega * k * dt), 2 * np.pi)
        v = speed + rng.normal(0.0, 0.5, n)
        if k % 7 == 3:
            h[1] = np.nan  # a read fault: the state is kept
            v[4] = np.nan
        np.testing.assert_allclose(fast.update(h, v), ref._update_numpy(h, v), rtol=0, atol=1e-9)
    assert np.any(fast._c != 0.0)
    for name in ("_heading", "_stages", "_seeded"):
        np.testing.assert_allclose(getattr(fast.yaw, name), getattr(ref.yaw, name), atol=1e-9)
