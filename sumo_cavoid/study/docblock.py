"""Measured tables in the project's documents, written by the command that measures them.

A document holds a block between ``<!-- BEGIN name -->`` and ``<!-- END name -->``; the command
(``sumo-cavoid reproduce --docs docs/reproduction.md``, ``sumo-cavoid bench --docs
docs/performance.md``) replaces what is between them, so nobody edits a measured number by hand.
"""

from __future__ import annotations

import re
from pathlib import Path

from sumo_cavoid.study.results import write_text


def _pattern(name: str) -> re.Pattern[str]:
    return re.compile(
        rf"(<!-- BEGIN {re.escape(name)}\b[^>]*-->\n)(.*?)(<!-- END {re.escape(name)} -->)",
        re.S,
    )


def problem(path: Path, name: str) -> str | None:
    """Why ``path`` cannot take block ``name`` (checked before anything runs), or None."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        return f"{path}: docs: cannot be read ({e.strerror})"
    if not _pattern(name).search(text):
        return f"{path}: docs: has no <!-- BEGIN {name} --> ... <!-- END {name} --> block"
    return None


def replace_block(path: Path, name: str, body: str) -> None:
    """Replace block ``name`` of ``path`` with ``body`` (atomically)."""
    text = path.read_text(encoding="utf-8")
    new, count = _pattern(name).subn(
        lambda m: m.group(1) + body.rstrip("\n") + "\n" + m.group(3), text
    )
    if count != 1:
        raise ValueError(f"{path}: expected one {name} block, found {count}")
    write_text(path, new)
