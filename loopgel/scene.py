"""The scene format (TOML): grid, materials, layout, protocol, boundary, effects, solvers.

``load_scene(path)`` validates a file and returns a :class:`Scene`; any problem raises
:class:`~loopgel.errors.SceneError` whose message is one line ``file: key: problem``.
The format is documented, with an example per feature, in ``docs/scenes.md``.

Index conventions: element (i, j, k) with 0 <= i < nx etc.; node (i, j, k) with
0 <= i <= nx.  Ranges are inclusive ``[lo, hi]`` or a single integer.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.effects import Effects
from loopgel.errors import ParameterError, SceneError
from loopgel.params import Material

VOID = "void"
AXES = {"x": 0, "y": 1, "z": 2}
FACES = {"x_min": (0, 0), "x_max": (0, 1), "y_min": (1, 0), "y_max": (1, 1), "z_min": (2, 0), "z_max": (2, 1)}

GLSM_KEYS = {
    "mode": (str, "average"),
    "method": (str, "newton"),
    "tol": (float, 1e-7),
    "dt": (float, 0.0),
    "max_steps": (int, 200000),
    "record_every": (int, 0),
    "max_cuts": (int, 8),  # static steps: halvings of a failed increment in a row
    "max_iter": (int, 0),  # iterations per equilibrium solve (0: the method's default)
    "rupture_x": (float, 0.99),  # quasi-static force ramps: rupture at this relative chain extension
}
FEM_KEYS = {
    "refine": (int, 1),
    "degree": (int, 1),
    "quadrature": (int, 2),
    "linear": (str, "mumps"),
    "rtol": (float, 1e-10),
    "atol": (float, 1e-12),
    "max_it": (int, 30),
    "max_cuts": (int, 8),
    "pseudo_transient": (bool, True),  # pseudo-transient continuation past folds (fem.problem)
    "ptc_after": (int, 3),  # ... tried once an increment has failed this many times in a row
    "kernel": (str, "quadrature"),  # constitutive kernel: numpy law at the quadrature points, or the UFL energy
}
ENUMS = {
    "solver.glsm.mode": ("average", "gauss"),
    "solver.glsm.method": ("fire", "newton", "explicit"),
    "solver.fem.linear": ("mumps", "gamg", "lu"),
    "solver.fem.kernel": ("quadrature", "ufl"),
    "protocol.initial": ("stress_free", "as_prepared"),
}


@dataclass(frozen=True)
class Step:
    """One protocol step: go from the previous (T, force) to (T, force)."""

    T: float
    force: float
    increments: int = 1
    time: float = 0.0  # dynamics: duration of the step
    force_rate: float = 0.0  # force factor added per time step (dynamics) until rupture
    until: str = "end"  # "end" or "rupture"


@dataclass(frozen=True)
class FixSet:
    nodes: np.ndarray  # node ids (flat lattice ids)
    dofs: tuple[int, ...]


@dataclass(frozen=True)
class ForceSet:
    nodes: np.ndarray
    total: np.ndarray  # total force vector in units of F0 (times the protocol force factor)
    unit: str  # "element": F0 = c0v0 Delta^2; "face": F0 = c0v0 * reference area of the face


@dataclass
class Scene:
    path: str
    name: str
    description: str
    shape: tuple[int, int, int]
    size: float
    materials: dict[str, Material]
    material_names: list[str]
    element_material: np.ndarray  # (nx, ny, nz) int, index into material_names, -1 = void
    T_init: float
    initial: str
    steps: list[Step]
    fixes: list[FixSet]
    forces: list[ForceSet]
    effects: Effects
    glsm: dict[str, Any]
    fem: dict[str, Any]
    outputs: dict[str, Any] = field(default_factory=dict)

    # --- derived -------------------------------------------------------------------
    @property
    def node_shape(self) -> tuple[int, int, int]:
        nx, ny, nz = self.shape
        return nx + 1, ny + 1, nz + 1

    def node_id(self, i, j, k):
        _, NY, NZ = self.node_shape
        return (np.asarray(i) * NY + np.asarray(j)) * NZ + np.asarray(k)

    def used_nodes_mask(self) -> np.ndarray:
        """Lattice nodes touched by at least one kept element, shape node_shape."""
        keep = self.element_material >= 0
        used = np.zeros(self.node_shape, dtype=bool)
        for di in (0, 1):
            for dj in (0, 1):
                for dk in (0, 1):
                    sl = (slice(di, di + self.shape[0]), slice(dj, dj + self.shape[1]), slice(dk, dk + self.shape[2]))
                    used[sl] |= keep
        return used

    def material_counts(self) -> dict[str, int]:
        out = {name: int(np.sum(self.element_material == m)) for m, name in enumerate(self.material_names)}
        out[VOID] = int(np.sum(self.element_material < 0))
        return out

    def law_materials(self) -> list[Material]:
        return [self.materials[n] for n in self.material_names]

    def summary(self) -> str:
        used = self.used_nodes_mask()
        counts = self.material_counts()
        kept = sum(v for k, v in counts.items() if k != VOID)
        lines = [
            f"scene {self.name}: {self.path}",
            f"  grid {self.shape[0]}x{self.shape[1]}x{self.shape[2]} elements of size {self.size:g}; "
            f"{kept} kept, {counts[VOID]} removed; {int(used.sum())} nodes",
            "  materials: "
            + ", ".join(
                f"{n} (n={self.materials[n].n:g}, l={self.materials[n].l:g}): {counts[n]}" for n in self.material_names
            ),
            f"  effects: {', '.join(self.effects.names()) or 'none'}",
            f"  protocol: T_init={self.T_init:g} C ({self.initial}), {len(self.steps)} step(s): "
            + ", ".join(
                f"T={s.T:g} F={s.force:g}" + (" until rupture" if s.until == "rupture" else "") for s in self.steps
            ),
            f"  boundary: {len(self.fixes)} fixed set(s), {len(self.forces)} force set(s)",
        ]
        return "\n".join(lines)


# ------------------------------------------------------------------------------------
class _Reader:
    def __init__(self, path: str) -> None:
        self.path = path

    def fail(self, key: str, problem: str) -> SceneError:
        return SceneError(self.path, key, problem)

    def table(self, d: Any, key: str) -> dict:
        if not isinstance(d, dict):
            raise self.fail(key, f"must be a table, got {type(d).__name__}")
        return d

    def keys(self, d: dict, key: str, allowed) -> None:
        for k in d:
            if k not in allowed:
                raise self.fail(f"{key}.{k}" if key else k, f"unknown key (allowed: {', '.join(sorted(allowed))})")

    def num(self, d: dict, key: str, full: str, default=None, kind=float, lo=None, hi=None, lo_open=False):
        if key not in d:
            if default is None:
                raise self.fail(full, "missing")
            return default
        v = d[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(full, f"must be a number, got {type(v).__name__} {v!r}")
        if kind is int:
            if isinstance(v, float) and not v.is_integer():
                raise self.fail(full, f"must be an integer, got {v!r}")
            v = int(v)
        else:
            v = float(v)
            if not np.isfinite(v):
                raise self.fail(full, f"must be finite, got {v!r}")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise self.fail(full, f"must be {'>' if lo_open else '>='} {lo}, got {v!r}")
        if hi is not None and v > hi:
            raise self.fail(full, f"must be <= {hi}, got {v!r}")
        return v

    def string(self, d: dict, key: str, full: str, default=None) -> str:
        if key not in d:
            if default is None:
                raise self.fail(full, "missing")
            return default
        v = d[key]
        if not isinstance(v, str):
            raise self.fail(full, f"must be a string, got {type(v).__name__} {v!r}")
        if full in ENUMS and v not in ENUMS[full]:
            raise self.fail(full, f"must be one of {', '.join(ENUMS[full])}, got {v!r}")
        return v

    def boolean(self, d: dict, key: str, full: str, default: bool) -> bool:
        if key not in d:
            return default
        v = d[key]
        if not isinstance(v, bool):
            raise self.fail(full, f"must be true or false, got {v!r}")
        return v

    def index_range(self, v: Any, full: str, n: int) -> tuple[int, int]:
        """An int or [lo, hi] inclusive, within 0..n-1."""
        if isinstance(v, bool):
            raise self.fail(full, f"must be an integer or [lo, hi], got {v!r}")
        if isinstance(v, int):
            lo = hi = v
        elif isinstance(v, list) and len(v) == 2 and all(isinstance(q, int) and not isinstance(q, bool) for q in v):
            lo, hi = v
        else:
            raise self.fail(full, f"must be an integer or [lo, hi], got {v!r}")
        lo = lo + n if lo < 0 else lo
        hi = hi + n if hi < 0 else hi
        if not (0 <= lo <= hi < n):
            raise self.fail(full, f"index range {v!r} outside the grid (0..{n - 1})")
        return lo, hi


def _section(raw: dict, key: str, r: _Reader) -> dict:
    return r.table(raw.get(key, {}), key)


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file.  Raises SceneError (one line) on any problem."""
    p = str(path)
    try:
        text = Path(p).read_text()
    except OSError as e:
        raise SceneError(p, "file", f"cannot be read ({e.strerror})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(p, "toml", f"not valid TOML ({e})") from None
    return parse_scene(raw, p)


def parse_scene(raw: dict, p: str = "<scene>") -> Scene:
    r = _Reader(p)
    r.keys(
        raw,
        "",
        {"name", "description", "grid", "materials", "layout", "protocol", "boundary", "effects", "solver", "outputs"},
    )
    name = r.string(raw, "name", "name", default=Path(p).stem)
    description = r.string(raw, "description", "description", default="")

    # grid -----------------------------------------------------------------------
    if "grid" not in raw:
        raise r.fail("grid", "missing")
    g = r.table(raw["grid"], "grid")
    r.keys(g, "grid", {"elements", "size"})
    el = g.get("elements")
    if not (isinstance(el, list) and len(el) == 3 and all(isinstance(q, int) and not isinstance(q, bool) for q in el)):
        raise r.fail("grid.elements", f"must be three integers [nx, ny, nz], got {el!r}")
    if min(el) < 1:
        raise r.fail("grid.elements", f"every count must be >= 1, got {el!r}")
    if int(np.prod(el)) > 5_000_000:
        raise r.fail("grid.elements", f"{int(np.prod(el))} elements is more than 5e6")
    shape = (el[0], el[1], el[2])
    size = r.num(g, "size", "grid.size", default=1.0, lo=0.0, lo_open=True)

    # effects --------------------------------------------------------------------
    e = _section(raw, "effects", r)
    r.keys(e, "effects", set(Effects().to_dict()))
    effects = Effects(**{k: r.boolean(e, k, f"effects.{k}", v) for k, v in Effects().to_dict().items()})
    if effects.kinetics and not effects.dynamics:
        raise r.fail("effects.kinetics", "loop kinetics need dynamics = true (eq. 1 is integrated in time)")

    # materials ------------------------------------------------------------------
    mats_raw = r.table(raw.get("materials", {"gel": {}}), "materials")
    if not mats_raw:
        raise r.fail("materials", "at least one material is needed")
    materials: dict[str, Material] = {}
    allowed = set(Material.field_names())
    for mname, mt in mats_raw.items():
        if mname == VOID:
            raise r.fail(f"materials.{mname}", "'void' is reserved for removed elements")
        mt = r.table(mt, f"materials.{mname}")
        r.keys(mt, f"materials.{mname}", allowed)
        kw = {k: r.num(mt, k, f"materials.{mname}.{k}") for k in mt}
        try:
            materials[mname] = Material(**kw)
        except ParameterError as ex:
            bad = str(ex).split()[1]
            raise r.fail(f"materials.{mname}.{bad}", str(ex).split(": ", 1)[1]) from None
    names = list(materials)

    # layout ---------------------------------------------------------------------
    lay = _section(raw, "layout", r)
    r.keys(lay, "layout", {"default", "region"})
    default = r.string(lay, "default", "layout.default", default=names[0])
    if default not in materials and default != VOID:
        raise r.fail("layout.default", f"unknown material {default!r}")
    emat = np.full(shape, -1 if default == VOID else names.index(default), dtype=np.int64)
    regions = lay.get("region", [])
    if not isinstance(regions, list):
        raise r.fail("layout.region", "must be an array of tables [[layout.region]]")
    ii, jj, kk = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    for q, reg in enumerate(regions):
        key = f"layout.region[{q}]"
        reg = r.table(reg, key)
        r.keys(reg, key, {"material", "i", "j", "k", "checker", "pattern", "legend"})
        sel = np.ones(shape, dtype=bool)
        for ax, (nm, idx) in enumerate((("i", ii), ("j", jj), ("k", kk))):
            if nm in reg:
                lo, hi = r.index_range(reg[nm], f"{key}.{nm}", shape[ax])
                sel &= (idx >= lo) & (idx <= hi)
        if "checker" in reg:
            par = r.num(reg, "checker", f"{key}.checker", kind=int, lo=0, hi=1)
            sel &= (ii + jj) % 2 == par
        if "pattern" in reg:
            pat = reg["pattern"]
            legend = r.table(reg.get("legend", {}), f"{key}.legend")
            if "material" in reg:
                raise r.fail(f"{key}.material", "a pattern region takes its materials from 'legend'")
            if not (isinstance(pat, list) and all(isinstance(s, str) for s in pat)):
                raise r.fail(f"{key}.pattern", "must be a list of strings (rows, top row = largest j)")
            if len(pat) != shape[1] or any(len(s) != shape[0] for s in pat):
                raise r.fail(f"{key}.pattern", f"must have {shape[1]} rows of {shape[0]} characters")
            codes = {}
            for ch, mn in legend.items():
                if not isinstance(mn, str) or (mn not in materials and mn != VOID):
                    raise r.fail(f"{key}.legend.{ch}", f"unknown material {mn!r}")
                codes[ch] = -1 if mn == VOID else names.index(mn)
            for row, s in enumerate(pat):
                j = shape[1] - 1 - row
                for i, ch in enumerate(s):
                    if ch not in codes:
                        raise r.fail(f"{key}.pattern", f"character {ch!r} (row {row}) is not in the legend")
                    emat[i, j, :][sel[i, j, :]] = codes[ch]
            continue
        mn = r.string(reg, "material", f"{key}.material")
        if mn != VOID and mn not in materials:
            raise r.fail(f"{key}.material", f"unknown material {mn!r}")
        emat[sel] = -1 if mn == VOID else names.index(mn)
    if not np.any(emat >= 0):
        raise r.fail("layout", "every element is removed")

    scene_tmp = Scene(
        p, name, description, shape, size, materials, names, emat, 0.0, "stress_free", [], [], [], effects, {}, {}
    )
    used = scene_tmp.used_nodes_mask()

    # protocol -------------------------------------------------------------------
    pr = _section(raw, "protocol", r)
    r.keys(pr, "protocol", {"T_init", "initial", "step"})
    T_init = r.num(pr, "T_init", "protocol.T_init", default=30.0, lo=-20.0, hi=100.0)
    initial = r.string(pr, "initial", "protocol.initial", default="stress_free")
    steps_raw = pr.get("step", [])
    if not isinstance(steps_raw, list):
        raise r.fail("protocol.step", "must be an array of tables [[protocol.step]]")
    steps: list[Step] = []
    Tprev, Fprev = T_init, 0.0
    for q, st in enumerate(steps_raw):
        key = f"protocol.step[{q}]"
        st = r.table(st, key)
        r.keys(st, key, {"T", "force", "increments", "time", "force_rate", "until"})
        T = r.num(st, "T", f"{key}.T", default=Tprev, lo=-20.0, hi=100.0)
        F = r.num(st, "force", f"{key}.force", default=Fprev)
        inc = r.num(st, "increments", f"{key}.increments", default=1, kind=int, lo=1, hi=100000)
        time = r.num(st, "time", f"{key}.time", default=0.0, lo=0.0)
        rate = r.num(st, "force_rate", f"{key}.force_rate", default=0.0, lo=0.0)
        until = r.string(st, "until", f"{key}.until", default="end")
        if until not in ("end", "rupture"):
            raise r.fail(f"{key}.until", f"must be 'end' or 'rupture', got {until!r}")
        if until == "rupture" and rate <= 0.0:
            raise r.fail(f"{key}.force_rate", "until = 'rupture' needs a force_rate > 0")
        if (F != 0.0 or rate > 0.0) and not effects.force:
            raise r.fail(f"{key}.force", "a force is applied but effects.force is false")
        if effects.dynamics and time <= 0.0 and until == "end":
            raise r.fail(f"{key}.time", "with dynamics every step needs a duration time > 0")
        steps.append(Step(T, F, inc, time, rate, until))
        Tprev, Fprev = T, F
    if not steps:
        steps = [Step(T_init, 0.0)]

    # boundary -------------------------------------------------------------------
    bd = _section(raw, "boundary", r)
    r.keys(bd, "boundary", {"fix", "force"})
    fixes: list[FixSet] = []
    forces: list[ForceSet] = []
    for q, fx in enumerate(_array(bd, "fix", r)):
        key = f"boundary.fix[{q}]"
        fx = r.table(fx, key)
        r.keys(fx, key, {"nodes", "dofs"})
        nodes = _node_set(fx, key, scene_tmp, used, r)
        dofs = fx.get("dofs", ["x", "y", "z"])
        if not (isinstance(dofs, list) and dofs and all(isinstance(d, str) and d in AXES for d in dofs)):
            raise r.fail(f"{key}.dofs", f"must be a non-empty list of 'x', 'y', 'z', got {dofs!r}")
        fixes.append(FixSet(nodes, tuple(sorted({AXES[d] for d in dofs}))))
    for q, fc in enumerate(_array(bd, "force", r)):
        key = f"boundary.force[{q}]"
        fc = r.table(fc, key)
        r.keys(fc, key, {"nodes", "total", "unit"})
        if not effects.force:
            raise r.fail(key, "a force set is given but effects.force is false")
        nodes = _node_set(fc, key, scene_tmp, used, r)
        tot = fc.get("total")
        if not (
            isinstance(tot, list)
            and len(tot) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in tot)
        ):
            raise r.fail(f"{key}.total", f"must be a vector [Fx, Fy, Fz], got {tot!r}")
        unit = r.string(fc, "unit", f"{key}.unit", default="element")
        if unit not in ("element", "face"):
            raise r.fail(f"{key}.unit", f"must be 'element' or 'face', got {unit!r}")
        forces.append(ForceSet(nodes, np.asarray(tot, dtype=float), unit))
    if effects.force and not forces:
        raise r.fail("boundary.force", "effects.force is true but no force set is given")

    # solver and outputs -----------------------------------------------------------
    sv = _section(raw, "solver", r)
    r.keys(sv, "solver", {"glsm", "fem"})
    glsm = _solver_table(sv, "glsm", GLSM_KEYS, r)
    fem = _solver_table(sv, "fem", FEM_KEYS, r)
    if fem["degree"] not in (1, 2):
        raise r.fail("solver.fem.degree", f"must be 1 or 2, got {fem['degree']}")
    if fem["refine"] < 1 or fem["refine"] > 8:
        raise r.fail("solver.fem.refine", f"must be in 1..8, got {fem['refine']}")
    if fem["quadrature"] < 1 or fem["quadrature"] > 12:
        raise r.fail("solver.fem.quadrature", f"must be in 1..12, got {fem['quadrature']}")
    out = _section(raw, "outputs", r)
    r.keys(out, "outputs", {"vtu", "every"})
    outputs = {
        "vtu": r.boolean(out, "vtu", "outputs.vtu", True),
        "every": r.num(out, "every", "outputs.every", 1, int, 1),
    }

    sc = scene_tmp
    sc.T_init, sc.initial, sc.steps, sc.fixes, sc.forces = T_init, initial, steps, fixes, forces
    sc.glsm, sc.fem, sc.outputs = glsm, fem, outputs
    return sc


def _array(d: dict, key: str, r: _Reader) -> list:
    v = d.get(key, [])
    if not isinstance(v, list):
        raise r.fail(f"boundary.{key}", f"must be an array of tables [[boundary.{key}]]")
    return v


def _solver_table(sv: dict, name: str, spec: dict, r: _Reader) -> dict:
    t = r.table(sv.get(name, {}), f"solver.{name}")
    r.keys(t, f"solver.{name}", set(spec))
    out = {}
    for k, (typ, dflt) in spec.items():
        full = f"solver.{name}.{k}"
        if typ is str:
            out[k] = r.string(t, k, full, default=dflt)
        elif typ is bool:
            out[k] = r.boolean(t, k, full, dflt)
        else:
            out[k] = r.num(t, k, full, default=dflt, kind=typ, lo=0.0 if typ is float else 0)
    if "rupture_x" in out and not 0.0 < out["rupture_x"] <= 1.0:
        raise r.fail(f"solver.{name}.rupture_x", f"must be in (0, 1], got {out['rupture_x']:g}")
    return out


def _node_set(d: dict, key: str, sc: Scene, used: np.ndarray, r: _Reader) -> np.ndarray:
    if "nodes" not in d:
        raise r.fail(f"{key}.nodes", "missing")
    sel_raw = d["nodes"]
    NS = sc.node_shape
    sel = np.ones(NS, dtype=bool)
    grid = np.meshgrid(*(np.arange(n) for n in NS), indexing="ij")
    if isinstance(sel_raw, str):
        if sel_raw not in FACES:
            raise r.fail(f"{key}.nodes", f"unknown face {sel_raw!r} (one of {', '.join(FACES)})")
        ax, side = FACES[sel_raw]
        sel &= grid[ax] == (NS[ax] - 1 if side else 0)
    else:
        t = r.table(sel_raw, f"{key}.nodes")
        r.keys(t, f"{key}.nodes", {"i", "j", "k", "face"})
        if "face" in t:
            f = t["face"]
            if f not in FACES:
                raise r.fail(f"{key}.nodes.face", f"unknown face {f!r} (one of {', '.join(FACES)})")
            ax, side = FACES[f]
            sel &= grid[ax] == (NS[ax] - 1 if side else 0)
        for ax, nm in enumerate("ijk"):
            if nm in t:
                lo, hi = r.index_range(t[nm], f"{key}.nodes.{nm}", NS[ax])
                sel &= (grid[ax] >= lo) & (grid[ax] <= hi)
    sel &= used
    ids = np.flatnonzero(sel.ravel())
    if ids.size == 0:
        raise r.fail(f"{key}.nodes", "selects no node of the sample (empty node set)")
    return ids
