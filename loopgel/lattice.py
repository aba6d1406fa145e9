"""The sample as both solvers see it: nodes, 8-node hexahedra, materials, the initial
(stress-free) state, boundary conditions and nodal loads.  No solver code here.

Initial state (docs/model.md, section 6): with ``protocol.initial = "stress_free"``
(the default) the lattice of spacing ``grid.size`` *is* the equilibrium state at
T_init, and each element's as-prepared reference is that lattice shrunk by
``pre[e] = lam_m(T_init)``, the isotropic free-swelling stretch of its material.  With
``"as_prepared"`` every pre = 1: the lattice is the as-prepared state and the solvers
first equilibrate at T_init.

Element node order (VTK_HEXAHEDRON): the bottom face (k) counter-clockwise
(0,0,0) (1,0,0) (1,1,0) (0,1,0), then the top face (k+1) likewise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from loopgel.analytic import isotropic_roots
from loopgel.energy import GelLaw
from loopgel.errors import SceneError
from loopgel.scene import Scene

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
        """As-prepared polymer fraction phi0 (1 + l/n) of every element's material (E,)."""
        return np.array([law.mat.phi0_eff for law in self.laws])[self.cell_mat]

    def reference_invariants(self, I1_lat, J_lat, cells=None) -> tuple[np.ndarray, np.ndarray]:
        """(I1, J) relative to the as-prepared reference from lattice invariants of the
        elements ``cells`` (all if None; leading axis): I1 = pre^2 I1_lat, J = pre^3 J_lat."""
        pre = self.pre if cells is None else self.pre[cells]
        pre = pre.reshape(pre.shape + (1,) * (np.ndim(I1_lat) - 1))
        return pre**2 * np.asarray(I1_lat), pre**3 * np.asarray(J_lat)

    def n_max_cell(self) -> np.ndarray:
        """Kuhn segments N of every element's load-bearing chain (n + l with loops, n without;
        inf for Gaussian chains): the chain extension is x = lam_bar / sqrt(N)."""
        N = np.array([(law.mat.n + (law.mat.l if law.loops else 0.0)) if law.finite else np.inf
                      for law in self.laws])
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
    from loopgel.effects import Effects

    return Effects(loops=law.loops, finite_extensibility=law.finite)


def build_lattice(scene: Scene) -> Lattice:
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
    lat = Lattice(scene, X, cells, keep, cell_mat, used, laws, pre, pre_mat, fixed, loads, faces_out, point)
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
    N = np.array([(law.mat.n + (law.mat.l if law.loops else 0.0)) if law.finite else np.inf for law in lat.laws])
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
