"""The plug-in interface under its original import path, for controllers written against it.

``from sumo_cavoid.controllers import Command, Observation`` keeps working; new code imports
``sumo_cavoid.control.interface`` (the types) and ``sumo_cavoid.control.registry`` (the names).
"""

from sumo_cavoid.control.baselines import ConstantSpeed
from sumo_cavoid.control.interface import (
    Command,
    Controller,
    Observation,
    World,
    can_reindex,
    reindex_state,
)
from sumo_cavoid.control.registry import (
    Factory,
    is_plugin_name,
    register,
    registered,
    resolve,
)

__all__ = [
    "Command",
    "ConstantSpeed",
    "Controller",
    "Factory",
    "Observation",
    "World",
    "can_reindex",
    "is_plugin_name",
    "register",
    "registered",
    "reindex_state",
    "resolve",
]
