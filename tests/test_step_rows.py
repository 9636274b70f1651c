"""A step's rows as the loop builds them: a plug-in's scalar log values, a vehicle joining mid-run,
and the columns the loop derives (range rate, TTC) checked against their definitions."""

from __future__ import annotations

import numpy as np
import pytest

from sumo_cavoid import scenario
from sumo_cavoid.controllers import Command, Observation
from sumo_cavoid.run import loop
from tests.conftest import write

pytestmark = pytest.mark.sumo

D_DES_M = 7.5


class HoldLoggingScalars:
    """Holds its speed and logs one value for all its vehicles (scalars, not arrays)."""

    def __init__(self, scenario, ids) -> None:
        self.n = len(ids)

    def reindex(self, ids, speed_mps) -> None:
        self.n = len(ids)

    def step(self, obs: Observation) -> Command:
        return Command(np.zeros(self.n), {"d_des_m": D_DES_M, "mode": "cruise"})


class HoldLoggingScalarGap(HoldLoggingScalars):
    """Also logs one perceived gap and range rate for all its vehicles (0-d values)."""

    def step(self, obs: Observation) -> Command:
        log = {"gap_m": np.float64(GAP_M), "range_rate_mps": np.float64(-2.0)}
        return Command(np.zeros(self.n), log)


GAP_M = 30.0

SCENARIO = """\
duration_s = 5.0
step_s = 0.1

[road]
kind = "straight"
lanes = 1
length_m = 800.0

[ego]
controller = "tests.test_step_rows:HoldLoggingScalars"
speed_kmh = 72.0
start_m = 100.0

[[vehicle]]
id = "lead"
gap_m = 40.0
speed_kmh = 72.0
speed_profile = [[0, 72], [1, 72], [2, 36]]

[[vehicle]]
id = "late"
controller = "tests.test_step_rows:HoldLoggingScalars"
depart_s = 2.0
speed_kmh = 50.0
"""


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    sc = scenario.load(write(tmp_path_factory.mktemp("rows"), "rows", SCENARIO))
    return loop.run(sc).timeseries


def test_scalar_log_values_hold_for_every_vehicle_of_the_group_also_one_that_joins(frame):
    late = frame[frame["vehicle"] == "late"]
    assert not late.empty and late["time_s"].min() >= 2.0  # it joined mid-run
    driven = frame[frame["vehicle"].isin(["ego", "late"])]
    assert (driven["d_des_m"] == D_DES_M).all()
    assert (driven["mode"] == "cruise").all()
    lead = frame[frame["vehicle"] == "lead"]  # a profile: no control columns
    assert lead["d_des_m"].isna().all() and lead["mode"].isna().all()


def test_range_rate_and_ttc_follow_their_definitions_from_ground_truth(frame):
    ego = frame[frame["vehicle"] == "ego"].set_index("time_s")
    lead = frame[frame["vehicle"] == "lead"].set_index("time_s")
    # not logged by the controller: the lane leader's speed less the ego's, as SUMO reports them
    want_rate = lead["speed_mps"] - ego["speed_mps"]
    assert np.allclose(ego["range_rate_mps"], want_rate, rtol=0, atol=1e-9)
    closing = -ego["range_rate_mps"].to_numpy()
    gap = ego["gap_m"].to_numpy()
    assert (closing > 0.5).any()  # the leader slowed from 72 to 36 km/h ahead of a held ego
    want_ttc = np.full(len(ego), np.inf)
    hit = closing > 0
    want_ttc[hit] = np.maximum(gap[hit], 0.0) / closing[hit]
    assert np.allclose(ego["ttc_s"], want_ttc, rtol=1e-12, atol=0)


def test_a_scalar_perceived_gap_gives_every_vehicle_of_the_group_its_ttc(tmp_path):
    text = SCENARIO.replace("HoldLoggingScalars", "HoldLoggingScalarGap")
    frame = loop.run(scenario.load(write(tmp_path, "scalar_gap", text))).timeseries
    driven = frame[frame["vehicle"].isin(["ego", "late"])]
    assert (driven["vehicle"] == "late").any()  # two vehicles in the group once it joined
    assert (driven["gap_m"] == GAP_M).all() and (driven["range_rate_mps"] == -2.0).all()
    assert np.allclose(driven["ttc_s"], GAP_M / 2.0, rtol=1e-12, atol=0)
