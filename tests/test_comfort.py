"""ISO 15622 comfort limits and the exceed share."""

import numpy as np
import pytest

from sumo_cavoid.control.comfort import comfort_exceed_share, comfort_limits


def test_limits_interpolate_between_5_and_20():
    lim = comfort_limits(np.array([0.0, 5.0, 12.5, 20.0, 40.0]))
    np.testing.assert_allclose(lim.accel_mps2, [4, 4, 3, 2, 2])
    np.testing.assert_allclose(lim.decel_mps2, [5, 5, 4.25, 3.5, 3.5])
    np.testing.assert_allclose(lim.jerk_mps3, [5, 5, 3.75, 2.5, 2.5])


def test_exceed_share():
    v = np.full(5, 25.0)
    a = np.array([0.0, 0.2, 0.4, -3.0, -3.0])
    # jerk (a_k - a_k-1)/0.1: 2, 2, -34, 0 -> sample 3 exceeds 2.5 m/s^3; no accel beyond
    assert comfort_exceed_share(v, a, 0.1) == pytest.approx(1 / 5)
    a2 = np.array([0.0, 0.0, -4.0, -4.0, np.nan])
    # sample 2: decel 4 > 3.5 and jerk; sample 3: decel; sample 4 invalid -> 2 of 4
    assert comfort_exceed_share(v, a2, 0.1) == pytest.approx(2 / 4)
    assert comfort_exceed_share([], [], 0.1) == 0.0
