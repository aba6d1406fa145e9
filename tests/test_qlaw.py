"""The compiled law at the FEM's quadrature points (loopgel/fem/qlaw.py, solver.fem.law) against the numpy
law of loopgel (the same shared-source kernels): coefficients to round-off for every effect set,
steady and fixed p_U, partly open loops; the rupture count past full extension; an FEM solve with
either backend reaching the same iterates; the selection and its error without numba."""

import sys

import numpy as np
import pytest

from loopgel.core.effects import Effects
from loopgel.core.energy import GelLaw
from loopgel.core.params import Material

qlaw = pytest.importorskip("loopgel.fem.qlaw")
needs_numba = pytest.mark.skipif(not qlaw.available(), reason="numba not installed")
NAMES = ("a", "b", "a_I", "b_I", "b_J", "pU")
MAT = Material(l=5.0)


def _states(n=600, seed=1):
    rng = np.random.default_rng(seed)
    # lattice invariants around the bilayer's: stretches up to near the folded strand's pole
    return rng.uniform(2.6, 7.5, n), rng.uniform(0.7, 3.5, n)


@needs_numba
@pytest.mark.parametrize("effects", [{}, {"loops": False}, {"finite_extensibility": False},
                                     {"loops": False, "finite_extensibility": False}])
@pytest.mark.parametrize("fixed", [False, True])
def test_compiled_law_equals_the_numpy_law(effects, fixed):
    """Both run loopgel.core.energy.lattice_coeffs_k / pU_and_slope_k, on scalars and on arrays: equal to
    a few hundred ulp (numba's libm against numpy's SIMD functions; a_I and b are sums with
    cancellation).  The states hold partly open loops (0.05 < p_U < 0.95), not only the ends."""
    law = GelLaw.of(MAT, Effects(**effects))
    I1, J = _states()
    pre, T = 1.25, 24.0
    pU = np.random.default_rng(2).uniform(0.0, 1.0, I1.size) if fixed else None
    ref = law.lattice_coefficients(I1, J, T, pre, pU=pU)
    out, bad = qlaw.coefficients(I1, J, pU, pre, law.params(T))
    assert bad == 0
    if law.loops and not fixed:
        assert np.mean((ref.pU > 0.05) & (ref.pU < 0.95)) > 0.2
    for k, name in enumerate(NAMES):
        r = getattr(ref, name)
        scale = np.max(np.abs(r)) + 1e-300
        assert np.max(np.abs(out[k] - r)) <= 1e-11 * scale, name


@needs_numba
def test_compiled_law_counts_points_past_full_extension():
    """A point whose load-carrying chain (n + l) is at or past full extension is counted, as numpy's
    ChainRupture (the quadrature kernel then writes NaN coefficients for the material)."""
    law = GelLaw(MAT)
    N = MAT.n + MAT.l
    pre = 1.1
    I1 = np.array([3.0, 3.0 * N / pre**2 * 1.01, 4.0, 3.0 * N / pre**2 * 1.2])
    _, bad = qlaw.coefficients(I1, np.ones(4), None, pre, law.params(25.0))
    assert bad == 2
    with pytest.raises(Exception, match="extension|rupture|Rupture"):
        law.lattice_coefficients(I1, np.ones(4), 25.0, pre)


@needs_numba
@pytest.mark.fem
def test_fem_with_the_compiled_law_reaches_the_numpy_laws_iterates():
    """The bilayer cooled 30 -> 24 C at refine 1 with solver.fem.law = numba and = numpy: the same
    Newton iterations and the same state to 1e-10 of the size (the laws agree to round-off)."""
    from helpers import bilayer_raw

    from loopgel.core.scene import parse_scene
    from loopgel.fem.api import solve

    sc = parse_scene(bilayer_raw((6, 2, 2), T_end=24.0, increments=2))
    a = solve(sc, sc.fem.replace(law="numba", linear="mumps"))
    b = solve(sc, sc.fem.replace(law="numpy", linear="mumps"))
    assert a.info["law"] == "numba" and b.info["law"] == "numpy"
    assert a.info["newton_total"] == b.info["newton_total"]
    size = float(np.max(a.lattice.extent(b.x)))
    assert np.max(np.abs(a.x - b.x)) / size < 1e-10


@pytest.mark.fem
def test_law_numba_without_numba_is_one_clear_error(monkeypatch):
    """'numba' asked for without numba: a SettingError naming solver.fem.law; 'auto' falls back to numpy."""
    from helpers import bilayer_raw

    from loopgel.core.errors import SettingError
    from loopgel.core.scene import parse_scene
    from loopgel.fem.api import make_problem

    monkeypatch.setitem(sys.modules, "numba", None)
    sc = parse_scene(bilayer_raw((6, 2, 2)))
    with pytest.raises(SettingError, match="solver.fem.law"):
        make_problem(sc, sc.fem.replace(law="numba"))
    assert make_problem(sc, sc.fem.replace(law="auto")).qkernel.law == "numpy"
