"""The embedding API (docs/api.md): the test writes its own SUMO loop and hands two vehicles to a
:class:`Driver`. Real SUMO on a road netconvert builds here.

Expected values come from the spacing policy by hand (eqs. 1-4 at equal speeds: d_des = t_h v +
d0 with the defaults t_h = 2 s, d0 = 5 m) and from SUMO itself (the speed a vehicle has one step
after the driver's command).
"""

from __future__ import annotations

import os
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sumo_cavoid.control.cavoid import CavoidConfig, CavoidController
from sumo_cavoid.control.interface import Command
from sumo_cavoid.control.params import PlannerParams
from sumo_cavoid.run.embed import Driver
from sumo_cavoid.sim import libsumo, sumo_binary, sumo_home
from sumo_cavoid.sim.roads import sumo_env

LEADER_MPS = 20.0  # the leader's type cannot go faster; the lane allows 30 m/s
STEP_S = 0.1
ROAD = {
    "r.nod.xml": '<nodes><node id="A" x="0" y="0"/><node id="B" x="2500" y="0"/></nodes>',
    "r.edg.xml": '<edges><edge id="AB" from="A" to="B" numLanes="1" speed="30"/></edges>',
    "r.rou.xml": f"""
        <routes>
          <vType id="slow" maxSpeed="{LEADER_MPS}" sigma="0" speedFactor="1"/>
          <vType id="car" sigma="0" speedFactor="1"/>
          <route id="r" edges="AB"/>
          <vehicle id="lead" type="slow" route="r" depart="0" departSpeed="{LEADER_MPS}"/>
          <vehicle id="f0" type="car" route="r" depart="4" departSpeed="25"/>
          <vehicle id="f1" type="car" route="r" depart="8" departSpeed="25"/>
        </routes>""",
}


@pytest.fixture(scope="module")
def road(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("embed")
    for name, text in ROAD.items():
        (root / name).write_text(textwrap.dedent(text).strip() + "\n")
    subprocess.run(
        [sumo_binary("netconvert"), "-n", "r.nod.xml", "-e", "r.edg.xml", "-o", "r.net.xml"],
        cwd=root, env=sumo_env(), check=True, capture_output=True,
    )  # fmt: skip
    return root


def _cmd(road: Path) -> list[str]:
    return [
        sumo_binary("sumo"), "-n", str(road / "r.net.xml"), "-r", str(road / "r.rou.xml"),
        "--step-length", f"{STEP_S:g}", "--no-step-log", "true", "--no-warnings", "true",
        "--collision.action", "warn", "--collision.mingap-factor", "0",
    ]  # fmt: skip


def _drive(api, duration_s: float, t_h_s: float = 2.0):
    """The user's loop: step SUMO, let the driver command f0 and f1, record what SUMO did."""
    config = CavoidConfig(step_s=STEP_S, planner=PlannerParams(t_h_s=t_h_s))
    driver = Driver.attach(api, CavoidController(config, ()))
    driver.add(["f0", "f1"])
    seen, delivered, collisions = [], [], 0
    commanded: dict[str, float] = {}
    while api.simulation.getTime() < duration_s:
        api.simulationStep()
        for vid, v in commanded.items():  # what SUMO made of the last command
            if vid in api.vehicle.getIDList():
                delivered.append(abs(api.vehicle.getSpeed(vid) - v))
        collisions += len(api.simulation.getCollisions())
        step = driver.step()
        seen.append((api.simulation.getTime(), step.ids))
        commanded = dict(zip(step.ids, step.speed_mps.tolist(), strict=True))
    gaps = {vid: api.vehicle.getLeader(vid, 500.0)[1] + api.vehicle.getMinGap(vid)
            for vid in ("f0", "f1")}  # fmt: skip
    speeds = {vid: api.vehicle.getSpeed(vid) for vid in ("f0", "f1")}
    return seen, delivered, collisions, gaps, speeds


def test_a_users_libsumo_loop_drives_vehicles_to_the_time_headway_gap(road):
    api = libsumo()
    api.start(_cmd(road))
    try:
        seen, delivered, collisions, gaps, speeds = _drive(api, 100.0)
    finally:
        api.close()
    # vehicles are taken on when SUMO inserts them, not before
    first = {vid: next(t for t, ids in seen if vid in ids) for vid in ("f0", "f1")}
    assert first["f0"] == pytest.approx(4.0, abs=STEP_S + 1e-9)
    assert first["f1"] == pytest.approx(8.0, abs=STEP_S + 1e-9)
    assert collisions == 0
    # SUMO's car following ignores the leader and no junction holds them: SUMO delivers the
    # commanded speed exactly
    assert max(delivered) < 1e-6
    for vid in ("f0", "f1"):  # they settle behind a 20 m/s leader at t_h v + d0 = 45 m
        assert speeds[vid] == pytest.approx(LEADER_MPS, abs=0.3)
        assert gaps[vid] == pytest.approx(2.0 * LEADER_MPS + 5.0, rel=0.10)


def test_the_headway_setting_moves_the_gap_in_a_traci_loop(road):
    import traci

    os.environ.setdefault("SUMO_HOME", sumo_home())
    gap_at = {}
    for t_h in (1.2, 3.0):
        traci.start(_cmd(road), label=f"embed-{t_h}")
        try:
            _seen, _delivered, collisions, gaps, _speeds = _drive(
                traci.getConnection(f"embed-{t_h}"), 100.0, t_h
            )
        finally:
            traci.getConnection(f"embed-{t_h}").close()
        assert collisions == 0
        gap_at[t_h] = gaps["f0"]
    for t_h, gap in gap_at.items():
        assert gap == pytest.approx(t_h * LEADER_MPS + 5.0, rel=0.10)
    assert gap_at[3.0] - gap_at[1.2] == pytest.approx(1.8 * LEADER_MPS, rel=0.2)


def test_removed_vehicles_are_sumos_to_drive_again(road):
    """After ``remove`` SUMO's own model brakes for the leader again: with the driver's command
    or its car-following exemption left behind, the follower would run into a stopping leader."""
    api = libsumo()
    api.start(_cmd(road))
    try:
        driver = Driver.attach(api)
        driver.add(["f0", "f1"])
        while api.simulation.getTime() < 40.0:
            api.simulationStep()
            driver.step()
        assert driver.ids == ("f0", "f1")
        driver.remove(["f0", "f1"])
        api.vehicle.setSpeed("lead", 0.0)  # the leader stops (at its type's deceleration)
        collisions = 0
        while api.simulation.getTime() < 80.0:
            api.simulationStep()
            collisions += len(api.simulation.getCollisions())
            assert driver.step().ids == ()
        speeds = [api.vehicle.getSpeed(v) for v in ("lead", "f0", "f1")]
    finally:
        api.close()
    assert collisions == 0
    assert max(speeds) < 0.1  # all stand, each behind the one ahead


def test_a_removed_vehicle_without_a_leader_is_sumos_again(road):
    """The front vehicle has no leader to ignore; ``remove`` still gives it back to SUMO:
    SUMO's default speed mode (every check on) and no command held."""
    api = libsumo()
    api.start(_cmd(road))
    try:
        driver = Driver.attach(api)
        driver.add("lead")
        while api.simulation.getTime() < 20.0:
            api.simulationStep()
            driver.step()
        assert driver.ids == ("lead",)
        assert api.vehicle.getSpeedMode("lead") != 31  # driven: SUMO's checks partly off
        driver.remove("lead")
        api.simulationStep()
        assert driver.step().ids == ()
        mode = api.vehicle.getSpeedMode("lead")
        ignored = api.vehicle.getParameter("lead", "carFollowModel.ignoreIDs")
    finally:
        api.close()
    assert mode == 31 and ignored == ""


def test_vehicles_leave_the_driver_when_they_arrive(road):
    """Past the road's end the vehicles are gone; the driver lets them go and goes on."""
    api = libsumo()
    api.start(_cmd(road))
    try:
        driver = Driver.attach(api)
        driver.add(["f0", "f1"])
        last = ()
        while api.simulation.getMinExpectedNumber() > 0:
            api.simulationStep()
            step = driver.step()
            last = step.ids or last
            assert np.all(np.isfinite(step.speed_mps))
        assert driver.step().ids == ()
    finally:
        api.close()
    assert last  # it drove someone until the end


def test_the_controller_alone_brakes_for_a_closer_slower_leader():
    """docs/api.md section 2's example: closing at 5 m/s, 55 m behind, where d_des at equal
    speeds alone is t_h v + d0 = 55 m: the controller must decelerate (not crash, not cruise)."""
    from sumo_cavoid.control.interface import Observation, World

    ctl = CavoidController(CavoidConfig(step_s=0.1), ids=("ego",))
    world = World(
        time_s=0.0, ids=("ego", "lead"), x_m=np.array([0.0, 60.0]), y_m=np.zeros(2),
        heading_rad=np.zeros(2), speed_mps=np.array([25.0, 20.0]), accel_mps2=np.zeros(2),
        lane=np.zeros(2, int), lane_pos_m=np.array([0.0, 60.0]), length_m=np.array([5.0, 5.0]),
        width_m=np.array([1.8, 1.8]),
    )  # fmt: skip
    obs = Observation(
        time_s=0.0, step_s=0.1, mu=0.9, ids=("ego",), index=np.array([0]), world=world,
        set_speed_mps=np.array([30.0]), leader_gap_m=np.array([55.0]),
        leader_speed_mps=np.array([20.0]),
    )  # fmt: skip
    command = ctl.step(obs)
    assert command.log["target"][0] == "lead"
    assert command.log["gap_m"][0] == pytest.approx(55.0, abs=1.0)  # 60 m less its 5 m length
    assert command.accel_mps2[0] < 0.0


def test_a_controller_at_another_step_than_sumos_is_refused(road):
    api = libsumo()
    api.start(_cmd(road))
    try:
        wrong = CavoidController(CavoidConfig(step_s=0.05), ())
        with pytest.raises(ValueError, match=r"step_s 0.05 s but SUMO steps 0.1 s"):
            Driver.attach(api, wrong)
    finally:
        api.close()


def test_adding_a_vehicle_again_sets_its_set_speed_anew(road):
    """f0 alone on the road ahead of nobody (the leader is removed) cruises at its set speed;
    adding it again with another one makes it cruise at that one (an ACC's set speed
    changed while driving)."""
    api = libsumo()
    api.start(_cmd(road))
    try:
        api.vehicle.remove("lead")
        driver = Driver.attach(api)
        driver.add("f0", set_speed_mps=25.0)
        while api.simulation.getTime() < 40.0:
            api.simulationStep()
            driver.step()
        before = api.vehicle.getSpeed("f0")
        driver.add("f0", set_speed_mps=15.0)
        while api.simulation.getTime() < 80.0:
            api.simulationStep()
            driver.step()
        after = api.vehicle.getSpeed("f0")
    finally:
        api.close()
    assert before == pytest.approx(25.0, abs=0.2)
    assert after == pytest.approx(15.0, abs=0.2)


def test_a_driver_refuses_what_it_cannot_drive_with(road):
    """Set speeds and mu that are not speeds or adhesions and a controller's non-finite command
    are each one clear error; a second step at SUMO's same instant steps nothing again."""

    class NaNAccel:  # a plug-in gone wrong
        def step(self, obs):
            return Command(np.full(len(obs.ids), np.nan))

        def reindex(self, ids, speed_mps):
            pass

    api = libsumo()
    api.start(_cmd(road))
    try:
        for mu in (0.0, -1.0, float("nan"), 3.0):
            with pytest.raises(ValueError, match="mu must be within"):
                Driver.attach(api, mu=mu)
        driver = Driver.attach(api)
        for speed in (-5.0, float("nan"), float("inf")):
            with pytest.raises(ValueError, match="set_speed_mps must be a finite speed >= 0"):
                driver.add("f0", set_speed_mps=speed)
        # ids that are not SUMO's (strings) would wait forever; a speed that is not a number
        with pytest.raises(TypeError, match="ids must be SUMO vehicle ids \\(str\\), got 5"):
            driver.add([5])
        with pytest.raises(TypeError, match="ids must be a vehicle id or an iterable of them"):
            driver.add(5)
        for name in ("set_speed_mps", "max_speed_mps"):
            for value in ("25", True):
                with pytest.raises(TypeError, match=f"{name} must be a number in m/s, got"):
                    driver.add("f0", **{name: value})
        with pytest.raises(TypeError):
            driver.add(["f0", 7])  # refused whole: f0 is not added either
        assert driver.ids == () and not driver._members
        driver.add("f0")
        while "f0" not in driver.ids:
            api.simulationStep()
            first = driver.step()
        assert driver.step() is first  # SUMO has not stepped: the controller does not either
        plug = Driver.attach(api, NaNAccel())
        plug.add("lead")
        api.simulationStep()
        with pytest.raises(ValueError, match="non-finite acceleration \\(nan\\) for 'lead'"):
            plug.step()
    finally:
        api.close()


def _start_behind_a_standing_car(root: Path, f0_edges: str):
    """SUMO on a two-edge road (AB, BC) where a car stands on AB for good and f0 (route
    ``f0_edges``) queues behind it until SUMO teleports it (``--time-to-teleport 2``)."""
    (root / "t.nod.xml").write_text(
        '<nodes><node id="A" x="0" y="0"/><node id="B" x="600" y="0"/>'
        '<node id="C" x="2000" y="0"/></nodes>'
    )
    (root / "t.edg.xml").write_text(
        '<edges><edge id="AB" from="A" to="B" numLanes="1" speed="20"/>'
        '<edge id="BC" from="B" to="C" numLanes="1" speed="20"/></edges>'
    )
    (root / "t.rou.xml").write_text(
        '<routes><vType id="car" sigma="0"/><route id="r" edges="AB BC"/>'
        f'<route id="f0r" edges="{f0_edges}"/>'
        '<vehicle id="block" type="car" route="r" depart="0" departSpeed="10">'
        '<stop lane="AB_0" endPos="300" duration="1000"/></vehicle>'
        '<vehicle id="f0" type="car" route="f0r" depart="5" departSpeed="10"/></routes>'
    )
    subprocess.run(
        [sumo_binary("netconvert"), "-n", "t.nod.xml", "-e", "t.edg.xml", "-o", "t.net.xml"],
        cwd=root, env=sumo_env(), check=True, capture_output=True,
    )  # fmt: skip
    api = libsumo()
    api.start([sumo_binary("sumo"), "-n", str(root / "t.net.xml"), "-r", str(root / "t.rou.xml"),
               "--step-length", f"{STEP_S:g}", "--no-step-log", "true", "--no-warnings", "true",
               "--collision.action", "warn", "--time-to-teleport", "2"])  # fmt: skip
    return api


def test_a_teleported_vehicle_is_driven_again_when_it_is_back(tmp_path):
    """A car stands on the first edge; SUMO teleports the driven car queued behind it onto the
    next edge (``--time-to-teleport 2``), putting it back at speed. The driver takes it on
    again when it is back, its controller restarted at the speed SUMO gave it (a second later
    SUMO delivers every command), and nothing collides; the jump of its speed reads as no
    acceleration."""
    api = _start_behind_a_standing_car(tmp_path, "AB BC")
    gone = back = None
    delivered, accels, collisions = [], [], 0
    try:
        driver = Driver.attach(api)
        driver.add("f0")
        commanded = None
        while api.simulation.getTime() < 120.0 and "f0" not in api.simulation.getArrivedIDList():
            api.simulationStep()
            t = api.simulation.getTime()
            collisions += len(api.simulation.getCollisions())
            here = "f0" in api.vehicle.getIDList()
            if gone is None and api.simulation.getEndingTeleportNumber():
                gone = t
            if here and commanded is not None and back is not None:
                delivered.append(abs(api.vehicle.getSpeed("f0") - commanded))
            step = driver.step()
            if step.observation is not None and "f0" in step.ids:
                world = step.observation.world
                accels.append(float(world.accel_mps2[world.row("f0")]))
            if gone is not None and back is None and "f0" in step.ids:
                back = t  # driven again
            commanded = dict(zip(step.ids, step.speed_mps.tolist(), strict=True)).get("f0")
    finally:
        api.close()
    assert gone is not None  # SUMO teleported it
    assert back is not None and back - gone < 1.0
    assert collisions == 0
    # SUMO limits the first steps after putting it back, then delivers every command exactly
    assert len(delivered) > 100 and max(delivered[10:]) < 1e-6
    # the jump of its speed at the teleport is no acceleration of its own (within mu g)
    assert max(map(abs, accels)) < 9.81


def test_a_teleport_to_the_routes_end_ends_the_vehicles_membership(tmp_path):
    """A driven car whose teleport takes it past its route's end has arrived: a later vehicle
    SUMO inserts under its id is not driven unless it is added again."""
    api = _start_behind_a_standing_car(tmp_path, "AB")
    arrived, driven_again = False, False
    try:
        driver = Driver.attach(api)
        driver.add("f0")
        while api.simulation.getTime() < 80.0:
            api.simulationStep()
            arrived = arrived or "f0" in api.simulation.getArrivedIDList()
            step = driver.step()
            if arrived and api.simulation.getTime() > 60.0 and "f0" not in api.vehicle.getIDList():
                api.vehicle.add("f0", "r", depart="now", departPos="400")  # the id used again
            driven_again = driven_again or (arrived and "f0" in step.ids)
    finally:
        api.close()
    assert arrived  # its teleport ended its trip
    assert not driven_again
