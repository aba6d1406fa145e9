"""The GMRES + GAMG path's defaults (solver.fem.pc_reuse, solver.fem.inexact; docs/fem.md "Linear
solvers"): the kept preconditioner and the inexact Newton steps land on the equilibrium of the exact
solver (MUMPS) and of the previous GAMG setting (a new preconditioner per Jacobian, GMRES rtol 1e-8)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from helpers import solve  # noqa: E402
from test_fem import _small_bilayer  # noqa: E402

from loopgel.core.scene import parse_scene  # noqa: E402

pytestmark = pytest.mark.fem


def test_gamg_defaults_land_on_the_exact_solvers_equilibrium():
    """6x2x2 bilayer at refine 2 (975 dofs), 30 -> 24 -> 18 C in 6 increments.  Every variant stops on
    the same Newton test (max |R_free| < 1e-9 c0v0 h^2), so the equilibria agree to what that test
    resolves: 1e-7 of the size (as GAMG against MUMPS in test_fem); the default must also build fewer
    GAMG preconditioners than Jacobians (the reuse is on) and not add Newton iterations beyond one
    per protocol step (the inexact steps keep the rate)."""
    sc = parse_scene(_small_bilayer())
    lu = solve("fem", sc, refine=2, linear="mumps")
    new = solve("fem", sc, refine=2, linear="gamg")
    old = solve("fem", sc, refine=2, linear="gamg", pc_reuse=0.0, inexact=False)
    assert sc.fem.pc_reuse > 0.0 and sc.fem.inexact  # the defaults
    size = float(np.max(lu.lattice.extent(lu.x)))
    for s in (new, old):
        assert s.info["linear"] == "gamg"
        assert np.max(np.abs(s.x - lu.x)) / size < 1e-7
        for a, b in zip(s.snapshots, lu.snapshots):
            assert a.T == b.T and np.max(np.abs(a.x - b.x)) / size < 1e-7
    assert old.info["pc_builds"] == old.info["newton_total"]  # one hierarchy per Jacobian
    assert new.info["pc_builds"] < new.info["newton_total"] / 2
    assert new.info["newton_total"] <= old.info["newton_total"] + len(sc.steps)
    assert new.info["linear_its"] < old.info["linear_its"]  # the inexact steps ask GMRES for less


# --- GAMG set up for large-deformation elasticity (fem.linear) ---------------------------------------------
def strip(nx: int, ny: int = 2, nz: int = 2, dT: float = 0.05, increments: int = 1) -> dict:
    """A thin bilayer strip nx x ny x nz (loops in the bottom half), equilibrated at 30 C and cooled by dT
    (issue 26's 60x4x4 strip, shorter): it bends; the mid-plane x = nx/2 fixed in x, one node line pinned."""
    i = nx // 2
    return {"name": "strip", "grid": {"elements": [nx, ny, nz], "size": 1.0},
            "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
            "layout": {"default": "plain", "region": [{"k": [0, nz // 2 - 1] if nz > 2 else 0, "material": "loops"}]},
            "effects": {"loops": True, "finite_extensibility": True},
            "protocol": {"T_init": 30.0, "initial": "stress_free",
                         "step": [{"T": 30.0 - dT, "increments": increments}]},
            "boundary": {"fix": [{"nodes": {"i": i}, "dofs": ["x"]},
                                 {"nodes": {"i": i, "j": 0, "k": 0}, "dofs": ["y", "z"]},
                                 {"nodes": {"i": i, "j": ny, "k": 0}, "dofs": ["z"]}]}}


def test_gamg_options_are_the_elasticity_setup():
    """GMRES + smoothed aggregation with Chebyshev/Jacobi smoothing on every level and a coarse limit
    (the FEniCS performance tests' elasticity options); the matrix GAMG aggregates has block size 3 (one
    node, three displacement components)."""
    from loopgel.fem.api import make_problem
    from loopgel.fem.linear import GAMG_COARSE_EQ, linear_options

    o = linear_options("gamg")
    assert (o["ksp_type"], o["pc_type"], o["pc_gamg_type"]) == ("gmres", "gamg", "agg")
    assert (o["mg_levels_ksp_type"], o["mg_levels_pc_type"]) == ("chebyshev", "jacobi")
    assert o["pc_gamg_coarse_eq_limit"] == GAMG_COARSE_EQ > 50
    sc = parse_scene(strip(4))
    pb = make_problem(sc, sc.fem.replace(linear="gamg"))
    assert pb.A.getBlockSize() == 3


@pytest.mark.parametrize("degree", [1, 2])
def test_near_nullspace_is_rigid_at_the_current_configuration(degree):
    """A free strip (no Dirichlet condition) in its stress-free state turned by a finite rotation (1 rad
    about x, then z): the tangent annihilates the six rigid-body modes taken at the current configuration
    X + u to round-off (|A m| / (|A| |m|) ~ eps), while the infinitesimal rotations about the reference
    coordinates X are not in its kernel any more (~1e-3: a wrong near-nullspace for GAMG)."""
    from loopgel.fem import compat
    from loopgel.fem.api import make_problem
    from loopgel.fem.linear import rigid_body_modes

    raw = strip(6)
    raw.pop("boundary")
    sc = parse_scene(raw)
    pb = make_problem(sc, sc.fem.replace(linear="gamg", degree=degree))
    assert pb.residual_scaled(30.0, 0.0) < 1e-10  # stress-free
    X = pb.V.tabulate_dof_coordinates()[:, :3]
    c, s = np.cos(1.0), np.sin(1.0)
    Q = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    pb.u.x.array[:] = (X @ Q.T - X).ravel()
    assert pb.residual_scaled(30.0, 0.0) < 1e-10  # still stress-free: a rigid motion
    x = compat.petsc_vec(pb.u).copy()
    pb._J(None, x, pb.A, pb.A)

    def defect(u):
        vs = rigid_body_modes(pb.V, u, pb.b, pb.comm).getVecs()
        y = vs[0].duplicate()
        out = []
        for v in vs:
            pb.A.mult(v, y)
            out.append(y.norm() / (pb.A.norm() * v.norm()))
        return np.array(out)

    cur, ref = defect(pb.u), defect(None)
    eps = np.finfo(float).eps
    assert np.all(cur < 1e3 * eps)
    assert np.all(ref[:3] < 1e3 * eps) and np.all(ref[3:] > 1e-4)  # translations are rigid either way


def test_gmres_iterations_are_recorded_per_newton_step():
    """Every GAMG step's record carries the GMRES iterations of each of its Newton steps; they add up to
    the solution's linear_its; the preconditioner is kept across the Newton steps (solver.fem.pc_reuse)."""
    sc = parse_scene(strip(8, increments=2))
    s = solve("fem", sc, refine=2, linear="gamg")
    its = [r.extra["gmres_its"] for r in s.records if r.kind == "increment"]
    assert len(its) == 2 and all(r.extra["linear"] == "gamg" for r in s.records)
    assert [len(i) for i in its] == [r.iterations for r in s.records if r.kind == "increment"]
    assert sum(map(sum, its)) == s.info["linear_its"] and all(i > 0 for ii in its for i in ii)
    assert s.info["linear_fallbacks"] == 0 and s.info["pc_builds"] < s.info["newton_total"]


# --- a failed GAMG solve redone with MUMPS (issue 26) -------------------------------------------------------
FAIL_GMRES = {"gel_ksp_max_it": "2"}  # GMRES cannot converge in 2 iterations: every GAMG solve fails (-3)


@pytest.fixture
def gmres_fails():
    """GMRES + GAMG limited to 2 iterations for the test (the PETSc option removed after it), set as the
    user's option (an earlier problem in this process set the key as its own default)."""
    from petsc4py import PETSc

    from loopgel.fem.linear import DefaultOptions

    o = PETSc.Options()
    for k, v in FAIL_GMRES.items():
        DefaultOptions.ours.discard(k)
        o[k] = v
    yield
    for k in FAIL_GMRES:
        o.delValue(k)


@pytest.mark.parametrize("refine,degree,nx", [(3, 1, 16), (1, 2, 24)])
def test_failed_gamg_solve_is_redone_with_mumps_on_a_thin_strip(gmres_fails, refine, degree, nx):
    """A thin strip cooled 30 -> 29.95 C at Q1 k = 3 (7 203 dofs: ``auto`` takes GAMG there) and Q2 k = 1,
    GAMG forced to fail (GMRES limited to 2 iterations): every solve is redone with MUMPS from the same
    start, no step is cut, the fallback is in each step's record, and the bend is MUMPS's to the Newton
    test's accuracy (1e-6 relative, far inside the issue's 1 %).  After FALLBACK_STICKY fallbacks the run
    stays on MUMPS."""
    from loopgel.compare.measures import bending_angle
    from loopgel.fem.linear import FALLBACK_STICKY

    sc = parse_scene(strip(nx, increments=4))
    lin = "auto" if degree == 1 else "gamg"
    s = solve("fem", sc, refine=refine, degree=degree, linear=lin)
    ref = solve("fem", sc, refine=refine, degree=degree, linear="mumps")
    assert s.info["linear"] == "gamg" and ref.info["linear"] == "mumps"
    inc = [r for r in s.records if r.kind == "increment"]
    assert len(inc) == 4 and all(r.cuts == 0 for r in inc)
    fell = [r for r in inc if "linear_fallback" in r.extra]
    assert len(fell) == FALLBACK_STICKY and all(r.extra["linear"] == "mumps" for r in inc)
    assert all(r.extra["linear_fallback"].startswith("SNES reason -3, DIVERGED_ITS") for r in fell)
    assert s.info["linear_fallbacks"] == FALLBACK_STICKY and s.info["linear_final"] == "mumps"
    a, b = bending_angle(s.lattice, s.x), bending_angle(ref.lattice, ref.x)
    assert b > 0 and abs(a - b) <= 1e-6 * abs(b)


@pytest.mark.mpi
def test_failed_gamg_solve_is_redone_with_mumps_under_mpirun(tmp_path):
    """The same under ``mpirun -n 2`` through the command line (``--linear auto``, Q1 k = 3): exit 0, the
    fallback in steps.json, the bend of a serial MUMPS run."""
    import json
    import os
    import subprocess
    import sys

    from helpers import ROOT

    from loopgel.compare.measures import bending_angle
    from loopgel.fem import compat

    launcher = compat.mpiexec_command(sys.executable)
    if launcher is None:
        pytest.skip("no mpirun/mpiexec")
    from test_fem import _vtu_x

    from loopgel.core.lattice import build_lattice

    nx = 16
    text = STRIP_TOML.format(nx=nx, i=nx // 2)
    scene = tmp_path / "strip.toml"
    scene.write_text(text)
    env = dict(os.environ, PYTHONHASHSEED="0", OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    cmd = [*launcher, "-n", "2", sys.executable, "-m", "loopgel", "run", "--solver", "fem", str(scene), "--refine", "3",
           "--linear", "auto", "--petsc", "-ksp_max_it 2", "--out", str(tmp_path / "mpi"), "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((tmp_path / "mpi" / "result.json").read_text())
    assert res["fem"]["ranks"] == 2 and res["fem"]["linear"] == "gamg" and res["fem"]["linear_fallbacks"] == 1
    steps = json.loads((tmp_path / "mpi" / "steps.json").read_text())["steps"]
    inc = [st for st in steps if st["kind"] == "increment"]
    assert len(inc) == 1 and inc[0]["cuts"] == 0 and inc[0]["extra"]["linear_fallback"].startswith("SNES reason -3")
    import tomllib

    sc = parse_scene(tomllib.loads(text))
    ref = solve("fem", sc, refine=3, linear="mumps")
    a = bending_angle(build_lattice(sc), _vtu_x(tmp_path / "mpi" / "step_000.vtu"))
    b = bending_angle(ref.lattice, ref.x)
    assert b > 0 and abs(a - b) <= 1e-6 * abs(b)


STRIP_TOML = """name = "strip"
[grid]
elements = [{nx}, 2, 2]
size = 1.0
[materials.plain]
l = 0
[materials.loops]
l = 5
[layout]
default = "plain"
[[layout.region]]
k = 0
material = "loops"
[effects]
loops = true
finite_extensibility = true
[protocol]
T_init = 30.0
initial = "stress_free"
[[protocol.step]]
T = 29.95
increments = 1
[[boundary.fix]]
nodes = {{ i = {i} }}
dofs = ["x"]
[[boundary.fix]]
nodes = {{ i = {i}, j = 0, k = 0 }}
dofs = ["y", "z"]
[[boundary.fix]]
nodes = {{ i = {i}, j = 2, k = 0 }}
dofs = ["z"]
"""


def test_auto_takes_gamg_from_the_measured_crossover_at_both_degrees():
    """solver.fem.linear = "auto" (docs/fem.md "Crossover re-measured"): PETSc's LU in serial below
    LU_MAX_DOFS, MUMPS there under MPI, GMRES + GAMG from GAMG_MIN_DOFS on at Q1 and Q2 (the bilayer's
    Q2 k = 1, 7 215 dofs, and issue 26's strips: 29 403 dofs at Q2 k = 1, 91 767 at Q1 k = 3)."""
    from loopgel.fem.problem import GAMG_MIN_DOFS, LU_MAX_DOFS, linear_solver

    assert GAMG_MIN_DOFS[2] <= 7215 and GAMG_MIN_DOFS[1] <= 7215
    for dofs, degree in ((7215, 1), (7215, 2), (29403, 2), (91767, 1)):
        assert linear_solver("auto", dofs, degree) == "gamg" == linear_solver("auto", dofs, degree, ranks=2)
    assert linear_solver("auto", LU_MAX_DOFS - 1, 2) == "lu"
    assert linear_solver("auto", min(GAMG_MIN_DOFS.values()) - 1, 2, ranks=2) == "mumps"
