"""The FEM solver (dolfinx): UFL law vs the numpy core, exact homogeneous states, the bilayer,
serial vs mpirun.  The first run compiles the forms (FFCx, ~1 min per law combination,
cached under $XDG_CACHE_HOME/fenics with PYTHONHASHSEED=0); later runs take seconds."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from fdcheck import assert_fd

# fem.compat imports the dolfinx-solver wheel's bootstrap (when present) before dolfinx
pytest.importorskip("loopgel.fem.compat")

import ufl  # noqa: E402
from helpers import lam_of, solve  # noqa: E402
from mpi4py import MPI  # noqa: E402

from loopgel.core.analytic import isotropic_roots, uniaxial  # noqa: E402
from loopgel.core.effects import Effects  # noqa: E402
from loopgel.core.energy import GelLaw  # noqa: E402
from loopgel.core.langevin import inverse_langevin as np_linv  # noqa: E402
from loopgel.core.params import Material  # noqa: E402
from loopgel.core.scene import load_scene, parse_scene  # noqa: E402
from loopgel.fem import compat  # noqa: E402
from loopgel.fem.energy import UflLaw, inverse_langevin  # noqa: E402
from loopgel.runner.run import run  # noqa: E402

pytestmark = pytest.mark.fem
ROOT = Path(__file__).resolve().parents[1]
CUBE = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]], float)


@pytest.fixture(scope="module")
def cube():
    return compat.create_hex_mesh(MPI.COMM_SELF, np.arange(8)[None, :], CUBE)


def _eval(msh, expr, pts):
    ex = compat.expression(expr, pts)
    return compat.eval_expression(ex, msh, np.array([0], dtype=np.int32)).reshape(pts.shape[0], -1)


def test_inverse_langevin_matches_numpy(cube):
    xs = np.concatenate([np.linspace(0.005, 0.99, 400), 1.0 - np.geomspace(1e-2, 1e-5, 60)])
    pts = np.zeros((xs.size, 3))
    pts[:, 0] = xs
    X = ufl.SpatialCoordinate(cube)
    got = _eval(cube, inverse_langevin(X[0]), pts)[:, 0]
    assert np.max(np.abs(got / np_linv(xs) - 1.0)) < 1e-9


@pytest.mark.parametrize(
    "mat,effects",
    [
        (Material(l=0.0), Effects()),
        (Material(l=5.0), Effects()),
        (Material(l=3.0), Effects(finite_extensibility=False)),
    ],
    ids=["fjc", "fjc_loops", "gaussian"],
)
def test_ufl_energy_and_derivatives_match_gellaw(cube, mat, effects):
    law = GelLaw.of(mat, effects)
    ul = UflLaw(law)
    rng = np.random.default_rng(1)
    pts = rng.uniform(0.0, 1.0, size=(40, 3))
    I1n = 2.0 + 9.5 * pts[:, 0]  # lam_bar 0.82 .. 1.96 < sqrt(n)
    Jn = 0.4 + 5.6 * pts[:, 1]
    pUn = pts[:, 2]
    T = 22.0
    X = ufl.SpatialCoordinate(cube)
    I1 = ufl.variable(2.0 + 9.5 * X[0])
    J = ufl.variable(0.4 + 5.6 * X[1])
    pU = X[2] if law.loops else 0.0
    W = ul.energy(I1, J, T, pU)
    vals = _eval(cube, ufl.as_vector([W, ufl.diff(W, I1), ufl.diff(W, J), ul.pU(I1)]), pts)
    pUw = pUn if law.loops else 0.0
    ref_W = law.energy(I1n, Jn, T, pUw)
    ref_1 = law.dI1(I1n, pUw)
    ref_J = law.dJ(Jn, T, pUw)
    np.testing.assert_allclose(vals[:, 0], ref_W, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(vals[:, 1], ref_1, rtol=1e-9)
    np.testing.assert_allclose(vals[:, 2], ref_J, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(vals[:, 3], law.pU_steady(I1n), rtol=1e-8, atol=1e-12)


def test_pU_jacobian_is_finite_at_the_folded_strands_pole(cube):
    """Issue 12 (Fig. 10 FEM failed with a NaN Jacobian, SNES reason -3): near the folded strand's
    pole (x_n -> 1, Linv(x_n) > 660) eq. (6)'s exponent a < -1420 and UFL's derivative of tanh,
    2 cosh(y)/(cosh(2y) + 1), was inf/inf.  Across that window p_U (UFL) equals the numpy law and
    dp_U/dI1 is finite and equals the numpy law's central difference."""
    mat = Material(l=5.0)
    law = GelLaw.of(mat, Effects())
    ul = UflLaw(law)
    xn = np.concatenate([np.linspace(0.99, 0.998, 5), 1.0 - np.geomspace(1.4e-3, 2e-6, 12)])
    I1n = 3.0 * mat.n * xn**2
    pts = np.zeros((xn.size, 3))
    pts[:, 0] = xn
    X = ufl.SpatialCoordinate(cube)
    I1 = ufl.variable(3.0 * mat.n * X[0] ** 2)
    pU = ul.pU(I1)
    vals = _eval(cube, ufl.as_vector([pU, ufl.diff(pU, I1)]), pts)
    assert np.all(np.isfinite(vals)), vals
    np.testing.assert_allclose(vals[:, 0], law.pU_steady(I1n), rtol=1e-12, atol=0.0)
    # to the differences' own error (tests/fdcheck.py; p_U's round-off is absolute: scale 1)
    assert_fd(law.pU_steady, I1n, 1e-7 * I1n, vals[:, 1], scale=1.0)


def _fig4(l: float) -> dict:  # noqa: E741
    raw = tomllib.loads((ROOT / "scenes" / "fig4_homogeneous.toml").read_text())
    raw["materials"]["gel"]["l"] = l
    return raw


def _vtu_x(path) -> np.ndarray:
    """Deformed node positions of a VTU (initial points + displacement)."""
    import meshio

    m = meshio.read(path)
    return m.points + m.point_data["displacement"]


@pytest.mark.parametrize("kernel", ["quadrature", pytest.param("ufl", marks=pytest.mark.slow)])
@pytest.mark.parametrize("l", [0.0, 5.0])
def test_homogeneous_matches_isotropic_roots(l, kernel):  # noqa: E741
    sc = parse_scene(_fig4(l))
    sol = solve("fem", sc, kernel=kernel)
    lat = sol.lattice
    seen = [(s.T, lam_of(lat, s.x)) for s in sol.snapshots if s.step >= 0]
    assert all(r.residual < sc.fem.tol for r in sol.records)
    assert len(seen) == len(sc.steps)
    for T, lam in seen:
        roots = [r.lam for r in isotropic_roots(T, lat.laws[0].mat) if r.stable]
        ref = min(roots, key=lambda r: abs(r - lam[0]))
        np.testing.assert_allclose(lam, ref, rtol=1e-6)


def test_homogeneous_refined_is_still_exact():
    raw = _fig4(0.0)
    raw["grid"]["elements"] = [2, 2, 2]
    raw["protocol"]["step"] = [{"T": 20.0}]
    sol = solve("fem", raw, refine=2)
    lat = sol.lattice
    ref = isotropic_roots(20.0, lat.laws[0].mat)[-1].lam
    np.testing.assert_allclose(lam_of(lat, sol.x), ref, rtol=1e-6)


@pytest.mark.parametrize("l,refine", [(0.0, 1), (5.0, 1), (5.0, 2)])
def test_uniaxial_force_matches_analytic(l, refine):  # noqa: E741
    """Uniaxial tension (eqs. 25-26): exact at refine 2 too, because the force is a uniform
    traction on the loaded faces (the lattice's nodal loads are its refine-1 limit)."""
    T = 25.0
    raw = {
        "grid": {"elements": [2, 2, 2]},
        "materials": {"gel": {"l": l}},
        "effects": {"loops": True, "finite_extensibility": True, "force": True},
        "protocol": {"T_init": T, "step": [{"T": T, "force": 1.0, "increments": 4}]},
        "boundary": {
            "fix": [{"nodes": "x_min", "dofs": ["x"]}, {"nodes": "y_min", "dofs": ["y"]},
                    {"nodes": "z_min", "dofs": ["z"]}],
            "force": [{"nodes": "x_max", "unit": "face", "total": [0.7, 0.0, 0.0]}],
        },
    }
    sol = solve("fem", raw, refine=refine)
    assert sol.records[-1].force == 1.0
    lat = sol.lattice
    la, lp, _ = uniaxial(T, 0.7, lat.laws[0].mat)
    np.testing.assert_allclose(lam_of(lat, sol.x), [la, lp, lp], rtol=1e-5)


@pytest.fixture(scope="module")
def bilayer_serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("bilayer1")
    res = run(load_scene(ROOT / "scenes" / "fig5a_bilayer.toml"), "fem", out, progress=False)
    return out, res


def test_bilayer_converges_every_step_and_bends(bilayer_serial):
    out, res = bilayer_serial
    assert res["converged"] is True
    steps = [s for s in res["steps"] if s["step"] >= 0]
    assert len(steps) == 15 and all(s["residual"] < 1e-9 for s in steps)  # 15 increments, none cut
    assert res["curvature_sign"] == 1  # bends away from the (more swollen) loop layer
    assert res["delta_z"] > 1.0
    assert res["materials"]["loops"]["pU_mean"] > 0.99
    for f in ("result.json", "step_000.vtu", "initial.vtu", "series.pvd"):
        assert (out / f).exists()


@pytest.mark.mpi
def test_serial_and_mpirun_agree(bilayer_serial, tmp_path):
    # the launcher of this interpreter's MPI: the venv's own (the wheel's MPICH) or Open MPI's mpirun
    launcher = compat.mpiexec_command(sys.executable)
    if launcher is None:
        pytest.skip("no mpirun/mpiexec")
    out1, _ = bilayer_serial
    env = dict(os.environ, PYTHONHASHSEED="0", OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    cmd = [*launcher, "-n", "2", sys.executable, "-m", "loopgel", "run", "--solver", "fem",
           str(ROOT / "scenes" / "fig5a_bilayer.toml"), "--out", str(tmp_path), "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]

    res = json.loads((tmp_path / "result.json").read_text())
    assert res["fem"]["ranks"] == 2 and res["fem"]["kernel"] == "quadrature"  # the default kernel
    a = _vtu_x(out1 / "step_000.vtu")
    b = _vtu_x(tmp_path / "step_000.vtu")
    assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(a))
    # the XDMF series written by both ranks: one time step per accepted point, phi as in result.json
    # (read in a fresh process: h5py's HDF5 and dolfinx's clash in one)
    code = ("import json, sys; import numpy as np; from loopgel.core.results import read_xdmf_series; "
            "s = read_xdmf_series(sys.argv[1]); c = s[-1][2]; "
            "print(json.dumps([len(s), [float(np.mean(c['phi'][c['material'] == k])) for k in (0, 1)]]))")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "fem_series.xdmf")], capture_output=True,
                       text=True, env=dict(env, PYTHONPATH=str(ROOT)), timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    n, phi = json.loads(r.stdout)
    res = json.loads((tmp_path / "result.json").read_text())
    assert n == len(res["steps"]) == 16
    np.testing.assert_allclose(phi, [res["materials"][m]["phi_mean"] for m in res["parameters"]], rtol=1e-12)


@pytest.mark.mpi
@pytest.mark.slow  # GAMG at refine 2 on two ranks: 441 s at load 20
def test_gamg_at_two_ranks_from_the_flat_sheet_in_one_increment(tmp_path):
    """GMRES + GAMG under mpirun -n 2, Q1 k = 2, the bilayer cooled 30 -> 15 C in one increment from
    the flat sheet (the accuracy study's protocol): converges (with PETSc's default coarse limit of
    50 equations every linear solve failed with SUBPC_ERROR, fem.problem.GAMG_COARSE_EQ) and lands
    on the serial MUMPS bend to the Newton test's accuracy."""
    launcher = compat.mpiexec_command(sys.executable)
    if launcher is None:
        pytest.skip("no mpirun/mpiexec")
    text = (ROOT / "scenes" / "fig5a_bilayer.toml").read_text()
    assert text.count("increments = 15") == 1
    scene = tmp_path / "one_increment.toml"
    scene.write_text(text.replace("increments = 15", "increments = 1"))
    env = dict(os.environ, PYTHONHASHSEED="0", OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    out = {}
    for name, pre, lin in (("mpi", [*launcher, "-n", "2"], "gamg"), ("serial", [], "mumps")):
        cmd = [*pre, sys.executable, "-m", "loopgel", "run", "--solver", "fem", str(scene), "--refine", "2", "--linear", lin,
               "--out", str(tmp_path / name), "--quiet"]
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]
        out[name] = json.loads((tmp_path / name / "result.json").read_text())
    assert out["mpi"]["fem"]["ranks"] == 2 and out["mpi"]["fem"]["linear"] == "gamg"
    a, b = _vtu_x(tmp_path / "mpi" / "step_000.vtu"), _vtu_x(tmp_path / "serial" / "step_000.vtu")
    assert np.max(np.abs(a - b)) <= 1e-6 * np.max(np.abs(b))


def test_guard_rejects_inadmissible_state():
    from loopgel.fem.api import make_problem

    raw = _fig4(0.0)
    raw["grid"]["elements"] = [1, 1, 1]
    sc = parse_scene(raw)
    pb = make_problem(sc)
    x = compat.petsc_vec(pb.u).copy()
    assert pb.admissible(x)
    y = x.duplicate()
    arr = copy.deepcopy(pb.V.tabulate_dof_coordinates()[: compat.owned_blocks(pb.V)])
    y.setArray((0.9 * arr).ravel())  # x - y shrinks the cube to 10 %: phi > 1
    assert not pb.admissible(x - y)
    assert pb._precheck(x, y) is True
    assert pb.admissible(x - y)


def test_failure_is_a_solver_error_with_last_state_saved(tmp_path):

    from loopgel.core.errors import SolverError

    raw = _fig4(0.0)
    raw["grid"]["elements"] = [1, 1, 1]
    raw["solver"] = {"fem": {"max_it": 1}, "stepping": {"max_cuts": 2, "relax": False}}
    sc = parse_scene(raw)
    with pytest.raises(SolverError, match="failed after 2 step cuts"):
        run(sc, "fem", tmp_path, progress=False)
    res = json.loads((tmp_path / "result.json").read_text())
    assert res["converged"] is False and res["error"] and res["failed_step"] == 0
    assert res["finite"] is True and len(res["failed_attempts"]) == 3
    assert (tmp_path / "last_good.vtu").exists() and (tmp_path / "initial.vtu").exists()


def _small_bilayer() -> dict:
    """The bilayer's materials and effects (same kernels) on 6x2x2, cooled in two protocol steps."""
    raw = tomllib.loads((ROOT / "scenes" / "fig5a_bilayer.toml").read_text())
    raw["name"] = "small_bilayer"
    raw["grid"]["elements"] = [6, 2, 2]
    raw["protocol"]["step"] = [{"T": 24.0, "increments": 3}, {"T": 18.0, "increments": 3}]
    raw["boundary"]["fix"] = [
        {"nodes": {"i": 3}, "dofs": ["x"]},
        {"nodes": {"i": 3, "j": 0, "k": 0}, "dofs": ["y", "z"]},
        {"nodes": {"i": 3, "j": 2, "k": 0}, "dofs": ["z"]},
    ]
    return raw


def test_interrupted_then_resumed_run_matches_uninterrupted(tmp_path):
    from loopgel.runner.run import OutputError

    sc = parse_scene(_small_bilayer())
    k = 2  # refined: the checkpoint must hold every dof, not only the lattice nodes
    full = run(sc, "fem", tmp_path / "full", overrides={"refine": k}, progress=False)
    assert full["converged"] is True and full["resumed_from_step"] is None
    # "interrupted" after the first protocol step
    part = run(sc, "fem", tmp_path / "res", overrides={"refine": k}, progress=False, stop_after=1)
    assert part["partial"] is True and part["final"]["step"] == 0
    with np.load(tmp_path / "res" / "state_000.npz") as d:
        assert d["ck_u"].shape[0] == (6 * k + 1) * (2 * k + 1) * (2 * k + 1) > 7 * 3 * 3
    # a checkpoint of another discretisation is refused
    with pytest.raises(OutputError, match="not this one"):
        run(sc, "fem", tmp_path / "res", overrides={"refine": 1}, progress=False, resume=True)
    res = run(sc, "fem", tmp_path / "res", overrides={"refine": k}, progress=False, resume=True)
    assert res["converged"] is True and res["resumed_from_step"] == 1 and res["partial"] is False
    # the record covers both steps, as in the uninterrupted run
    assert [(s["step"], s["T"]) for s in res["steps"]] == [(s["step"], s["T"]) for s in full["steps"]]
    a = _vtu_x(tmp_path / "full" / "step_001.vtu")
    b = _vtu_x(tmp_path / "res" / "step_001.vtu")
    assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(a))
    assert res["delta_z"] == pytest.approx(full["delta_z"], rel=1e-8)
    # the final checkpoints (every dof of the refined mesh) agree too
    with np.load(tmp_path / "full" / "state_001.npz") as f, np.load(tmp_path / "res" / "state_001.npz") as r:
        np.testing.assert_array_equal(f["ck_keys"], r["ck_keys"])
        assert np.max(np.abs(f["ck_u"] - r["ck_u"])) <= 1e-8 * np.max(np.abs(f["ck_u"]))
    # resuming a finished run leaves its result intact
    before = (tmp_path / "res" / "result.json").read_bytes()
    run(sc, "fem", tmp_path / "res", overrides={"refine": k}, progress=False, resume=True)
    assert (tmp_path / "res" / "result.json").read_bytes() == before


@pytest.mark.mpi
def test_serial_checkpoint_resumes_under_mpirun(tmp_path):
    """The checkpoint is partition-independent: a serial first step, resumed on 2 ranks."""
    launcher = compat.mpiexec_command(sys.executable)
    if launcher is None:
        pytest.skip("no mpirun/mpiexec")
    text = (ROOT / "scenes" / "fig5a_bilayer.toml").read_text()
    text = text.replace('name = "fig5a_bilayer"', 'name = "small_bilayer"').replace("[18, 6, 2]", "[6, 2, 2]")
    text = text.replace("T = 15.0\nincrements = 15", "T = 24.0\nincrements = 3\n[[protocol.step]]\nT = 18.0\nincrements = 3")
    text = text.replace("i = 9", "i = 3").replace("j = 6", "j = 2")
    path = tmp_path / "small_bilayer.toml"
    path.write_text(text)
    sc = load_scene(path)
    assert sc.shape == (6, 2, 2) and [s.T for s in sc.steps] == [24.0, 18.0]
    full = run(sc, "fem", tmp_path / "full", overrides={"refine": 2}, progress=False)
    run(sc, "fem", tmp_path / "res", overrides={"refine": 2}, progress=False, stop_after=1)
    env = dict(os.environ, PYTHONHASHSEED="0", OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    cmd = [*launcher, "-n", "2", sys.executable, "-m", "loopgel", "run", "--solver", "fem", str(path),
           "--out", str(tmp_path / "res"),
           "--refine", "2", "--resume", "--quiet"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    a = _vtu_x(tmp_path / "full" / "step_001.vtu")
    b = _vtu_x(tmp_path / "res" / "step_001.vtu")
    assert np.max(np.abs(a - b)) <= 1e-8 * np.max(np.abs(a))

    res = json.loads((tmp_path / "res" / "result.json").read_text())
    assert res["resumed_from_step"] == 1 and res["fem"]["ranks"] == 2 and res["converged"] is True
    assert res["delta_z"] == pytest.approx(full["delta_z"], rel=1e-8)


_COMPILE_ONE_FORM = """
import sys
from loopgel.fem import compat
import ufl
m = compat.create_hex_mesh(compat.MPI.COMM_SELF, __import__('numpy').arange(8)[None, :], CUBE)
X = ufl.SpatialCoordinate(m)
compat.form(ufl.sin(X[0]) * X[1] ** 3 * ufl.dx(metadata={"quadrature_degree": 2}))
print("compiled")
"""


def test_a_killed_compile_does_not_block_later_runs(tmp_path):
    """A compile killed between FFCx's ``.c`` (in progress) and ``.c.cached`` (done) used to
    make every later run wait and fail with "JIT compilation timed out" (loopgel/fem/jitcache.py)."""
    env = dict(os.environ, XDG_CACHE_HOME=str(tmp_path), PYTHONHASHSEED="0")
    code = f"CUBE = __import__('numpy').array({CUBE.tolist()})\n" + _COMPILE_ONE_FORM

    def compile_once():
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                              cwd=ROOT, timeout=300)

    r = compile_once()
    assert r.returncode == 0 and "compiled" in r.stdout, r.stderr[-2000:]
    cache = tmp_path / "fenics"
    done = list(cache.glob("libffcx_forms_*.c.cached"))
    assert len(done) == 1
    # what a kill -9 mid-compile leaves: the module's .c, no .c.cached and no library
    done[0].unlink()
    for lib in cache.glob(done[0].name.removesuffix(".c.cached") + "*.so"):
        lib.unlink()
    r = compile_once()
    assert r.returncode == 0 and "compiled" in r.stdout, r.stderr[-2000:]
    assert len(list(cache.glob("libffcx_forms_*.c.stale"))) == 1
    assert len(list(cache.glob("libffcx_forms_*.c.cached"))) == 1


def test_auto_linear_solver_switches_by_size_and_agrees(monkeypatch):
    """solver.fem.linear = "auto": in serial PETSc's LU below fem.problem.LU_MAX_DOFS, MUMPS below
    GAMG_MIN_DOFS, GMRES + GAMG (rigid-body near-nullspace) from there on; each lands on MUMPS's
    equilibrium (all to the Newton test; GMRES rtol 1e-8; the two LUs differ by round-off)."""
    import loopgel.fem.problem as fp

    raw = _small_bilayer()
    raw["protocol"]["step"] = [{"T": 24.0, "increments": 2}]
    sc = parse_scene(raw)
    lu = solve("fem", sc, linear="mumps")
    auto = solve("fem", sc)
    assert sc.fem.linear == "auto" and auto.info["dofs"] < fp.LU_MAX_DOFS and auto.info["linear"] == "lu"
    size = float(np.max(auto.lattice.extent(lu.x)))
    assert np.max(np.abs(auto.x - lu.x)) / size < 1e-9
    monkeypatch.setattr(fp, "LU_MAX_DOFS", auto.info["dofs"])
    mid = solve("fem", sc)
    assert mid.info["linear"] == "mumps"
    assert np.max(np.abs(mid.x - lu.x)) / size < 1e-12  # the same solver: the same iterates
    monkeypatch.setattr(fp, "GAMG_MIN_DOFS", {1: auto.info["dofs"], 2: auto.info["dofs"]})
    big = solve("fem", sc)
    assert big.info["linear"] == "gamg"
    assert np.max(np.abs(big.x - lu.x)) / size < 1e-7
    assert fp.linear_solver("auto", 100, 1, ranks=2) == "mumps" and fp.linear_solver("lu", 100, 1, ranks=2) == "mumps"


def test_petsc_lu_falls_back_to_mumps_after_a_failed_solve():
    """solver.fem.linear = "lu" (no pivoting): a Newton solve that fails (here: one iteration allowed)
    switches the problem to MUMPS; the next solve runs MUMPS and converges to the same state as a
    MUMPS run from the start."""
    from loopgel.fem.api import make_problem

    sc = parse_scene(_small_bilayer())
    pb = make_problem(sc, sc.fem.replace(linear="lu"))
    assert pb.linear == "lu"
    its = pb.snes.getTolerances()[3]
    pb.snes.setTolerances(max_it=1)
    ok, *_ = pb.solve_at(20.0, 0.0)
    assert not ok and pb.linear == "mumps"
    assert pb.snes.getKSP().getPC().getFactorSolverType() == "mumps"
    pb.snes.setTolerances(max_it=its)
    ok, n, reason, _ = pb.solve_at(29.0, 0.0)
    ref = make_problem(sc, sc.fem.replace(linear="mumps"))
    ok_ref, *_ = ref.solve_at(29.0, 0.0)
    assert ok and ok_ref, reason
    u, v = pb.u.x.array, ref.u.x.array
    assert np.max(np.abs(u - v)) / np.max(np.abs(v)) < 1e-7
