"""Inverse design (issue 16): the loop fraction f, the gLSM adjoint, objectives, the design loop.

The FEM halves (f = 0 / 1 in the FEM, its Taylor test, gLSM-FEM gradient agreement) are in
tests/test_design_fem.py."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from fdcheck import assert_fd
from helpers import ROOT, bilayer_raw

from loopgel.core.contract import StepRecord
from loopgel.core.energy import FractionLaw, GelLaw
from loopgel.core.lattice import build_lattice, fraction_stretch, initial_stretch
from loopgel.core.params import Material
from loopgel.core.scene import load_scene, parse_scene
from loopgel.design.filter import binarise, density_filter, project, project_deriv
from loopgel.design.forward import GlsmForward, NotDifferentiable, fold_on_path
from loopgel.design.objectives import Target
from loopgel.design.scene_out import dumps
from loopgel.design.spec import DesignError, parse_design

# a small bilayer (loops in the bottom layer), stopped at 27 C where loops are partly open
SMALL = bilayer_raw((4, 2, 2), T_end=27.0, increments=3)


def small_scene(**protocol):
    raw = copy.deepcopy(SMALL)
    raw["protocol"].update(protocol)
    return parse_scene(raw, "small.toml")


# --- the law -------------------------------------------------------------------------------
def test_fraction_law_ends_are_the_two_materials():
    """f = 0 is the plain law and f = 1 the loop law, to round-off (energy and both derivatives)."""
    rng = np.random.default_rng(0)
    I1 = 3.0 * rng.uniform(1.2, 3.4, 50)
    J = rng.uniform(1.2, 6.0, 50)
    pU = rng.uniform(0.0, 1.0, 50)
    loop, plain = GelLaw(Material(l=5.0)), GelLaw(Material(l=0.0), loops=False)
    for f, ref, p in ((0.0, plain, 0.0 * pU), (1.0, loop, pU)):
        fl = FractionLaw.bound(loop, f)
        for a, b in ((fl.energy(I1, J, 20.0, pU), ref.energy(I1, J, 20.0, p)),
                     (fl.dI1(I1, pU), ref.dI1(I1, p)), (fl.dJ(J, 20.0, pU), ref.dJ(J, 20.0, p))):
            np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-18)


def test_fraction_law_f_derivative_against_differences():
    """lattice_df (analytic d/df of u_I1, u_J at fixed p_U and pre) against central differences."""
    rng = np.random.default_rng(1)
    I1, J, pU, pre = 3.0 * rng.uniform(0.8, 2.0, 30), rng.uniform(1.2, 6.0, 30), rng.uniform(0, 1, 30), 1.3
    f = rng.uniform(0.1, 0.9, 30)
    loop = GelLaw(Material(l=5.0))
    da, db = FractionLaw.bound(loop, f).lattice_df(I1, J, 22.0, pU, pre)
    h = 1e-6
    # to the differences' own error (tests/fdcheck.py): truncation measured by step doubling,
    # round-off in units of the coefficients' size (u_J is a difference of pressures)
    size = np.abs(FractionLaw.bound(loop, f).lattice_derivs(I1, J, 22.0, pU, pre)).max()
    for k, exact in ((0, da), (1, db)):
        assert_fd(lambda ff, k=k: FractionLaw.bound(loop, ff).lattice_derivs(I1, J, 22.0, pU, pre)[k], f, h, exact,
                  scale=size)


def test_fraction_stretch_ends_and_derivative():
    """pre(0), pre(1) are the plain and loop free-swelling stretches at T_init; dpre/df by the implicit
    function theorem agrees with central differences of pre(f) (interior f)."""
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    lat = build_lattice(sc)
    loop = lat.laws[1]
    f = np.array([0.0, 1.0, 0.1, 0.37, 0.5, 0.81, 0.95])
    pre, d = fraction_stretch(sc, loop, f)
    assert abs(pre[0] - initial_stretch(sc, lat.laws[0])) < 1e-13
    assert abs(pre[1] - initial_stretch(sc, loop)) < 1e-13
    # pre(f) is polished by Newton to the round-off of eq. (11); d itself divides by a central
    # difference ds/dlam of the same step, so both carry the error class of tests/fdcheck.py
    assert_fd(lambda ff: fraction_stretch(sc, loop, ff)[0], f[2:], 1e-6, d[2:])
    assert np.all(np.diff(pre[[0, 2, 3, 4, 5, 6, 1]]) > 0)  # more loops swell more


@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_glsm_fraction_zero_one_is_the_two_materials(mode):
    """The bilayer as a loop fraction (f = 1 in the loop layer, 0 elsewhere) is the bilayer itself."""
    from loopgel.glsm.api import solve

    sc = small_scene()
    st = sc.glsm.replace(mode=mode, tol=1e-11)
    a = solve(sc, st)
    lat = build_lattice(sc)
    b = solve(sc, st, lattice=build_lattice(sc, frac=(lat.cell_mat == 1).astype(float)))
    L = float(np.max(lat.extent(a.x)))
    assert np.max(np.abs(a.x - b.x)) / L < 1e-12
    for k in ("phi", "pU", "lam_bar"):
        np.testing.assert_allclose(b.fields[k], a.fields[k], rtol=0, atol=1e-12)
    assert 0.05 < a.fields["pU"].max() < 0.95  # loops partly open at 27 C


@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_fraction_lattice_runs_the_numpy_kernels(mode):
    """A loop fraction (per-element laws) runs the numpy kernels: 'auto' picks them, 'numba' is one
    clear refusal, the design's forward model selects 'numpy' explicitly (and its solution says so).
    Where numba is installed, the numpy loop-fraction forces at f = 0 / 1 equal the compiled kernels'
    forces of the two-material bilayer to 1e-12 (so the choice costs speed, not the law)."""
    from loopgel.glsm import fastkernel
    from loopgel.glsm.model import GelEnergy, KernelUnavailable

    sc = small_scene()
    lat = build_lattice(sc)
    latf = build_lattice(sc, frac=(lat.cell_mat == 1).astype(float))
    assert GelEnergy(latf, mode, "auto").backend == "numpy"
    with pytest.raises(KernelUnavailable, match="loop fraction"):
        GelEnergy(latf, mode, "numba")
    fw = GlsmForward(sc, sc.glsm.replace(kernel="auto"))
    assert fw.settings.kernel == "numpy"
    assert fw.solve(np.full(fw.n_design, 0.5)).info["kernel"] == "numpy"
    if not fastkernel.available():
        return
    nb, npf = GelEnergy(lat, mode, "numba"), GelEnergy(latf, mode, "numpy")
    assert nb.backend == "numba"
    rng = np.random.default_rng(5)
    x = lat.X * 1.1 + 0.05 * sc.size * rng.standard_normal(lat.X.shape)
    pU = npf.pU_steady(npf.geometry(x))
    F_nb, F_np = nb.forces(x, 27.0, pU), npf.forces(x, 27.0, pU)
    assert 0.05 < pU.max() < 0.95
    assert np.max(np.abs(F_np - F_nb)) / np.max(np.abs(F_nb)) < 1e-12


# --- the adjoint: Taylor test ----------------------------------------------------------------
def _taylor(forward, targets, f0, d, hs):
    def J(f):
        x = forward.solve(f).x
        return sum(t.value_grad(x)[0] for t in targets), x

    J0, x0 = J(f0)
    dJdx = sum(t.value_grad(x0)[1] for t in targets)
    g = forward.gradient(dJdx)
    rem = [abs(J(f0 + h * d)[0] - J0 - h * float(g @ d)) for h in hs]
    return float(np.polyfit(np.log(hs), np.log(rem), 1)[0]), rem, g


def taylor_targets(lat, rng):
    return [Target("curve", lat, kappa=[0.05]),
            Target("nodes", lat, y=lat.X * 1.2 + 0.3 * rng.standard_normal(lat.X.shape), weight=0.5)]


@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_glsm_gradient_taylor(mode):
    """|J(f + h d) - J(f) - h dJ.d| falls as h^2 (fitted order 1.8-2.2) for a random direction d, with
    loops partly open (27 C): the adjoint gradient is exact (to the tangent's accuracy)."""
    sc = small_scene()
    fw = GlsmForward(sc, sc.glsm.replace(mode=mode, tol=1e-12))
    rng = np.random.default_rng(3)
    f0 = rng.uniform(0.25, 0.75, fw.n_design)
    fw.solve(f0)
    pU = fw.sol.fields["pU"]
    assert 0.01 < pU.max() < 0.95
    d = rng.standard_normal(f0.size)
    d *= 0.2 / np.max(np.abs(d))
    order, rem, g = _taylor(fw, taylor_targets(fw.lat, rng), f0, d, [0.4, 0.2, 0.1, 0.05])
    assert 1.8 <= order <= 2.2, (order, rem)


# --- objectives, filter, scene writer, spec ------------------------------------------------------
def dome_surface(radius=16.0, half=11.0, n=24):
    """A spherical cap as (points, triangles) (scripts/make_dome_target.py)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_dome_target", ROOT / "scripts" / "make_dome_target.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.dome(radius, half, n)


@pytest.mark.parametrize("kind", ["curve", "quadric", "curvature", "fold", "delta_z", "nodes", "points", "surface"])
def test_objective_gradients(kind):
    """dJ/dx of every target kind against central differences on a curled, noisy sheet."""
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    lat = build_lattice(sc)
    rng = np.random.default_rng(5)
    X = lat.X
    R = 12.0
    c = X[:, 0] - 9.0
    x = np.stack([(R - X[:, 2]) * np.sin(c / R) * 1.2, X[:, 1] * 1.2, R - (R - X[:, 2]) * np.cos(c / R)], 1)
    x += 0.05 * rng.standard_normal(X.shape)
    par = {"curve": {"kappa": [0.08, -0.04]}, "quadric": {"kx": 0.05, "ky": -0.03}, "curvature": {"value": 0.04},
           "fold": {"value": 120.0, "column": 9}, "delta_z": {"value": 5.0},
           "nodes": {"y": X + 0.3 * rng.standard_normal(X.shape)}}
    if kind == "surface":
        from loopgel.design.surface import HeightField

        par["surface"] = {"surface": HeightField(*dome_surface(30.0, 14.0, 40)), "stretch": None}
    t = Target(kind, lat, **par.get(kind, {}))
    if kind == "points":
        t = Target(kind, lat, y=t.mid.X * 1.1 + 0.2 * rng.standard_normal(t.mid.X.shape))
    J, g, _ = t.value_grad(x)
    d = rng.standard_normal(x.shape)
    h = 1e-6

    def fd_at(hh: float) -> float:
        return (t.value_grad(x + hh * d)[0] - t.value_grad(x - hh * d)[0]) / (2 * hh)

    fd = fd_at(h)
    # the method's error, measured rather than assumed: truncation (O(h^2)) and the round-off of
    # J's cancellation (~ eps |J_terms| / h, larger than eps |J| / h where J is a small difference
    # of large terms) both show as the spread of the estimate over h / 2, h, 2 h
    tol = 8 * np.finfo(float).eps * abs(J) / h + 2 * (abs(fd_at(2 * h) - fd) + abs(fd_at(h / 2) - fd))
    assert abs(fd - float(np.sum(g * d))) <= tol, (fd, float(np.sum(g * d)), tol)


def test_curve_target_is_the_arc():
    """A one-piece curve target of curvature 1/R is a circular arc of radius R; the shape error of
    the arc itself is zero and the fitted stretch is the layout's."""
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    lat = build_lattice(sc)
    t = Target("curve", lat, kappa=[1.0 / 12.0])
    y = t.layout(1.17)
    r = np.hypot(y[:, 0], y[:, 2] - 12.0)
    np.testing.assert_allclose(r, 12.0, rtol=1e-12)
    p = t.mid.points(lat.X)
    x = lat.X.copy()
    x[:] = 0.0
    # put the mid-surface on the arc: every node at its column's arc point (thickness ignored)
    for q in range(t.mid.P):
        sel = (lat.X[:, 0] == p[q, 0]) & (lat.X[:, 1] == p[q, 1])
        x[sel] = y[q]
    _, _, info = t.value_grad(x)
    assert info["shape_error"] < 1e-7
    assert abs(info["stretch"] - 1.17) < 1e-6


def test_filter_and_projection():
    ijk = np.array([(i, j, k) for i in range(5) for j in range(3) for k in range(2)])
    W = density_filter(ijk, 1.6)
    np.testing.assert_allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0)
    assert W[0, 1] == 0.0  # (0, 0, 0) and (0, 0, 1): different layers never mix
    ft = np.linspace(0.0, 1.0, 41)
    for beta in (1.0, 8.0):
        p = project(ft, beta)
        assert abs(p[0]) < 1e-15 and abs(p[-1] - 1.0) < 1e-15
        h = 1e-6
        np.testing.assert_allclose(project_deriv(ft, beta), (project(ft + h, beta) - project(ft - h, beta)) / (2 * h),
                                   rtol=1e-6)
    assert np.array_equal(binarise(ft), (ft >= 0.5).astype(float))


def test_scene_writer_round_trip():
    """Every shipped scene written back to TOML parses to the same document."""
    for p in sorted((ROOT / "scenes").glob("*.toml")):
        raw = tomllib.loads(p.read_text())
        assert tomllib.loads(dumps(raw, "header\nline")) == raw, p.name


@pytest.mark.parametrize("fill", [0.0, 1.0])
def test_binary_design_of_one_material_is_a_scene(fill):
    """A binary design all plain (or all loops) is written without the unused material (a scene
    refuses a material no element uses) and parses to that layout; a mixed one keeps both."""
    from loopgel.design.scene_out import design_scene_raw

    sc = small_scene()
    lat = build_lattice(sc)
    for fb, names in ((np.full(lat.n_cells, fill), ["loops"] if fill else ["plain"]),
                      ((lat.cell_mat == 1).astype(float), ["plain", "loops"])):
        out = parse_scene(tomllib.loads(dumps(design_scene_raw(sc, lat, fb, "d", "d"))), "d.toml")
        assert sorted(out.material_names) == sorted(names)
        mats = np.array(out.material_names)[out.element_material[tuple(lat.cell_ijk.T)]]
        np.testing.assert_array_equal(mats, np.where(fb >= 0.5, "loops", "plain"))


def _design_raw(tmp_path, **over):
    raw = {"scene": str(tmp_path / "small.toml"), "target": [{"kind": "curve", "curvature": [0.05]}]}
    raw.update(over)
    return raw


def test_design_file_errors(tmp_path):
    """Bad design files: one DesignError naming the key."""
    (tmp_path / "small.toml").write_text(dumps(SMALL))
    cases = [
        ({"target": [{"kind": "helix"}]}, "target[0].kind"),
        ({"target": []}, "target"),
        ({"projection": {"beta": [1.0, 4.0], "iterations": [5]}}, "projection.iterations"),
        ({"solver": "abaqus"}, "solver"),
        ({"solver": {"name": "glsm", "glsm": {"mode": "fast"}}}, "solver.glsm.mode"),
        ({"filter": {"radius": -1.0}}, "filter.radius"),
        ({"target": [{"kind": "fold", "i": 99, "angle": 90.0}]}, "target[0].i"),
        ({"target": [{"kind": "nodes"}]}, "target[0]"),
        ({"unknown": 1}, "unknown"),
    ]
    for over, key in cases:
        with pytest.raises(DesignError) as e:
            parse_design(_design_raw(tmp_path, **over), str(tmp_path / "d.toml"))
        assert f": {key}: " in str(e.value), (key, str(e.value))
    bad = copy.deepcopy(SMALL)
    bad["materials"]["loops"]["chi1"] = 0.6
    (tmp_path / "small.toml").write_text(dumps(bad))
    with pytest.raises(DesignError, match="differ only in l"):
        parse_design(_design_raw(tmp_path), str(tmp_path / "d.toml"))


def test_fold_on_the_path_is_refused():
    """A path with an increment reached by relaxation (or a FIRE burst) is not differentiated."""
    sc = small_scene()
    fw = GlsmForward(sc)
    rec = StepRecord(0, "increment", 28.0, 0.0, 0.0, 0.5, 4, 1e-10, "newton")
    ok = SimpleNamespace(records=[rec])
    assert fold_on_path(ok) is None
    for bad in (StepRecord(0, "relaxation", 27.5, 0.0, 0.0, 0.5, 9, 1e-10, "relaxation"),
                StepRecord(0, "increment", 27.5, 0.0, 0.0, 0.5, 9, 1e-10, "newton", extra={"fallbacks": 1})):
        fw.sol = SimpleNamespace(records=[rec, bad])
        with pytest.raises(NotDifferentiable, match="crosses a fold .*T = 27.5"):
            fw.gradient(np.zeros((fw.scene.node_shape[0], 3)))


# --- one short design run, end to end ------------------------------------------------------------
def test_short_design_run(tmp_path):
    """A small sheet (8x2x2, 30 -> 20 C) designed to the node positions of a known pattern (loops in
    the bottom layer of the left half, on top in the right half: an S): 15 L-BFGS-B iterations
    (beta 1, then 8) from a noisy uniform start reduce the objective at least 100-fold and the binary
    design is the pattern itself; it is an ordinary scene whose gLSM solve is the fraction solve of
    the binary f (to round-off)."""
    from loopgel.design.run import run_design
    from loopgel.glsm.api import solve

    raw = copy.deepcopy(SMALL)
    raw["grid"]["elements"] = [8, 2, 2]
    raw["protocol"]["step"] = [{"T": 20.0, "increments": 3}]
    raw["boundary"]["fix"] = [{"nodes": {"i": 4}, "dofs": ["x"]}, {"nodes": {"i": 4, "j": 0, "k": 0}, "dofs": ["y", "z"]},
                              {"nodes": {"i": 4, "j": 2, "k": 0}, "dofs": ["z"]}]
    (tmp_path / "sheet.toml").write_text(dumps(raw))
    pat = copy.deepcopy(raw)
    pat["layout"]["region"] = [{"i": [0, 3], "k": 0, "material": "loops"}, {"i": [4, 7], "k": 1, "material": "loops"}]
    (tmp_path / "pattern.toml").write_text(dumps(pat))
    design = {"name": "s_small", "scene": "sheet.toml", "check": "none",
              "solver": {"name": "glsm", "glsm": {"tol": 1e-9}},
              "target": [{"kind": "nodes", "scene": "pattern.toml"}],
              "filter": {"radius": 1.0}, "projection": {"beta": [1.0, 8.0], "iterations": [10, 5]},
              "initial": {"value": 0.5, "noise": 0.1, "seed": 2}}
    (tmp_path / "d.toml").write_text(dumps(design))
    res = run_design(tmp_path / "d.toml", tmp_path / "out", log=lambda m: None, render=False)
    J = [h["J"] for h in res["history"]]
    assert res["history"][0]["iteration"] == 0 and res["history"][-1]["iteration"] <= 15
    J_bin = res["table"][1]["J"]
    assert J_bin < J[0] / 100.0, (J, J_bin)
    sc = load_scene(tmp_path / "out" / "design_scene.toml")
    z = np.load(tmp_path / "out" / "fraction.npz")
    lat = build_lattice(sc)
    assert np.array_equal((lat.cell_mat == sc.material_names.index("loops")).astype(float), z["f_binary"])
    target = build_lattice(load_scene(tmp_path / "pattern.toml"))
    assert np.array_equal(lat.cell_mat, target.cell_mat)  # the known pattern, recovered
    a = solve(sc, sc.glsm.replace(tol=1e-9))
    b = GlsmForward(load_scene(tmp_path / "sheet.toml"), sc.glsm.replace(tol=1e-9)).solve(z["f_binary"])
    np.testing.assert_allclose(a.x, b.x, atol=1e-10)
    assert Path(tmp_path / "out" / "history.csv").read_text().count("\n") == len(J) + 1


def test_cli_design_bad_file(tmp_path, capsys):
    """``loopgel design`` on a bad design file: exit code 2 and one line naming the file and key."""
    from loopgel.cli.main import main

    (tmp_path / "small.toml").write_text(dumps(SMALL))
    (tmp_path / "d.toml").write_text(dumps(_design_raw(tmp_path, target=[{"kind": "curve"}])))
    rc = main(["design", str(tmp_path / "d.toml"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "d.toml: target[0].curvature: missing" in err[0], err


def test_robust_objective_is_the_mean_over_K(tmp_path):
    """Robust design: the objective and its gradient are the means over the K samples."""
    from loopgel.design.run import make_design
    from loopgel.design.spec import load_design

    (tmp_path / "small.toml").write_text(dumps(SMALL))
    raw = _design_raw(tmp_path, robust={"K": [3e5, 3e6]}, solver={"name": "glsm", "glsm": {"tol": 1e-10}})
    (tmp_path / "d.toml").write_text(dumps(raw))
    spec = load_design(tmp_path / "d.toml")
    rob = make_design(spec, log=None)
    f = np.random.default_rng(0).uniform(0.2, 0.8, rob.forwards[0].n_design)
    ev = rob.evaluate_f(f)
    single = []
    for K in spec.robust_K:
        s = copy.copy(spec)
        s.robust_K = []
        s.scene = spec.scene_with_K(K)
        single.append(make_design(s, log=None).evaluate_f(f))
    assert single[0].J != pytest.approx(single[1].J, rel=1e-3)  # K matters at 27 C
    assert ev.J == pytest.approx(0.5 * (single[0].J + single[1].J), rel=1e-12)
    np.testing.assert_allclose(ev.grad, 0.5 * (single[0].grad + single[1].grad), rtol=1e-9, atol=1e-18)


def test_refused_trial_points_are_backed_off_from():
    """Trial points whose forward path crosses a fold are refused, not differentiated: on a
    quadratic J = |rho - c|^2 whose forward model 'crosses a fold' for rho_0 > 0.6 (c_0 = 0.9
    beyond), L-BFGS-B from rho = 0.2 meets refused points and backs off: the run ends (no error)
    at an accepted point, at most 0.6 in rho_0, with J less than a third of the start's; a stage
    whose start is refused (beta 4 'folds' for rho_0 > 0.4) ends the continuation with the previous
    stage's design, evaluated at its beta."""
    from loopgel.design.optimize import Design, Evaluation

    c = np.array([0.9, 0.3, 0.7])
    cells = np.array([[0, 0, 0], [5, 0, 0], [10, 0, 0]])  # filter radius 1: W = identity

    class Fake(Design):
        def evaluate(self, rho, beta):
            if rho[0] > 0.6 or (beta > 2.0 and rho[0] > 0.4):
                raise NotDifferentiable("fake: the path from T_init crosses a fold (test)")
            self.n_evals += 1
            d = rho - c
            return Evaluation(float(d @ d), {"beta": beta}, None, 2.0 * d, rho.copy(), [], [])

    J0 = float(np.sum((0.2 - c) ** 2))
    dsg = Fake([], [], cells, radius=1.0, log=None)
    rho, ev = dsg.run(np.full(3, 0.2), [1.0], [15])
    assert dsg.refused and all("fold" in r for r in dsg.refused)
    assert rho[0] <= 0.6 and ev.J < J0 / 3, (rho, ev.J, J0)
    assert np.array_equal(ev.f, rho) and dsg.final_beta == 1.0
    dsg = Fake([], [], cells, radius=1.0, log=None)
    rho2, ev2 = dsg.run(np.full(3, 0.2), [1.0, 4.0], [15, 5])
    assert dsg.final_beta == 1.0 and 0.4 < rho2[0] <= 0.6 and ev2.terms["beta"] == 1.0, rho2
    assert np.array_equal(ev2.f, rho2)


# --- several states along the protocol (issue 27) ------------------------------------------------
TWO_STATES = [{"T": 28.0, "increments": 2}, {"T": 26.0, "increments": 2}]


def two_state_targets(lat, rng):
    """A curve at the end of the first step (28 C) and a node target plus a quadric at 26 C."""
    return [Target("curve", lat, kappa=[0.05], step=0),
            Target("nodes", lat, y=lat.X * 1.2 + 0.3 * rng.standard_normal(lat.X.shape), weight=0.5, step=1),
            Target("quadric", lat, kx=0.03, ky=-0.02, step=1)]


def multi_state_taylor(fw, rng):
    """Taylor remainders of the multi-state objective of ``Design.evaluate_f`` (the design loop's
    own sum over the states) along a random direction."""
    from loopgel.design.optimize import Design

    f0 = rng.uniform(0.25, 0.75, fw.n_design)
    dsg = Design([fw], [two_state_targets(build_lattice(fw.scene, frac=f0, loops=fw.loops), rng)],
                 build_lattice(fw.scene).cell_ijk, log=None)
    ev = dsg.evaluate_f(f0)
    pU = [s.fields["pU"].max() for s in fw.sol.snapshots[1:]]
    d = rng.standard_normal(f0.size)
    d *= 0.2 / np.max(np.abs(d))
    hs = [0.4, 0.2, 0.1, 0.05]
    rem = [abs(dsg.evaluate_f(f0 + h * d, gradient=False).J - ev.J - h * float(ev.grad @ d)) for h in hs]
    return float(np.polyfit(np.log(hs), np.log(rem), 1)[0]), rem, ev, pU


@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_glsm_multi_state_gradient_taylor(mode):
    """Two states of one path (28 C and 26 C, loops partly open at both): the objective is the sum
    of the targets at their states, its gradient the sum of each state's adjoint; Taylor remainder
    of fitted order 1.8-2.2.  The two states' shapes differ (the second is not the first)."""
    sc = small_scene(step=TWO_STATES)
    fw = GlsmForward(sc, sc.glsm.replace(mode=mode, tol=1e-12))
    order, rem, ev, pU = multi_state_taylor(fw, np.random.default_rng(3))
    assert all(0.01 < p < 0.95 for p in pU), pU
    assert np.max(np.abs(fw.x_at(0) - fw.x_at(1))) > 1e-3
    assert set(ev.shape_errors) == {0, 1}  # the curve (28 C) and the nodes (26 C): one error per state
    assert 1.8 <= order <= 2.2, (order, rem)


def test_state_gradient_is_that_states_own():
    """The gradient at an intermediate state is the adjoint of that state's equilibrium: the same as
    the gradient of the scene whose protocol stops there."""
    rng = np.random.default_rng(4)
    sc = small_scene(step=TWO_STATES)
    short = small_scene(step=TWO_STATES[:1])
    a, b = GlsmForward(sc, sc.glsm.replace(tol=1e-12)), GlsmForward(short, short.glsm.replace(tol=1e-12))
    f = rng.uniform(0.2, 0.8, a.n_design)
    a.solve(f)
    b.solve(f)
    np.testing.assert_allclose(a.x_at(0), b.sol.x, rtol=0, atol=1e-12)
    t = Target("curve", a.lat, kappa=[0.05])
    g = t.value_grad(a.x_at(0))[1]
    ga, gb = a.gradient(g, 0), b.gradient(g)
    assert np.max(np.abs(ga - gb)) <= 1e-9 * np.max(np.abs(gb))
    assert np.max(np.abs(a.gradient(g) - ga)) > 1e-3 * np.max(np.abs(ga))  # the end state's differs


def test_fold_before_a_state_is_refused_after_it_is_not():
    """A fold on the path before a state refuses that state's gradient; one after it does not."""
    sc = small_scene(step=TWO_STATES)
    fw = GlsmForward(sc)
    fw.solve(np.full(fw.n_design, 0.5))
    recs = list(fw.sol.records)
    bad = StepRecord(1, "relaxation", 27.0, 0.0, 0.0, 0.5, 9, 1e-10, "relaxation")
    fw.sol.records = recs + [bad]
    z = np.zeros_like(fw.sol.x)
    assert fw.gradient(z, 0).shape == (fw.n_design,)
    with pytest.raises(NotDifferentiable, match="T = 27"):
        fw.gradient(z, 1)
    with pytest.raises(NotDifferentiable):
        fw.gradient(z)


def test_target_states_in_the_design_file(tmp_path):
    """``T`` / ``force`` of a [[target]]: the protocol step ending there; a point that no step ends at
    is one DesignError naming the key."""
    raw = copy.deepcopy(SMALL)
    raw["protocol"]["step"] = TWO_STATES
    (tmp_path / "small.toml").write_text(dumps(raw))
    d = _design_raw(tmp_path, target=[{"kind": "curve", "curvature": [0.05], "T": 28.0},
                                      {"kind": "quadric", "kx": 0.1, "ky": 0.0, "T": 26.0, "force": 0.0},
                                      {"kind": "delta_z", "value": 1.0}])
    spec = parse_design(d, str(tmp_path / "d.toml"))
    assert [t.step for t in spec.targets] == [0, 1, None]
    assert spec.targets[0].at == "T = 28 C"
    for bad, key in (({"T": 27.0}, "target[0].T"), ({"force": 2.0}, "target[0].force")):
        with pytest.raises(DesignError) as e:
            parse_design(_design_raw(tmp_path, target=[{"kind": "curve", "curvature": [0.05], **bad}]),
                         str(tmp_path / "d.toml"))
        assert f": {key}: no protocol step ends at" in str(e.value), str(e.value)


def test_two_state_design_run(tmp_path):
    """A short two-state design run end to end (a curve at 28 C, a quadric at 26 C): the results
    table has one row per state for the continuous design and for the binary one, the history a
    shape error per state, the largest of which is the run's shape error."""
    from loopgel.design.run import run_design

    raw = copy.deepcopy(SMALL)
    raw["protocol"]["step"] = TWO_STATES
    (tmp_path / "small.toml").write_text(dumps(raw))
    d = _design_raw(tmp_path, check="none", solver={"name": "glsm", "glsm": {"tol": 1e-9}},
                    target=[{"kind": "curve", "curvature": [0.05], "T": 28.0},
                            {"kind": "quadric", "kx": 0.02, "ky": -0.02, "T": 26.0}],
                    projection={"beta": [1.0], "iterations": [2]})
    (tmp_path / "d.toml").write_text(dumps(d))
    res = run_design(tmp_path / "d.toml", tmp_path / "out", log=lambda m: None, render=False)
    states = [r["design"] for r in res["table"]]
    assert states == ["continuous (beta 1)", "continuous, state T = 28 C", "continuous, state T = 26 C",
                      "binary (design_scene.toml)", "binary, state T = 28 C", "binary, state T = 26 C"], states
    h = res["history"][-1]
    assert h["shape_error"] == max(h["shape_error[0]"], h["shape_error[1]"])
    assert res["target_descriptions"][0].endswith("at T = 28 C")


# --- targets from mesh files (issue 27) -------------------------------------------------------------
@pytest.mark.parametrize("ext", ["stl", "obj", "ply", "vtu"])
def test_surface_target_from_mesh_files(tmp_path, ext):
    """A dome written as STL / OBJ / PLY / VTU (meshio) is read back as the same height field; the
    sheet laid on the dome itself (at the fitted scale, turned and moved) has shape error 0 and the
    fitted scale; a quadric kx = ky = 1/R is the same target to the mesh's linear interpolation."""
    import meshio

    from loopgel.design.surface import HeightField, read_surface

    pts, tri = dome_surface(16.0, 11.0, 44)
    f = tmp_path / f"dome.{ext}"
    meshio.write(str(f), meshio.Mesh(pts, [("triangle", tri)]), **({"binary": False} if ext in ("stl", "ply") else {}))
    P, T = read_surface(f)
    assert len(T) == len(tri)
    hf = HeightField(P, T, str(f))
    sc = small_scene()
    raw = copy.deepcopy(SMALL)
    raw["grid"]["elements"] = [6, 6, 2]
    lat = build_lattice(parse_scene(raw, "sq.toml"))
    t = Target("surface", lat, surface=hf, stretch=None)
    y = t.layout(1.2)
    Rz = np.array([[np.cos(0.3), -np.sin(0.3), 0.0], [np.sin(0.3), np.cos(0.3), 0.0], [0.0, 0.0, 1.0]])
    x = np.zeros_like(lat.X)
    p = t.mid.points(lat.X)
    for q in range(t.mid.P):
        x[(lat.X[:, 0] == p[q, 0]) & (lat.X[:, 1] == p[q, 1])] = y[q] @ Rz.T + 3.0
    _, _, info = t.value_grad(x)
    assert info["shape_error"] < 1e-6 and abs(info["stretch"] - 1.2) < 1e-5, info
    quad = Target("quadric", lat, kx=1 / 16.0, ky=1 / 16.0, stretch=1.2)
    assert quad.value_grad(x)[2]["shape_error"] < 0.01  # the sphere against its parabola, 7x7 sheet
    del sc


def test_surface_target_errors(tmp_path):
    """A mesh file that cannot be read, holds no surface, or does not cover the sheet: one DesignError
    naming the key."""
    import meshio

    from loopgel.design.run import make_design
    from loopgel.design.spec import load_design

    (tmp_path / "small.toml").write_text(dumps(SMALL))
    (tmp_path / "junk.stl").write_text("not a mesh\n")
    pts, tri = dome_surface(16.0, 11.0, 12)
    meshio.write(str(tmp_path / "lines.vtu"), meshio.Mesh(pts, [("line", tri[:, :2])]))
    meshio.write(str(tmp_path / "tiny.obj"), meshio.Mesh(pts * 0.05, [("triangle", tri)]))
    for fname, key, what in (("junk.stl", "target[0].file", "cannot be read"),
                             ("lines.vtu", "target[0].file", "no triangles"),
                             ("missing.obj", "target[0].file", "no such file")):
        with pytest.raises(DesignError) as e:
            parse_design(_design_raw(tmp_path, target=[{"kind": "surface", "file": fname}]), str(tmp_path / "d.toml"))
        assert f": {key}: " in str(e.value) and what in str(e.value), str(e.value)
    (tmp_path / "d.toml").write_text(dumps(_design_raw(tmp_path, target=[{"kind": "surface", "file": "tiny.obj"}])))
    with pytest.raises(DesignError, match="does not cover the sheet"):
        make_design(load_design(tmp_path / "d.toml"), log=None)


def test_warm_start_from_the_previous_path():
    """The gLSM forward model starts every increment's Newton from the previous solve's equilibrium
    there (moved by the path's change since): for a nearby f, the same equilibria as a cold solve
    (to the Newton tolerance), every increment warm-started, and fewer Newton iterations."""
    sc = small_scene(step=TWO_STATES)
    st = sc.glsm.replace(tol=1e-11)
    warm, cold = GlsmForward(sc, st), GlsmForward(sc, st)
    cold.warm = False
    rng = np.random.default_rng(8)
    f = rng.uniform(0.2, 0.8, warm.n_design)
    warm.solve(f)
    assert warm.warm_hits == 0  # nothing to start from
    f2 = np.clip(f + 0.05 * rng.standard_normal(f.size), 0, 1)
    a, b = warm.solve(f2), cold.solve(f2)
    n_inc = sum(r.kind == "increment" for r in a.records)
    assert warm.warm_hits == n_inc  # every increment (the initial state is the stress-free start)
    L = float(np.max(warm.lat.extent(b.x)))
    for k in (0, 1):
        assert np.max(np.abs(warm.x_at(k) - cold.x_at(k))) / L < 1e-9
    its = [sum(r.iterations for r in s.records) for s in (a, b)]
    assert its[0] < its[1], its
