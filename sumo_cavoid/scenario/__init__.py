"""The scenario file format: the model (frozen dataclasses), loading and validation.

``load(path)`` is the one entry point; see docs/scenarios.md for every key.
"""

from sumo_cavoid.scenario.load import NAME_MAX, from_mapping, load
from sumo_cavoid.scenario.model import (
    SUMO_MODELS,
    VEHICLE_LENGTH_M,
    VEHICLE_WIDTH_M,
    Ego,
    Output,
    Scenario,
    ScenarioError,
    Traffic,
    Vehicle,
    front_position_m,
)
from sumo_cavoid.scenario.road import Road

__all__ = [
    "NAME_MAX",
    "SUMO_MODELS",
    "VEHICLE_LENGTH_M",
    "VEHICLE_WIDTH_M",
    "Ego",
    "Output",
    "Road",
    "Scenario",
    "ScenarioError",
    "Traffic",
    "Vehicle",
    "from_mapping",
    "front_position_m",
    "load",
]
