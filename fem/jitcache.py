"""A JIT cache that survives killed compiles.

FFCx marks a form as "being compiled" by creating ``<module>.c`` in the cache directory
(``$XDG_CACHE_HOME/fenics``) and as "done" by writing ``<module>.c.cached``.  A process killed
in between (Ctrl-C during the first, minute-long compile, a CI timeout, ``kill -9``) leaves the
``.c`` behind, and every later run waits ``timeout`` seconds for it and then fails with
"JIT compilation timed out".

loopgel compiles under an exclusive ``flock`` on ``loopgel-jit.lock`` in the same directory.
The kernel drops a ``flock`` when its holder dies, so inside the lock no other loopgel process
can be compiling, and a ``.c`` without its ``.c.cached`` is the remnant of a dead one: it is
moved aside (``.c.stale``) and the form is compiled afresh.  Under MPI only the compiling rank
(rank 0 of the form's communicator, see ``dolfinx.jit.mpi_jit``) takes the lock; the others
load the finished module.
"""

from __future__ import annotations

import fcntl
import logging
import os
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

LOCK_NAME = "loopgel-jit.lock"


def cache_dir() -> Path:
    """dolfinx's JIT cache directory (its options, else the documented default)."""
    try:
        import dolfinx.jit as jit

        get = getattr(jit, "get_options", None) or jit.get_parameters
        return Path(str(get()["cache_dir"])).expanduser()
    except Exception:  # pragma: no cover - a dolfinx without either accessor
        return Path(os.getenv("XDG_CACHE_HOME", str(Path.home() / ".cache"))) / "fenics"


def sweep_stale(cache: Path) -> list[Path]:
    """Move aside every FFCx ``.c`` that has no ``.c.cached``; return what was moved.

    Only call this holding the lock (no live loopgel compile then exists)."""
    moved = []
    for c in cache.glob("libffcx_*.c"):
        if not c.with_suffix(".c.cached").exists():
            try:
                os.replace(c, c.with_suffix(".c.stale"))
                moved.append(c)
            except FileNotFoundError:  # another process finished it in between
                pass
    return moved


def _rank(obj: Any) -> int:
    """Rank of this process in the communicator of the mesh ``obj`` (a form or expression) is on."""
    try:
        import ufl

        dom = obj.ufl_domain() if hasattr(obj, "ufl_domain") else ufl.domain.extract_unique_domain(obj)
        return int(dom.ufl_cargo().comm.rank)
    except Exception:
        from mpi4py import MPI

        return MPI.COMM_WORLD.rank if MPI.COMM_WORLD.size > 1 else 0


_note: Callable[[str], None] | None = None
_noted: set[str] = set()
SLOW_S = 2.0  # a form that takes longer than this to load is being compiled


def set_note(fn: Callable[[str], None] | None) -> None:
    """Who hears the one-line notes ("compiling forms (first run only)", "waiting for ...");
    the command line passes its progress line's ``note``.  Each note is given once per process."""
    global _note
    _note = fn


def _say(key: str, text: str) -> None:
    if _note is not None and key not in _noted:
        _noted.add(key)
        _note(text)


class _CompilerChatter(logging.Filter):
    """Drops the root logger's records below WARNING: setuptools' build_ext (FFCx's compile)
    resets the root level to INFO and logs every gcc call there ("INFO:root:...")."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING


_CHATTER = _CompilerChatter()


@contextmanager
def _quiet_compiler() -> Iterator[None]:
    root = logging.getLogger()
    level = root.level
    root.addFilter(_CHATTER)
    try:
        yield
    finally:
        root.removeFilter(_CHATTER)
        root.setLevel(level)


@contextmanager
def compile_guard(obj: Any) -> Iterator[None]:
    """Hold the cache lock (on the compiling rank) while ``obj`` is compiled or loaded; a note
    when the lock is held by another process or the load takes long (a compile)."""
    with _quiet_compiler():
        if _rank(obj) != 0:
            yield
            return
        with _locked():
            yield


@contextmanager
def _locked() -> Iterator[None]:
    cache = cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / LOCK_NAME, "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            _say("wait", f"waiting for another process's form compile ({cache / LOCK_NAME})")
            fcntl.flock(fh, fcntl.LOCK_EX)
        timer = threading.Timer(SLOW_S, _say, ("compile", "compiling forms (first run only, ~1 min per "
                                                           "law combination; cached in " f"{cache})"))
        timer.daemon = True
        timer.start()
        try:
            sweep_stale(cache)
            yield
        finally:
            timer.cancel()
            fcntl.flock(fh, fcntl.LOCK_UN)
