"""plan() in Numba's threads gives the serial kernel's results exactly."""

from __future__ import annotations

import numpy as np
import pytest

from sumo_cavoid.control import planner
from sumo_cavoid.control.params import PlannerParams


@pytest.fixture
def threads():
    yield planner.set_threads
    planner.set_threads(1)


def test_threaded_plan_equals_the_serial_plan(threads):
    rng = np.random.default_rng(4)
    n = 3 * planner.PARALLEL_FROM + 5  # uneven blocks
    v1 = rng.uniform(0, 35, n)
    gap = np.where(rng.random(n) < 0.2, np.nan, rng.uniform(0.5, 150, n))  # some cruise
    args = (v1, np.full(n, 30.0), gap, v1 + rng.normal(0, 4, n), rng.uniform(0.2, 1.0, n))
    params = PlannerParams(comfort="iso15622")
    prev = rng.uniform(-3, 2, n)
    threads(1)
    serial = planner.plan(*args, params, prev_accel_mps2=prev, dt_s=0.1)
    threads(2)
    threaded = planner.plan(*args, params, prev_accel_mps2=prev, dt_s=0.1)
    assert set(serial.mode) >= {0, 1}  # cruise and follow both present
    for name in ("accel_mps2", "cost", "mode", "constraint_active", "d_des_m"):
        np.testing.assert_array_equal(getattr(threaded, name), getattr(serial, name))


def test_thread_count_must_be_positive(threads):
    with pytest.raises(ValueError, match="count must be >= 1"):
        threads(0)
