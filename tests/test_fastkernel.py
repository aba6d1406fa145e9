"""The compiled gLSM kernels (loopgel/glsm/fastkernel.py, issue 14) against the numpy path: the same law
source compiled by numba, the same element energy, forces, steady p_U and errors; and the
selection of the kernel (solver.glsm.kernel) with and without numba."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from loopgel.core.errors import ChainRupture, SceneError
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import parse_scene
from loopgel.glsm import fastkernel
from loopgel.glsm.backend import kernel_for
from loopgel.glsm.model import GelEnergy, InvalidState, KernelUnavailable
from loopgel.glsm.solver import GLSMProblem

needs_numba = pytest.mark.skipif(not fastkernel.available(), reason="numba not installed")
RTOL = 1e-12


def _raw() -> dict:
    return {
        "grid": {"elements": [4, 3, 2], "size": 1.3},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [{"T": 25.0}]},
    }


def _lattice(effects: dict | None = None, kernel: str | None = None):
    raw = _raw()
    if effects:
        raw["effects"] = effects
    if kernel:
        raw["solver"] = {"glsm": {"kernel": kernel}}
    return build_lattice(parse_scene(raw))


def _distorted(lat, seed: int = 3) -> np.ndarray:
    """A strongly distorted state: 5 % swelling and node noise of 0.12 lattice spacings."""
    rng = np.random.default_rng(seed)
    return lat.X * 1.05 + 0.12 * lat.size * rng.standard_normal(lat.X.shape)


def _partly_open(ge: GelEnergy, x: np.ndarray, seed: int = 4) -> np.ndarray:
    """p_U off its steady state: random in (0, 1) on the loop elements, 1 (all loops open) on
    a quarter of them, 0 on the plain ones."""
    rng = np.random.default_rng(seed)
    loops = np.isin(ge.lat.cell_mat, [m for m, _ in ge.loop_groups])
    pU = np.where(loops, rng.uniform(0.05, 0.95, ge.E), 0.0)
    pU[loops & (rng.random(ge.E) < 0.25)] = 1.0
    assert 0 < np.sum(pU == 1.0) < np.sum(loops)
    return pU


def _rel(a, b) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@needs_numba
@pytest.mark.parametrize("mode", ["average", "gauss"])
@pytest.mark.parametrize(
    "effects", [None, {"finite_extensibility": False}, {"loops": False}], ids=["fjc-loops", "gaussian", "no-loops"]
)
def test_compiled_and_numpy_kernels_agree(mode, effects):
    """Forces, element and total energy, average invariants and steady p_U to 1e-12 (relative)
    at T = 25 C, loops partly open, strongly distorted elements."""
    lat = _lattice(effects)
    npy, nb = GelEnergy(lat, mode, "numpy"), GelEnergy(lat, mode, "numba")
    assert (npy.backend, nb.backend) == ("numpy", "numba")
    x = _distorted(lat)
    geo = npy.geometry(x)
    pU = _partly_open(npy, x) if npy.loop_groups else np.zeros(npy.E)
    T = 25.0
    F_np, F_nb = npy.forces(x, T, pU), nb.forces(x, T, pU)
    assert _rel(F_nb, F_np) < RTOL
    e_np = npy.element_energy(geo, T, pU)
    e_nb = nb._fast.element_energy(x, T, pU, mode)  # noqa: SLF001
    assert np.max(np.abs(e_nb - e_np) / np.abs(e_np)) < RTOL
    assert abs(nb.energy(x, T, pU) - npy.energy(x, T, pU)) < RTOL * np.sum(np.abs(e_np))
    s_np, s_nb = npy.state(x), nb.state(x)
    assert _rel(s_nb.I1, s_np.I1) < RTOL and _rel(s_nb.J, s_np.J) < RTOL
    p_np, p_nb = npy.pU_steady(s_np), nb.pU_steady(s_nb)
    if npy.loop_groups:
        assert 0.0 < np.max(p_np) and _rel(p_nb, p_np) < RTOL
    else:
        assert np.all(p_nb == 0.0) and np.all(p_np == 0.0)
    if mode == "gauss":  # p_U given per Gauss point (E, 8): the same forces for equal columns
        F_q = nb._fast.forces(x, T, np.repeat(pU[:, None], 8, axis=1), mode)  # noqa: SLF001
        assert _rel(F_q, F_nb) < RTOL


@needs_numba
@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_compiled_forces_agree_over_several_blocks(mode):
    """More elements than one block of the compiled kernels (fastkernel.BLK, the last block
    partial): forces and (average mode) I1, J to 1e-12, so that nothing of one block leaks
    into the next (the 4x3x2 lattice above fits in one block)."""
    raw = {**_raw(), "grid": {"elements": [11, 4, 3], "size": 1.3}}
    lat = build_lattice(parse_scene(raw))
    assert lat.n_cells > 2 * fastkernel.BLK and lat.n_cells % fastkernel.BLK
    npy, nb = GelEnergy(lat, mode, "numpy"), GelEnergy(lat, mode, "numba")
    x = _distorted(lat, seed=5)
    pU = _partly_open(npy, x)
    for _ in range(2):  # the second call reuses every buffer of the first
        assert _rel(nb.forces(x, 25.0, pU), npy.forces(x, 25.0, pU)) < RTOL
    if mode == "average":
        s_np, s_nb = npy.state(x), nb.state(x)
        assert _rel(s_nb.I1, s_np.I1) < RTOL and _rel(s_nb.J, s_np.J) < RTOL


@needs_numba
@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_compiled_kernels_raise_like_numpy(mode):
    """phi >= 1 (an element squeezed) and a chain past full extension (the lattice stretched)
    raise the same exceptions in both backends, with the same chain extension."""
    lat = _lattice()
    npy, nb = GelEnergy(lat, mode, "numpy"), GelEnergy(lat, mode, "numba")
    pU = np.zeros(npy.E)
    squeezed = lat.X.copy()
    squeezed[lat.cells[0]] = squeezed[lat.cells[0]].mean(axis=0) + 0.3 * (squeezed[lat.cells[0]] - squeezed[lat.cells[0]].mean(axis=0))
    for ge in (npy, nb):
        with pytest.raises(InvalidState):
            ge.forces(squeezed, 25.0, pU)
        with pytest.raises(InvalidState):
            ge.energy(squeezed, 25.0, pU)
    stretched = lat.X * np.array([3.2, 1.0, 1.0])  # x_{n+l} > 1 in the loop layer, x_n > 1 in the plain one
    xs = []
    for ge in (npy, nb):
        with pytest.raises(ChainRupture) as err:
            ge.forces(stretched, 25.0, pU)
        xs.append(err.value.x)
        with pytest.raises(ChainRupture):
            ge.energy(stretched, 25.0, pU)
    assert xs[0] > 1.0 and abs(xs[1] - xs[0]) < 1e-14 * xs[0]


def test_kernel_selection_and_numpy_fallback(monkeypatch):
    """auto -> numba when importable, numpy otherwise; 'numba' without numba is one clear
    error; the scene key reaches the solver and is validated."""
    lat = _lattice(kernel="numpy")
    assert GLSMProblem(lat).model.backend == "numpy"  # solver.glsm.kernel from the scene
    sc = lat.scene
    st = sc.glsm.replace(kernel="auto")
    assert kernel_for(sc, st) == "numpy"  # auto: numpy for static Newton runs on small lattices ...
    big = parse_scene({**_raw(), "grid": {"elements": [12, 6, 3]}})
    assert kernel_for(big, st) == "auto"  # ... compiled from NEWTON_NUMBA_FROM elements (the tangent too)
    assert (kernel_for(sc, st.replace(method="fire")), kernel_for(sc, st.replace(method="explicit"))) == ("auto", "auto")
    assert GelEnergy(lat, "average", "auto").backend == ("numba" if fastkernel.available() else "numpy")
    monkeypatch.setitem(sys.modules, "numba", None)  # numba missing
    assert not fastkernel.available()
    assert GelEnergy(lat, "average", "auto").backend == "numpy"
    assert GLSMProblem(_lattice(kernel="auto")).model.backend == "numpy"
    with pytest.raises(KernelUnavailable, match="numba is not installed"):
        GelEnergy(lat, "average", "numba")
    with pytest.raises(SceneError, match="solver.glsm.kernel"):
        _lattice(kernel="cuda")


# the tangent's second derivatives are central differences (relative step H) of first derivatives
# that the two backends compute to a few ulp apart (numba's libm against numpy's; u_J has a
# cancellation): the tangents then differ by ~eps / H relative, not 1e-12
H = 1e-6
RTOL_TANGENT = 20.0 * np.finfo(float).eps / H


@needs_numba
@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_compiled_tangent_matches_numpy(mode):
    """The compiled tangent (glsm.fastkernel, summed straight into the CSC values) against the numpy
    one (element matrices, then the sparse sum) on a bilayer with loops partly open (steady p_U of a
    distorted state between 0 and 1): p_U fixed, with the steady d p_U/d I1 term (computed inside)
    and with d p_U/d I1 given (the kinetic implicit step's route), on all dofs and on a subset."""
    lat = _lattice()
    nb = GelEnergy(lat, mode, "numba")
    x = _distorted(lat)
    geo = nb.geometry(x, check=False)
    pU = nb.pU_steady(geo)
    loops = pU[lat.cell_mat == 1]
    assert np.any((loops > 0.05) & (loops < 0.95))  # partly open
    dp = nb.dpU_dI1_steady(geo)
    dofs = np.flatnonzero(np.arange(3 * nb.N) % 7 != 3)
    T = 25.0
    K0 = nb.tangent(geo, T, pU, None, None).toarray()
    for d_np, d_fast, sub in ((None, None, None), (dp, "steady", None), (dp, dp, None), (dp, "steady", dofs)):
        Kn = nb.tangent(geo, T, pU, d_np, sub)
        Kf = nb.tangent_at(x, T, pU, d_fast, sub)
        assert Kf.shape == Kn.shape and np.array_equal(Kf.indptr, Kn.indptr) and np.array_equal(Kf.indices, Kn.indices)
        assert _rel(Kf.toarray(), Kn.toarray()) < RTOL_TANGENT
    # the p_U term is there (non-symmetric, far above the tolerance)
    Ks = nb.tangent(geo, T, pU, dp, None).toarray()
    assert _rel(Ks, K0) > 1e3 * RTOL_TANGENT and _rel(Ks, Ks.T) > 1e3 * RTOL_TANGENT
    nb.fast_tangent = False  # the numpy fallback of tangent_at
    assert _rel(nb.tangent_at(x, T, pU, "steady", None).toarray(), Ks) == 0.0
