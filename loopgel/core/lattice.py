"""The sample as both solvers see it: nodes, 8-node hexahedra, materials, the initial
(stress-free) state, boundary conditions and nodal loads.  No solver code here.

Initial state (docs/model.md, section 6): with ``protocol.initial = "stress_free"``
(the default) the lattice of spacing ``grid.size`` *is* the equilibrium state at
T_init, and each element's as-prepared reference is that lattice shrunk by
``pre[e] = lam_m(T_init)``, the isotropic free-swelling stretch of its material.  With
``"as_prepared"`` every pre = 1: the lattice is the as-prepared state and the solvers
first equilibrate at T_init.

Loop fraction (docs/model.md section 10): ``build_lattice(scene, frac=f)`` gives every kept element
its own loop fraction f in [0, 1] between the scene's plain and loop materials
(:class:`loopgel.core.energy.FractionLaw`); its stress-free start is then the free-swelling stretch
pre(f) of that mixture at T_init (:func:`fraction_stretch`, with dpre/df for gradients).

Element node order (VTK_HEXAHEDRON): the bottom face (k) counter-clockwise
(0,0,0) (1,0,0) (1,1,0) (0,1,0), then the top face (k+1) likewise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from loopgel.core.analytic import isotropic_roots
from loopgel.core.effects import Effects
from loopgel.core.energy import FractionLaw, GelLaw
from loopgel.core.errors import SceneError
from loopgel.core.scene import Scene

HEX_OFFSETS = np.array(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=np.int64
)


# local node numbers of the two hexahedron faces normal to each axis (VTK order)
HEX_FACES = {0: ([0, 3, 7, 4], [1, 2, 6, 5]), 1: ([0, 1, 5, 4], [3, 2, 6, 7]), 2: ([0, 1, 2, 3], [4, 5, 6, 7])}


@dataclass
class Lattice:
    """Compact (hole-free) numbering of the kept elements and their nodes."""

    scene: Scene
    X: np.ndarray  # (N, 3) initial node positions (lattice)
    cells: np.ndarray  # (E, 8) node indices into X
    cell_ijk: np.ndarray  # (E, 3) element lattice indices
    cell_mat: np.ndarray  # (E,) material index into scene.material_names
    lattice_node: np.ndarray  # (N,) flat lattice node id of each node
    laws: list[GelLaw]
    pre: np.ndarray  # (E,) initial stretch of each element's reference (1 for as_prepared)
    pre_mat: np.ndarray  # (M,) the same per material
    fixed: np.ndarray  # (N, 3) bool: constrained displacement components
    load_dirs: np.ndarray  # (N, 3) nodal force per unit protocol force factor (units kBT/v0 * length^2)
    # the same loads as tractions where a force set covers whole element faces: per set, the
    # faces (nf, 4) (node indices) and the dead traction per unit lattice area (3,) whose
    # consistent Q1 nodal loads they are; ``point_loads`` (N, 3) the sets without whole faces
    load_faces: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    point_loads: np.ndarray | None = None
    frac: np.ndarray | None = None  # (E,) loop fraction of every element (None: the materials as they are)
    frac_law: FractionLaw | None = None  # the loop material's law with loop fraction ``frac`` (E,)
    dpre_df: np.ndarray | None = None  # (E,) d pre / d f (stress-free start of a loop fraction)

    @property
    def n_nodes(self) -> int:
        return self.X.shape[0]

    @property
    def n_cells(self) -> int:
        return self.cells.shape[0]

    @property
    def size(self) -> float:
        return self.scene.size

    def ref_volume(self) -> np.ndarray:
        """Reference (as-prepared) volume of every element, (size/pre)^3."""
        return (self.size / self.pre) ** 3

    @property
    def phi0_cell(self) -> np.ndarray:
        """As-prepared polymer fraction phi0 (1 + l/n) of every element's material (E,)
        (phi0 (1 + f l/n) with a loop fraction f)."""
        if self.frac_law is not None:
            return np.asarray(self.frac_law.phi0_eff, dtype=float)
        return np.array([law.mat.phi0_eff for law in self.laws])[self.cell_mat]

    def reference_invariants(self, I1_lat, J_lat, cells=None) -> tuple[np.ndarray, np.ndarray]:
        """(I1, J) relative to the as-prepared reference from lattice invariants of the
        elements ``cells`` (all if None; leading axis): I1 = pre^2 I1_lat, J = pre^3 J_lat."""
        pre = self.pre if cells is None else self.pre[cells]
        pre = pre.reshape(pre.shape + (1,) * (np.ndim(I1_lat) - 1))
        return pre**2 * np.asarray(I1_lat), pre**3 * np.asarray(J_lat)

    def n_max_cell(self) -> np.ndarray:
        """Kuhn segments N of every element's load-bearing chain (n + l with loops, n without;
        inf for Gaussian chains): the chain extension is x = lam_bar / sqrt(N).  With a loop fraction
        f < 1 the plain share of the chains (n segments) bears the largest extension: N = n + l only
        where f = 1."""
        if self.frac_law is not None:
            m = self.frac_law.mat
            if not self.frac_law.finite:
                return np.full(self.n_cells, np.inf)
            return np.where(self.frac >= 1.0, m.n + m.l, m.n)
        N = np.array([law.n_max if law.finite else np.inf for law in self.laws])
        return N[self.cell_mat]

    def extent(self, x: np.ndarray) -> np.ndarray:
        return x.max(axis=0) - x.min(axis=0)


def initial_stretch(scene: Scene, law: GelLaw, name: str = "") -> float:
    """lam_m(T_init): the free-swelling stretch of a material at the initial temperature.

    The swollen (largest) stable root where eq. (11) has several.  A material without a stable
    free-swelling state at T_init raises SceneError naming it."""
    roots = [r for r in isotropic_roots(scene.T_init, law.mat, _effects_of(law)) if r.stable]
    if not roots:
        raise SceneError(scene.path, f"materials.{name}" if name else "materials",
                         f"has no stable free-swelling state at T_init = {scene.T_init:g} C (eq. 11 has no stable "
                         "root between phi = 1 and full chain extension)")
    if scene.initial == "as_prepared":
        return 1.0
    return roots[-1].lam


def _effects_of(law: GelLaw):
    return Effects(loops=law.loops, finite_extensibility=law.finite)


def fraction_pair(scene: Scene, loops: str | None = None) -> tuple[int, int]:
    """(plain, loop) material indices for a loop fraction: the scene's material without loops and
    the one with loops (``loops`` names it when several have l > 0).  The two must agree in every
    parameter but l and the loop-only ones (K, gamma0, kr0), so that f mixes exactly the two
    materials (docs/model.md section 10).  One SceneError otherwise."""
    names = scene.material_names
    key = "materials"
    if not scene.effects.loops:
        raise SceneError(scene.path, "effects.loops", "a loop fraction needs loops = true")
    plain = [q for q, n in enumerate(names) if not scene.materials[n].has_loops]
    looped = [q for q, n in enumerate(names) if scene.materials[n].has_loops]
    if loops is not None:
        if loops not in names or not scene.materials[loops].has_loops:
            raise SceneError(scene.path, key, f"no material {loops!r} with loops (l > 0) for the loop fraction")
        looped = [names.index(loops)]
    if len(plain) != 1 or len(looped) != 1:
        raise SceneError(scene.path, key, "a loop fraction needs exactly one material without loops (l = 0) and one "
                         f"with loops (l > 0); this scene has {len(plain)} and {len(looped)}")
    a, b = scene.materials[names[plain[0]]], scene.materials[names[looped[0]]]
    for name in a.field_names():
        if name in ("l", "K", "gamma0", "kr0"):
            continue
        if getattr(a, name) != getattr(b, name):
            raise SceneError(scene.path, f"materials.{names[looped[0]]}.{name}",
                             f"differs from materials.{names[plain[0]]}.{name} ({getattr(b, name):g} against "
                             f"{getattr(a, name):g}): a loop fraction mixes two materials that differ only in l")
    return plain[0], looped[0]


def fraction_stretch(scene: Scene, law: GelLaw, frac, ngrid: int = 240) -> tuple[np.ndarray, np.ndarray]:
    """(pre, dpre/df) per element: the isotropic free-swelling stretch at T_init of the loop fraction
    ``frac`` of the loop material ``law`` (the largest stable root of eq. 11, as
    :func:`initial_stretch`), and its derivative by the implicit function theorem on the isotropic
    stress s(lam, f) = 0: dpre/df = -(ds/df)/(ds/dlam) (ds/df analytic, ds/dlam by central
    differences).  All ones and zeros for ``protocol.initial = "as_prepared"``."""
    f = np.asarray(frac, dtype=float)
    if scene.initial == "as_prepared":
        return np.ones_like(f), np.zeros_like(f)
    m = law.mat
    T = scene.T_init
    lo = (m.phi0 * (1.0 + f * m.l / m.n)) ** (1.0 / 3.0) * (1.0 + 1e-9)
    if law.finite:
        hi = np.sqrt(np.where(f >= 1.0, m.n + m.l, m.n)) * (1.0 - 1e-9)
    else:
        hi = np.full_like(f, 20.0)

    def s(lam, fr):
        fl = FractionLaw.bound(law, fr)
        lam = np.asarray(lam, dtype=float)
        return fl.principal_stress(np.stack([lam, lam, lam], axis=-1), T)[..., 0]

    t = np.linspace(0.0, 1.0, ngrid)
    grid = lo[:, None] * (hi / lo)[:, None] ** t[None, :]  # (E, G), geometric
    sg = s(grid.ravel(), np.repeat(f, ngrid)).reshape(grid.shape)
    up = (sg[:, :-1] < 0.0) & (sg[:, 1:] > 0.0)  # stable crossings (ds/dlam > 0)
    if not np.all(up.any(axis=1)):
        bad = int(np.flatnonzero(~up.any(axis=1))[0])
        raise SceneError(scene.path, "materials", f"the loop fraction f = {f[bad]:.4g} has no stable free-swelling "
                         f"state at T_init = {T:g} C (no stress-free start)")
    i = (up.shape[1] - 1) - np.argmax(up[:, ::-1], axis=1)  # the largest stable root
    r = np.arange(f.size)
    a, b = grid[r, i], grid[r, i + 1]
    sa, sb = sg[r, i], sg[r, i + 1]
    side = np.zeros(f.size, dtype=int)
    for _ in range(100):  # Illinois regula falsi, vectorised; then Newton polishes
        c = b - sb * (b - a) / (sb - sa)
        c = np.where(np.isfinite(c) & (c > a) & (c < b), c, 0.5 * (a + b))
        sc = s(c, f)
        left = sc < 0.0  # the root lies in (c, b)
        sb = np.where(left & (side == 1), 0.5 * sb, sb)
        sa = np.where(~left & (side == -1), 0.5 * sa, sa)
        a, sa = np.where(left, c, a), np.where(left, sc, sa)
        b, sb = np.where(left, b, c), np.where(left, sb, sc)
        side = np.where(left, 1, -1)
        if np.all(b - a <= 1e-12 * b):
            break
    lam = 0.5 * (a + b)
    for _ in range(2):
        h = 1e-7 * lam
        sl = s(lam, f)
        lam = lam - sl * (2.0 * h) / (s(lam + h, f) - s(lam - h, f))
    h = 1e-6 * lam
    ds_dlam = (s(lam + h, f) - s(lam - h, f)) / (2.0 * h)
    I1, J = 3.0 * lam**2, lam**3
    fl = FractionLaw.bound(law, f)
    da, db = fl.lattice_df(I1, J, T, law.pU_steady(I1), 1.0)
    ds_df = (2.0 / J) * da * lam**2 + db  # eq. (16), B = lam^2 I
    return lam, -ds_df / ds_dlam


def build_lattice(scene: Scene, frac=None, loops: str | None = None) -> Lattice:
    """The lattice of ``scene``; with ``frac`` (one loop fraction per kept element, in lattice
    order) every element mixes the scene's plain and loop materials (``loops`` names the latter
    when needed; :func:`fraction_pair`)."""
    nx, ny, nz = scene.shape
    NX, NY, NZ = scene.node_shape
    keep = np.argwhere(scene.element_material >= 0)  # (E, 3), lexicographic i, j, k
    cell_mat = scene.element_material[keep[:, 0], keep[:, 1], keep[:, 2]]
    corner = keep[:, None, :] + HEX_OFFSETS[None, :, :]  # (E, 8, 3)
    flat = (corner[..., 0] * NY + corner[..., 1]) * NZ + corner[..., 2]
    used = np.unique(flat)
    renum = np.full(NX * NY * NZ, -1, dtype=np.int64)
    renum[used] = np.arange(used.size)
    cells = renum[flat]
    ii, rem = np.divmod(used, NY * NZ)
    jj, kk = np.divmod(rem, NZ)
    X = np.stack([ii, jj, kk], axis=1).astype(float) * scene.size

    laws = [GelLaw.of(m, scene.effects) for m in scene.law_materials()]
    pre_mat = np.array([initial_stretch(scene, law, nm) for law, nm in zip(laws, scene.material_names)])
    pre = pre_mat[cell_mat]
    frac_law = dpre = None
    if frac is not None:
        ip, il = fraction_pair(scene, loops)
        frac = np.array(frac, dtype=float)
        if frac.shape != (keep.shape[0],) or not np.all(np.isfinite(frac)) or frac.min() < 0.0 or frac.max() > 1.0:
            raise SceneError(scene.path, "loop fraction", f"needs {keep.shape[0]} values in [0, 1] (one per kept "
                             f"element), got shape {frac.shape}")
        cell_mat = np.where(frac >= 0.5, il, ip)
        frac_law = FractionLaw.bound(laws[il], frac)
        pre, dpre = fraction_stretch(scene, laws[il], frac)

    fixed = np.zeros((used.size, 3), dtype=bool)
    for fs in scene.fixes:
        idx = renum[fs.nodes]
        for d in fs.dofs:
            fixed[idx, d] = True

    loads = np.zeros((used.size, 3))
    point = np.zeros((used.size, 3))
    faces_out: list[tuple[np.ndarray, np.ndarray]] = []
    c0v0 = laws[0].mat.c0v0
    for q, fs in enumerate(scene.forces):
        faces, face_pre = _loaded_faces(flat, fs, pre)
        if fs.unit == "element":
            F0 = c0v0 * scene.size**2
        elif faces.size:
            F0 = c0v0 * float(np.sum((scene.size / face_pre) ** 2))
        else:
            ax = "xyz"[int(np.argmax(np.abs(fs.total)))]
            raise SceneError(scene.path, f"boundary.force[{q}].unit",
                             f"'face' needs element faces normal to the force ({ax}) with all four nodes in the "
                             "set, and this node set holds none (use unit = 'element', or select a face)")
        total = fs.total * F0
        if faces.size:
            # a uniform traction over the faces (lattice area size^2 each); its consistent Q1
            # load gives each face's 4 nodes a quarter of the face's share
            t = total / (len(faces) * scene.size**2)
            cf = renum[faces]
            np.add.at(loads, cf.ravel(), np.tile(t * scene.size**2 / 4.0, (cf.size, 1)))
            faces_out.append((cf, t))
        else:
            idx = renum[fs.nodes]
            np.add.at(point, idx, np.tile(total / len(idx), (len(idx), 1)))
            np.add.at(loads, idx, np.tile(total / len(idx), (len(idx), 1)))
    _check_translation(scene, fixed, loads)
    lat = Lattice(scene, X, cells, keep, cell_mat, used, laws, pre, pre_mat, fixed, loads, faces_out, point,
                  frac=frac, frac_law=frac_law, dpre_df=dpre)
    _check_rupture_start(scene, lat)
    return lat


def _check_translation(scene: Scene, fixed: np.ndarray, loads: np.ndarray) -> None:
    """A net force along an axis in which no node is fixed has no equilibrium (the sample
    would translate for ever): SceneError.  (A free rotation under dead loads is fine: the
    sample turns until the loads' moment vanishes.)"""
    if not np.any(loads):
        return
    net = loads.sum(axis=0)
    scale = np.abs(loads).sum(axis=0).max()
    for d in range(3):
        if not fixed[:, d].any() and abs(net[d]) > 1e-9 * scale:
            ax = "xyz"[d]
            raise SceneError(scene.path, "boundary.fix",
                             f"no node is fixed in {ax}, but the force sets pull the sample along {ax} (net force "
                             f"{net[d] / (scene.size**2 * scene.law_materials()[0].c0v0):.4g} F0): there is no "
                             f"equilibrium; fix some node in {ax} or balance the forces")


def _check_rupture_start(scene: Scene, lat: Lattice) -> None:
    """A ramp to rupture must start below rupture_x: the chain extension x = pre / sqrt(N) of
    every material's initial (free-swelling) state (SceneError otherwise)."""
    if not any(s.until == "rupture" for s in scene.steps):
        return
    N = np.array([law.n_max if law.finite else np.inf for law in lat.laws])
    x0 = lat.pre_mat / np.sqrt(N)
    m = int(np.argmax(x0))
    if x0[m] >= scene.rupture_x:
        raise SceneError(scene.path, "protocol.rupture_x",
                         f"the chains of material {scene.material_names[m]!r} start at x = {x0[m]:.4g} >= rupture_x "
                         f"= {scene.rupture_x:g} (n = {lat.laws[m].mat.n:g}): the ramp would rupture before any load")


def check_protocol_states(scene: Scene) -> None:
    """Every material has a stable free-swelling state (eq. 11) at T_init and at the end
    temperature of every protocol step (SceneError naming the step otherwise): without one the
    gel has no equilibrium to go to (it collapses to phi -> 1 or swells to full chain extension)
    and no solver can follow.  About 30 ms per (T, material):
    ``loopgel check`` and ``loopgel run`` call it, the solvers do not."""
    laws = [GelLaw.of(m, scene.effects) for m in scene.law_materials()]
    seen: set[float] = set()
    for q, st in [(-1, None)] + list(enumerate(scene.steps)):
        T = scene.T_init if st is None else float(st.T)
        if T in seen:
            continue
        seen.add(T)
        for law, name in zip(laws, scene.material_names):
            if not [r for r in isotropic_roots(T, law.mat, _effects_of(law)) if r.stable]:
                where = "protocol.T_init" if st is None else f"protocol.step[{q}].T"
                raise SceneError(scene.path, where, f"material {name!r} has no stable free-swelling state at "
                                 f"T = {T:g} C (eq. 11 has no stable root between phi = 1 and full chain "
                                 "extension)")


def _loaded_faces(flat, fs, pre) -> tuple[np.ndarray, np.ndarray]:
    """The distinct element faces normal to the force's main axis whose four nodes all lie in
    the force set: (flat node ids (nf, 4), pre of an element owning each face (nf,))."""
    inset = np.isin(flat, fs.nodes)
    seen: dict[tuple, tuple[np.ndarray, float]] = {}
    for f in HEX_FACES[int(np.argmax(np.abs(fs.total)))]:
        on = np.flatnonzero(np.all(inset[:, f], axis=1))
        for e in on:
            row = flat[e, f]
            seen.setdefault(tuple(sorted(row.tolist())), (row, float(pre[e])))
    if not seen:
        return np.zeros((0, 4), dtype=np.int64), np.zeros(0)
    rows, pres = zip(*seen.values())
    return np.array(rows, dtype=np.int64), np.array(pres)
