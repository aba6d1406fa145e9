"""The one reader of input files: scene files (loopgel.core.scene), solver settings
(loopgel.core.settings) and design files (loopgel.design.spec) check their values with it, so a
bad value reads the same everywhere (``file: key: problem``, docs/hard-cases.md)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from loopgel.core.errors import SceneError

MAX_INT = 2**63 - 1  # integers beyond int64 (and float's range) are refused where a number is read


def short(v: Any, n: int = 60) -> str:
    """``repr(v)`` cut to ``n`` characters (a value in a message, never a page of it)."""
    t = repr(v)
    return t if len(t) <= n else t[: n - 3] + "..."


class Reader:
    """Typed values of one input file (``path``): a bad one is ``error(path, key, problem)``."""

    def __init__(self, path: str, error: Callable[[str, str, str], Exception] = SceneError) -> None:
        self.path = path
        self.error = error

    def fail(self, key: str, problem: str) -> Exception:
        return self.error(self.path, key, problem)

    def table(self, d: Any, key: str) -> dict:
        if not isinstance(d, dict):
            raise self.fail(key, f"must be a table, got {type(d).__name__}")
        return d

    def keys(self, d: dict, key: str, allowed) -> None:
        for k in d:
            if k not in allowed:
                raise self.fail(f"{key}.{k}" if key else k, f"unknown key (allowed: {', '.join(sorted(allowed))})")

    def num(self, d: dict, key: str, full: str, default=None, kind=float, lo=None, hi=None, lo_open=False):
        """``d[key]`` as a number (``default`` if absent; None: the key is required)."""
        if key not in d:
            if default is None:
                raise self.fail(full, "missing")
            return default
        return self.number(d[key], full, kind=kind, lo=lo, hi=hi, lo_open=lo_open)

    def number(self, v: Any, full: str, kind=float, lo=None, hi=None, lo_open=False):
        """``v`` as a finite float (or an int, ``kind=int``) within [lo, hi] (``lo_open``: > lo)."""
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(full, f"must be a number, got {type(v).__name__} {short(v)}")
        if isinstance(v, int) and abs(v) > MAX_INT:  # (a 401-digit integer: no float holds it)
            raise self.fail(full, f"must be below 2^63 in magnitude, got an integer of {len(str(abs(v)))} digits")
        if kind is int:
            if isinstance(v, float) and not v.is_integer():
                raise self.fail(full, f"must be an integer, got {v!r}")
            v = int(v)
        else:
            v = float(v)
            if not math.isfinite(v):
                raise self.fail(full, f"must be finite, got {v!r}")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise self.fail(full, f"must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
        if hi is not None and v > hi:
            raise self.fail(full, f"must be <= {hi:g}, got {v!r}")
        return v

    def numlist(self, d: dict, key: str, full: str, default: list, lo=None, kind=float, lo_open=False) -> list:
        """``d[key]``: a number or a non-empty list of numbers, as a list (``default`` if absent)."""
        if key not in d:
            return list(default)
        v = d[key]
        if not isinstance(v, list):
            v = [v]
        if not v:
            raise self.fail(full, "must not be empty")
        return [self.number(q, f"{full}[{i}]", lo=lo, kind=kind, lo_open=lo_open) for i, q in enumerate(v)]

    def string(self, d: dict, key: str, full: str, default=None, choices: tuple | None = None) -> str:
        if key not in d:
            if default is None:
                raise self.fail(full, "missing")
            return default
        v = d[key]
        if not isinstance(v, str):
            raise self.fail(full, f"must be a string, got {type(v).__name__} {v!r}")
        if choices is not None and v not in choices:
            raise self.fail(full, f"must be one of {', '.join(choices)}, got {v!r}")
        return v

    def boolean(self, d: dict, key: str, full: str, default: bool) -> bool:
        if key not in d:
            return default
        v = d[key]
        if not isinstance(v, bool):
            raise self.fail(full, f"must be true or false, got {v!r}")
        return v

    def index_range(self, v: Any, full: str, n: int) -> tuple[int, int]:
        """An int or [lo, hi] inclusive, within 0..n-1 (negative indices count from the end)."""
        if isinstance(v, bool):
            raise self.fail(full, f"must be an integer or [lo, hi], got {v!r}")
        if isinstance(v, int):
            lo = hi = v
        elif isinstance(v, list) and len(v) == 2 and all(isinstance(q, int) and not isinstance(q, bool) for q in v):
            lo, hi = v
        else:
            raise self.fail(full, f"must be an integer or [lo, hi], got {short(v)}")
        lo = lo + n if lo < 0 else lo
        hi = hi + n if hi < 0 else hi
        if not (0 <= lo <= hi < n):
            raise self.fail(full, f"index range {v!r} outside the grid (0..{n - 1})")
        return lo, hi

    def array(self, d: dict, key: str, full: str) -> list:
        v = d.get(key, [])
        if not isinstance(v, list):
            raise self.fail(full, f"must be an array of tables [[{full}]]")
        return v
