"""Roads: plain XML geometry, netconvert builds and caching, and smooth curves in real SUMO."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sumo_cavoid import scenario, sim
from sumo_cavoid.control.sensors import SensorParams, YawRateSensor, curvature
from sumo_cavoid.scenario import road as road_geometry
from sumo_cavoid.sim import roads
from tests.conftest import write


@pytest.mark.parametrize("radius_m", [250.0, -250.0])
def test_centreline_arc_has_the_radius_and_turns_the_right_way(radius_m):
    road = road_geometry.Road(kind="curved", radius_m=radius_m, arc_deg=90.0, lead_in_m=100.0)
    pts = np.array(road_geometry.centreline(road))
    arc = pts[1:-1]  # between the lead-in start and the run-out end
    centre = np.array([100.0, radius_m])  # the circle is tangent to +x at the end of the lead-in
    np.testing.assert_allclose(np.hypot(*(arc - centre).T), abs(radius_m), rtol=1e-12)
    assert np.sign(pts[-1, 1]) == np.sign(radius_m)  # left curves end up at +y, right at -y
    seg = np.hypot(*np.diff(arc, axis=0).T)
    assert seg.max() <= road_geometry.ARC_STEP_M + 1e-9


def test_build_is_cached_by_parameters(tmp_path, monkeypatch):
    monkeypatch.setenv("SUMO_CAVOID_CACHE", str(tmp_path))
    a = roads.build_network(road_geometry.Road(length_m=500.0))
    mtime = a.stat().st_mtime_ns
    assert roads.build_network(road_geometry.Road(length_m=500.0)) == a
    assert a.stat().st_mtime_ns == mtime  # not rebuilt
    b = roads.build_network(road_geometry.Road(length_m=600.0))
    assert b != a and b.exists()
    net = a.read_text()
    assert 'id="road_0"' in net and 'id="road_1"' in net and 'length="500.0000"' in net


def test_roads_build_after_libsumo_has_set_a_data_only_sumo_home(tmp_path, monkeypatch):
    import libsumo  # noqa: F401 - importing it points SUMO_HOME at a package without binaries

    monkeypatch.setenv("SUMO_CAVOID_CACHE", str(tmp_path))
    monkeypatch.setenv("SUMO_HOME", str(tmp_path / "sumo_data"))  # what libsumo does
    assert roads.build_network(road_geometry.Road(length_m=1234.0)).exists()


@pytest.mark.sumo
@pytest.mark.parametrize("radius_m", [250.0, -250.0])
def test_yaw_rate_from_sumo_heading_matches_v_over_r(tmp_path, radius_m):
    """A yaw-rate sensor on SUMO's heading reads v / R within 2 % at 30 m/s on R = 250 m."""
    path = write(
        tmp_path,
        "curve",
        f"""
        duration_s = 20.0
        [road]
        kind = "curved"
        radius_m = {radius_m}
        arc_deg = 180.0
        lead_in_m = 0.0
        [ego]
        speed_kmh = 108.0
        lane = 0
        controller = "never_brake"
        """,
    )
    sc = scenario.load(path)
    params = SensorParams()
    simulation = sim.start(sc)
    try:
        simulation.step()
        simulation.take_control("ego")
        sensor = YawRateSensor(1, params, sc.step_s)
        readings = []
        for _ in range(150):
            w = simulation.world()
            i = w.index(["ego"])
            readings.append(curvature(sensor.update(w.heading_rad[i]), w.speed_mps[i], params)[0])
            simulation.set_speeds(["ego"], np.array([30.0]))
            simulation.step()
    finally:
        simulation.close()
        simulation.cleanup()
    lane_radius = abs(radius_m) + (2.0 if radius_m > 0 else -2.0)  # lane 0: right of centre
    settled = np.array(readings[50:])  # after the filter's settling (5 tau)
    expected = math.copysign(1.0 / lane_radius, radius_m)
    np.testing.assert_allclose(settled, expected, rtol=0.02)
