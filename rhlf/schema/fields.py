"""Typed field readers for documents parsed from outside (TOML tables, JSON objects): each checks one value and
returns it in its Python type, or raises :class:`FieldError` naming the field's path and what is wrong.

A path is dotted for table keys and indexed for list items: ``robots.R2.port``, ``body.std[1]``
(:func:`join`). Callers with their own error type (a lab config's ``ConfigError``, a bus message's
``MessageError``) turn a :class:`FieldError` into theirs at their entry point; the problem texts are shared,
so every reader of outside data words the same mistake the same way. Pure Python, no I/O.
"""
from __future__ import annotations

import math
import re
from typing import Any, Collection, Mapping, Sequence

#: A sender or robot id on the team bus, a team name: 1-64 characters of letters, digits and ``_.-``.
ID_PATTERN = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


class FieldError(ValueError):
    """A value that breaks its field's rule; the message is ``path: problem``."""

    def __init__(self, path: str, problem: str) -> None:
        super().__init__(f"{path}: {problem}" if path else problem)
        self.path = path
        self.problem = problem


def join(path: str, key: str | int) -> str:
    """The path of ``key`` inside ``path``: ``a.b`` for a table key, ``a[3]`` for a list index."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def number(v: Any, path: str, *, lo: float | None = None, positive: bool = False) -> float:
    """A finite int or float (not a bool) as float; optionally > 0 or >= ``lo``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise FieldError(path, f"must be a number, got {v!r}")
    if not math.isfinite(v):
        raise FieldError(path, f"must be finite, got {v!r}")
    if positive and not v > 0:
        raise FieldError(path, f"must be > 0, got {v!r}")
    if lo is not None and v < lo:
        raise FieldError(path, f"must be >= {lo:g}, got {v!r}")
    return float(v)


def integer(v: Any, path: str, *, lo: int | None = None, hi: int | None = None) -> int:
    """An int (not a bool), optionally within [``lo``, ``hi``]."""
    if isinstance(v, bool) or not isinstance(v, int) or (lo is not None and v < lo) or (hi is not None and v > hi):
        if hi is not None:
            rule = f"an integer in [{lo if lo is not None else '-inf'}, {hi}]"
        else:
            rule = "an integer" if lo is None else f"an integer >= {lo}"
        raise FieldError(path, f"must be {rule}, got {v!r}")
    return v


def string(v: Any, path: str, *, limit: int | None = None, empty: bool = False) -> str:
    """A string, non-empty unless ``empty``, of at most ``limit`` characters."""
    if not isinstance(v, str) or (not v and not empty) or (limit is not None and len(v) > limit):
        rule = "a string" if empty else "a non-empty string"
        raise FieldError(path, f"must be {rule}{f' of at most {limit} characters' if limit else ''}, got {v!r}")
    return v


def ident(v: Any, path: str) -> str:
    """An id: 1-64 characters ``[A-Za-z0-9_.-]`` (:data:`ID_PATTERN`)."""
    if not isinstance(v, str) or not ID_PATTERN.match(v):
        raise FieldError(path, f"must be an id of 1-64 characters [A-Za-z0-9_.-], got {v!r}")
    return v


def choice(v: Any, path: str, choices: Sequence[str]) -> str:
    """One of ``choices``."""
    if not isinstance(v, str) or v not in choices:
        raise FieldError(path, f"must be one of {', '.join(choices)}; got {v!r}")
    return v


def boolean(v: Any, path: str) -> bool:
    """``true`` or ``false``."""
    if not isinstance(v, bool):
        raise FieldError(path, f"must be true or false, got {v!r}")
    return v


def table(v: Any, path: str, what: str = "a table") -> Mapping:
    """A mapping (a TOML table, a JSON object; ``what`` names it in the error)."""
    if not isinstance(v, Mapping):
        raise FieldError(path, f"must be {what}, got {type(v).__name__}")
    return v


def known_keys(d: Mapping, allowed: Collection[str], path: str) -> None:
    """Every key of ``d`` is one of ``allowed`` (a misspelt key is an error, not ignored)."""
    for k in d:
        if k not in allowed:
            raise FieldError(join(path, k), f"unknown key (allowed: {', '.join(sorted(allowed))})")


def numbers(v: Any, path: str, n: int, *, lo: float | None = None, positive: bool = False) -> tuple[float, ...]:
    """A list of exactly ``n`` numbers, each as :func:`number` checks it (its index in the path)."""
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise FieldError(path, f"must be a list of {n} numbers, got {v!r}")
    return tuple(number(x, join(path, i), lo=lo, positive=positive) for i, x in enumerate(v))


def matrix(v: Any, path: str, n: int) -> tuple[tuple[float, ...], ...]:
    """An ``n`` x ``n`` list of rows of numbers."""
    if not (isinstance(v, (list, tuple)) and len(v) == n and all(isinstance(r, (list, tuple)) and len(r) == n
                                                                 for r in v)):
        raise FieldError(path, f"must be a {n}x{n} list of rows")
    return tuple(numbers(row, join(path, i), n) for i, row in enumerate(v))


__all__ = ["FieldError", "ID_PATTERN", "boolean", "choice", "ident", "integer", "join", "known_keys", "matrix",
           "number", "numbers", "string", "table"]
