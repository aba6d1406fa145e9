"""A JIT cache that survives killed compiles.

FFCx marks a module as "being compiled" by creating ``<module>.c`` in the cache directory
(``$XDG_CACHE_HOME/fenics``) and as "done" by writing ``<module>.c.cached``; a process that
finds the ``.c`` without the ``.c.cached`` waits ``timeout`` (10) seconds for another process
to finish.  A process killed in between (Ctrl-C during a first, minute-long compile, a CI
timeout, ``kill -9``) leaves the ``.c`` behind, and every later run fails with "JIT compilation
timed out".

:func:`install` wraps FFCx's cache lookup so that each module is looked up and compiled under
an exclusive ``flock`` on ``<module>.lock`` beside it.  The kernel drops a ``flock`` when its
holder dies, so whoever holds the lock knows that no other loopgel process is compiling that
module: a ``.c`` without ``.c.cached`` is then a dead compile's remnant and is moved aside
(``.c.stale``) before the module is compiled afresh.  A second process that wants a module
being compiled waits for the lock (as long as the compile takes) instead of timing out.
Different modules compile concurrently; loading a cached module takes the lock only briefly.
Under MPI only rank 0 compiles (``dolfinx.jit.mpi_jit``); the other ranks load afterwards.
"""

from __future__ import annotations

import fcntl
import functools
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

_held = threading.local()  # per thread: the lock files taken inside the current compile_* call


def _stack() -> list:
    if not hasattr(_held, "fds"):
        _held.fds = []
    return _held.fds


def move_aside_if_stale(cache: Path, module_name: str) -> bool:
    """Holding ``module_name``'s lock: move a ``.c`` without ``.c.cached`` aside; True if moved."""
    c = cache / f"{module_name}.c"
    if c.exists() and not c.with_suffix(".c.cached").exists():
        os.replace(c, c.with_suffix(".c.stale"))
        return True
    return False


def _locked_lookup(orig: Callable) -> Callable:
    @functools.wraps(orig)
    def get_cached_module(module_name, object_names, cache_dir, timeout):
        cache = Path(cache_dir)
        cache.mkdir(parents=True, exist_ok=True)
        fh = open(cache / f"{module_name}.lock", "a")
        fcntl.flock(fh, fcntl.LOCK_EX)
        _stack().append(fh)  # released when the enclosing compile_* returns (the module is done)
        move_aside_if_stale(cache, module_name)
        return orig(module_name, object_names, cache_dir, timeout)

    get_cached_module._loopgel = True  # type: ignore[attr-defined]
    return get_cached_module


def _releasing(orig: Callable) -> Callable:
    @functools.wraps(orig)
    def compile_objects(*args: Any, **kwargs: Any) -> Any:
        depth = len(_stack())
        try:
            return orig(*args, **kwargs)
        finally:
            fds = _stack()
            while len(fds) > depth:
                fh = fds.pop()
                fcntl.flock(fh, fcntl.LOCK_UN)
                fh.close()

    return compile_objects


def install() -> bool:
    """Wrap FFCx's JIT cache lookup (idempotent); False if this FFCx has no such function."""
    import ffcx.codegeneration.jit as jit

    look = getattr(jit, "get_cached_module", None)
    if look is None:  # pragma: no cover - an FFCx without it: nothing to guard
        return False
    if getattr(look, "_loopgel", False):
        return True
    jit.get_cached_module = _locked_lookup(look)
    for name in ("compile_forms", "compile_expressions", "compile_elements"):
        if hasattr(jit, name):
            setattr(jit, name, _releasing(getattr(jit, name)))
    return True
