"""The compiled target tracker against its NumPy reference, to 1e-9, over moving scenes."""

from __future__ import annotations

import numpy as np
import pytest

from sumo_cavoid.control.geometry import path_coordinates, path_point
from sumo_cavoid.control.interface import reindex_state
from sumo_cavoid.control.sensors import SensorParams, radar
from sumo_cavoid.control.targeting import Bodies, Placement, TargetTracker

NOISY = SensorParams(range_noise_m=0.5, bearing_noise_deg=0.3, range_rate_noise_mps=0.2,
                     dropout=0.3, target_hold_s=0.3)  # fmt: skip


def assert_same(a, b):
    np.testing.assert_array_equal(a.index, b.index)
    np.testing.assert_array_equal(a.held, b.held)
    for x, y in [
        (a.gap_m, b.gap_m),
        (a.range_rate_mps, b.range_rate_mps),
        (a.lateral_m, b.lateral_m),
    ]:
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)


def assert_same_state(fast, ref):
    for name in TargetTracker.VEHICLE_STATE:
        x, y = getattr(fast, name), getattr(ref, name)
        if x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)
        else:
            np.testing.assert_array_equal(x, y)


def test_path_point_equals_path_coordinates():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-50, 250, 400), rng.uniform(-30, 30, 400)
    c = np.concatenate((rng.uniform(-0.02, 0.02, 300), [0.0] * 50, rng.uniform(-0.5, 0.5, 50)))
    x[:3], y[3] = np.nan, np.nan
    for code, mode in enumerate(("none", "paper", "exact")):
        along, lateral = path_coordinates(x, y, c, mode)
        pts = np.array([path_point(*args, code) for args in zip(x, y, c, strict=True)])
        np.testing.assert_allclose(pts[:, 0], along, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pts[:, 1], lateral, rtol=0, atol=1e-9)
        assert (np.isnan(along) | np.isnan(lateral)).sum() >= 4


class Scene:
    """``n`` egos on a three-lane road with ``m`` other vehicles, all moving; a few cut in."""

    def __init__(self, n: int, m: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.rng = rng
        total = n + m
        self.x = np.sort(rng.uniform(0, 40 * total, total))
        self.lane = rng.integers(0, 3, total).astype(float)
        self.v = rng.uniform(15, 30, total)
        self.ids = tuple(f"v{k}" for k in range(total))
        self.egos = rng.choice(total, n, replace=False)

    def step(self, dt: float) -> None:
        self.x += self.v * dt
        self.v = np.maximum(self.v + self.rng.normal(0, 0.5, self.v.size), 0.0)
        change = self.rng.random(self.lane.size) < 0.05
        self.lane = np.clip(self.lane + change * self.rng.choice([-0.5, 0.5], self.lane.size), 0, 2)

    def scan(self, params: SensorParams, rng: np.random.Generator, order: np.ndarray):
        x, y, v = self.x[order], 3.5 * self.lane[order], self.v[order]
        ids = tuple(np.array(self.ids, dtype=object)[order])
        egos = np.array([ids.index(self.ids[e]) for e in self.egos])
        heading = np.zeros(x.size)
        det = radar(np.column_stack((x[egos], y[egos])), heading[egos], v[egos],
                    np.column_stack((x, y)), heading, v, np.full(x.size, 4.5), np.full(x.size, 1.8),
                    params, rng, exclude=egos)  # fmt: skip
        return det, v[egos], ids


@pytest.mark.parametrize("mode", ["none", "paper", "exact"])
@pytest.mark.parametrize("with_speed", [True, False])
@pytest.mark.parametrize("with_map", [False, True])
@pytest.mark.parametrize("with_bodies", [False, True])
def test_compiled_tracker_equals_the_numpy_reference(mode, with_speed, with_map, with_bodies):
    n, m, dt = 6, 14, 0.1
    scene = Scene(n, m, seed=len(mode) + 2 * with_speed)
    fast, ref = TargetTracker(n, NOISY, dt), TargetTracker(n, NOISY, dt)
    radar_rng = np.random.default_rng(5)
    order = np.arange(n + m)
    held = found = none = 0
    for step in range(80):
        scene.step(dt)
        if step % 10 == 9:  # the world's order changes: targets are followed by id
            order = scene.rng.permutation(n + m)
        det, speed, ids = scene.scan(NOISY, radar_rng, order)
        curvature = scene.rng.uniform(-3e-3, 3e-3, n)
        curvature[0] = np.nan
        placement = None
        if with_map:
            k = det.ego.size
            placement = Placement(det.rho_m * np.cos(det.theta_rad), scene.rng.normal(0, 2, k),
                                  np.full(k, 3.5), scene.rng.random(k) < 0.5,
                                  scene.rng.normal(0, 0.3, k),
                                  scene.rng.normal(0, 0.5, n))  # fmt: skip
        bodies = None
        if with_bodies:  # turned bodies, a few of them against the path
            r, o = scene.rng, n + m
            bodies = Bodies(r.normal(0, 50, n), r.normal(0, 5, n), r.normal(0, 0.1, n),
                            r.uniform(1.6, 2.0, n), r.normal(0, 50, o), r.normal(0, 5, o),
                            np.where(r.random(o) < 0.2, np.pi, r.normal(0, 0.5, o)),
                            r.uniform(3, 12, o), r.uniform(1.6, 2.6, o))  # fmt: skip
        args = (det, curvature, mode, 3.5, speed if with_speed else None, ids, placement)
        a = fast.update(*args, bodies=bodies)
        b = ref.update(*args, compiled=False, bodies=bodies)
        assert_same(a, b)
        assert_same_state(fast, ref)
        held += int(b.held.sum())
        found += int((b.index >= 0).sum())
        none += int((b.index < 0).sum())
    assert held > 0 and found > held and none > 0  # the scenes hold, track and lose targets


def test_compiled_tracker_equals_the_reference_across_reindex_and_without_ids():
    dt = 0.1
    scene = Scene(4, 10, seed=9)
    trackers = [TargetTracker(4, NOISY, dt), TargetTracker(4, NOISY, dt)]
    rng = np.random.default_rng(1)
    order = np.arange(14)
    for step in range(40):
        scene.step(dt)
        det, speed, ids = scene.scan(NOISY, rng, order)
        use_ids = ids if step < 30 else None  # columns taken as the same objects
        a = trackers[0].update(det, 0.0, "exact", 3.5, speed, use_ids)
        b = trackers[1].update(det, 0.0, "exact", 3.5, speed, use_ids, compiled=False)
        assert_same(a, b)
        if step == 15:  # ego 1 leaves, a new ego joins in front
            rows = np.array([0, 2, 3, -1])
            for t in trackers:
                reindex_state(t, rows, TargetTracker(1, NOISY, dt))
            scene.egos = np.append(scene.egos[[0, 2, 3]], int(np.argmax(scene.x)) - 1)
        assert_same_state(*trackers)
