"""The design file (TOML): which sample, which target, which optimiser settings (docs/design.md).

``load_design(path)`` validates a file and returns a :class:`DesignSpec`; any problem raises
:class:`DesignError` with one line ``file: key: problem`` (exit code 2).

    name = "curl"
    scene = "../scenes/fig5a_bilayer.toml"   # the sample: grid, materials, protocol, boundary
    loops = "loops"                          # the loop material (when the scene has several)
    check = "fem"                            # re-run the binarised design with this solver (or "none")
    [solver]
    name = "glsm"                            # design with this solver (or simply solver = "glsm")
    [solver.glsm]                            # overrides of the scene's solver settings
    tol = 1e-8
    [[target]]                               # one or more terms, summed with their weights
    kind = "curve"                           # nodes | points | curve | quadric | surface | curvature | ...
    curvature = [0.08, -0.08]
    T = 22.0                                 # optional: the state at the end of the protocol step ending
    force = 0.0                              # ... at this T (and force); default: the end of the protocol
    [penalty]
    volume = 0.0                             # weight of mean(f) (or of (mean(f) - volume_target)^2)
    perimeter = 0.0                          # weight of the mean squared jump of f between neighbours
    [filter]
    radius = 1.5                             # in-layer density filter radius (elements)
    [projection]
    eta = 0.5
    beta = [1.0, 4.0, 16.0]                  # continuation ...
    iterations = [30, 15, 15]                # ... L-BFGS-B iterations per stage
    [initial]
    value = 0.5
    noise = 0.05
    seed = 1
    [robust]
    K = [3e5, 1e6, 3e6]                      # optional: the objective averaged over these K
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.core.errors import SceneError, SettingError
from loopgel.core.scene import Scene, load_scene, read_text

__all__ = ["DesignError", "DesignSpec", "TargetSpec", "load_design", "parse_design", "KINDS"]

KINDS = ("nodes", "points", "curve", "quadric", "surface", "curvature", "delta_z", "fold")
SOLVERS = ("glsm", "fem")
MAX_ITERATIONS = 10000


class DesignError(SceneError):
    """A malformed design file: ``file: key: problem``."""


@dataclass
class TargetSpec:
    kind: str
    weight: float = 1.0
    params: dict[str, Any] = field(default_factory=dict)
    step: int | None = None  # the state: the end of this protocol step (None: the end of the protocol)
    at: str = ""  # the state in words ("T = 22 C"), empty for the end of the protocol


@dataclass
class DesignSpec:
    path: str
    name: str
    description: str
    scene: Scene
    loops: str | None
    solver: str
    check: str | None
    settings: dict[str, dict[str, Any]]  # "glsm" / "fem" / "stepping" overrides
    targets: list[TargetSpec]
    volume: float = 0.0
    volume_target: float | None = None
    perimeter: float = 0.0
    radius: float = 1.5
    eta: float = 0.5
    betas: list[float] = field(default_factory=lambda: [1.0, 4.0, 16.0])
    iterations: list[int] = field(default_factory=lambda: [30, 15, 15])
    initial_value: float = 0.5
    initial_noise: float = 0.05
    seed: int = 0
    initial_file: str | None = None
    robust_K: list[float] = field(default_factory=list)
    raw: dict[str, Any] = field(default_factory=dict)

    def solver_settings(self, name: str):
        """The scene's settings of solver ``name`` with the design's overrides."""
        return getattr(self.scene, name).replace(**self.settings.get(name, {}))

    def stepping(self):
        return self.scene.stepping.replace(**self.settings.get("stepping", {}))

    def scene_with_K(self, K: float) -> Scene:
        """The sample with the loop material's K replaced (robust design)."""
        import copy
        from dataclasses import replace

        from loopgel.core.lattice import fraction_pair

        sc = copy.copy(self.scene)
        _, il = fraction_pair(sc, self.loops)
        name = sc.material_names[il]
        sc.materials = dict(sc.materials)
        sc.materials[name] = replace(sc.materials[name], K=float(K))
        return sc


def load_design(path: str | Path) -> DesignSpec:
    p = str(path)
    text = read_text(p)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise DesignError(p, "toml", f"not valid TOML ({e})") from None
    return parse_design(raw, p)


def _num(p: str, d: dict, key: str, full: str, default=None, lo=None, hi=None, kind=float, lo_open=False):
    if key not in d:
        if default is None:
            raise DesignError(p, full, "missing")
        return default
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise DesignError(p, full, f"must be a finite number, got {v!r}")
    if kind is int:
        if isinstance(v, float) and not v.is_integer():
            raise DesignError(p, full, f"must be an integer, got {v!r}")
        v = int(v)
    else:
        v = float(v)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise DesignError(p, full, f"must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and v > hi:
        raise DesignError(p, full, f"must be <= {hi:g}, got {v!r}")
    return v


def _table(p: str, d: Any, key: str) -> dict:
    if not isinstance(d, dict):
        raise DesignError(p, key, f"must be a table, got {type(d).__name__}")
    return d


def _keys(p: str, d: dict, key: str, allowed) -> None:
    for k in d:
        if k not in allowed:
            raise DesignError(p, f"{key}.{k}" if key else k, f"unknown key (allowed: {', '.join(sorted(allowed))})")


def _numlist(p: str, d: dict, key: str, full: str, default: list, lo=None, kind=float, lo_open=False) -> list:
    if key not in d:
        return list(default)
    v = d[key]
    if not isinstance(v, list):
        v = [v]
    if not v:
        raise DesignError(p, full, "must not be empty")
    return [_num(p, {key: q}, key, f"{full}[{i}]", lo=lo, kind=kind, lo_open=lo_open) for i, q in enumerate(v)]


def _path(p: str, value: Any, full: str) -> str:
    if not isinstance(value, str) or not value:
        raise DesignError(p, full, f"must be a file name, got {value!r}")
    q = Path(value)
    if not q.is_absolute():
        q = Path(p).resolve().parent / q
    if not q.is_file():
        raise DesignError(p, full, f"no such file {str(q)!r}")
    return str(q)


TARGET_KEYS = {
    "nodes": {"file", "scene"},
    "points": {"file"},
    "curve": {"curvature", "stretch"},
    "quadric": {"kx", "ky", "stretch"},
    "surface": {"file", "scale"},
    "curvature": {"H"},
    "delta_z": {"value"},
    "fold": {"i", "angle"},
}


def _state(p: str, t: dict, key: str, scene: Scene) -> tuple[int | None, str]:
    """The protocol step whose end is the target's state (``T`` and / or ``force`` of the step's
    end point; the first such step), or None for the end of the protocol."""
    if "T" not in t and "force" not in t:
        return None, ""
    T = _num(p, t, "T", f"{key}.T") if "T" in t else None
    F = _num(p, t, "force", f"{key}.force") if "force" in t else None
    what = ", ".join(s for s in (f"T = {T:g} C" if T is not None else "", f"force {F:g}" if F is not None else "") if s)
    ends = []
    for k, st in enumerate(scene.steps):
        if st.until == "rupture":
            continue
        ends.append(f"T = {st.T:g} C, force {st.force:g}")
        if (T is None or abs(st.T - T) <= 1e-9) and (F is None or abs(st.force - F) <= 1e-9):
            return k, what
    raise DesignError(p, f"{key}.T" if T is not None else f"{key}.force",
                      f"no protocol step ends at {what} (the step ends: {'; '.join(ends) or 'none'}; "
                      "a state is the end of a step: split the step there)")


def _target(p: str, t: Any, q: int, scene: Scene) -> TargetSpec:
    key = f"target[{q}]"
    t = _table(p, t, key)
    kind = t.get("kind")
    if kind not in KINDS:
        raise DesignError(p, f"{key}.kind", f"must be one of {', '.join(KINDS)}, got {kind!r}")
    _keys(p, t, key, {"kind", "weight", "T", "force"} | TARGET_KEYS[kind])
    w = _num(p, t, "weight", f"{key}.weight", default=1.0, lo=0.0, lo_open=True)
    step, at = _state(p, t, key, scene)
    par: dict[str, Any] = {}
    if kind in ("curve", "quadric"):
        st = t.get("stretch", "free")
        if st != "free":
            st = _num(p, t, "stretch", f"{key}.stretch", lo=0.0, lo_open=True)
        par["stretch"] = None if st == "free" else st
    if kind == "curve":
        par["kappa"] = _numlist(p, t, "curvature", f"{key}.curvature", [])
        if not par["kappa"]:
            raise DesignError(p, f"{key}.curvature", "missing (1/length, one value per equal piece along x)")
    elif kind == "quadric":
        par["kx"] = _num(p, t, "kx", f"{key}.kx")
        par["ky"] = _num(p, t, "ky", f"{key}.ky")
    elif kind == "surface":
        from loopgel.design.surface import HeightField, SurfaceError, read_surface

        if "file" not in t:
            raise DesignError(p, f"{key}.file", "missing (a mesh file: STL, OBJ, PLY, VTU, ...)")
        f = _path(p, t["file"], f"{key}.file")
        try:
            par["surface"] = HeightField(*read_surface(f), path=f)
        except SurfaceError as e:
            raise DesignError(p, f"{key}.file", str(e)) from None
        sc = t.get("scale", 1.0)
        if sc != "free":
            sc = _num(p, t, "scale", f"{key}.scale", default=1.0, lo=0.0, lo_open=True)
        par["stretch"] = None if sc == "free" else sc
    elif kind == "curvature":
        par["value"] = _num(p, t, "H", f"{key}.H")
    elif kind == "delta_z":
        par["value"] = _num(p, t, "value", f"{key}.value", lo=0.0)
    elif kind == "fold":
        nx = scene.shape[0]
        par["column"] = _num(p, t, "i", f"{key}.i", kind=int, lo=1, hi=nx - 1)
        par["value"] = _num(p, t, "angle", f"{key}.angle", lo=0.0, hi=180.0)
    elif kind in ("nodes", "points"):
        if ("file" in t) == ("scene" in t):
            raise DesignError(p, key, "needs exactly one of file (an .npz) or scene (a pattern to solve)"
                              if kind == "nodes" else "needs file (an .npz with 'points')")
        if "file" in t:
            f = _path(p, t["file"], f"{key}.file")
            try:
                with np.load(f) as z:
                    arr = np.asarray(z["x" if kind == "nodes" else "points"], dtype=float)
            except Exception as e:  # noqa: BLE001 - any unreadable file is one message
                raise DesignError(p, f"{key}.file", f"cannot be read as an .npz with "
                                  f"{'x' if kind == 'nodes' else 'points'} ({e})") from None
            if arr.ndim != 2 or arr.shape[1] != 3 or not np.all(np.isfinite(arr)):
                raise DesignError(p, f"{key}.file", f"must hold finite (n, 3) positions, got shape {arr.shape}")
            par["y"] = arr
        else:
            par["scene"] = _path(p, t["scene"], f"{key}.scene")
    return TargetSpec(kind, w, par, step, at)


def parse_design(raw: dict, p: str = "<design>") -> DesignSpec:
    _keys(p, raw, "", {"name", "description", "scene", "loops", "solver", "check", "target", "penalty", "filter",
                       "projection", "initial", "robust"})
    if "scene" not in raw:
        raise DesignError(p, "scene", "missing (the sample: a scene file)")
    scene_path = _path(p, raw["scene"], "scene")
    scene = load_scene(scene_path)
    name = raw.get("name", Path(p).stem)
    desc = raw.get("description", "")
    if not isinstance(name, str) or not isinstance(desc, str):
        raise DesignError(p, "name", "name and description must be strings")
    loops = raw.get("loops")
    if loops is not None and not isinstance(loops, str):
        raise DesignError(p, "loops", f"must be a material name, got {loops!r}")
    from loopgel.core.lattice import fraction_pair

    try:
        fraction_pair(scene, loops)
    except SceneError as e:
        raise DesignError(p, f"scene ({e.key})", e.problem) from None
    sv = raw.get("solver", "glsm")
    settings: dict[str, dict[str, Any]] = {}
    if isinstance(sv, dict):
        _keys(p, sv, "solver", {"name", "glsm", "fem", "stepping"})
        solver = sv.get("name", "glsm")
        for k in ("glsm", "fem", "stepping"):
            if k in sv:
                settings[k] = dict(_table(p, sv[k], f"solver.{k}"))
    else:
        solver = sv
    if solver not in SOLVERS:
        raise DesignError(p, "solver", f"must be one of {', '.join(SOLVERS)}, got {solver!r}")
    check = raw.get("check", "fem" if solver == "glsm" else "glsm")
    if check not in SOLVERS + ("none",):
        raise DesignError(p, "check", f"must be one of glsm, fem, none, got {check!r}")
    spec = DesignSpec(p, name, desc, scene, loops, solver, None if check == "none" else check, settings, [])
    for k, over in settings.items():  # validate the overrides now
        try:
            (spec.scene.stepping if k == "stepping" else getattr(spec.scene, k)).replace(**over)
        except SettingError as e:
            raise DesignError(p, e.key, e.problem) from None
    targets = raw.get("target")
    if not isinstance(targets, list) or not targets:
        raise DesignError(p, "target", "at least one [[target]] is needed")
    spec.targets = [_target(p, t, q, scene) for q, t in enumerate(targets)]
    pen = _table(p, raw.get("penalty", {}), "penalty")
    _keys(p, pen, "penalty", {"volume", "volume_target", "perimeter"})
    spec.volume = _num(p, pen, "volume", "penalty.volume", default=0.0, lo=0.0)
    spec.volume_target = (_num(p, pen, "volume_target", "penalty.volume_target", lo=0.0, hi=1.0)
                          if "volume_target" in pen else None)
    spec.perimeter = _num(p, pen, "perimeter", "penalty.perimeter", default=0.0, lo=0.0)
    flt = _table(p, raw.get("filter", {}), "filter")
    _keys(p, flt, "filter", {"radius"})
    spec.radius = _num(p, flt, "radius", "filter.radius", default=1.5, lo=0.0, hi=1000.0)
    pr = _table(p, raw.get("projection", {}), "projection")
    _keys(p, pr, "projection", {"eta", "beta", "iterations"})
    spec.eta = _num(p, pr, "eta", "projection.eta", default=0.5, lo=0.0, hi=1.0, lo_open=True)
    if spec.eta >= 1.0:
        raise DesignError(p, "projection.eta", "must be < 1")
    spec.betas = _numlist(p, pr, "beta", "projection.beta", [1.0, 4.0, 16.0], lo=0.0)
    spec.iterations = _numlist(p, pr, "iterations", "projection.iterations", [30, 15, 15], lo=1, kind=int)
    if len(spec.iterations) != len(spec.betas):
        raise DesignError(p, "projection.iterations", f"needs one count per beta ({len(spec.betas)}), "
                          f"got {len(spec.iterations)}")
    if sum(spec.iterations) > MAX_ITERATIONS:
        raise DesignError(p, "projection.iterations", f"more than {MAX_ITERATIONS} iterations in all")
    ini = _table(p, raw.get("initial", {}), "initial")
    _keys(p, ini, "initial", {"value", "noise", "seed", "file"})
    spec.initial_value = _num(p, ini, "value", "initial.value", default=0.5, lo=0.0, hi=1.0)
    spec.initial_noise = _num(p, ini, "noise", "initial.noise", default=0.05, lo=0.0, hi=0.5)
    spec.seed = _num(p, ini, "seed", "initial.seed", default=0, lo=0, kind=int)
    if "file" in ini:
        spec.initial_file = _path(p, ini["file"], "initial.file")
    rb = _table(p, raw.get("robust", {}), "robust")
    _keys(p, rb, "robust", {"K"})
    spec.robust_K = _numlist(p, rb, "K", "robust.K", [], lo=0.0, lo_open=True) if "K" in rb else []
    spec.raw = raw
    return spec
