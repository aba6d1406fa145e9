"""A JIT cache that survives killed compiles, and says when it compiles.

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

The command line hears two one-line notes (:func:`set_note`): "compiling forms (first run
only ...)" when a module takes longer than ``SLOW_S`` (a compile, not a load), and "waiting for
another process's form compile" when the lock is taken.  The gcc lines that setuptools logs at
INFO on the root logger during a compile are dropped (warnings pass).
"""

from __future__ import annotations

import fcntl
import functools
import logging
import os
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

SLOW_S = 2.0  # a module that takes longer than this under its lock is being compiled
_note: Callable[[str], None] | None = None
_noted: set[str] = set()
_held = threading.local()  # per thread: the module locks taken inside the current compile_* call


def set_note(fn: Callable[[str], None] | None) -> None:
    """Who hears the one-line notes; the command line passes its progress line's ``note``.
    Each note is given once per process."""
    global _note
    _note = fn


def _say(key: str, text: str) -> None:
    if _note is not None and key not in _noted:
        _noted.add(key)
        _note(text)


def move_aside_if_stale(cache: Path, module_name: str) -> bool:
    """Holding ``module_name``'s lock: move a ``.c`` without ``.c.cached`` aside; True if moved."""
    c = cache / f"{module_name}.c"
    if c.exists() and not c.with_suffix(".c.cached").exists():
        os.replace(c, c.with_suffix(".c.stale"))
        return True
    return False


class ModuleLock:
    """The exclusive lock of one FFCx module (``<cache>/<module>.lock``), with the notes."""

    def __init__(self, cache: Path, module_name: str) -> None:
        self.cache, self.module_name = Path(cache), module_name
        self._fh: Any = None
        self._timer: threading.Timer | None = None

    def acquire(self) -> None:
        self.cache.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.cache / f"{self.module_name}.lock", "a")
        try:
            fcntl.flock(self._fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            _say("wait", f"waiting for another process's form compile ({self.cache})")
            fcntl.flock(self._fh, fcntl.LOCK_EX)
        self._timer = threading.Timer(SLOW_S, _say, ("compile", "compiling forms (first run only, "
                                                                "~1 min per law combination; cached in "
                                                                f"{self.cache})"))
        self._timer.daemon = True
        self._timer.start()
        move_aside_if_stale(self.cache, self.module_name)

    def release(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None


@contextmanager
def module_lock(cache: Path, module_name: str) -> Iterator[ModuleLock]:
    lk = ModuleLock(cache, module_name)
    lk.acquire()
    try:
        yield lk
    finally:
        lk.release()


class _CompilerChatter(logging.Filter):
    """Drops the root logger's records below WARNING: setuptools' build_ext (FFCx's compile)
    resets the root level to INFO and logs every gcc call there ("INFO:root:...")."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING


_CHATTER = _CompilerChatter()


@contextmanager
def quiet_compiler() -> Iterator[None]:
    root = logging.getLogger()
    level = root.level
    root.addFilter(_CHATTER)
    try:
        yield
    finally:
        root.removeFilter(_CHATTER)
        root.setLevel(level)


def _stack() -> list[ModuleLock]:
    if not hasattr(_held, "locks"):
        _held.locks = []
    return _held.locks


def _locked_lookup(orig: Callable) -> Callable:
    @functools.wraps(orig)
    def get_cached_module(module_name, object_names, cache_dir, timeout):
        lk = ModuleLock(Path(cache_dir), module_name)
        lk.acquire()
        _stack().append(lk)  # released when the enclosing compile_* returns (the module is done)
        return orig(module_name, object_names, cache_dir, timeout)

    get_cached_module._loopgel = True  # type: ignore[attr-defined]
    return get_cached_module


def _releasing(orig: Callable) -> Callable:
    @functools.wraps(orig)
    def compile_objects(*args: Any, **kwargs: Any) -> Any:
        depth = len(_stack())
        try:
            with quiet_compiler():
                return orig(*args, **kwargs)
        finally:
            locks = _stack()
            while len(locks) > depth:
                locks.pop().release()

    return compile_objects


def install() -> bool:
    """Wrap FFCx's JIT cache lookup (idempotent); False if this FFCx has no such function."""
    # lazy: ffcx after dolfinx (loopgel.fem.compat)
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
