"""The binarised design as an ordinary scene file (what ``loopgel run`` and ``compare`` read).

The base scene's TOML is kept (grid, materials, protocol, boundary, effects, solver, outputs);
its layout is replaced by one ASCII pattern per layer (docs/scenes.md): ``L`` the loop material,
``P`` the plain one, ``.`` the removed elements of the base scene.  :func:`dumps` writes the TOML
(scene documents only: tables, arrays of tables, scalars, arrays, inline tables).
"""

from __future__ import annotations

import re

import numpy as np

from loopgel.core.lattice import Lattice, fraction_pair
from loopgel.core.scene import Scene

__all__ = ["design_scene_raw", "dumps"]

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _string(s: str) -> str:
    """A TOML basic string that reads back as ``s``: quotes and backslashes escaped, and every
    character that is not printable (controls, DEL U+007F, zero-width and other format
    characters) written as a \\uXXXX escape -- TOML refuses a raw DEL, and an invisible
    character would make the file lie about its names."""
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch.isprintable():
            out.append(ch)
        else:
            c = ord(ch)
            out.append(f"\\u{c:04X}" if c <= 0xFFFF else f"\\U{c:08X}")
    return '"' + "".join(out) + '"'


def _key(k: str) -> str:
    return k if _BARE.match(k) else _string(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not np.isfinite(v):
            raise ValueError(f"cannot write {v!r} to a scene")
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(q) for q in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(q)}" for k, q in v.items()) + " }"
    raise ValueError(f"cannot write a {type(v).__name__} to a scene")


def _aot(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(q, dict) for q in v)


def _emit(d: dict, prefix: str, lines: list[str], inline_tables: bool) -> None:
    for k, v in d.items():
        if not isinstance(v, dict) and not _aot(v) or (inline_tables and isinstance(v, dict)):
            lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in d.items():
        name = prefix + _key(k)
        if isinstance(v, dict) and not inline_tables:
            if not v or any(not isinstance(q, dict) and not _aot(q) for q in v.values()):
                lines.append(f"\n[{name}]")  # (a table holding only tables needs no header of its own)
            _emit(v, name + ".", lines, False)
        elif _aot(v):
            for item in v:
                lines.append(f"\n[[{name}]]")
                _emit(item, name + ".", lines, True)


def dumps(raw: dict, header: str = "") -> str:
    """TOML text of a scene document (tables of arrays of tables get inline sub-tables)."""
    lines = [f"# {q}" if q else "#" for q in header.splitlines()] if header else []
    _emit(raw, "", lines, False)
    return "\n".join(lines).lstrip("\n") + "\n"


def design_scene_raw(scene: Scene, lat: Lattice, frac_binary: np.ndarray, name: str, description: str,
                     loops: str | None = None) -> dict:
    """The base scene's document with the layout of the binary loop fraction ``frac_binary``."""
    ip, il = fraction_pair(scene, loops)
    names = scene.material_names
    nx, ny, nz = scene.shape
    grid = np.full((nx, ny, nz), ".", dtype="<U1")
    i, j, k = lat.cell_ijk.T
    grid[i, j, k] = np.where(np.asarray(frac_binary) >= 0.5, "L", "P")
    regions = []
    for kk in range(nz):
        rows = ["".join(grid[:, jj, kk]) for jj in range(ny - 1, -1, -1)]  # first row = largest j
        legend = {"L": names[il], "P": names[ip]}
        if "." in "".join(rows):
            legend["."] = "void"
        regions.append({"k": kk, "pattern": rows, "legend": legend})
    raw = {key: v for key, v in scene.raw.items() if key not in ("name", "description", "layout")}
    # a scene refuses a material no element uses: a design all plain (or all loops) drops the other
    used = {c for r in regions for row in r["pattern"] for c in row}
    unused = [names[q] for q, c in ((il, "L"), (ip, "P")) if c not in used]
    if unused:
        raw["materials"] = {k: v for k, v in raw["materials"].items() if k not in unused}
        for r in regions:
            r["legend"] = {c: m for c, m in r["legend"].items() if m not in unused}
    out = {"name": name, "description": description}
    out.update(raw)
    out["layout"] = {"default": names[ip] if "P" in used else names[il], "region": regions}
    return out
