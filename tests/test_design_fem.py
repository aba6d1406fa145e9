"""Inverse design in the FEM (issue 16): f = 0 / 1, the adjoint's Taylor test, and the gLSM (Gauss
points) and FEM (Q1, k = 1, 2x2x2 quadrature) gradients of the same discrete energy.

One FractionSolver (compiled once) serves every test; the small bilayer stops at 27 C, where loops
are partly open."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import fem_only, solve
from test_design import SMALL, _taylor, small_scene, taylor_targets

pytestmark = [*fem_only, pytest.mark.slow]  # the design forms compile: 746 s cold at load 20 (make test step 2)


@pytest.fixture(scope="module")
def fem_forward():
    from loopgel.design.forward import FemForward

    sc = small_scene()
    return FemForward(sc, sc.fem.replace(tol=1e-12))


def test_fem_fraction_zero_one_is_the_two_materials(fem_forward):
    """The bilayer as a loop fraction (1 in the loop layer, 0 elsewhere) in the FEM's own residual form
    is the FEM bilayer (fem.api) to round-off."""
    from loopgel.core.lattice import build_lattice

    sc = fem_forward.scene
    lat = build_lattice(sc)
    a = solve("fem", SMALL, tol=1e-12)
    b = fem_forward.solve((lat.cell_mat == 1).astype(float))
    L = float(np.max(lat.extent(a.x)))
    assert np.max(np.abs(a.x - b.x)) / L < 1e-12
    for k in ("phi", "pU", "lam_bar"):
        np.testing.assert_allclose(b.fields[k], a.fields[k], rtol=0, atol=1e-11)
    assert 0.05 < a.fields["pU"].max() < 0.95


def test_fem_gradient_taylor(fem_forward):
    """Taylor remainder of the FEM adjoint gradient: fitted order 1.8-2.2 (random direction)."""
    rng = np.random.default_rng(3)
    f0 = rng.uniform(0.25, 0.75, fem_forward.n_design)
    fem_forward.solve(f0)
    assert 0.01 < fem_forward.sol.fields["pU"].max() < 0.95
    d = rng.standard_normal(f0.size)
    d *= 0.2 / np.max(np.abs(d))
    order, rem, _ = _taylor(fem_forward, taylor_targets(fem_forward.lat, rng), f0, d, [0.4, 0.2, 0.1, 0.05])
    assert 1.8 <= order <= 2.2, (order, rem)


def test_glsm_gauss_and_fem_q1_gradients_agree(fem_forward):
    """The same discrete energy (gLSM Gauss points = FEM Q1, k = 1, 2x2x2 quadrature): node positions to
    round-off, adjoint gradients to 1e-6 of their largest entry."""
    from loopgel.design.forward import GlsmForward

    sc = fem_forward.scene
    g = GlsmForward(sc, sc.glsm.replace(mode="gauss", tol=1e-12))
    rng = np.random.default_rng(7)
    f0 = rng.uniform(0.1, 0.9, g.n_design)
    xg = g.solve(f0).x
    xf = fem_forward.solve(f0).x
    assert np.max(np.abs(xg - xf)) < 1e-11
    targets = taylor_targets(g.lat, rng)
    dJdx = sum(t.value_grad(xg)[1] for t in targets)
    gg, gf = g.gradient(dJdx), fem_forward.gradient(dJdx)
    assert np.max(np.abs(gg - gf)) <= 1e-6 * np.max(np.abs(gg))


# --- several states along the protocol (issue 27) ------------------------------------------------
@pytest.fixture(scope="module")
def fem_two_states():
    from test_design import TWO_STATES

    from loopgel.design.forward import FemForward

    sc = small_scene(step=TWO_STATES)
    return FemForward(sc, sc.fem.replace(tol=1e-12))


def test_fem_multi_state_gradient_taylor(fem_two_states):
    """The multi-state objective (28 C and 26 C of one path) in the FEM: Taylor order 1.8-2.2."""
    from test_design import multi_state_taylor

    order, rem, ev, pU = multi_state_taylor(fem_two_states, np.random.default_rng(3))
    assert all(0.01 < p < 0.95 for p in pU), pU
    assert set(ev.shape_errors) == {0, 1}
    assert 1.8 <= order <= 2.2, (order, rem)


def test_multi_state_gradients_glsm_gauss_and_fem_agree(fem_two_states):
    """The multi-state gradient (each state's adjoint, summed) of gLSM Gauss and FEM Q1 k = 1 agree to
    1e-6 of the largest entry; so does each state's own."""
    from test_design import two_state_targets

    from loopgel.core.lattice import build_lattice
    from loopgel.design.forward import GlsmForward
    from loopgel.design.optimize import Design

    fw = fem_two_states
    sc = fw.scene
    g = GlsmForward(sc, sc.glsm.replace(mode="gauss", tol=1e-12))
    rng = np.random.default_rng(7)
    f0 = rng.uniform(0.1, 0.9, g.n_design)
    targets = two_state_targets(build_lattice(sc, frac=f0), rng)
    cells = build_lattice(sc).cell_ijk
    eg = Design([g], [targets], cells, log=None).evaluate_f(f0)
    ef = Design([fw], [targets], cells, log=None).evaluate_f(f0)
    for k in (0, 1):
        assert np.max(np.abs(g.x_at(k) - fw.x_at(k))) < 1e-11
    assert abs(eg.J - ef.J) <= 1e-9 * abs(eg.J)
    assert np.max(np.abs(eg.grad - ef.grad)) <= 1e-6 * np.max(np.abs(eg.grad))
    dJdx = targets[0].value_grad(g.x_at(0))[1]
    g0, f0g = g.gradient(dJdx, 0), fw.gradient(dJdx, 0)
    assert np.max(np.abs(g0 - f0g)) <= 1e-6 * np.max(np.abs(g0))


def test_fem_warm_start_from_the_previous_path(fem_two_states):
    """The FEM forward model starts every increment's Newton from the previous solve's state there:
    for a nearby f the cold solve's equilibria (to the Newton tolerance), every increment warm,
    fewer Newton iterations."""
    from loopgel.core.lattice import build_lattice

    fw = fem_two_states
    rng = np.random.default_rng(8)
    f = rng.uniform(0.2, 0.8, fw.n_design)
    f2 = np.clip(f + 0.05 * rng.standard_normal(f.size), 0, 1)
    fw.warm = False
    cold = fw.solve(f2)
    xc = [fw.x_at(k).copy() for k in (0, 1)]
    fw.warm = True
    try:
        fw.solve(f)
        warm = fw.solve(f2)
    finally:
        fw.warm = True
    assert fw.warm_hits == sum(r.kind == "increment" for r in warm.records)
    L = float(np.max(build_lattice(fw.scene).extent(cold.x)))
    for k in (0, 1):
        assert np.max(np.abs(fw.x_at(k) - xc[k])) / L < 1e-9
    its = [sum(r.iterations for r in s.records) for s in (warm, cold)]
    assert its[0] < its[1], its


MPI_GRADIENT = """
import json, sys
import numpy as np
from mpi4py import MPI
sys.path.insert(0, sys.argv[1])  # tests/: the helpers
from helpers import bilayer_raw
from loopgel.core.scene import parse_scene
from loopgel.core.lattice import build_lattice
from loopgel.design.forward import state_snapshot
from loopgel.design.objectives import Target
from loopgel.fem.adjoint import FractionSolver
raw = bilayer_raw((4, 2, 2), T_end=27.0, increments=3)
raw["protocol"]["step"] = [{"T": 28.0, "increments": 2}, {"T": 26.0, "increments": 2}]
sc = parse_scene(raw, "small.toml")
f = np.random.default_rng(7).uniform(0.1, 0.9, int(np.sum(sc.element_material >= 0)))
fs = FractionSolver(sc, sc.fem.replace(tol=1e-12), frac=f, comm=MPI.COMM_WORLD)
sol = fs.solve(f)
out = {}
for k in (0, 1):
    x = state_snapshot(sol, k).x
    dJdx = Target("curve", build_lattice(sc, frac=f), kappa=[0.05]).value_grad(x)[1] if x is not None else None
    out[k] = fs.gradient(dJdx, k).tolist()
if MPI.COMM_WORLD.rank == 0:
    out["ranks"] = MPI.COMM_WORLD.size
    print("RESULT" + json.dumps(out))
"""


@pytest.mark.mpi
def test_fem_adjoint_under_mpirun_equals_serial(fem_two_states, tmp_path):
    """The FEM adjoint gradient (each state of the two-state path) with the mesh distributed over 2
    ranks equals the serial one to 1e-8 of its largest entry."""
    import json
    import os
    import subprocess
    import sys

    from loopgel.core.lattice import build_lattice
    from loopgel.design.objectives import Target
    from loopgel.fem import compat

    launcher = compat.mpiexec_command(sys.executable)
    if launcher is None:
        pytest.skip("no mpirun/mpiexec")
    (tmp_path / "grad.py").write_text(MPI_GRADIENT)
    env = dict(os.environ, PYTHONHASHSEED="0", OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    r = subprocess.run([*launcher, "-n", "2", sys.executable, str(tmp_path / "grad.py"),
                        str(Path(__file__).resolve().parent)], capture_output=True,
                       text=True, env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    par = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT"))[6:])
    assert par["ranks"] == 2
    fw = fem_two_states
    f = np.random.default_rng(7).uniform(0.1, 0.9, fw.n_design)
    fw.warm = False
    fw.solve(f)
    fw.warm = True
    for k in (0, 1):
        t = Target("curve", build_lattice(fw.scene, frac=f), kappa=[0.05])
        g = fw.gradient(t.value_grad(fw.x_at(k))[1], k)
        gp = np.asarray(par[str(k)])
        print(f"state {k}: max |g_2 - g_1| / max |g_1| = {np.max(np.abs(gp - g)) / np.max(np.abs(g)):.2e}")
        assert np.max(np.abs(gp - g)) <= 1e-8 * np.max(np.abs(g)), k
