"""Controller names: the registry a scenario's ``controller`` field is resolved through.

A name is one of the built-ins (``"cavoid"``, ``"never_brake"``), a name given to :func:`register`,
or ``"package.module:factory"``. A factory is called as ``factory(scenario, ids)`` and returns an
object with ``step(observation) -> Command`` (``interface.Controller``). Built-ins are held as
import paths and imported only when a run builds them, so validating a scenario file does not
import the planner (and Numba). SUMO's own car-following models (``"sumo:ACC"`` ...) are not
controllers of this registry: SUMO drives those vehicles (``scenario.model.SUMO_MODELS``).

A ``module:factory`` name is checked when the scenario is loaded, without calling anything
(:func:`plugin_problem`): a class must define ``step`` and be constructible as
``cls(scenario, ids)``; a function must take ``(scenario, ids)`` and declare that it returns a
controller, with a return annotation naming a class that defines ``step`` (or ``Controller``).
Calling a factory to see what it returns could be slow or have effects, and a function's
signature alone cannot tell a factory from ``os.path.join``. Registered names are trusted.
"""

from __future__ import annotations

import importlib
import inspect
import typing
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


def _is_controller_class(obj: Any) -> bool:
    return isinstance(obj, type) and callable(getattr(obj, "step", None))


def plugin_problem(name: str) -> str | None:
    """Why ``name`` is not a controller factory (a phrase), or None: checked when a scenario is
    loaded, by inspection only (the module docstring says what is accepted)."""
    if name in _REGISTRY or name in BUILTINS:
        return None  # registered on purpose; the built-ins are known without importing them
    if ":" not in name:
        return "unknown"
    try:
        factory = resolve(name)
    except ImportError as e:
        return f"cannot be imported ({type(e).__name__}: {e})"
    except (AttributeError, ValueError):
        return "names nothing in its module"
    if not callable(factory):
        return f"is a {type(factory).__name__}, not a controller class or factory"
    try:
        inspect.signature(factory).bind(None, ())
    except TypeError:
        return "cannot be called as factory(scenario, ids)"
    except ValueError:  # a built-in without a signature: nothing to go by
        return "has no signature to check; wrap it in a class with a step method"
    if isinstance(factory, type):
        return None if _is_controller_class(factory) else "is a class without a step method"
    try:
        returns = typing.get_type_hints(factory).get("return")
    except Exception:  # an annotation that does not resolve
        returns = None
    if returns is Controller or _is_controller_class(returns):
        return None
    return (
        "is a function that does not declare it returns a controller; annotate it "
        "(def factory(scenario, ids) -> MyController) with a class that has a step method"
    )


def is_plugin_name(name: str) -> bool:
    """Whether ``name`` resolves to a controller factory (:func:`plugin_problem`)."""
    return plugin_problem(name) is None


def takes_new_vehicles(name: str) -> bool:
    """Whether vehicles may join ``name``'s set during a run: the built-ins take them; a plug-in
    class only with a ``reindex`` (a factory function that is not a class cannot be told apart
    here, and is trusted)."""
    if name in BUILTINS and name not in _REGISTRY:
        return True
    factory = resolve(name)
    return not isinstance(factory, type) or hasattr(factory, "reindex")
