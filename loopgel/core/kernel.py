"""The shared-source convention for the hot pieces of the law: written once, run twice.

A function decorated with :func:`kernel` is plain arithmetic on its arguments (``+ - * /``,
``np.sqrt``, ``np.exp``, ``np.log``, ``np.log1p``, ``np.expm1``, ``np.tanh``, ``np.abs``,
``np.maximum``, ``np.isfinite``, fixed-count ``for`` loops, ``if`` on scalar parameters),
with :func:`where` as the only branch on data, calls to other kernels, and no
``np.errstate``, masked indexing, allocation or exception.  numpy runs it on whole arrays
(the public wrappers in :mod:`loopgel.core.langevin`, :mod:`loopgel.core.chains`,
:mod:`loopgel.core.mixing`, :mod:`loopgel.core.energy` add the checks, ``np.errstate`` and
``np.asarray`` around it); ``glsm.fastkernel`` compiles the *same* functions with numba
on scalars (``numba.extending.register_jitable`` on :data:`KERNELS`, and a scalar
overload of :func:`where`).  So the law exists once; the two backends are held against
each other by the tests.

loopgel does not import numba.
"""

from __future__ import annotations

import hashlib
import inspect
import sys
from collections.abc import Callable

import numpy as np

__all__ = ["KERNELS", "kernel", "where", "source_hash"]

KERNELS: list[Callable] = []


def kernel(fn: Callable) -> Callable:
    """Register ``fn`` as a shared-source kernel (returned unchanged)."""
    KERNELS.append(fn)
    return fn


def where(cond, a, b):
    """``np.where(cond, a, b)``; compiled on scalars as ``a if cond else b`` (both arguments
    are evaluated in either backend)."""
    return np.where(cond, a, b)


def source_hash() -> str:
    """sha256 of the modules that define kernels (their constants included): a compiled
    cache keys on it, so an edit of the law recompiles."""
    h = hashlib.sha256()
    for name in sorted({fn.__module__ for fn in KERNELS} | {__name__}):
        h.update(name.encode())
        h.update(inspect.getsource(sys.modules[name]).encode())
    return h.hexdigest()
