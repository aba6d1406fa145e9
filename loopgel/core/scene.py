"""The scene format (TOML): grid, materials, layout, protocol, boundary, effects, solvers, outputs.

``load_scene(path)`` validates a file and returns a :class:`Scene`; any problem raises
:class:`~loopgel.core.errors.SceneError` whose message is one line ``file: key: problem``.  Every
value that would make a run fail later, or mean nothing, is refused here, or where the model is
needed to see it by ``loopgel.core.lattice.build_lattice`` (initial states, loads against supports)
and ``loopgel.core.lattice.check_protocol_states`` (a free-swelling state at every protocol
temperature); :func:`check_settings` holds settings against the scene.  The format is
documented, with an example per feature, in ``docs/scenes.md``; what is refused, in
``docs/hard-cases.md`` (section 7).

Index conventions: element (i, j, k) with 0 <= i < nx etc.; node (i, j, k) with
0 <= i <= nx.  Ranges are inclusive ``[lo, hi]`` or a single integer.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import stat
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.core.effects import Effects
from loopgel.core.errors import ParameterError, SceneError, SettingError, printable
from loopgel.core.params import Material
from loopgel.core.reader import Reader, short
from loopgel.core.settings import FemSettings, GlsmSettings, Settings, Stepping

VOID = "void"
AXES = {"x": 0, "y": 1, "z": 2}
FACES = {"x_min": (0, 0), "x_max": (0, 1), "y_min": (1, 0), "y_max": (1, 1), "z_min": (2, 0), "z_max": (2, 1)}
MAX_ELEMENTS = 5_000_000
MAX_FILE_BYTES = 16 * 2**20  # a scene is a small text file; anything longer is refused unread
RUPTURE_X = 0.99  # default protocol.rupture_x (docs/stepping.md)
RUPTURE_AVERAGE = "volume"  # default protocol.rupture_average (loopgel.core.rupture, docs/model.md section 9)
# sections that define the physics and the protocol (a checkpoint must agree on them)
PHYSICS_SECTIONS = ("grid", "materials", "layout", "protocol", "boundary", "effects")


@dataclass(frozen=True)
class Step:
    """One protocol step: go from the previous (T, force) to (T, force).

    ``time`` is the duration (dynamics); ``force_rate`` the growth of the force factor per
    increment (quasi-static) or per unit time (dynamics) of a ramp ``until = "rupture"``."""

    T: float
    force: float
    increments: int = 1
    time: float = 0.0
    force_rate: float = 0.0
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
    glsm: GlsmSettings = field(default_factory=GlsmSettings)
    fem: FemSettings = field(default_factory=FemSettings)
    stepping: Stepping = field(default_factory=Stepping)
    rupture_x: float = RUPTURE_X
    rupture_average: str = RUPTURE_AVERAGE  # "volume" or "point" (loopgel.core.rupture)
    rupture_length: float | None = None  # side of the averaging cube (None: one lattice cell, grid.size)
    outputs: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)

    # --- derived -------------------------------------------------------------------
    @property
    def node_shape(self) -> tuple[int, int, int]:
        nx, ny, nz = self.shape
        return nx + 1, ny + 1, nz + 1

    def node_id(self, i, j, k):
        """Flat lattice id of node (i, j, k) (arrays broadcast)."""
        _, NY, NZ = self.node_shape
        return (np.asarray(i) * NY + np.asarray(j)) * NZ + np.asarray(k)

    def node_ijk(self, ids) -> np.ndarray:
        """(i, j, k) of flat lattice node ids, shape (..., 3): the inverse of :meth:`node_id`."""
        return np.stack(np.unravel_index(np.asarray(ids), self.node_shape), axis=-1)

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

    def fingerprint(self, discretisation: dict | None = None) -> str:
        """A hash of the physics and protocol (and a solver's discretisation): a checkpoint
        may only be resumed by a run with the same fingerprint."""
        data = {k: self.raw.get(k) for k in PHYSICS_SECTIONS}
        data["discretisation"] = discretisation or {}
        text = json.dumps(data, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def summary(self) -> str:
        used = self.used_nodes_mask()
        counts = self.material_counts()
        kept = sum(v for k, v in counts.items() if k != VOID)
        lines = [
            f"scene {printable(self.name)}: {printable(self.path)}",
            f"  grid {self.shape[0]}x{self.shape[1]}x{self.shape[2]} elements of size {self.size:g}; "
            f"{kept} kept, {counts[VOID]} removed; {int(used.sum())} nodes",
            "  materials: "
            + ", ".join(
                f"{printable(n)} (n={self.materials[n].n:g}, l={self.materials[n].l:g}): {counts[n]}"
                for n in self.material_names
            ),
            f"  effects: {', '.join(self.effects.names()) or 'none'}",
            f"  protocol: T_init={self.T_init:g} C ({self.initial}), {len(self.steps)} step(s): "
            + ", ".join(
                f"T={s.T:g} F={s.force:g}"
                + (f" t={s.time:g}" if s.time > 0 else "")
                + (f" until rupture (rate {s.force_rate:g})" if s.until == "rupture" else "")
                for s in self.steps
            ),
            f"  boundary: {len(self.fixes)} fixed set(s), {len(self.forces)} force set(s)",
        ]
        return "\n".join(lines)


def split_increments(scene: Scene) -> Scene:
    """The same scene with every quasi-static step of n increments split into n steps of one:
    the same (T, F) points, each one a protocol step (a snapshot after every increment)."""
    if scene.effects.dynamics:
        return scene
    out: list[Step] = []
    Tp, Fp = scene.T_init, 0.0
    for st in scene.steps:
        if st.until == "rupture" or st.increments == 1:
            out.append(st)
        else:
            n = st.increments
            for i in range(1, n + 1):
                s = i / n
                T = st.T if i == n else Tp + (st.T - Tp) * s
                F = st.force if i == n else Fp + (st.force - Fp) * s
                out.append(Step(T, F, 1))
        Tp, Fp = st.T, st.force
    sc = copy.copy(scene)
    sc.steps = out
    return sc


# ------------------------------------------------------------------------------------
class _Reader(Reader):
    """The scene file's reader (loopgel/core/reader.py: the same for settings and design files)."""

    def __init__(self, path: str) -> None:
        super().__init__(path, SceneError)

    def settings(self, cls: type[Settings], d: dict) -> Settings:
        try:
            return cls.from_table(d)
        except SettingError as e:
            raise self.fail(e.key, e.problem) from None


_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _not_regular(mode: int) -> str | None:
    """What a file of ``mode`` is when it is not a regular file (None for a regular file)."""
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


def read_bytes(p: str, what: str = "scene", limit: int | None = None) -> bytes:
    """The bytes of a regular file of at most ``limit`` (MAX_FILE_BYTES) bytes, or one SceneError.

    Anything that is not a regular file (a FIFO, a device, a socket, a directory) is refused
    from its status, before it is opened (a FIFO would block ``open`` forever, a device never
    end); the file is then opened without blocking and checked again (it cannot be swapped in
    between)."""
    limit = MAX_FILE_BYTES if limit is None else limit
    try:
        kind = _not_regular(os.stat(p).st_mode)
        if kind is not None:
            raise SceneError(p, "file", f"cannot be read: it is {kind}, not a regular file")
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
        with os.fdopen(fd, "rb") as f:
            kind = _not_regular(os.fstat(f.fileno()).st_mode)
            if kind is not None:
                raise SceneError(p, "file", f"cannot be read: it is {kind}, not a regular file")
            data = f.read(limit + 1)
    except OSError as e:
        raise SceneError(p, "file", f"cannot be read ({e.strerror or e})") from None
    if len(data) > limit:
        raise SceneError(p, "file", f"is longer than {limit / 2**20:g} MiB: not a {what} file")
    return data


def read_text(p: str) -> str:
    """The text of a scene file: a regular file of at most MAX_FILE_BYTES, UTF-8 without a
    byte-order mark (one SceneError otherwise)."""
    data = read_bytes(p)
    for bom, enc in ((b"\xef\xbb\xbf", "UTF-8"), (b"\xff\xfe", "UTF-16"), (b"\xfe\xff", "UTF-16")):
        if data.startswith(bom):
            raise SceneError(p, "file", f"starts with a byte-order mark ({enc} BOM, bytes "
                             f"{' '.join(f'{b:02X}' for b in bom)}); save it as UTF-8 without a BOM")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(p, "file", f"is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); "
                         "save it as UTF-8") from None


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file.  Raises SceneError (one line) on any problem."""
    p = str(path)
    text = read_text(p)
    return parse_scene(parse_toml(text, p), p)


def parse_toml(text: str, p: str) -> dict:
    """A TOML document, or one SceneError (invalid, or nested deeper than the parser goes)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(p, "toml", f"not valid TOML ({e})") from None
    except RecursionError:
        raise SceneError(p, "toml", "arrays or tables nested too deeply to read") from None


def parse_scene(raw: dict, p: str = "<scene>") -> Scene:
    """Validate a parsed TOML document (see :func:`load_scene`)."""
    r = _Reader(p)
    r.keys(raw, "", {"name", "description", "grid", "materials", "layout", "protocol", "boundary", "effects",
                     "solver", "outputs"})
    name = r.string(raw, "name", "name", default=Path(p).stem)
    description = r.string(raw, "description", "description", default="")
    shape, size = _grid(raw, r)
    effects = _effects(raw, r)
    materials = _materials(raw, r)
    if effects.kinetics and not any(m.has_loops for m in materials.values()):
        raise r.fail("effects.kinetics", "no material has loops (l > 0): there is nothing to open or close")
    names = list(materials)
    emat = _layout(raw, r, shape, materials, names)
    sc = Scene(p, name, description, shape, size, materials, names, emat, 30.0, "stress_free", [], [], [], effects)
    sc.T_init, sc.initial, sc.rupture_x, sc.steps = _protocol(raw, r, effects, materials)
    sc.rupture_average, sc.rupture_length = _rupture_volume(raw, r, size)
    sc.fixes, sc.forces = _boundary(raw, r, sc, effects)
    sc.glsm, sc.fem, sc.stepping = _solvers(raw, r)
    sc.raw = raw
    try:
        check_settings(sc, sc.stepping, given_settings(sc))
    except SettingError as e:
        raise r.fail(e.key, e.problem) from None
    sc.outputs = _outputs(raw, r)
    return sc


# --- sections --------------------------------------------------------------------------
def _section(raw: dict, key: str, r: _Reader) -> dict:
    return r.table(raw.get(key, {}), key)


def _grid(raw: dict, r: _Reader) -> tuple[tuple[int, int, int], float]:
    if "grid" not in raw:
        raise r.fail("grid", "missing")
    g = r.table(raw["grid"], "grid")
    r.keys(g, "grid", {"elements", "size"})
    el = g.get("elements")
    if not (isinstance(el, list) and len(el) == 3 and all(isinstance(q, int) and not isinstance(q, bool) for q in el)):
        raise r.fail("grid.elements", f"must be three integers [nx, ny, nz], got {short(el)}")
    if min(el) < 1:
        raise r.fail("grid.elements", f"every count must be >= 1, got {short(el)}")
    n = math.prod(el)
    if n > MAX_ELEMENTS:  # (a count of 400 digits is named by its size, not printed)
        count = str(n) if n < 10**12 else f"about 1e{len(str(n)) - 1}"
        raise r.fail("grid.elements", f"{count} elements is more than {MAX_ELEMENTS:.0e}")
    size = r.num(g, "size", "grid.size", default=1.0, lo=0.0, lo_open=True)
    if not 1e-12 < size < 1e12:
        raise r.fail("grid.size", f"must lie in (1e-12, 1e12), got {size!r}")
    return (el[0], el[1], el[2]), size


def _effects(raw: dict, r: _Reader) -> Effects:
    e = _section(raw, "effects", r)
    r.keys(e, "effects", set(Effects().to_dict()))
    effects = Effects(**{k: r.boolean(e, k, f"effects.{k}", v) for k, v in Effects().to_dict().items()})
    if effects.kinetics and not effects.dynamics:
        raise r.fail("effects.kinetics", "loop kinetics need dynamics = true (eq. 1 is integrated in time)")
    if effects.kinetics and not effects.loops:
        raise r.fail("effects.kinetics", "loop kinetics need loops = true")
    return effects


def _materials(raw: dict, r: _Reader) -> dict[str, Material]:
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
        except ParameterError as ex:  # "parameter NAME[ ...] = VALUE: why"
            bad = str(ex).split()[1]
            raise r.fail(f"materials.{mname}.{bad}", str(ex).split(" ", 1)[1]) from None
    c0 = {m.c0v0 for m in materials.values()}
    if len(c0) > 1:
        raise r.fail("materials", f"every material must have the same c0v0 (the force unit F0 = c0v0 size^2), "
                     f"got {sorted(c0)}")
    return materials


def _layout(raw: dict, r: _Reader, shape, materials: dict, names: list[str]) -> np.ndarray:
    lay = _section(raw, "layout", r)
    r.keys(lay, "layout", {"default", "region"})
    default = r.string(lay, "default", "layout.default", default=names[0])
    if default not in materials and default != VOID:
        raise r.fail("layout.default", f"unknown material {default!r}")
    emat = np.full(shape, -1 if default == VOID else names.index(default), dtype=np.int64)
    ii, jj, kk = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    for q, reg in enumerate(r.array(lay, "region", "layout.region")):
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
        if not sel.any():
            raise r.fail(key, "selects no element (its i, j, k ranges and checker leave none)")
        if "pattern" in reg:
            _pattern(reg, key, r, shape, materials, names, sel, emat)
            continue
        if "legend" in reg:
            raise r.fail(f"{key}.legend", "a legend needs a pattern")
        mn = r.string(reg, "material", f"{key}.material")
        if mn != VOID and mn not in materials:
            raise r.fail(f"{key}.material", f"unknown material {mn!r}")
        emat[sel] = -1 if mn == VOID else names.index(mn)
    if not np.any(emat >= 0):
        raise r.fail("layout", "every element is removed")
    for m, name in enumerate(names):
        if not np.any(emat == m):
            raise r.fail(f"materials.{name}", "is used by no element of the layout (a misspelt name in [layout]? "
                         "remove it or place it)")
    return emat


def _pattern(reg: dict, key: str, r: _Reader, shape, materials, names, sel, emat) -> None:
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
        if len(ch) != 1:
            raise r.fail(f"{key}.legend.{ch}", "legend keys are single characters")
        if not isinstance(mn, str) or (mn not in materials and mn != VOID):
            raise r.fail(f"{key}.legend.{ch}", f"unknown material {mn!r}")
        codes[ch] = -1 if mn == VOID else names.index(mn)
    for row, s in enumerate(pat):
        j = shape[1] - 1 - row
        for i, ch in enumerate(s):
            if ch not in codes:
                raise r.fail(f"{key}.pattern", f"character {ch!r} (row {row}) is not in the legend")
            emat[i, j, :][sel[i, j, :]] = codes[ch]


STEP_KEYS = {"T", "force", "increments", "time", "force_rate", "until"}


def _protocol(raw: dict, r: _Reader, effects: Effects, materials: dict) -> tuple[float, str, float, list[Step]]:
    pr = _section(raw, "protocol", r)
    r.keys(pr, "protocol", {"T_init", "initial", "step", "rupture_x", "rupture_average", "rupture_length"})
    T_init = r.num(pr, "T_init", "protocol.T_init", default=30.0, lo=-20.0, hi=100.0)
    initial = r.string(pr, "initial", "protocol.initial", default="stress_free", choices=("stress_free", "as_prepared"))
    rupture_x = r.num(pr, "rupture_x", "protocol.rupture_x", default=RUPTURE_X, lo=0.0, hi=1.0, lo_open=True)
    if rupture_x >= 1.0:
        raise r.fail("protocol.rupture_x", "must be < 1 (x = 1 is full extension, where the chain force diverges)")
    steps_raw = r.array(pr, "step", "protocol.step")
    if not steps_raw:
        raise r.fail("protocol.step", "at least one [[protocol.step]] is needed (e.g. T = 15.0)")
    steps: list[Step] = []
    Tprev, Fprev, t_prev = T_init, 0.0, 0.0
    for q, st in enumerate(steps_raw):
        key = f"protocol.step[{q}]"
        st = r.table(st, key)
        r.keys(st, key, STEP_KEYS)
        T = r.num(st, "T", f"{key}.T", default=Tprev, lo=-20.0, hi=100.0)
        F = r.num(st, "force", f"{key}.force", default=Fprev)
        inc = r.num(st, "increments", f"{key}.increments", default=1, kind=int, lo=1, hi=100000)
        time = r.num(st, "time", f"{key}.time", default=0.0, lo=0.0)
        rate = r.num(st, "force_rate", f"{key}.force_rate", default=0.0, lo=0.0)
        until = r.string(st, "until", f"{key}.until", default="end", choices=("end", "rupture"))
        if (F != 0.0 or rate > 0.0) and not effects.force:
            raise r.fail(f"{key}.force", "a force is applied but effects.force is false")
        if until == "rupture":
            if rate <= 0.0:
                raise r.fail(f"{key}.force_rate", "until = 'rupture' needs a force_rate > 0")
            if "force" in st:
                raise r.fail(f"{key}.force", "a ramp to rupture sets the force by force_rate (leave force out)")
            if T != Tprev:
                raise r.fail(f"{key}.T", f"a ramp to rupture holds T (here {Tprev:g} C): change T in a step before it")
            if not effects.finite_extensibility:
                raise r.fail(f"{key}.until", "Gaussian chains (finite_extensibility = false) never reach rupture_x")
            if q != len(steps_raw) - 1:
                raise r.fail(f"{key}.until", "a ramp to rupture ends the protocol: it must be the last step")
        elif rate > 0.0:
            raise r.fail(f"{key}.force_rate", "a force_rate needs until = 'rupture'")
        if effects.dynamics:
            if "increments" in st:
                raise r.fail(f"{key}.increments", "with dynamics the time steps come from solver.stepping "
                             "(dt or dt_tol), not increments")
            if time <= 0.0 and until == "end":
                raise r.fail(f"{key}.time", "with dynamics every step needs a duration time > 0")
        elif "time" in st:
            raise r.fail(f"{key}.time", "a duration needs effects.dynamics = true (quasi-static steps have none)")
        if effects.dynamics and 0.0 < time <= 1e-9 * (t_prev + time):
            raise r.fail(f"{key}.time", f"time = {time:g} is too short to resolve after t = {t_prev:g} (less than "
                         "1e-9 of the time elapsed)")
        steps.append(Step(T, F, inc, time, rate, until))
        Tprev, Fprev = T, F
        t_prev += time
    for name, m in materials.items():
        T_low = min([T_init] + [s.T for s in steps])
        if T_low + m.T0 <= 0.0:
            raise r.fail(f"materials.{name}.T0", f"T + T0 must be > 0 (an absolute temperature): T0 = {m.T0:g} at "
                         f"T = {T_low:g} C")
    return T_init, initial, rupture_x, steps


def _rupture_volume(raw: dict, r: _Reader, size: float) -> tuple[str, float | None]:
    """protocol.rupture_average ("volume": the rms chain extension over cubes of side
    protocol.rupture_length, an integer multiple of grid.size, default one cell; "point": the
    largest at any evaluation point, mesh-dependent)."""
    pr = raw.get("protocol", {})
    avg = r.string(pr, "rupture_average", "protocol.rupture_average", default=RUPTURE_AVERAGE,
                   choices=("volume", "point"))
    if "rupture_length" not in pr:
        return avg, None
    if avg == "point":
        raise r.fail("protocol.rupture_length", "an averaging length needs rupture_average = 'volume'")
    L = r.num(pr, "rupture_length", "protocol.rupture_length", lo=0.0, lo_open=True)
    m = L / size
    if abs(m - round(m)) > 1e-9 * max(m, 1.0) or round(m) < 1:
        raise r.fail("protocol.rupture_length", f"must be a whole number of lattice cells (grid.size = {size:g}), "
                     f"got {L:g}")
    return avg, float(round(m) * size)


def _boundary(raw: dict, r: _Reader, sc: Scene, effects: Effects) -> tuple[list[FixSet], list[ForceSet]]:
    bd = _section(raw, "boundary", r)
    r.keys(bd, "boundary", {"fix", "force"})
    used = sc.used_nodes_mask()
    fixes: list[FixSet] = []
    forces: list[ForceSet] = []
    fixed = np.zeros((used.size, 3), dtype=bool)
    for q, fx in enumerate(r.array(bd, "fix", "boundary.fix")):
        key = f"boundary.fix[{q}]"
        fx = r.table(fx, key)
        r.keys(fx, key, {"nodes", "dofs"})
        nodes = _node_set(fx, key, sc, used, r)
        dofs = fx.get("dofs", ["x", "y", "z"])
        if not (isinstance(dofs, list) and dofs and all(isinstance(d, str) and d in AXES for d in dofs)):
            raise r.fail(f"{key}.dofs", f"must be a non-empty list of 'x', 'y', 'z', got {dofs!r}")
        fs = FixSet(nodes, tuple(sorted({AXES[d] for d in dofs})))
        sub = fixed[np.ix_(nodes, fs.dofs)]
        if sub.all():
            raise r.fail(key, "fixes nothing new: every one of its dofs is already fixed by an earlier "
                         "[[boundary.fix]]")
        fixed[np.ix_(nodes, fs.dofs)] = True
        fixes.append(fs)
    if fixed[used.ravel()].all():
        raise r.fail("boundary.fix", "fixes every dof of every node: nothing can move")
    for q, fc in enumerate(r.array(bd, "force", "boundary.force")):
        key = f"boundary.force[{q}]"
        fc = r.table(fc, key)
        r.keys(fc, key, {"nodes", "total", "unit"})
        if not effects.force:
            raise r.fail(key, "a force set is given but effects.force is false")
        nodes = _node_set(fc, key, sc, used, r)
        tot = fc.get("total")
        if not (isinstance(tot, list) and len(tot) == 3
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in tot)):
            raise r.fail(f"{key}.total", f"must be a vector [Fx, Fy, Fz], got {tot!r}")
        if not all(math.isfinite(v) for v in tot):
            raise r.fail(f"{key}.total", f"must be finite, got {tot!r}")
        if not any(v != 0.0 for v in tot):
            raise r.fail(f"{key}.total", "is the zero vector (no force)")
        unit = r.string(fc, "unit", f"{key}.unit", default="element", choices=("element", "face"))
        total = np.asarray(tot, dtype=float)
        for f in fixes:
            both = np.intersect1d(f.nodes, nodes)
            clash = [d for d in f.dofs if total[d] != 0.0]
            if both.size and clash:
                i, j, k = sc.node_ijk(both[0])
                raise r.fail(f"{key}.nodes", f"node ({i}, {j}, {k}) is fixed in {'xyz'[clash[0]]} and loaded in "
                             "that direction (the load would do nothing)")
        forces.append(ForceSet(nodes, total, unit))
    if effects.force and not forces:
        raise r.fail("boundary.force", "effects.force is true but no force set is given")
    if forces and not any(s.force != 0.0 or s.until == "rupture" for s in sc.steps):
        raise r.fail("boundary.force", "force sets are given but no protocol step applies them (force = 0 in every "
                     "step, no ramp to rupture)")
    return fixes, forces


DYNAMICS_KEYS = ("dt", "dt_init", "dt_tol", "dt_max", "max_steps")


def given_settings(scene: Scene, solver: str | None = None, overrides: dict | None = None,
                   stepping: dict | None = None) -> set[str]:
    """The setting keys set explicitly: in the scene's [solver.*] tables, or as overrides of
    ``solver``'s settings and of the stepping (``solver.stepping.dt``, ...)."""
    sv = scene.raw.get("solver", {}) if isinstance(scene.raw.get("solver", {}), dict) else {}
    given = {f"solver.{t}.{k}" for t in ("glsm", "fem", "stepping") for k in sv.get(t, {})}
    given |= {f"solver.{solver}.{k}" for k, v in (overrides or {}).items() if v is not None}
    return given | {f"solver.stepping.{k}" for k, v in (stepping or {}).items() if v is not None}


def check_settings(scene: Scene, stepping: Stepping, given: set[str] | frozenset = frozenset()) -> None:
    """Settings that cannot work with ``scene`` or mean nothing in it: SettingError naming the
    key.  ``given``: the keys set explicitly (``solver.stepping.dt``, ...), in the scene or on
    the command line; a default that does nothing here is no error, a value set for nothing is."""
    st = stepping

    def key(k: str) -> str:
        return f"{Stepping.table}.{k}"

    rupture = any(s.until == "rupture" for s in scene.steps)
    if not scene.effects.dynamics:
        for k in DYNAMICS_KEYS:
            if key(k) in given:
                raise SettingError(key(k), "means nothing without effects.dynamics = true (quasi-static steps have "
                                   "no time steps)")
        if "solver.glsm.integrator" in given:
            raise SettingError("solver.glsm.integrator", "means nothing without effects.dynamics = true")
    else:
        if key("max_increments") in given:
            raise SettingError(key("max_increments"), "means nothing with dynamics (it bounds a quasi-static "
                               "ramp; use max_steps)")
        if st.dt > 0.0:
            for k in ("dt_tol", "dt_init", "dt_max"):
                if key(k) in given:
                    raise SettingError(key(k), f"means nothing with a fixed time step (dt = {st.dt:g})")
            for q, step in enumerate(scene.steps):
                if step.time > 0.0 and step.time / st.dt > st.max_steps:
                    raise SettingError(key("dt"), f"dt = {st.dt:g} needs {math.ceil(step.time / st.dt)} time steps "
                                       f"for protocol.step[{q}] (time = {step.time:g}), more than max_steps = "
                                       f"{st.max_steps}")
        elif 0.0 < st.dt_max < st.dt_init:
            raise SettingError(key("dt_init"), f"dt_init = {st.dt_init:g} is larger than dt_max = {st.dt_max:g}")
    if not rupture:
        for k in ("rupture_xtol", "max_increments"):
            if key(k) in given:
                raise SettingError(key(k), "means nothing without a protocol step until = 'rupture'")
    elif st.rupture_xtol >= scene.rupture_x:
        raise SettingError(key("rupture_xtol"), f"must be smaller than protocol.rupture_x = {scene.rupture_x:g} "
                           f"(the rupture is located in [rupture_x - rupture_xtol, rupture_x]), got "
                           f"{st.rupture_xtol:g}")


def _solvers(raw: dict, r: _Reader) -> tuple[GlsmSettings, FemSettings, Stepping]:
    sv = _section(raw, "solver", r)
    r.keys(sv, "solver", {"glsm", "fem", "stepping"})
    glsm = r.settings(GlsmSettings, r.table(sv.get("glsm", {}), "solver.glsm"))
    fem = r.settings(FemSettings, r.table(sv.get("fem", {}), "solver.fem"))
    stepping = r.settings(Stepping, r.table(sv.get("stepping", {}), "solver.stepping"))
    return glsm, fem, stepping  # type: ignore[return-value]


def _outputs(raw: dict, r: _Reader) -> dict[str, Any]:
    out = _section(raw, "outputs", r)
    r.keys(out, "outputs", {"vtu", "every"})
    return {
        "vtu": r.boolean(out, "vtu", "outputs.vtu", True),
        "every": r.num(out, "every", "outputs.every", 1, int, 1),
    }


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
            if not isinstance(f, str):
                raise r.fail(f"{key}.nodes.face", f"must be one face name (one of {', '.join(FACES)}), "
                             f"got {type(f).__name__} {short(f)}")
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
