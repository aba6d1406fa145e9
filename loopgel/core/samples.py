"""Scene dicts (the scene format of :mod:`loopgel.scene`, before parsing) of the samples that tests
and benchmarks build at any size."""

from __future__ import annotations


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
