"""gLSM solver (issue 3): exact forces, homogeneous and uniaxial analytic limits, the
bilayer bending, loop kinetics, result files."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from helpers import SYM_FIX, lam_of, solve, step_states

from loopgel.core.analytic import isotropic_roots, uniaxial
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import load_scene, parse_scene
from loopgel.glsm.element import HexKernel
from loopgel.glsm.model import GelEnergy
from loopgel.glsm.solver import GLSMProblem
from loopgel.runner.run import run

ROOT = Path(__file__).resolve().parents[1]


def _bilayer_small():
    raw = {
        "grid": {"elements": [3, 2, 2], "size": 1.3},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [{"T": 30.0}]},
    }
    return build_lattice(parse_scene(raw))


def _fd_columns(f, x, h):
    """Central differences of f (an array) along every coordinate of x, at steps h and 2h."""
    out = []
    for hh in (h, 2 * h):
        cols = []
        for n in range(x.shape[0]):
            for i in range(3):
                xp, xm = x.copy(), x.copy()
                xp[n, i] += hh
                xm[n, i] -= hh
                cols.append((np.asarray(f(xp)) - np.asarray(f(xm))) / (2 * hh))
        out.append(np.array(cols))
    return out


def _fd_tol(d1, d2, size, h):
    """The differences' own error (tests/fdcheck.py): twice the truncation, measured by step
    doubling, plus 64 ulps of the differenced quantity's size over h."""
    return 2.0 * np.abs(d2 - d1) / 3.0 + 64 * np.finfo(float).eps * size / h


@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_forces_match_finite_differences(mode):
    lat = _bilayer_small()
    rng = np.random.default_rng(1)
    x = lat.X * 1.05 + 0.06 * rng.standard_normal(lat.X.shape)
    ge = GelEnergy(lat, mode)
    geo = ge.geometry(x)
    loops = (lat.cell_mat == 1).reshape((-1,) + (1,) * (len(ge.pU_shape()) - 1))
    pU = np.clip(ge.pU_steady(geo) + 0.2, 0, 1) * loops  # p_U held fixed, not steady
    F = ge.forces(x, 24.0, pU)
    h = 1e-5  # truncation ~ h^2 and round-off ~ eps E / h (E ~ 1, F ~ 1e-3) balance near here
    d1, d2 = _fd_columns(lambda v: ge.energy(v, 24.0, pU), x, h)
    # round-off in units of the element energies summed (the total is their signed sum)
    size = np.sum(np.abs(ge.element_energy(geo, 24.0, pU)))
    tol = _fd_tol(d1, d2, size, h)
    assert np.all(np.abs(F.ravel() + d1) <= tol), np.max(np.abs(F.ravel() + d1) / tol)
    assert np.max(tol) < 1e-4 * np.max(np.abs(F))  # sharp: a wrong term is an O(1) error


@pytest.mark.parametrize("mode", ["average", "gauss"])
def test_tangent_matches_finite_differences(mode):
    """The Newton tangent, including the steady-state d p_U/d I1 term."""
    lat = _bilayer_small()
    rng = np.random.default_rng(2)
    x = lat.X * 1.1 + 0.04 * rng.standard_normal(lat.X.shape)
    ge = GelEnergy(lat, mode)
    geo = ge.geometry(x)
    pU = ge.pU_steady(geo)
    assert np.any((pU > 0.05) & (pU < 0.95))  # loops partly open: the d p_U/d I1 term matters
    K = ge.tangent(geo, 25.0, pU, ge.dpU_dI1_steady(geo)).toarray()
    h = 1e-5

    def forces(v):
        return ge.forces(v, 25.0, ge.pU_steady(ge.geometry(v))).ravel()

    d1, d2 = _fd_columns(forces, x, h)  # row j: d F / d x_j = -K[:, j]
    # a nodal force is a signed sum of element contributions of size (element energy / element
    # size), far above the net force where they cancel: round-off in those units
    size = np.sum(np.abs(ge.element_energy(geo, 25.0, pU))) / lat.size
    tol = _fd_tol(d1, d2, size, h)
    assert np.all(np.abs(K.T + d1) <= tol), np.max(np.abs(K.T + d1) / tol)
    assert np.max(tol) < 1e-4 * np.max(np.abs(K))  # sharp: a wrong term is an O(1) error


def test_element_invariants_exact_for_affine_maps():
    lat = _bilayer_small()
    A = np.array([[1.2, 0.1, 0.0], [0.0, 0.9, 0.2], [0.05, 0.0, 1.1]])
    geo = HexKernel(lat.size).geometry(np.take((lat.X @ A.T).T, lat.cells, axis=1))
    assert np.allclose(geo.J, np.linalg.det(A), rtol=1e-14)
    assert np.allclose(geo.I1, np.trace(A.T @ A), rtol=1e-14)


def test_volume_of_distorted_hex_is_exact():
    """V from 2x2x2 Gauss equals a fine midpoint quadrature of det(dx/dxi)."""
    k = HexKernel(1.0)
    rng = np.random.default_rng(3)
    from loopgel.core.lattice import HEX_OFFSETS

    xe = HEX_OFFSETS + 0.2 * rng.standard_normal((8, 3))
    V = k.geometry(xe.T[:, None, :]).J[0]
    m = 40
    t = (np.arange(m) + 0.5) / m
    xi = np.stack(np.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    from loopgel.glsm.element import _shape_derivs

    jac = np.einsum("ai,qad->qid", xe, _shape_derivs(xi))
    assert abs(V - np.mean(np.linalg.det(jac))) < 1e-4 * V


def test_average_fast_path_equals_gauss_point_path():
    """The coefficient-basis kernel (closed-form V and <tr C>) against the general 8-Gauss-point
    kinematics on strongly distorted elements: invariants and forces to round-off."""
    from loopgel.glsm.model import GelEnergy

    raw = {
        "grid": {"elements": [7, 5, 3]},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [{"T": 30.0}]},
    }
    lat = build_lattice(parse_scene(raw))
    ge = GelEnergy(lat, "average")
    rng = np.random.default_rng(11)
    x = lat.X * 1.05 + 0.12 * lat.size * rng.standard_normal(lat.X.shape)
    geo = ge.geometry(x)
    st = ge.state(x)
    assert np.allclose(st.I1, geo.I1, rtol=1e-13, atol=0)
    assert np.allclose(st.J, geo.J, rtol=1e-12, atol=0)
    pU = ge.pU_steady(geo)
    f_fast = ge.forces(x, 25.0, pU)
    f_ref = -ge.scatter(ge.element_grad(geo, 25.0, pU))
    assert np.max(np.abs(f_fast - f_ref)) < 1e-11 * np.max(np.abs(f_ref))


def _fig4(l: float, Ts) -> dict:
    raw = tomllib.loads((ROOT / "scenes" / "fig4_homogeneous.toml").read_text())
    raw["materials"]["gel"]["l"] = l
    raw["protocol"]["step"] = [{"T": float(T)} for T in Ts]
    return raw


@pytest.mark.parametrize("l,mode", [(0, "average"), (5, "average"), (5, "gauss")])
def test_homogeneous_isotropic_lambda(l, mode):
    Ts = [33.0, 30.0, 27.0, 24.0, 20.0, 15.0]
    sol = solve("glsm", _fig4(l, Ts), mode=mode)
    lat = sol.lattice
    lams = [lam_of(lat, x) for _, x in step_states(sol)]
    assert len(lams) == len(Ts)
    mat = lat.laws[0].mat
    for T, lam in zip(Ts, lams):
        ref = [r.lam for r in isotropic_roots(T, mat) if r.stable]
        assert len(ref) == 1
        assert np.allclose(lam, ref[0], rtol=2e-3), (T, lam, ref)


@pytest.mark.parametrize("l", [0, 5])
def test_uniaxial_force(l):
    raw = {
        "grid": {"elements": [4, 4, 4]},
        "materials": {"gel": {"l": l}},
        "effects": {"force": True},
        "protocol": {"T_init": 25.0, "step": [{"T": 25.0, "force": 1.0, "increments": 2}]},
        "boundary": {"fix": SYM_FIX, "force": [{"nodes": "x_max", "total": [0.7, 0, 0], "unit": "face"}]},
    }
    sol = solve("glsm", raw)
    lat, x = sol.lattice, sol.x
    lam = lat.pre[0] * lat.extent(x) / lat.extent(lat.X)
    la, lp, _ = uniaxial(25.0, 0.7, lat.laws[0].mat)
    assert abs(lam[0] / la - 1) < 5e-3 and abs(lam[1] / lp - 1) < 5e-3 and abs(lam[2] / lp - 1) < 5e-3


def test_bilayer_bends_towards_the_plain_layer(tmp_path):
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    res = run(sc, "glsm", tmp_path, progress=False)
    # published-gLSM average mode unchanged by the solver contract (issue 11): Delta z at 15 C
    assert res["delta_z"] == pytest.approx(6.9687, abs=1e-4)
    # plain layer (top, +z) on the concave side: the ends rise above the middle
    assert res["curvature_sign"] == 1
    assert res["materials"]["loops"]["pU_mean"] > 0.9
    assert res["converged"] is True and all(s["residual"] < 1e-7 for s in res["steps"])
    data = json.loads((tmp_path / "result.json").read_text())
    assert data["solver"] == "glsm" and data["glsm"]["method"] == "newton"
    assert (tmp_path / "step_000.vtu").exists() and (tmp_path / "series.pvd").exists()
    # one frame per accepted point, timestep = its temperature, in protocol order (issue 25)
    pvd = (tmp_path / "series.pvd").read_text()
    ts = [float(v) for v in re.findall(r'timestep="([^"]+)"', pvd)]
    files = re.findall(r'file="([^"]+)"', pvd)
    assert "timestep = temperature T [C]" in pvd and files == [f"frame_{k:04d}.vtu" for k in range(len(ts))]
    assert ts == [s["T"] for s in res["steps"]] and ts[0] == 30.0 and ts[-1] == pytest.approx(15.0)
    # resume: nothing left to do, the result stays as it is
    before = (tmp_path / "result.json").read_bytes()
    res2 = run(sc, "glsm", tmp_path, progress=False, resume=True)
    assert res2["delta_z"] == pytest.approx(res["delta_z"], rel=1e-12)
    assert (tmp_path / "result.json").read_bytes() == before


def test_kinetics_relax_to_steady_state():
    raw = {
        "grid": {"elements": [2, 2, 2]},
        "materials": {"gel": {"l": 5, "kr0": 1e-5}},
        "effects": {"dynamics": True, "kinetics": True},
        "protocol": {"T_init": 30.0, "step": [{"T": 29.0, "time": 0.5}, {"T": 29.0, "time": 40.0}]},
        "boundary": {"fix": SYM_FIX},
    }
    sol = solve("glsm", raw)
    lat = sol.lattice
    pb = GLSMProblem(lat, T=29.0)
    (x1, p1), (x2, p2) = [(s.x, s.fields["pU"]) for s in sol.snapshots if s.step >= 0]
    # just after the sudden cooling p_U lags behind its steady state ...
    assert abs(p1.mean() - pb.model.pU_steady(pb.model.state(x1)).mean()) > 1e-2
    # ... and relaxes to it
    assert np.allclose(p2, pb.model.pU_steady(pb.model.state(x2)), atol=2e-3)
    ref = [r for r in isotropic_roots(29.0, lat.laws[0].mat) if r.stable][0]
    lam = lat.pre[0] * lat.extent(x2) / lat.extent(lat.X)
    assert np.allclose(lam, ref.lam, rtol=2e-3)
    assert np.allclose(p2, ref.pU, atol=3e-3)


def test_dynamic_ramp_locates_rupture():
    """Fig. 11 protocol: the force grows at force_rate per unit time until a chain reaches
    rupture_x; the rupture is located inside the last time step."""
    raw = {
        "grid": {"elements": [2, 1, 1]},
        "materials": {"gel": {"l": 5}},
        "effects": {"force": True, "dynamics": True},
        "protocol": {"T_init": 30.0, "step": [{"force_rate": 0.5, "until": "rupture"}]},
        "boundary": {"fix": SYM_FIX, "force": [{"nodes": "x_max", "total": [1.0, 0, 0], "unit": "face"}]},
    }
    sol = solve("glsm", raw)
    r = sol.rupture
    assert r is not None and r.force > 1.0
    assert 0.99 - 1e-4 <= r.chain_extension <= 0.99
    assert sol.records[-1].kind == "rupture" and sol.records[-1].chain_extension == r.chain_extension
    assert all(rec.chain_extension <= 0.99 for rec in sol.records)  # nothing past rupture was accepted
    assert r.force == pytest.approx(0.5 * r.time, rel=1e-9)  # F = rate * t
    assert np.all(np.isfinite(sol.x))


def test_dynamic_run_resumes_after_the_last_completed_step(tmp_path):
    raw = {
        "name": "dyn",
        "grid": {"elements": [4, 2, 2]},
        "materials": {"gel": {"l": 5, "kr0": 1e-4}},
        "effects": {"dynamics": True, "kinetics": True},
        "protocol": {"T_init": 30.0, "step": [{"T": 25.0, "time": 3.0}, {"T": 25.0, "time": 3.0}]},
        "boundary": {"fix": SYM_FIX},
    }
    sc = parse_scene(raw)
    full = run(sc, "glsm", tmp_path / "a", progress=False)
    run(sc, "glsm", tmp_path / "b", progress=False)
    (tmp_path / "b" / "state_001.npz").unlink()
    (tmp_path / "b" / "result.json").unlink()
    res = run(sc, "glsm", tmp_path / "b", progress=False, resume=True)
    assert res["resumed_from_step"] == 1
    assert res["extent"] == pytest.approx(full["extent"], rel=1e-12)
    xa = np.load(tmp_path / "a" / "state_001.npz")["ck_x"]
    xb = np.load(tmp_path / "b" / "state_001.npz")["ck_x"]
    assert np.array_equal(xa, xb)
    pvd = (tmp_path / "b" / "series.pvd").read_text()  # every accepted point once, as in the full run
    assert pvd == (tmp_path / "a" / "series.pvd").read_text() and "timestep = time t" in pvd
    assert len(re.findall("frame_", pvd)) == len(res["steps"])
    assert [s["time"] for s in res["snapshots"]] == pytest.approx([0.0, 3.0, 6.0])
