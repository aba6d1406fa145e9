"""numba for the shared-source kernels of :mod:`loopgel.core.kernel`, registered once per process.

The compiled backends of both solvers (``glsm.fastkernel``: element forces and tangents;
``fem.qlaw``: the law at the FEM's quadrature points) call :func:`numba_kernels` before they
build their own jitted loops: it registers every function of :data:`loopgel.core.kernel.KERNELS`
with ``numba.extending.register_jitable`` and the scalar overload of :func:`loopgel.core.kernel.where`
(``a if c else b``), once per process, so that a process running both solvers (the
cross-check) registers them once.  numba is imported here, inside the function, and nowhere
else in loopgel: importing loopgel never imports numba.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.core import energy as _energy  # noqa: F401 - every kernel module is imported (KERNELS complete)
from loopgel.core import kernel as _lk

__all__ = ["numba_kernels", "available", "is_warm", "mark_warm"]

_REGISTERED = False


def available() -> bool:
    """numba can be imported."""
    try:
        importlib.import_module("numba")
    except ImportError:
        return False
    return True


def numba_kernels() -> Any:
    """Register the shared kernels with numba (once per process); returns the numba module."""
    global _REGISTERED
    # lazy: optional dependency (numba, the fast extra)
    import numba

    if not _REGISTERED:
        # lazy: optional dependency (numba, the fast extra)
        from numba.core import types
        from numba.extending import overload, register_jitable

        @overload(_lk.where)
        def _where(c, a, b):
            if isinstance(c, types.Boolean):
                return lambda c, a, b: a if c else b
            return lambda c, a, b: np.where(c, a, b)  # arrays: numba's np.where

        for fn in _lk.KERNELS:
            register_jitable(fn)
        _REGISTERED = True
    return numba


def _stamp(dispatcher: Any, name: str, key: str):
    """The file that says ``name``'s kernels (source hash ``key``) were compiled into numba's
    cache: beside numba's own index of ``dispatcher`` (NUMBA_CACHE_DIR, or the package's
    __pycache__), keyed on numba's version too; None where numba cannot cache."""

    # lazy: optional dependency (numba, the fast extra)
    import numba

    cache = getattr(dispatcher, "_cache", None)
    path = getattr(cache, "_cache_path", None)
    if not path:
        return None
    return Path(path) / f"loopgel-{name}-{key[:16]}-numba{numba.__version__}.warm"


def is_warm(dispatcher: Any, name: str, key: str) -> bool:
    """``name``'s compiled kernels are in numba's cache (:func:`mark_warm` ran after compiling
    them), so that using them costs a load (~1-2 s), not a compile (~4-60 s): the ``auto``
    kernels of short runs take them only then (a cold run is never slower than 1.5x a warm one)."""
    p = _stamp(dispatcher, name, key)
    return p is not None and p.exists()


def mark_warm(dispatcher: Any, name: str, key: str) -> None:
    """Record that ``name``'s kernels were compiled (or loaded) for every type the solvers pass."""
    p = _stamp(dispatcher, name, key)
    if p is not None:
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.touch()
        except OSError:  # a read-only cache: numba compiles in memory, nothing to record
            pass
