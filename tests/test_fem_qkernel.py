"""The FEM's quadrature kernel (loopgel/fem/qkernel.py: the numpy law at the quadrature points) against
its reference, the pure UFL energy (solver.fem.kernel = "ufl"): the quadrature point order,
residual vectors and Jacobian matrices at a distorted, partly open-loop state, whole solves.
The UFL reference forms compile for ~1-3 min per law set on a cold FFCx cache."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("loopgel.fem.compat")

import ufl  # noqa: E402
from helpers import solve  # noqa: E402

from loopgel.core.scene import parse_scene  # noqa: E402
from loopgel.fem import compat  # noqa: E402

pytestmark = pytest.mark.fem
ROOT = Path(__file__).resolve().parents[1]
T_TEST = 25.0


def _bilayer(shape=(3, 2, 2), effects=None, materials=None) -> dict:
    """The bilayer's layout (loops in the bottom layer) at T_init = 25 C on a small grid."""
    raw = tomllib.loads((ROOT / "scenes" / "fig5a_bilayer.toml").read_text())
    raw["name"] = "qkernel_bilayer"
    raw["grid"]["elements"] = list(shape)
    raw["protocol"] = {"T_init": T_TEST, "step": [{"T": T_TEST, "increments": 1}]}
    raw["boundary"] = {"fix": [{"nodes": {"i": 0}, "dofs": ["x"]}, {"nodes": {"i": 0, "j": 0, "k": 0}, "dofs": ["y", "z"]},
                               {"nodes": {"i": 0, "j": shape[1], "k": 0}, "dofs": ["z"]}]}
    if effects:
        raw["effects"].update(effects)
    if materials:
        raw["materials"] = materials
    return raw


LAW_SETS = {
    "fjc_loops": {},  # loops (n = 4, l = 5) below, plain gel above
    "fjc_plain": {"materials": {"plain": {"l": 0}, "loops": {"l": 0, "phi0": 0.15}}},  # two plain gels
    "gaussian": {"effects": {"finite_extensibility": False}},
}


def _distort(pb) -> None:
    """A smooth non-affine state satisfying the Dirichlet conditions: local stretches 0.85 .. 1.0
    (reference lam_bar of the loop layer across the loop opening at 25 C) plus shear."""

    def f(x):
        s = 0.925 + 0.075 * np.sin(1.3 * x[0] + 0.4) * np.cos(0.9 * x[1])
        return np.stack([(s - 1.0) * x[0] + 0.04 * x[1] * x[2], (s - 1.0) * x[1] + 0.03 * np.sin(x[0]),
                         (0.9 * s - 1.0) * x[2] + 0.05 * x[0] * x[1] / 3.0])

    pb.u.interpolate(f)
    compat.set_bc(compat.petsc_vec(pb.u), pb.bcs, None, 1.0)  # the Dirichlet components stay 0
    compat.scatter_function(pb.u)


def _problem(sc, degree: int, kernel: str):
    from loopgel.fem.api import make_problem

    return make_problem(sc, sc.fem.replace(degree=degree, kernel=kernel))


def _pair(key: str, degree: int):
    sc = parse_scene(_bilayer(**LAW_SETS[key]))
    out = []
    for kernel in ("ufl", "quadrature"):
        pb = _problem(sc, degree, kernel)
        _distort(pb)
        out.append(pb)
    return out


def _dense(A, pb) -> np.ndarray:
    """The Jacobian on the free dofs (the Dirichlet rows and columns hold the identity), dense."""
    import scipy.sparse as sp

    ai, aj, av = A.getValuesCSR()
    n = A.getSize()
    free = np.setdiff1d(np.arange(n[0]), np.concatenate([compat.bc_dofs(bc) for bc in pb.bcs]))
    return sp.csr_matrix((av, aj, ai), shape=n).toarray()[np.ix_(free, free)]


@pytest.mark.parametrize("degree", [1, 2], ids=["Q1", "Q2"])
def test_quadrature_point_order(degree):
    """int J dx and int J x_0 dx through the quadrature Function equal the UFL integrals to round-off:
    the point order of the quadrature space is that of basix.make_quadrature (the Expression's)."""
    import dolfinx.fem as dfem

    from loopgel.fem.energy import kinematics

    pb = _problem(parse_scene(_bilayer()), degree, "quadrature")
    _distort(pb)
    k = pb.qkernel
    I1, J = k.invariants()
    assert np.ptp(J) > 0.05  # J varies inside the cells: a permuted point order would show
    fq = dfem.Function(k.Q)
    k.write(fq, J)  # the path of the law's coefficients
    msh = pb.fm.mesh
    dx = ufl.Measure("dx", domain=msh, metadata={"quadrature_degree": k.q, "quadrature_rule": "default"})
    X = ufl.SpatialCoordinate(msh)
    _, _, Ju = kinematics(pb.u)
    for w in (1.0, X[0] * X[1] + X[2] ** 2):
        a = dfem.assemble_scalar(compat.form(fq * w * dx))
        b = dfem.assemble_scalar(compat.form(Ju * w * dx))
        assert a == pytest.approx(b, rel=1e-13)


@pytest.mark.slow  # compiles the UFL energy of every law set: minutes with a cold FFCx cache
@pytest.mark.parametrize("degree", [1, 2], ids=["Q1", "Q2"])
@pytest.mark.parametrize("key", list(LAW_SETS))
def test_residual_and_jacobian_match_the_ufl_energy(key, degree):
    pu, pq = _pair(key, degree)
    np.testing.assert_array_equal(pu.V.tabulate_dof_coordinates(), pq.V.tabulate_dof_coordinates())
    x = compat.petsc_vec(pq.u).copy()
    pq._F(None, x, pq.b)
    pu._F(None, x, pu.b)
    if key == "fjc_loops":  # the state is partly open: both sides of the loop opening are sampled
        pU = pq.qkernel.fields(T_TEST)["pU"][pq.qkernel.cell_mat == 1]
        assert np.any((pU > 0.05) & (pU < 0.95))
    ru, rq = pu.b.getArray(), pq.b.getArray()
    assert np.max(np.abs(ru)) > 0.0
    assert np.max(np.abs(rq - ru)) <= 1e-9 * np.max(np.abs(ru))
    pq._J(None, x, pq.A, pq.A)
    pu._J(None, x, pu.A, pu.A)
    Au, Aq = _dense(pu.A, pu), _dense(pq.A, pq)
    assert np.max(np.abs(Aq - Au)) <= 1e-8 * np.max(np.abs(Au))
    if key == "fjc_loops":  # the p_U terms make the tangent non-symmetric; both kernels agree on that
        asym = np.max(np.abs(Au - Au.T))
        assert asym > 1e-5 * np.max(np.abs(Au))
        assert np.max(np.abs((Aq - Aq.T) - (Au - Au.T))) <= 1e-8 * asym


def test_small_bilayer_solve_matches_the_ufl_kernel():
    """The whole protocol of a 6x2x2 bilayer (30 C -> 24 C -> 18 C): node positions to 1e-8."""
    raw = tomllib.loads((ROOT / "scenes" / "fig5a_bilayer.toml").read_text())
    raw["grid"]["elements"] = [6, 2, 2]
    raw["protocol"]["step"] = [{"T": 24.0, "increments": 3}, {"T": 18.0, "increments": 3}]
    raw["boundary"]["fix"] = [
        {"nodes": {"i": 3}, "dofs": ["x"]},
        {"nodes": {"i": 3, "j": 0, "k": 0}, "dofs": ["y", "z"]},
        {"nodes": {"i": 3, "j": 2, "k": 0}, "dofs": ["z"]},
    ]
    sc = parse_scene(raw)
    su = solve("fem", sc, kernel="ufl")
    sq = solve("fem", sc, kernel="quadrature")
    assert len(sq.records) == len(su.records) and not sq.failed_attempts
    assert np.max(np.abs(sq.x - sq.lattice.X)) > 0.1  # the protocol moved the nodes by far more than the tolerance
    assert np.max(np.abs(sq.x - su.x)) <= 1e-8 * np.max(np.abs(su.x))
    np.testing.assert_allclose(sq.fields["pU"], su.fields["pU"], rtol=0, atol=1e-8)


def test_kinetic_pU_hook_holds_pU_fixed():
    """p_U given per quadrature point (the kinetic hook) equal to the steady state gives the same
    residual, and a Jacobian without the p_U slope (symmetric)."""
    pb = _problem(parse_scene(_bilayer()), 1, "quadrature")
    _distort(pb)
    k = pb.qkernel
    x = compat.petsc_vec(pb.u).copy()
    pb._F(None, x, pb.b)
    r0 = pb.b.getArray().copy()
    k.pU_internal = k.fields(T_TEST)["pU"]
    pb._F(None, x, pb.b)
    np.testing.assert_allclose(pb.b.getArray(), r0, rtol=0, atol=1e-13 * np.max(np.abs(r0)))
    pb._J(None, x, pb.A, pb.A)
    A = _dense(pb.A, pb)
    assert np.max(np.abs(A - A.T)) <= 1e-12 * np.max(np.abs(A))


def test_kinetic_pU_is_an_internal_variable_of_the_step():
    """Loop kinetics (eq. 1): p_U per quadrature point starts at the steady state of the lattice
    configuration, a backward-Euler step makes it eq. (1) over dt from p_U(t_n) with the rates of
    the step's end state (per point, to round-off), and the backend's state and checkpoint carry it
    (a corrupt one is refused)."""
    from loopgel.core import chains
    from loopgel.core.errors import CheckpointError
    from loopgel.fem.backend import FemBackend

    raw = _bilayer(effects={"dynamics": True, "kinetics": True})
    raw["materials"]["loops"].update(kr0=1e-3, K=1e5)
    raw["protocol"]["step"] = [{"T": 22.0, "time": 1.0}]
    sc = parse_scene(raw)
    pb = _problem(sc, 1, "quadrature")
    be, k = FemBackend(pb), pb.qkernel
    lat = pb.fm.lattice
    loops = k.cell_mat == [law.loops for law in lat.laws].index(True)
    law = lat.laws[int(k.cell_mat[loops][0])]
    pre = float(lat.pre_mat[int(k.cell_mat[loops][0])])
    np.testing.assert_allclose(k.pU_internal[loops], law.pU_steady(np.full(loops.sum(), 3.0 * pre**2))[:, None]
                               * np.ones(k.nq), rtol=1e-14)
    assert be.begin(T_TEST).ok
    p_n = k.pU_internal.copy()
    dt = 0.5
    assert be.reach(22.0, 0.0, dt).ok
    k.update(22.0)  # the end state's invariants (p_U held)
    lam = pre * np.sqrt(k.I1[loops] / 3.0)
    expect = chains.pU_step(p_n[loops], lam, law.mat, dt)
    np.testing.assert_allclose(k.pU_internal[loops], expect, rtol=0, atol=1e-13)
    assert np.max(np.abs(k.pU_internal[loops] - p_n[loops])) > 1e-4  # the loops moved (5e-4 in this step)
    assert np.all(k.pU_internal[~loops] == 0.0)
    # the state (restore after a cut) and the checkpoint carry p_U
    saved, ck = be.state(), be.checkpoint()
    p_ref = k.pU_internal.copy()
    k.pU_internal = np.zeros_like(p_ref)
    be.restore(saved)
    np.testing.assert_array_equal(k.pU_internal, p_ref)
    k.pU_internal = np.zeros_like(p_ref)
    be.load(ck)
    np.testing.assert_array_equal(k.pU_internal, p_ref)
    bad = dict(ck, pU=ck["pU"] + 2.0)
    with pytest.raises(CheckpointError, match="p_U"):
        be.load(bad)
    with pytest.raises(CheckpointError, match="p_U"):
        be.load({key: v for key, v in ck.items() if key != "pU"})


def test_jacobians_finite_where_the_folded_strand_nears_full_extension():
    """Fig. 11b under the UFL kernel stopped at F = 72 (a failed linear solve at any dt): its
    Jacobian was NaN where the folded strand reached x_n > 0.9987, where eq. (6)'s exponent
    |ln K Pc - gamma0/b Linv(x_n)| passes 1420 and UFL's derivative of tanh is inf/inf.  A uniaxial
    stretch putting the loop layer's folded strand at x_n = 0.9993 (the plain layer at x = 0.74):
    both kernels' Jacobians are finite and agree as at the distorted state."""
    pu, pq = _pair("fjc_loops", 1)
    lat = pq.fm.lattice
    pre = lat.pre_mat[1]
    lam_lat = 0.9993 * np.sqrt(lat.laws[1].mat.n) / pre  # lattice lam_bar = sqrt(I1_lat / 3)
    s = float(np.sqrt(3.0 * lam_lat**2 - 2.0))
    for pb in (pu, pq):
        pb.u.interpolate(lambda x: np.stack([(s - 1.0) * x[0], 0.0 * x[1], 0.0 * x[2]]))
        compat.scatter_function(pb.u)
    _, I1 = pq.kinematics_at_qp()
    xn = pre * np.sqrt(I1[pq.qkernel.cell_mat == 1] / 3.0) / np.sqrt(lat.laws[1].mat.n)
    assert np.allclose(xn, 0.9993, atol=1e-12)
    x = compat.petsc_vec(pq.u).copy()
    for pb in (pu, pq):
        pb.jacobian_finite = True
        pb._J(None, x, pb.A, pb.A)
        assert pb.jacobian_finite
    Au, Aq = _dense(pu.A, pu), _dense(pq.A, pq)
    assert np.all(np.isfinite(Au)) and np.all(np.isfinite(Aq))
    assert np.max(np.abs(Aq - Au)) <= 1e-8 * np.max(np.abs(Au))
