"""The package's layering, read from its source with ``ast``: which layer each module may import,
what the pure core may import from outside, and that no modules import each other in a cycle.

Every import counts wherever it is written (module level, inside a function, under
``if TYPE_CHECKING``), and so do import paths given as string literals
(``importlib.import_module("...")``, ``"package.module:attribute"`` held as data).
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

import pytest

PACKAGE = "sumo_cavoid"
PACKAGE_DIR = Path(__file__).resolve().parent.parent / PACKAGE

# layer -> the layers below it that it may import (a layer may always import itself)
ALLOWED_BELOW: dict[str, frozenset[str]] = {
    "common": frozenset(),
    "control": frozenset({"common"}),
    "scenario": frozenset({"common", "control"}),
    "sim": frozenset({"common", "control", "scenario"}),
    "run": frozenset({"common", "control", "scenario", "sim"}),
    "study": frozenset({"common", "control", "scenario", "sim", "run"}),
    "bench": frozenset({"common", "control", "scenario", "sim", "run", "study"}),
    "cli": frozenset({"common", "control", "scenario", "sim", "run", "study", "bench"}),
}
# modules outside the sub-packages, and the layer they belong to
LAYER_OF_MODULE = {f"{PACKAGE}.controllers": "control", f"{PACKAGE}.cli": "cli"}

# the pure core: the standard library (less a subprocess) plus these, nothing else
CONTROL_THIRD_PARTY = frozenset({"numpy", "numba"})
CONTROL_FORBIDDEN = frozenset(
    {"pandas", "matplotlib", "libsumo", "traci", "sumolib", "sumo", "subprocess", "scipy"}
)

IMPORT_FUNCTIONS = {"import_module", "__import__"}
IMPORT_PATH = re.compile(rf"{PACKAGE}(\.\w+)+(:[\w.]+)?")  # "package.module:attribute"

Sources = dict[str, tuple[str, bool]]  # module name -> (source text, is a package __init__)


def package_sources(package_dir: Path) -> Sources:
    out = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir.parent).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts.pop()
        out[".".join(parts)] = (path.read_text(), is_package)
    return out


def imported_names(module: str, source: str, is_package: bool) -> set[str]:
    """Every dotted name ``source`` imports (absolute, relative ones resolved), with, for
    ``from m import a``, both ``m`` and ``m.a`` (``a`` may be a submodule)."""
    here = module.split(".") if is_package else module.split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = here[: len(here) - node.level + 1]
                base = ".".join(stem + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names if alias.name != "*")
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            arg = node.args[0]
            if name in IMPORT_FUNCTIONS and isinstance(arg, ast.Constant):
                if isinstance(arg.value, str):
                    out.add(arg.value)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if IMPORT_PATH.fullmatch(node.value):
                out.add(node.value.partition(":")[0])
    return out


def internal(name: str, known: set[str]) -> str | None:
    """The package module that importing ``name`` runs (``name`` may end in an attribute)."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def module_graph(sources: Sources) -> dict[str, set[str]]:
    """Module -> the package modules it imports. A module's own parent packages are left out:
    importing a module always runs them first, so they are no choice of its source."""
    known = set(sources)
    graph = {}
    for module, (source, is_package) in sources.items():
        targets = {internal(n, known) for n in imported_names(module, source, is_package)}
        graph[module] = {t for t in targets if t and t != module and not module.startswith(t + ".")}
    return graph


def layer_of(module: str) -> str | None:
    """The layer of a package module; None for the package's own ``__init__``."""
    if module == PACKAGE:
        return None
    if module in LAYER_OF_MODULE:
        return LAYER_OF_MODULE[module]
    top = module.split(".")[1]
    if top not in ALLOWED_BELOW:
        raise KeyError(f"{module} belongs to no layer")
    return top


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    out = []
    for module, targets in sorted(graph.items()):
        layer = layer_of(module)
        for target in sorted(targets):
            below = layer_of(target)
            if layer is None:
                out.append(f"{module} imports {target} (the package __init__ imports nothing)")
            elif below is not None and below != layer and below not in ALLOWED_BELOW[layer]:
                out.append(f"{module} ({layer}) imports {target} ({below})")
    return out


def control_external_violations(sources: Sources) -> list[str]:
    out = []
    for module, (source, is_package) in sorted(sources.items()):
        if layer_of(module) != "control":
            continue
        tops = {n.split(".")[0] for n in imported_names(module, source, is_package)}
        for top in sorted(tops - {PACKAGE, ""}):
            stdlib = top in sys.stdlib_module_names
            if top in CONTROL_FORBIDDEN or not (stdlib or top in CONTROL_THIRD_PARTY):
                out.append(f"{module} (control) imports {top}")
    return out


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


@pytest.fixture(scope="module")
def sources() -> Sources:
    return package_sources(PACKAGE_DIR)


def test_every_module_has_a_layer(sources):
    assert {f"{PACKAGE}.{layer}" for layer in ALLOWED_BELOW} <= set(sources)
    for module in sources:
        layer_of(module)  # raises for a module outside every layer


def test_layers_import_only_layers_below(sources):
    assert layer_violations(module_graph(sources)) == []


def test_package_init_imports_nothing(sources):
    source, _ = sources[PACKAGE]
    tree = ast.parse(source)
    assert not [n for n in ast.walk(tree) if isinstance(n, ast.Import | ast.ImportFrom)]


def test_control_imports_numpy_numba_and_the_standard_library_only(sources):
    assert control_external_violations(sources) == []


def test_no_import_cycle(sources):
    assert cycles(module_graph(sources)) == []


# the checker itself, on synthetic packages

EMPTY = ("", True)


def test_checker_catches_a_control_module_importing_sim():
    lazy = "def f():\n    from sumo_cavoid.sim import Simulation\n"
    typing_only = (
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..sim import roads\n"
    )
    by_name = "import importlib\nmod = importlib.import_module('sumo_cavoid.sim.roads')\n"
    held = "PATH = 'sumo_cavoid.sim.roads:build_network'\n"
    for source in (lazy, typing_only, by_name, held):
        sources = {
            "sumo_cavoid": EMPTY,
            "sumo_cavoid.control": EMPTY,
            "sumo_cavoid.control.bad": (source, False),
            "sumo_cavoid.sim": EMPTY,
            "sumo_cavoid.sim.roads": ("", False),
        }
        found = layer_violations(module_graph(sources))
        assert found and all(
            f.startswith("sumo_cavoid.control.bad (control) imports") for f in found
        )


def test_checker_allows_imports_down_and_within_a_layer():
    sources = {
        "sumo_cavoid": EMPTY,
        "sumo_cavoid.common": EMPTY,
        "sumo_cavoid.control": ("from sumo_cavoid.control import a\n", True),
        "sumo_cavoid.control.a": ("from . import b\nfrom ..common import x\n", False),
        "sumo_cavoid.control.b": ("import numpy\nX = 'sumo_cavoid.control.a:f'\n", False),
        "sumo_cavoid.cli": ("from sumo_cavoid.control import a\n", False),
    }
    graph = module_graph(sources)
    assert graph["sumo_cavoid.control.a"] == {"sumo_cavoid.control.b", "sumo_cavoid.common"}
    assert layer_violations(graph) == []
    assert control_external_violations(sources) == []


def test_checker_catches_the_package_init_importing():
    sources = {
        "sumo_cavoid": ("from sumo_cavoid import common\n", True),
        "sumo_cavoid.common": EMPTY,
    }
    assert layer_violations(module_graph(sources)) != []


def test_checker_catches_forbidden_imports_in_control():
    for name in ("pandas", "subprocess", "libsumo", "scipy.optimize", "requests"):
        sources = {
            "sumo_cavoid.control": EMPTY,
            "sumo_cavoid.control.bad": (f"def f():\n    import {name}\n", False),
        }
        assert control_external_violations(sources) == [
            f"sumo_cavoid.control.bad (control) imports {name.split('.')[0]}"
        ]
    shim = {"sumo_cavoid.controllers": ("from pandas import DataFrame\n", False)}
    assert control_external_violations(shim) == ["sumo_cavoid.controllers (control) imports pandas"]


def test_checker_finds_a_cycle():
    sources = {
        "sumo_cavoid": EMPTY,
        "sumo_cavoid.run": EMPTY,
        "sumo_cavoid.run.a": ("def f():\n    from sumo_cavoid.run import b\n", False),
        "sumo_cavoid.run.b": ("from sumo_cavoid.run.c import g\n", False),
        "sumo_cavoid.run.c": ("from .a import f\n", False),
        "sumo_cavoid.run.d": ("from .a import f\n", False),
    }
    assert cycles(module_graph(sources)) == [
        ["sumo_cavoid.run.a", "sumo_cavoid.run.b", "sumo_cavoid.run.c"]
    ]
