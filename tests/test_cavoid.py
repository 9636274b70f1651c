"""The cavoid controller without SUMO: sensor faults in the world it reads, its state across
reindexing, and the lane map's path (docs/method.md sections 10 and 2)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sumo_cavoid import scenario
from sumo_cavoid.control.cavoid import from_scenario
from sumo_cavoid.control.interface import Observation, World
from sumo_cavoid.control.lanemap import Lane, LaneMap
from sumo_cavoid.control.planner import PlannerParams
from sumo_cavoid.control.sensors import SensorParams, radar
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
    ctrl = from_scenario(sc, ("ego",))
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


def fleet_world(t: float, names: tuple[str, ...]) -> World:
    """Egos ``names`` on parallel lanes 10 m apart, each 65 m behind its own slower leader."""
    k = len(names)
    lane_y = 10.0 * np.arange(k)
    ego_x = 20.0 + 20.0 * t - 3.0 * np.arange(k)  # slightly different states per ego
    lead_x = 89.5 + 10.0 * t + np.zeros(k)
    x = np.concatenate([ego_x, lead_x])
    return World(
        time_s=t,
        ids=(*names, *(f"lead_{v}" for v in names)),
        x_m=x,
        y_m=np.concatenate([lane_y, lane_y]),
        heading_rad=np.zeros(2 * k),
        speed_mps=np.concatenate([np.full(k, 20.0) - 0.5 * np.arange(k), np.full(k, 10.0)]),
        accel_mps2=np.zeros(2 * k),
        lane=np.zeros(2 * k, dtype=int),
        lane_pos_m=x,
        length_m=np.full(2 * k, 4.5),
        width_m=np.full(2 * k, 1.8),
    )


def observe(t: float, world: World, ids: tuple[str, ...]) -> Observation:
    return Observation(
        time_s=t, step_s=0.1, mu=MU, ids=ids, index=world.index(ids), world=world,
        set_speed_mps=np.full(len(ids), 25.0), leader_gap_m=np.full(len(ids), np.nan),
        leader_speed_mps=np.full(len(ids), np.nan),
    )  # fmt: skip


@pytest.mark.parametrize("actuation", ["plant", "lag", "ideal"])
def test_reindexed_vehicles_continue_exactly_as_before(tmp_path, actuation):
    """Vehicles that stay keep their whole state: their commands are bit-identical to those of
    a controller that never changed its set; a new vehicle starts like one at a run's start."""
    sc = scenario.load(straight_scenario(tmp_path, "s", actuation=actuation, mu=MU))
    names = ("a", "b", "c", "d")
    steady, changing, newcomer = (
        from_scenario(sc, ids) for ids in (("a", "b", "c"), ("a", "b", "c"), ("d",))
    )
    for k in range(30):
        t = 0.1 * k
        w = fleet_world(t, names)
        if k == 15:  # b leaves, d joins (in front of a), and the order changes
            changing.reindex(("c", "d", "a"), w.speed_mps[w.index(("c", "d", "a"))])
        ids = changing.ids
        out_steady = steady.step(observe(t, w, ("a", "b", "c")))
        out_changing = changing.step(observe(t, w, ids))
        by_id = dict(zip(ids, out_changing.accel_mps2, strict=True))
        for vid, a in zip(("a", "b", "c"), out_steady.accel_mps2, strict=True):
            if vid in by_id:
                assert by_id[vid] == a, (k, vid)
        if k >= 15:
            # d joined at step 15: it matches a controller that started with d at step 15
            out_new = newcomer.step(observe(t, w, ("d",)))
            assert by_id["d"] == out_new.accel_mps2[0], k
            assert out_changing.log["target"][ids.index("d")] == "lead_d"
    assert changing.n == 3 and changing.ids == ("c", "d", "a")


R_M = 250.0  # the bend's radius


def bend_map() -> LaneMap:
    """A straight lane ``a_0`` along +x to the origin, then ``b_0``, a left arc of R = 250 m."""
    angle = np.linspace(0.0, 1.0, 300)
    arc = np.column_stack((R_M * np.sin(angle), R_M * (1.0 - np.cos(angle))))
    straight = Lane("a_0", np.array([[-100.0, 0.0], [0.0, 0.0]]), 4.0, 100.0, "b_0")
    return LaneMap.from_lanes([straight, Lane("b_0", arc, 4.0, R_M)])


def bend_observation(lane_map: LaneMap | None) -> Observation:
    """The ego 10 m before the bend, on the straight; the leader 70 m into it, in the same lane
    (its front bumper there, its body 4.5 m back along the arc)."""
    a = 70.0 / R_M
    w = World(
        time_s=0.0, ids=("ego", "lead"),
        x_m=np.array([-10.0, R_M * np.sin(a)]), y_m=np.array([0.0, R_M * (1.0 - np.cos(a))]),
        heading_rad=np.array([0.0, a]), speed_mps=np.array([20.0, 10.0]),
        accel_mps2=np.zeros(2), lane=np.zeros(2, dtype=int), lane_pos_m=np.array([90.0, 70.0]),
        length_m=np.full(2, 4.5), width_m=np.full(2, 1.8), lane_id=("a_0", "b_0"),
    )  # fmt: skip
    return dataclasses.replace(observe(0.0, w, ("ego",)), lane_map=lane_map)


def test_the_map_path_sees_the_leader_round_the_bend_ahead(tmp_path):
    """The yaw-rate circle of the straight (C = 0) puts the leader 70 m into the bend 9.8 m to
    the left, out of the corridor; along the lanes it is in the ego's lane, the rear of its body
    10 + 70 - 4.5 m ahead (to the 0.1 m the nearest body point and the chords leave)."""
    sc = scenario.load(straight_scenario(tmp_path, "s", actuation="ideal", mu=MU))
    by_map = from_scenario(sc, ("ego",))
    assert by_map.config.compensation == "map"
    cmd = by_map.step(bend_observation(bend_map()))
    assert cmd.log["target"][0] == "lead"
    assert cmd.log["gap_m"][0] == pytest.approx(10.0 + 70.0 - 4.5, abs=0.1)
    assert abs(cmd.log["target_lateral_m"][0]) < 0.9 + 0.05  # at most half its width off
    exact = from_scenario(
        dataclasses.replace(sc, ego=dataclasses.replace(sc.ego, compensation="exact")), ("ego",)
    )
    assert exact.step(bend_observation(bend_map())).log["target"][0] is None


def test_without_a_lane_map_the_map_mode_is_the_exact_mode(tmp_path):
    sc = scenario.load(straight_scenario(tmp_path, "s", actuation="plant", mu=MU))
    by_map = from_scenario(sc, ("ego",))
    exact = from_scenario(
        dataclasses.replace(sc, ego=dataclasses.replace(sc.ego, compensation="exact")), ("ego",)
    )
    for k in range(20):
        t = 0.1 * k
        obs = observe(t, world(t, 20.0 + 20.0 * t, 89.5 + 10.0 * t), ("ego",))
        assert by_map.step(obs).accel_mps2[0] == exact.step(obs).accel_mps2[0]


def test_leader_estimate_reads_a_braking_onset_within_two_steps_and_restarts_at_a_new_target(
    tmp_path,
):
    """A leader 50 m ahead braking at 8 m/s^2 from step 3; then another car is the target."""
    sc = scenario.load(straight_scenario(tmp_path, "s", actuation="ideal", mu=MU))
    ctrl = from_scenario(sc, ("ego",))
    lead_v, lead_x, estimates = 20.0, 70.0, []
    for k in range(15):
        t = 0.1 * k
        if k > 2:
            lead_x += lead_v * 0.1 - 0.5 * 8.0 * 0.01
            lead_v -= 0.8
        w = world(t, 20.0 + 20.0 * t, lead_x, speed_mps=(20.0, lead_v))
        ctrl.step(observe(t, w, ("ego",)))
        estimates.append(ctrl.leader_accel[0])
    assert estimates[2] == 0.0  # a leader at a constant speed
    assert estimates[4] <= -4.0  # half the deceleration two steps after the onset
    assert estimates[-1] == pytest.approx(-8.0, abs=0.05)  # a constant deceleration, no lag
    # the same gap and speed, but another car: its acceleration is not known yet
    w = dataclasses.replace(w, ids=("ego", "cut"), time_s=1.5)
    ctrl.step(observe(1.5, w, ("ego",)))
    assert ctrl.leader_accel[0] == 0.0


class _Laps:
    """A stage timer that keeps nothing: it makes the controller take its staged step."""

    def start(self) -> None: ...

    def lap(self, stage: str) -> None: ...


@pytest.mark.parametrize("compensation", ["exact", "paper", "none"])
@pytest.mark.parametrize("leader_model", ["constant_speed", "constant_accel"])
@pytest.mark.parametrize("n", [1, 5])
def test_the_fused_step_commands_what_the_staged_step_does_bit_for_bit(
    compensation, leader_model, n, monkeypatch
):
    """``_step_fused`` is the stages' arithmetic in two compiled calls: every command and log
    value equals the staged step's (stage by stage, as the benchmark times it), through
    following and, once the leaders stand just ahead, collision-risk braking."""
    from sumo_cavoid.bench.worlds import SyntheticTraffic, load_base_scenario
    from sumo_cavoid.control import cavoid

    base = load_base_scenario()
    cfg = dataclasses.replace(
        cavoid.config_of(base),
        compensation=compensation,
        planner=dataclasses.replace(base.planner, leader_model=leader_model),
    )
    traffic = SyntheticTraffic.build(n, np.random.default_rng(7))
    fused = cavoid.CavoidController(cfg, traffic.ids[:n])
    staged = cavoid.CavoidController(cfg, traffic.ids[:n], timer=_Laps())
    took_fused = []  # the controllers that took the fused step, one entry per step
    step_fused = cavoid.CavoidController._step_fused

    def counted(self, obs, index):
        took_fused.append(self)
        return step_fused(self, obs, index)

    monkeypatch.setattr(cavoid.CavoidController, "_step_fused", counted)
    modes = set()
    for k in range(160):
        if k == 60:  # the leaders stand some 15 m ahead: too close to stop comfortably
            traffic.x_m[n : 2 * n] = traffic.x_m[:n] + 15.0 + 4.5
            traffic.speed_mps[n : 2 * n] = 0.0
        obs = traffic.observation(base)
        a, b = fused.step(obs), staged.step(obs)
        np.testing.assert_array_equal(a.accel_mps2, b.accel_mps2)
        assert a.log.keys() == b.log.keys()
        for key in a.log:
            np.testing.assert_array_equal(a.log[key], b.log[key], err_msg=f"{key} at step {k}")
        modes |= set(a.log["mode"])
        traffic.advance(a.accel_mps2, base.step_s)
    assert {"follow", "risk"} <= modes
    assert took_fused == [fused] * 160  # every step of the untimed one, none of the timed one


def test_an_observation_of_other_vehicles_is_refused_before_any_state_changes():
    """An observation whose vehicles are not the controller's (no reindex) is one ValueError,
    on either path, and the controller goes on as if it had not been called."""
    from sumo_cavoid.bench.worlds import SyntheticTraffic, load_base_scenario
    from sumo_cavoid.control import cavoid

    base = load_base_scenario()
    cfg = cavoid.config_of(base)
    for timer in (None, _Laps()):
        traffic = SyntheticTraffic.build(2, np.random.default_rng(1))
        ctl = cavoid.CavoidController(cfg, traffic.ids[:1], timer=timer)
        twin = cavoid.CavoidController(cfg, traffic.ids[:1], timer=timer)
        for _ in range(3):
            obs = traffic.observation(base)
            one = dataclasses.replace(obs, ids=obs.ids[:1], index=obs.index[:1],
                                      set_speed_mps=obs.set_speed_mps[:1])  # fmt: skip
            ctl.step(one), twin.step(one)
            with pytest.raises(ValueError, match="reindex"):
                ctl.step(obs)  # two vehicles for a controller of one
            with pytest.raises(ValueError, match="reindex"):  # as many, but another one
                ctl.step(dataclasses.replace(one, ids=obs.ids[1:], index=obs.index[1:]))
            with pytest.raises(ValueError, match="not rows"):
                ctl.step(dataclasses.replace(one, index=one.index + 0.9))
        np.testing.assert_array_equal(ctl.step(one).accel_mps2, twin.step(one).accel_mps2)
        assert ctl.curvature.yaw._heading.tolist() == twin.curvature.yaw._heading.tolist()


def test_loosely_typed_inputs_command_what_float64_arrays_do():
    """What a user's own loop may hand the controller (docs/api.md): a list of rows, an int
    mu, a scalar set speed, float32 ground truth; the commands are those of the float64
    arrays the loop builds, on either path."""
    from sumo_cavoid.bench.worlds import SyntheticTraffic, load_base_scenario
    from sumo_cavoid.control import cavoid

    base = load_base_scenario()
    cfg = cavoid.config_of(base)
    traffic = SyntheticTraffic.build(3, np.random.default_rng(2))
    strict = cavoid.CavoidController(cfg, traffic.ids[:3])
    loose = cavoid.CavoidController(cfg, traffic.ids[:3])
    staged = cavoid.CavoidController(cfg, traffic.ids[:3], timer=_Laps())
    for _ in range(20):
        obs = dataclasses.replace(traffic.observation(base), mu=1, set_speed_mps=np.full(3, 30.0))
        w = obs.world
        world32 = dataclasses.replace(
            w, **{f: getattr(w, f).astype(np.float32).astype(float) for f in ("x_m", "y_m")}
        )
        obs = dataclasses.replace(obs, world=world32)
        lax = dataclasses.replace(
            obs, index=obs.index.tolist(), set_speed_mps=30.0,
            world=dataclasses.replace(world32, x_m=world32.x_m.astype(np.float32),
                                      y_m=world32.y_m.astype(np.float32)),
        )  # fmt: skip
        a, b, c = strict.step(obs), loose.step(lax), staged.step(lax)
        np.testing.assert_array_equal(a.accel_mps2, b.accel_mps2)
        np.testing.assert_array_equal(a.accel_mps2, c.accel_mps2)
        traffic.advance(a.accel_mps2, base.step_s)


def test_mu_outside_its_range_bounds_the_plant_as_it_bounds_the_planner(tmp_path):
    """An adhesion reading of 0, -1 or NaN (a user's loop, a faulty estimator) is read as the
    planner reads it (docs/method.md section 10: held to MU_RANGE, NaN as MU_FALLBACK), by the
    plant too: braking hard for a close slow leader never exceeds that mu times g."""
    from sumo_cavoid.control import cavoid
    from sumo_cavoid.control.planner import MU_FALLBACK, MU_RANGE

    sc = scenario.load(straight_scenario(tmp_path, "s", mu=MU, actuation="plant"))
    for mu, bound in ((0.0, MU_RANGE[0]), (-1.0, MU_RANGE[0]), (float("nan"), MU_FALLBACK)):
        for timer in (None, _Laps()):  # the fused step and the staged one
            ctrl = cavoid.CavoidController(cavoid.config_of(sc), ("ego",), timer=timer)
            peak = 0.0
            for k in range(30):  # the leader 25 m ahead at half the ego's speed
                t = 0.1 * k
                obs = Observation(
                    time_s=t, step_s=0.1, mu=mu, ids=("ego",), index=np.array([0]),
                    world=world(t, 20.0 + 20.0 * t, 45.0 + 10.0 * t),
                    set_speed_mps=np.array([20.0]), leader_gap_m=np.array([np.nan]),
                    leader_speed_mps=np.array([np.nan]),
                )  # fmt: skip
                a = float(np.asarray(ctrl.step(obs).accel_mps2)[0])
                assert np.isfinite(a)
                peak = max(peak, -a)
            assert peak <= bound * 9.81 + 1e-9, (mu, timer, peak)
            assert peak > 0.5 * bound * 9.81, (mu, timer, peak)  # it does brake


def test_a_first_reading_that_is_not_a_speed_starts_the_plant_at_rest(tmp_path):
    """A NaN ego speed in the very first observation (the plant's state is built from it)
    gives a finite command, and the next clean readings drive on."""
    sc = scenario.load(straight_scenario(tmp_path, "s", mu=MU, actuation="plant"))
    ctrl = from_scenario(sc, ("ego",))
    for k, speed in enumerate((float("nan"), 20.0, 20.0)):
        obs = Observation(
            time_s=0.1 * k, step_s=0.1, mu=MU, ids=("ego",), index=np.array([0]),
            world=world(0.1 * k, 20.0, 200.0, speed_mps=(speed, 10.0)),
            set_speed_mps=np.array([20.0]), leader_gap_m=np.array([np.nan]),
            leader_speed_mps=np.array([np.nan]),
        )  # fmt: skip
        assert np.isfinite(np.asarray(ctrl.step(obs).accel_mps2)).all()


def test_an_observation_at_another_step_or_with_set_speeds_of_other_vehicles_is_refused(tmp_path):
    sc = scenario.load(straight_scenario(tmp_path, "s", mu=MU))
    ctrl = from_scenario(sc, ("ego",))
    obs = Observation(
        time_s=0.0, step_s=0.1, mu=MU, ids=("ego",), index=np.array([0]),
        world=world(0.0, 20.0, 200.0), set_speed_mps=np.array([20.0]),
        leader_gap_m=np.array([np.nan]), leader_speed_mps=np.array([np.nan]),
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"step_s 0\.2 s is not the controller's 0\.1 s"):
        ctrl.step(dataclasses.replace(obs, step_s=0.2))
    with pytest.raises(ValueError, match="set_speed_mps has 2 values for 1 vehicles"):
        ctrl.step(dataclasses.replace(obs, set_speed_mps=np.array([20.0, 30.0])))
    with pytest.raises(ValueError, match="'lead' among them"):
        ctrl.step(dataclasses.replace(obs, ids=("lead",), index=np.array([1])))
    assert np.isfinite(np.asarray(ctrl.step(obs).accel_mps2)).all()


def test_a_leader_past_a_kink_of_the_lanes_at_the_egos_speed_does_not_close_in(tmp_path):
    """Lanes that turn 14 degrees at a node (netconvert's polylines do): a leader 30 m past
    the kink at the ego's own speed moves partly across the line of sight, so its Doppler rate
    is some +0.4 m/s (by hand: 20 cos(2 deg) - 20 cos(12 deg) with the line of sight 12 deg off
    the ego's axis); along the path the two close at 0 (docs/method.md section 2)."""
    kink = math.radians(14.0)
    u = np.array([math.cos(kink), math.sin(kink)])
    lanes = [
        Lane("a_0", np.array([[-200.0, 0.0], [0.0, 0.0]]), 3.2, 200.0, "b_0"),
        Lane("b_0", np.array([[0.0, 0.0], 200.0 * u]), 3.2, 200.0),
    ]
    front = 30.0 * u
    w = World(
        time_s=0.0, ids=("ego", "lead"), x_m=np.array([-5.0, front[0]]),
        y_m=np.array([0.0, front[1]]), heading_rad=np.array([0.0, kink]),
        speed_mps=np.array([20.0, 20.0]), accel_mps2=np.zeros(2), lane=np.zeros(2, dtype=int),
        lane_pos_m=np.array([195.0, 30.0]), length_m=np.full(2, 4.5), width_m=np.full(2, 1.8),
        lane_id=("a_0", "b_0"),
    )  # fmt: skip
    obs = dataclasses.replace(observe(0.0, w, ("ego",)), lane_map=LaneMap.from_lanes(lanes))
    sc = scenario.load(straight_scenario(tmp_path, "s", actuation="ideal", mu=MU))
    raw = radar(
        [[-5.0, 0.0]], [0.0], [20.0], [front], [kink], [20.0], [4.5], [1.8],
        SensorParams(), np.random.default_rng(0),
    )  # fmt: skip
    assert raw.valid[0, 0] and raw.range_rate_mps[0, 0] > 0.3
    cmd = from_scenario(sc, ("ego",)).step(obs)
    assert cmd.log["target"][0] == "lead"
    assert abs(cmd.log["range_rate_mps"][0]) < 0.05


def test_the_fused_step_places_on_the_lane_map_as_the_staged_step_does(tmp_path):
    """The "map" compensation (the lane map's placement and the rate along the path) on both
    paths: two egos behind a leader past a 14-degree kink, the commands and logs bit for bit."""
    from sumo_cavoid.control import cavoid

    kink = math.radians(14.0)
    u = np.array([math.cos(kink), math.sin(kink)])
    lane_map = LaneMap.from_lanes([
        Lane("a_0", np.array([[-200.0, 0.0], [0.0, 0.0]]), 3.2, 200.0, "b_0"),
        Lane("b_0", np.array([[0.0, 0.0], 200.0 * u]), 3.2, 200.0),
    ])  # fmt: skip
    sc = scenario.load(straight_scenario(tmp_path, "s", actuation="plant", mu=MU))
    cfg = cavoid.config_of(sc)
    fused = cavoid.CavoidController(cfg, ("e0", "e1"))
    staged = cavoid.CavoidController(cfg, ("e0", "e1"), timer=_Laps())
    for k in range(15):
        t = 0.1 * k
        ego_x = np.array([-40.0, -75.0]) + 20.0 * t
        lead = (10.0 + 18.0 * t) * u
        w = World(
            time_s=t, ids=("e0", "e1", "lead"), x_m=np.array([*ego_x, lead[0]]),
            y_m=np.array([0.0, 0.0, lead[1]]), heading_rad=np.array([0.0, 0.0, kink]),
            speed_mps=np.array([20.0, 20.0, 18.0]), accel_mps2=np.zeros(3),
            lane=np.zeros(3, dtype=int), lane_pos_m=np.array([*(ego_x + 200.0), 10.0 + 18 * t]),
            length_m=np.full(3, 4.5), width_m=np.full(3, 1.8), lane_id=("a_0", "a_0", "b_0"),
        )  # fmt: skip
        obs = dataclasses.replace(observe(t, w, ("e0", "e1")), lane_map=lane_map)
        a, b = fused.step(obs), staged.step(obs)
        np.testing.assert_array_equal(a.accel_mps2, b.accel_mps2)
        for key in ("gap_m", "range_rate_mps", "a_des_mps2", "target_lateral_m"):
            np.testing.assert_array_equal(a.log[key], b.log[key])
        assert list(a.log["target"]) == list(b.log["target"])
    assert list(a.log["target"]) == ["lead", "e0"]  # e1 follows e0
