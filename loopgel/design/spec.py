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

import copy
import tomllib
import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.core.errors import SceneError, SettingError
from loopgel.core.lattice import fraction_pair
from loopgel.core.reader import Reader
from loopgel.core.scene import Scene, load_scene, read_text
from loopgel.design.surface import HeightField, SurfaceError, read_surface

__all__ = ["DesignError", "DesignSpec", "TargetSpec", "load_design", "parse_design", "KINDS"]

KINDS = ("nodes", "points", "curve", "quadric", "surface", "curvature", "delta_z", "fold")
SOLVERS = ("glsm", "fem")
MAX_ITERATIONS = 10000
MAX_ROBUST = 16  # robust.K values (forward models)
MAX_BETA = 1e4  # tanh(beta (f - eta)) is +-1 in double precision for |f - eta| > 19 / beta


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
    except RecursionError:
        raise DesignError(p, "toml", "arrays or tables nested too deeply to read") from None
    return parse_design(raw, p)


def _num(p: str, d: dict, key: str, full: str, default=None, lo=None, hi=None, kind=float, lo_open=False):
    return Reader(p, DesignError).num(d, key, full, default=default, kind=kind, lo=lo, hi=hi, lo_open=lo_open)


def _table(p: str, d: Any, key: str) -> dict:
    return Reader(p, DesignError).table(d, key)


def _keys(p: str, d: dict, key: str, allowed) -> None:
    Reader(p, DesignError).keys(d, key, allowed)


def _numlist(p: str, d: dict, key: str, full: str, default: list, lo=None, kind=float, lo_open=False) -> list:
    return Reader(p, DesignError).numlist(d, key, full, default, lo=lo, kind=kind, lo_open=lo_open)



def npz_array(p: str, f: str, name: str, full: str) -> np.ndarray:
    """Array ``name`` of the .npz file ``f`` as floats: data only (no pickle, no object arrays),
    or one DesignError naming what the file is or lacks."""

    what = f"cannot be read as an .npz with an array {name!r}"
    try:
        with np.load(f, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise DesignError(p, full, f"{what} (an .npy array, not an .npz of named arrays)")
            if name not in z.files:
                raise DesignError(p, full, f"has no array {name!r} (it holds: {', '.join(z.files) or 'nothing'})")
            a = z[name]
    except DesignError:
        raise
    except ValueError as e:  # a text file or pickle ("pickled data"), an object array
        why = "an object array or pickled data: only numbers are read" if "pickle" in str(e) else str(e)
        raise DesignError(p, full, f"{what} ({why})") from None
    except (OSError, EOFError, zipfile.BadZipFile) as e:
        raise DesignError(p, full, f"{what} ({type(e).__name__}: {e})") from None
    if a.dtype.kind not in "biuf":
        raise DesignError(p, full, f"array {name!r} holds {a.dtype} values, not numbers")
    return np.asarray(a, dtype=float)


def _path(p: str, value: Any, full: str) -> str:
    if not isinstance(value, str) or not value:
        raise DesignError(p, full, f"must be a file name, got {value!r}")
    q = Path(value)
    if not q.is_absolute():
        q = Path(p).resolve().parent / q
    if not q.exists():
        raise DesignError(p, full, f"no such file {str(q)!r}")
    if not q.is_file():  # a FIFO or a device would block or never end
        raise DesignError(p, full, f"{str(q)!r} is not a regular file")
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
        if len(par["kappa"]) > scene.shape[0]:  # (the target's cost grows with the pieces: 200k took minutes)
            raise DesignError(p, f"{key}.curvature", f"{len(par['kappa'])} pieces, more than the sample's "
                              f"{scene.shape[0]} element columns along x (a piece shorter than an element "
                              "bends nothing)")
    elif kind == "quadric":
        par["kx"] = _num(p, t, "kx", f"{key}.kx")
        par["ky"] = _num(p, t, "ky", f"{key}.ky")
    elif kind == "surface":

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
            arr = npz_array(p, f, "x" if kind == "nodes" else "points", f"{key}.file")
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
    for i, (a, b) in enumerate(zip(spec.betas, spec.betas[1:])):
        if b < a:  # a continuation sharpens the projection; a smaller beta undoes the binarisation so far
            raise DesignError(p, f"projection.beta[{i + 1}]", f"must not decrease (continuation sharpens the "
                              f"projection towards 0/1), got {b:g} after {a:g}")
    if max(spec.betas) > MAX_BETA:
        raise DesignError(p, "projection.beta", f"must be <= {MAX_BETA:g} (beyond it the projection is a 0/1 step "
                          f"in floating point, its gradient 0 or overflowing), got {max(spec.betas):g}")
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
        rho = npz_array(p, spec.initial_file, "rho", "initial.file")
        if rho.ndim != 1 or not np.all(np.isfinite(rho)):
            raise DesignError(p, "initial.file", f"'rho' must be finite numbers, one per design element, "
                              f"got shape {rho.shape}")
    rb = _table(p, raw.get("robust", {}), "robust")
    _keys(p, rb, "robust", {"K"})
    spec.robust_K = _numlist(p, rb, "K", "robust.K", [], lo=0.0, lo_open=True) if "K" in rb else []
    if len(spec.robust_K) > MAX_ROBUST:  # one forward model (a whole solve per evaluation) per value
        raise DesignError(p, "robust.K", f"{len(spec.robust_K)} values, more than {MAX_ROBUST} (each is a forward "
                          "solve per evaluation)")
    spec.raw = raw
    return spec
