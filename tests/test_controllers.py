"""The controller plug-in interface: names, factories, and re-forming per-vehicle state."""

from __future__ import annotations

import numpy as np

from sumo_cavoid import controllers  # the plug-in import path, kept as a re-export
from sumo_cavoid.control.cavoid import from_scenario


class Part:
    VEHICLE_STATE = ("history",)

    def __init__(self, n: int, start: float) -> None:
        self.history = np.full((2, n), start)  # (steps, n): the vehicle is the last axis
        self.gain = 3.0  # shared: not per vehicle


class Toy:
    VEHICLE_STATE = ("value", "name")
    VEHICLE_PARTS = ("part",)

    def __init__(self, values, names, start: float = 0.0) -> None:
        self.value = np.array(values, dtype=float)
        self.name = np.array(names)
        self.n = len(values)
        self.part = Part(self.n, start)


def test_reindex_state_keeps_reorders_and_adds():
    toy = Toy([1.0, 2.0, 3.0], ["a", "b", "c"])
    toy.part.history[1] = [10.0, 20.0, 30.0]
    fresh = Toy([7.0, 8.0], ["newcomer", "d"], start=-1.0)
    controllers.reindex_state(toy, np.array([2, -1, 0, -1]), fresh)
    assert toy.value.tolist() == [3.0, 7.0, 1.0, 8.0]
    assert toy.name.tolist() == ["c", "newcomer", "a", "d"]  # the string width grows as needed
    assert toy.part.history.tolist() == [[0.0, -1.0, 0.0, -1.0], [30.0, -1.0, 10.0, -1.0]]
    assert toy.n == 4 and toy.part.gain == 3.0
    controllers.reindex_state(toy, np.array([], dtype=int), Toy([], []))
    assert toy.value.shape == (0,) and toy.part.history.shape == (2, 0) and toy.n == 0


def test_names_resolve_to_factories():
    assert controllers.resolve("cavoid") is from_scenario
    assert controllers.is_plugin_name("never_brake")
    assert controllers.is_plugin_name("tests.plugins:Sine")
    assert not controllers.is_plugin_name("os:path")  # importable, but not a factory
    assert not controllers.is_plugin_name("no_such_module:X")
    assert not controllers.is_plugin_name("nothing")


def test_only_controllers_with_reindex_can_change_their_vehicles(tmp_path):
    from sumo_cavoid import scenario
    from tests.conftest import straight_scenario

    sc = scenario.load(straight_scenario(tmp_path, "s"))
    assert controllers.can_reindex(from_scenario(sc, ("ego",)))
    from tests.plugins import Sine

    assert controllers.can_reindex(controllers.ConstantSpeed(sc, ("ego",)))  # stateless
    assert not controllers.can_reindex(Sine(sc, ("ego",)))
