"""Shared helpers: solving scenes (dicts or files) through the solver registry.

The PyPI dolfinx wheels (dolfinx-solver-*, the pip route) must have ``dolfinx_solver``
imported before ``dolfinx`` (it loads their MPI); tests that only ``importorskip("dolfinx")``
then work on both stacks.  Debian's dolfinx has no such module."""

from __future__ import annotations

try:
    import dolfinx_solver  # noqa: F401
except ImportError:
    pass

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from loopgel.core.samples import bilayer_raw  # noqa: F401 - the tests import it from here
from loopgel.core.scene import Scene, parse_scene

ROOT = Path(__file__).resolve().parents[1]
HAVE_DOLFINX = importlib.util.find_spec("dolfinx") is not None
_BIN = Path(sys.executable).parent
LOOPGEL = str(_BIN / "loopgel")  # the console script of this interpreter's environment
SYM_FIX = [
    {"nodes": "x_min", "dofs": ["x"]},
    {"nodes": "y_min", "dofs": ["y"]},
    {"nodes": "z_min", "dofs": ["z"]},
]


def scene_of(raw_or_scene, name: str = "<scene>") -> Scene:
    return raw_or_scene if isinstance(raw_or_scene, Scene) else parse_scene(raw_or_scene, name)


def solve(solver: str, raw_or_scene, stepping: dict | None = None, **over):
    """A Solution of ``solver`` on a scene dict or Scene, settings overridden by ``over``."""
    from loopgel.runner.registry import solve as rsolve

    return rsolve(solver, scene_of(raw_or_scene), stepping=stepping, **over)


def lam_of(lat, x) -> np.ndarray:
    """Stretch per axis from the as-prepared state (homogeneous samples)."""
    return lat.extent(x) / lat.extent(lat.X) * lat.pre[0]


def step_states(sol) -> list[tuple[float, np.ndarray]]:
    """(T, x) at the end of every protocol step (the initial state left out)."""
    return [(s.T, s.x) for s in sol.snapshots if s.step >= 0]


fem_only = [pytest.mark.fem, pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")]
