"""Fuzzing the front door (issue 16): generated scenario, study and grid documents and random
bytes each end as a loaded scenario or one :class:`ScenarioError` that names the file and the
field, in one line; a sample through the command line exits 2, prints one line on stderr and
nothing on stdout, and writes nothing (docs/scenarios.md)."""

from __future__ import annotations

import copy
import json
import math
import shutil
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sumo_cavoid import cli
from sumo_cavoid.scenario import Scenario, ScenarioError, load
from sumo_cavoid.scenario import study as study_mod
from sumo_cavoid.study import batch

ROOT = Path(__file__).resolve().parents[1]
NET = ROOT / "networks" / "straight.net.xml"  # one edge, "road"
FUZZ = settings(max_examples=150, suppress_health_check=[HealthCheck.function_scoped_fixture])


# --- a TOML writer for generated documents (the standard library reads TOML only) ---


def _key(k: str) -> str:
    return _string(k)


def _string(s: str) -> str:
    # TOML's basic strings take JSON's escapes; DEL must be escaped too
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict[str, Any]) -> str:
    return "".join(f"{_key(k)} = {_value(v)}\n" for k, v in doc.items())


# --- values and documents ---

PATHLIKE = ["../../etc/passwd", "/dev/null", "/", ".", "..", "~", "a/b/c.net.xml", "nul\x00x",
            "C:\\con", "\n", "x" * 300, "ünïcødé.net.xml", "\u202e", "sumo:", "os.path:join",
            "tests.plugins:Nope", ":", "cavoid\n"]  # fmt: skip
leaves = st.one_of(
    st.booleans(),
    st.integers(),
    st.sampled_from([0, -1, 2**63, -(2**63) - 1, 10**400, -(10**400)]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 5e-324, 0.0, -0.0]),
    st.text(max_size=30),
    st.sampled_from(PATHLIKE),
)
values = st.recursive(
    leaves,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


def deep(depth: int, leaf: Any = 1) -> Any:
    v = leaf
    for i in range(depth):
        v = [v] if i % 2 else {"k": v}
    return v


SCENARIO = {
    "duration_s": 2.0, "step_s": 0.1, "mu": 0.9, "seed": 0,
    "road": {"kind": "straight", "lanes": 2, "lane_width_m": 4.0, "length_m": 3000.0},
    "ego": {"speed_kmh": 72.0, "lane": 0, "controller": "cavoid", "actuation": "ideal"},
    "controller": {"t_h_s": 2.0},
    "sensors": {},
    "traffic": {"flow_veh_h": 0.0},
    "vehicle": [{"id": "lead", "lane": 0, "gap_m": 65.0, "speed_kmh": 36.0,
                 "speed_profile": [[0.0, 36.0], [1.0, 20.0]], "lane_changes": [[1.0, 1]]}],
}  # fmt: skip
STUDY = {
    "mu": 0.9,
    "sumo": {"net_file": "n.net.xml", "route_files": ["r.rou.xml"], "end_s": 10.0,
             "step_s": 0.1, "options": []},
    "control": {"controller": "cavoid", "share": 0.5, "vtypes": ["passenger"], "seed": 0},
    "measures": {"ttc_threshold_s": 3.0},
    "controller": {}, "sensors": {},
}  # fmt: skip
ROUTES = '<routes><flow id="f" from="road" to="road" begin="0" end="5" number="2"/></routes>'


def paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every place in ``doc`` a value can be put: each key and index, and a new key per table."""
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        out.append((*prefix, "unknown_key"))
        for k, v in doc.items():
            out += paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += paths(v, (*prefix, i))
    return out


def mutated(base: dict[str, Any]):
    """``base`` with some of its values (or whole tables) replaced by generated ones."""
    places = paths(base)
    edits = st.lists(
        st.tuples(st.sampled_from(places), values | st.builds(deep, st.integers(1, 60))),
        min_size=1, max_size=4,
    )  # fmt: skip

    def apply(changes) -> dict[str, Any]:
        doc = copy.deepcopy(base)
        for place, value in changes:
            node = doc
            for part in place[:-1]:
                try:
                    node = node[part]
                except (KeyError, IndexError, TypeError):
                    break
            else:
                last = place[-1]
                if isinstance(node, dict) and isinstance(last, str):
                    node[last] = value
                elif isinstance(node, list) and isinstance(last, int) and last < len(node):
                    node[last] = value
        return doc

    return edits.map(apply)


def scenario_overrides():
    keys = st.sampled_from(["ego.speed_kmh", "vehicle[0].gap_m", "vehicle[0].speed_profile[0].x",
                            "vehicle[0].id.x", "road", "road.kind.x", "x[0]", "vehicle[9].id",
                            "vehicle[a].id", "", ".", "ego..lane", "controller.t_h_s", "name",
                            "vehicle[0].lane_changes[0]"])  # fmt: skip
    return st.dictionaries(keys | st.text(max_size=12), values, max_size=3)


def check_error(e: ScenarioError, path: Path) -> None:
    assert e.file == str(path), e
    assert e.field, e
    assert "\n" not in str(e) and "\r" not in str(e), repr(str(e))


def try_load(loader, path: Path, *args) -> Any:
    try:
        return loader(path, *args)
    except ScenarioError as e:
        check_error(e, path)
        return e


# --- scenarios ---


def test_the_unmutated_documents_load(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(dumps(SCENARIO))
    assert isinstance(load(path), Scenario)
    shutil.copy(NET, tmp_path / "n.net.xml")
    (tmp_path / "r.rou.xml").write_text(ROUTES)
    path = tmp_path / "st.toml"
    path.write_text(dumps(STUDY))
    assert isinstance(study_mod.load(path), study_mod.Study)


@FUZZ
@given(doc=mutated(SCENARIO), overrides=scenario_overrides())
def test_a_generated_scenario_loads_or_names_its_field(tmp_path, doc, overrides):
    path = tmp_path / "s.toml"
    path.write_text(dumps(doc), encoding="utf-8")
    out = try_load(load, path)
    assert isinstance(out, Scenario | ScenarioError)
    assert isinstance(try_load(load, path, overrides), Scenario | ScenarioError)


@FUZZ
@given(data=st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_random_bytes_are_one_scenario_error(tmp_path, data):
    path = tmp_path / "s.toml"
    path.write_bytes(data)
    for loader in (load, study_mod.load):
        out = try_load(loader, path)
        assert isinstance(out, ScenarioError | Scenario | study_mod.Study)


@pytest.mark.parametrize("depth", [50, 1000, 100_000])
@pytest.mark.parametrize("kind", ["array", "table"])
def test_deep_nesting_in_the_file_is_one_error(tmp_path, depth, kind):
    open_, close = ("[", "]") if kind == "array" else ("{a = ", "}")
    path = tmp_path / "s.toml"
    path.write_text(f"mu = {open_ * depth}1{close * depth}\n")
    for loader in (load, study_mod.load):
        with pytest.raises(ScenarioError) as e:
            loader(path)
        check_error(e.value, path)


def test_a_path_that_is_not_a_file(tmp_path):
    for path in (tmp_path, tmp_path / "nul\x00.toml", tmp_path / ("x" * 5000)):
        for loader in (load, study_mod.load):
            with pytest.raises(ScenarioError) as e:
                loader(path)
            check_error(e.value, path)


# the crashes the fuzzing found, each one error now
@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("duration_s = 1" + "0" * 400, "duration_s"),  # beyond a float
        ("mu = 1" + "0" * 5000, "toml"),  # beyond what Python converts
        ('"" = 1', '""'),
        ('"a\\nb" = 1', '"a\\nb"'),
        ('[road]\nkind = "net"\nnet_file = "a\\nb"\nroute = ["x"]', "road.net_file"),
        ("duration_s = 86400\n[road]\nlength_m = 1e12\n[traffic]\nflow_veh_h = 5000",
         "road.length_m"),
        ("duration_s = 10\n[road]\nlanes = 8\nlength_m = 1e6\n[traffic]\nflow_veh_h = 50000",
         "traffic.flow_veh_h"),  # on the longest road there is
    ],
)  # fmt: skip
def test_found_crashes(tmp_path, text, field):
    path = tmp_path / "s.toml"
    path.write_text(text + "\n")
    with pytest.raises(ScenarioError) as e:
        load(path)
    check_error(e.value, path)
    assert e.value.field == field


@pytest.mark.parametrize(
    ("key", "field"),
    [("vehicle[0].speed_profile[0].x", "vehicle[0].speed_profile[0].x"),
     ("ego.speed_kmh.x", "ego.speed_kmh.x"), ("", '""'), ("a\tb", '"a\\tb"'),
     ("vehicle[١].id", "vehicle[١].id")],
)  # fmt: skip
def test_an_override_of_no_field(tmp_path, key, field):
    path = tmp_path / "s.toml"
    path.write_text(dumps(SCENARIO))
    with pytest.raises(ScenarioError) as e:
        load(path, {key: 1.0})
    check_error(e.value, path)
    assert e.value.field == field


# --- studies ---


@pytest.fixture
def study_dir(tmp_path):
    shutil.copy(NET, tmp_path / "n.net.xml")
    (tmp_path / "r.rou.xml").write_text(ROUTES)
    return tmp_path


@FUZZ
@given(doc=mutated(STUDY))
def test_a_generated_study_loads_or_names_its_field(study_dir, doc):
    path = study_dir / "st.toml"
    path.write_text(dumps(doc), encoding="utf-8")
    assert isinstance(try_load(study_mod.load, path), study_mod.Study | ScenarioError)


# --- grids ---


GRID = {"scenarios": ["base.toml"], "seeds": [0, 1], "grid": {"ego.speed_kmh": [72.0, 90.0]}}


@FUZZ
@given(doc=mutated(GRID))
def test_a_generated_grid_expands_or_names_its_field(tmp_path, doc):
    (tmp_path / "base.toml").write_text(dumps(SCENARIO))
    grid = doc.get("grid")
    if isinstance(grid, dict):  # a product of at most a few hundred variants
        lists = [v for v in grid.values() if isinstance(v, list)]
        seeds = doc.get("seeds")
        if math.prod(len(v) for v in lists) * (len(seeds) if isinstance(seeds, list) else 1) > 200:
            return
    path = tmp_path / "g.toml"
    path.write_text(dumps(doc), encoding="utf-8")
    try:
        jobs = batch.expand(path)
    except ScenarioError as e:
        check_error(e, path)
    else:
        assert all(isinstance(j, batch.Job) for j in jobs)


@pytest.mark.parametrize(
    "text", ["scenarios = " + "[" * 1000 + "]" * 1000, "seeds = [1" + "0" * 5000 + "]"]
)
def test_a_grid_beyond_the_toml_reader(tmp_path, text):
    path = tmp_path / "g.toml"
    path.write_text(text + "\n")
    with pytest.raises(ScenarioError) as e:
        batch.expand(path)
    check_error(e.value, path)


# --- through the command line ---


def _cli(argv: list[str]) -> tuple[int, str, str]:
    import contextlib
    import io

    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        status = cli.main(argv)
    return status, stdout.getvalue(), stderr.getvalue()


def _refused(status: int, stdout: str, stderr: str, path: Path) -> None:
    assert status == 2
    assert stdout == ""
    assert stderr.count("\n") == 1 and stderr.startswith(f"error: {path}: "), stderr


@settings(max_examples=12)
@given(doc=mutated(SCENARIO))
def test_a_bad_scenario_on_the_command_line(tmp_path_factory, doc):
    tmp = tmp_path_factory.mktemp("cli")
    path = tmp / "s.toml"
    path.write_text(dumps(doc), encoding="utf-8")
    if not isinstance(try_load(load, path), ScenarioError):
        return  # a valid scenario runs: not this test's business
    out = tmp / "out"
    _refused(*_cli(["run", str(path), "--out", str(out)]), path)
    assert sorted(p.name for p in tmp.iterdir()) == ["s.toml"]


@settings(max_examples=10)
@given(doc=mutated(STUDY))
def test_a_bad_study_on_the_command_line(tmp_path_factory, doc):
    tmp = tmp_path_factory.mktemp("cli")
    shutil.copy(NET, tmp / "n.net.xml")
    (tmp / "r.rou.xml").write_text(ROUTES)
    path = tmp / "st.toml"
    path.write_text(dumps(doc), encoding="utf-8")
    if not isinstance(try_load(study_mod.load, path), ScenarioError):
        return
    _refused(*_cli(["run", str(path), "--out", str(tmp / "out")]), path)
    assert sorted(p.name for p in tmp.iterdir()) == ["n.net.xml", "r.rou.xml", "st.toml"]


@settings(max_examples=10)
@given(doc=mutated(GRID))
def test_a_bad_grid_on_the_command_line(tmp_path_factory, doc):
    tmp = tmp_path_factory.mktemp("cli")
    (tmp / "base.toml").write_text(dumps(SCENARIO))
    path = tmp / "g.toml"
    path.write_text(dumps(doc), encoding="utf-8")
    try:
        batch.expand(path)
    except ScenarioError:
        pass
    else:
        return
    _refused(*_cli(["batch", str(path), "--out", str(tmp / "out")]), path)
    assert sorted(p.name for p in tmp.iterdir()) == ["base.toml", "g.toml"]
