"""common.jitcache: a cached kernel is stale as soon as any source it compiles from changes."""

import shutil

from numba.core import caching

from sumo_cavoid.common import jitcache
from sumo_cavoid.control import planner


def test_a_kernels_cache_stamp_covers_the_modules_it_compiles_in():
    """The planner's kernel compiles in the solver's search: its cache stamp holds the stamp of
    every control and common module, not only of planner.py."""
    locator = planner._plan_kernel._cache._impl.locator
    assert type(locator).__module__ == jitcache.__name__
    _own, sources = locator.get_source_stamp()
    assert sources == jitcache.sources_stamp()
    names = {p.name for p in jitcache._SOURCES}
    assert {"planner.py", "solver.py", "prediction.py", "units.py"} <= names


def test_the_stamp_changes_with_any_one_source(tmp_path):
    """Editing one file (a constant of the solver) changes the stamp; a copy does not."""
    copies = []
    for path in jitcache._SOURCES:
        copies.append(tmp_path / path.parent.name / path.name)
        copies[-1].parent.mkdir(exist_ok=True)
        shutil.copyfile(path, copies[-1])
    copies = tuple(copies)
    assert jitcache.sources_stamp(copies) == jitcache.sources_stamp()
    solver_copy = tmp_path / "control" / "solver.py"
    text = solver_copy.read_text()
    solver_copy.write_text(text.replace("GRID_POINTS = 5", "GRID_POINTS = 6"))
    assert "GRID_POINTS = 5" in text
    assert jitcache.sources_stamp(copies) != jitcache.sources_stamp()


def test_other_packages_keep_numbas_own_locators():
    """Only this package's files get the widened stamp."""
    ours = [c for c in caching.CacheImpl._locator_classes if c.__module__ == jitcache.__name__]
    assert len(ours) == 3
    for cls in ours:
        assert cls.from_function(shutil.copyfile, shutil.__file__) is None
