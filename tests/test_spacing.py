"""d_des of eqs. 1-4 at hand-computed points."""

import numpy as np
import pytest

from sumo_cavoid.control.planner import PlannerParams
from sumo_cavoid.control.spacing import desired_distance

P = PlannerParams(t_h_s=1.6)  # the hand values below use t_h = 1.6 s


@pytest.mark.parametrize(
    ("v1", "v2", "expected"),
    [
        (10.0, 10.0, 21.0),  # 1.6*10 + 5 - 0.375*0 = 21
        (20.0, 10.0, 40.75),  # 1.6*20 + 5 - 0.375*(10-20) = 32 + 5 + 3.75
        (10.0, 20.0, 17.25),  # 16 + 5 - 3.75: an opening gap asks for less
        (0.0, 0.0, 5.0),  # d0 = 5 = d_min
        (60.0, 30.0, 100.0),  # 96 + 5 + 11.25 = 112.25 -> d_max
        (0.0, 10.0, 5.0),  # 0 + 5 - 3.75 = 1.25 -> d_min
    ],
)
def test_desired_distance_points(v1, v2, expected):
    assert desired_distance(v1, v2, P) == pytest.approx(expected, abs=1e-12)


def test_vectorised_and_nan():
    d = desired_distance(np.array([10.0, np.nan]), np.array([10.0, 5.0]), P)
    assert d[0] == pytest.approx(21.0)
    assert np.isnan(d[1])
