"""What the tests share: solving scenes (dicts or files) through the solver registry, scene dicts of
the samples built at any size (``bilayer_raw``), the console script, marks.  A plain module the
tests import (``from helpers import solve``); tests/conftest.py only prepares the process."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from loopgel.core.scene import Scene, parse_scene

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"  # the test scenes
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


def bilayer_raw(shape: tuple[int, int, int], T_end: float = 15.0, increments: int = 1) -> dict:
    """A bilayer scene (as a dict): loops in the bottom layer, cooled from 30 C to ``T_end`` in
    ``increments``; the mid-plane x fixed in x, one node line pinned (as scenes/fig5a_bilayer.toml)."""
    nx, ny, nz = shape
    i = nx // 2
    return {
        "grid": {"elements": list(shape)},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [{"T": T_end, "increments": increments}]},
        "boundary": {"fix": [
            {"nodes": {"i": i}, "dofs": ["x"]},
            {"nodes": {"i": i, "j": 0, "k": 0}, "dofs": ["y", "z"]},
            {"nodes": {"i": i, "j": ny, "k": 0}, "dofs": ["z"]},
        ]},
    }
