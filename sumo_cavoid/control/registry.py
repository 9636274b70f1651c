"""Controller names: the registry a scenario's ``controller`` field is resolved through.

A name is one of the built-ins (``"cavoid"``, ``"never_brake"``), a name given to :func:`register`,
or ``"package.module:factory"``. A factory is called as ``factory(scenario, ids)`` and returns an
object with ``step(observation) -> Command`` (``interface.Controller``). Built-ins are held as
import paths and imported only when a run builds them, so validating a scenario file does not
import the planner (and Numba). SUMO's own car-following models (``"sumo:ACC"`` ...) are not
controllers of this registry: SUMO drives those vehicles (``scenario.model.SUMO_MODELS``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from sumo_cavoid.control.interface import Controller

Factory = Callable[[Any, tuple[str, ...]], Controller]

# name -> "module:attribute"; every built-in takes vehicles joining and leaving (``reindex``).
BUILTINS: dict[str, str] = {
    "cavoid": "sumo_cavoid.control.cavoid:from_scenario",
    "never_brake": "sumo_cavoid.control.baselines:ConstantSpeed",
}
_REGISTRY: dict[str, Factory] = {}


def register(name: str, factory: Factory) -> None:
    """Make ``factory(scenario, ids) -> Controller`` available to scenarios as ``name``."""
    _REGISTRY[name] = factory


def unregister(name: str) -> None:
    """Forget a name given to :func:`register` (a no-op for names it does not hold)."""
    _REGISTRY.pop(name, None)


def registered() -> dict[str, Factory]:
    """The names given to :func:`register` (not the built-ins)."""
    return dict(_REGISTRY)


def names() -> list[str]:
    """Every name a scenario can use besides ``module:factory``: built-ins, then registered."""
    return [*BUILTINS, *sorted(_REGISTRY)]


def _import(path: str) -> Any:
    module, _, attr = path.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def resolve(name: str) -> Factory:
    """The factory of a controller name: registered, built-in, or ``module:attribute``."""
    if name in _REGISTRY:
        return _REGISTRY[name]
    if name in BUILTINS:
        return _import(BUILTINS[name])
    if ":" in name:
        return _import(name)
    raise KeyError(name)


def is_plugin_name(name: str) -> bool:
    """Whether ``name`` resolves to a callable factory (checked when a scenario is loaded)."""
    if name in BUILTINS and name not in _REGISTRY:
        return True  # known without importing it
    try:
        factory = resolve(name)
    except (KeyError, ImportError, AttributeError, ValueError):
        return False
    return callable(factory)


def takes_new_vehicles(name: str) -> bool:
    """Whether vehicles may join ``name``'s set during a run: the built-ins take them; a plug-in
    class only with a ``reindex`` (a factory function that is not a class cannot be told apart
    here, and is trusted)."""
    if name in BUILTINS and name not in _REGISTRY:
        return True
    factory = resolve(name)
    return not isinstance(factory, type) or hasattr(factory, "reindex")
