"""Validation at the edge: build frozen parameter dataclasses from TOML tables.

Every parameter dataclass of the package is built through :func:`build`, which rejects unknown
keys (naming the nearest valid one), checks each value's type against the field's annotation, and
then asks the dataclass for its own range checks (an optional ``problems()`` method returning
``(field, message)`` pairs). Errors carry the dotted field path so the command line can print
``error: FILE: FIELD: what is wrong``.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import math
import os
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A bad value in a configuration file: ``field`` is the dotted path, ``message`` says why."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def unknown_key_message(key: str, valid: typing.Iterable[str]) -> str:
    """'unknown key' with the nearest valid name, for a typo the user can fix at once."""
    valid = sorted(valid)
    near = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    hint = f"; did you mean '{near[0]}'?" if near else f"; valid keys: {', '.join(valid)}"
    return f"unknown key{hint}"


def check_keys(table: Mapping[str, Any], valid: typing.Iterable[str], where: str) -> None:
    """Reject keys of ``table`` that are not in ``valid``."""
    valid = list(valid)
    for key in table:
        if key not in valid:
            raise ConfigError(join(where, key), unknown_key_message(key, valid))


def shown(text: str) -> str:
    """``text`` as it is when it prints on one line, else quoted with escapes."""
    return text if text.isprintable() and text else json.dumps(text)


def join(where: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{where}[{key}]"
    key = shown(key)  # one line, never empty
    return f"{where}.{key}" if where else key


def _type_name(tp: Any) -> str:
    return {float: "a number", int: "an integer", str: "a string", bool: "true or false"}.get(
        tp, getattr(tp, "__name__", str(tp))
    )


def _short(value: Any) -> str:
    """``repr(value)``, cut short: a value in a message is a hint, not a dump."""
    try:
        text = repr(value)
    except ValueError:  # an integer of more digits than Python prints
        return "an integer of too many digits"
    return text if len(text) <= 40 else f"{text[:20]}...({len(text)} characters)"


def coerce(value: Any, tp: Any, field: str) -> Any:
    """Check ``value`` against the annotation ``tp`` (float, int, str, bool, Literal, Optional)."""
    origin = typing.get_origin(tp)
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            shown = ", ".join(repr(c) for c in choices)
            raise ConfigError(field, f"must be one of {shown}, got {_short(value)}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return coerce(value, args[0], field)
    if origin is tuple:  # tuple[X, ...]: a TOML array of X
        if not isinstance(value, list | tuple):
            raise ConfigError(field, f"must be a list, got {_short(value)}")
        item = typing.get_args(tp)[0]
        return tuple(coerce(v, item, join(field, i)) for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(field, f"must be true or false, got {_short(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(field, f"must be a number, got {_short(value)}")
        try:  # TOML integers have no bound, floats do
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise ConfigError(field, f"must be finite, got {_short(value)}")
        return number
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(field, f"must be an integer, got {_short(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(field, f"must be a string, got {_short(value)}")
        return value
    raise TypeError(f"unsupported field type {tp!r} for {field}")


def build(cls: type[T], table: Mapping[str, Any] | None, where: str) -> T:
    """Build the frozen dataclass ``cls`` from ``table``; missing keys keep their defaults.

    Raises
    ------
    ConfigError
        On an unknown key, a value of the wrong type, an empty list for a field of
        ``cls.NOT_EMPTY`` (field -> what to write instead), or a range check of
        ``cls.problems()``.
    """
    table = {} if table is None else table
    if not isinstance(table, Mapping):
        raise ConfigError(where, "must be a table")
    hints, names = _fields_of(cls)
    check_keys(table, names, where)
    values = {k: coerce(v, hints[k], join(where, k)) for k, v in table.items()}
    for key, hint in getattr(cls, "NOT_EMPTY", {}).items():  # [] would mean the key left out
        if key in values and not values[key]:
            raise ConfigError(join(where, key), f"is an empty list; {hint}")
    obj = cls(**values)
    problems = getattr(obj, "problems", None)
    if problems is not None:
        for key, message in problems():
            raise ConfigError(join(where, key), message)
    return obj


def positive(obj: Any, *names: str) -> list[tuple[str, str]]:
    """Range-check helper: each named field must be > 0."""
    return [(n, f"must be > 0, got {getattr(obj, n)!r}") for n in names if not getattr(obj, n) > 0]


def non_negative(obj: Any, *names: str) -> list[tuple[str, str]]:
    """Range-check helper: each named field must be >= 0."""
    return [
        (n, f"must be >= 0, got {getattr(obj, n)!r}") for n in names if not getattr(obj, n) >= 0
    ]


def within(obj: Any, name: str, lo: float, hi: float) -> list[tuple[str, str]]:
    """Range-check helper: ``lo <= field <= hi``."""
    value = getattr(obj, name)
    if lo <= value <= hi:
        return []
    return [(name, f"must be between {lo:g} and {hi:g}, got {value!r}")]


@functools.cache
def _fields_of(cls: type) -> tuple[dict[str, Any], list[str]]:
    """A dataclass's resolved type hints and its init fields' names (resolving the hints
    evaluates every annotation: once per class, not once per table, which for a scenario of
    thousands of vehicles was most of its loading)."""
    names = [f.name for f in dataclasses.fields(cls) if f.init]  # type: ignore[arg-type]
    return typing.get_type_hints(cls), names


THREADS_VARIABLE = "SUMO_CAVOID_THREADS"


def threads_from_environment() -> int | None:
    """The planner's thread count ``SUMO_CAVOID_THREADS`` asks for (None: unset or blank);
    :class:`ConfigError` unless a whole number >= 1 (docs/performance.md, "Threads")."""
    text = os.environ.get(THREADS_VARIABLE, "").strip()
    if not text:
        return None
    try:
        count = int(text)
    except ValueError:
        count = 0
    if count < 1:
        raise ConfigError(THREADS_VARIABLE, f"must be a whole number of threads, got {text!r}")
    return count
