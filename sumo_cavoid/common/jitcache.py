"""Numba's on-disk cache for the compiled kernels, keyed by every source they compile from.

Numba checks a cached kernel against its own module's source only, but a kernel compiles in the
functions and constants it calls from other modules (the planner's kernel holds the solver's
whole search): edit ``control/solver.py`` alone and the planner would keep running the old
search from its cache. So every function of ``control`` and ``common`` is cached with a stamp
of all their modules; a change to any of them recompiles them all. ``control`` installs it on
import (its ``__init__``), before any kernel is defined (docs/performance.md, "Compiling");
``common`` has no kernel of its own. ``NUMBA_CACHE_LOCATOR_CLASSES``, when a user sets it,
replaces Numba's locators and these with them.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from numba.core import caching

_PACKAGE = Path(__file__).resolve().parent.parent
_FOLDERS = (_PACKAGE / "common", _PACKAGE / "control")
_SOURCES = tuple(path for folder in _FOLDERS for path in sorted(folder.glob("*.py")))


def sources_stamp(paths: tuple[Path, ...] = _SOURCES) -> str:
    """One hash of the files' names (with their folder's) and contents."""
    digest = hashlib.sha256()
    for path in paths:
        digest.update(f"{path.parent.name}/{path.name}".encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


_STAMP = sources_stamp()


def _stamped(base: type) -> type:
    """``base`` (one of Numba's locators) for the files of ``_FOLDERS`` only, its stamp
    widened."""

    class Locator(base):
        def get_source_stamp(self):
            return (super().get_source_stamp(), _STAMP)

        @classmethod
        def from_function(cls, py_func, py_file):
            if Path(py_file).resolve().parent not in _FOLDERS:
                return None
            return super().from_function(py_func, py_file)

    Locator.__name__ = Locator.__qualname__ = f"Stamped{base.__name__}"
    return Locator


def install() -> None:
    """Put the stamped locators first in Numba's search (once), in Numba's own order."""
    classes = caching.CacheImpl._locator_classes
    if any(getattr(c, "__module__", None) == __name__ for c in classes):
        return
    bases = (
        caching.UserProvidedCacheLocator,
        caching.InTreeCacheLocator,
        caching.UserWideCacheLocator,
    )
    classes[:0] = [_stamped(b) for b in bases]
