"""Hard cases (issue 7): numerically hard protocols stay finite, converged and conservative.

Every case asserts finite node positions, converged residuals (from the solver's record) and
polymer conservation per element, phi V = phi0_eff V_ref, with phi as the solver reports it and
V from :func:`loopgel.geometry.hex_invariants` (independent geometry code), V_ref = (size/pre)^3.
FEM cases carry the ``fem`` marker and are skipped without dolfinx.  Measured numbers and the
choices behind each case: ``docs/hard-cases.md``.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from glsm.protocol import solve_scene as glsm_solve
from glsm.run import fields_of
from loopgel.analytic import isotropic_branch, isotropic_roots
from loopgel.errors import SolverError
from loopgel.geometry import hex_invariants
from loopgel.lattice import build_lattice
from loopgel.results import element_fields
from loopgel.scene import load_scene, parse_scene

ROOT = Path(__file__).resolve().parents[1]
PY = str(ROOT / ".venv" / "bin" / "python") if (ROOT / ".venv" / "bin" / "python").exists() else sys.executable
HAVE_DOLFINX = importlib.util.find_spec("dolfinx") is not None
fem_only = [pytest.mark.fem, pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")]

SYM_FIX = [
    {"nodes": "x_min", "dofs": ["x"]},
    {"nodes": "y_min", "dofs": ["y"]},
    {"nodes": "z_min", "dofs": ["z"]},
]
TOL = 1e-7  # gLSM residual tolerance (max nodal force / c0v0 size^2)

# the bistable window of the isotropic l = 5 gel at K = 5e6 (three roots at 24.5 ... 24.9 C)
K_BISTABLE = 5e6
T_COOL = [round(25.4 - 0.1 * i, 3) for i in range(1, 15)]  # 25.3 ... 24.0
T_HEAT = [round(24.0 + 0.1 * i, 3) for i in range(1, 15)]  # 24.1 ... 25.4


# --- scenes ---------------------------------------------------------------------------
def homogeneous(l: float = 5.0, T_init: float = 30.0, steps=(), n: int = 2, **mat) -> dict:  # noqa: E741
    return {
        "grid": {"elements": [n, n, n]},
        "materials": {"gel": {"l": l, **mat}},
        "protocol": {"T_init": T_init, "step": list(steps)},
        "boundary": {"fix": SYM_FIX},
    }


def force_ramp(l: float = 0.0, rate: float = 2.0, dynamics: bool = False) -> dict:  # noqa: E741
    raw = homogeneous(l, 30.0, [{"force_rate": rate, "until": "rupture"}])
    raw["effects"] = {"force": True, "dynamics": dynamics}
    raw["boundary"]["force"] = [{"nodes": "x_max", "total": [1.0, 0.0, 0.0], "unit": "face"}]
    return raw


def strip(**loops) -> dict:
    """A thin 40x2x1 strip, loops in its first half (i < 20), cooled 30 -> 15 C."""
    return {
        "grid": {"elements": [40, 2, 1]},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5, **loops}},
        "layout": {"default": "plain", "region": [{"i": [0, 19], "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [{"T": 15.0, "increments": 15}]},
        "boundary": {
            "fix": [
                {"nodes": {"i": 0, "j": 0, "k": 0}},
                {"nodes": {"i": 1, "j": 0, "k": 0}, "dofs": ["y", "z"]},
                {"nodes": {"i": 0, "j": 1, "k": 0}, "dofs": ["z"]},
            ]
        },
    }


EXTREMES = [{}, {"K": 1e-3}, {"K": 1e12}, {"gamma0": 0.0}, {"gamma0": 10.0}]
EXTREME_IDS = ["default", "K=1e-3", "K=1e12", "gamma0=0", "gamma0=10"]


def write_scene(path: Path, raw: dict) -> Path:
    """A scene dict as TOML (only the shapes used here)."""

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(u) for u in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(u)}" for k, u in v.items()) + " }"
        return repr(v)

    lines = []
    for sec in ("grid", "effects", "solver"):
        if sec in raw:
            for sub, tab in raw[sec].items() if sec == "solver" else [(None, raw[sec])]:
                lines.append(f"[{sec}.{sub}]" if sub else f"[{sec}]")
                lines += [f"{k} = {val(v)}" for k, v in tab.items()]
    for m, tab in raw["materials"].items():
        lines.append(f"[materials.{m}]")
        lines += [f"{k} = {val(v)}" for k, v in tab.items()]
    if "layout" in raw:
        lines += ["[layout]", f"default = {val(raw['layout']['default'])}"]
        for reg in raw["layout"].get("region", []):
            lines.append("[[layout.region]]")
            lines += [f"{k} = {val(v)}" for k, v in reg.items()]
    lines.append("[protocol]")
    lines.append(f"T_init = {val(raw['protocol']['T_init'])}")
    for st in raw["protocol"]["step"]:
        lines.append("[[protocol.step]]")
        lines += [f"{k} = {val(v)}" for k, v in st.items()]
    for kind in ("fix", "force"):
        for b in raw.get("boundary", {}).get(kind, []):
            lines.append(f"[[boundary.{kind}]]")
            lines += [f"{k} = {val(v)}" for k, v in b.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


# --- checks ---------------------------------------------------------------------------
def check_state(lat, x, phi) -> None:
    """Finite positions; phi V = phi0_eff V_ref per element (V from independent geometry)."""
    assert np.all(np.isfinite(x)), "non-finite node positions"
    assert np.all(np.isfinite(phi)), "non-finite phi"
    J, _ = hex_invariants(x, lat.cells, lat.size)
    assert np.all(J > 0), "inverted element"
    V = J * lat.size**3
    V_ref = (lat.size / lat.pre) ** 3
    phi0 = np.array([law.mat.phi0_eff for law in lat.laws])[lat.cell_mat]
    np.testing.assert_allclose(phi * V, phi0 * V_ref, rtol=1e-10)
    assert np.all((phi > 0) & (phi < 1))


def check_glsm(lat, x, pU, record, tol: float = TOL) -> None:
    f = fields_of(lat, x, pU, record["mode"])
    check_state(lat, x, f["phi"])
    # the independent geometry gives the same phi (element_fields on hex_invariants)
    J, I1 = hex_invariants(x, lat.cells, lat.size)
    np.testing.assert_allclose(element_fields(lat, J, I1, pU)["phi"], f["phi"], rtol=1e-10)
    for s in record["steps"]:
        if s.get("kind") == "equilibrium":
            assert s["converged"] is True
            assert all(inc["converged"] and inc["residual"] < tol for inc in s["increments"])
            if s["increments"]:
                assert s["residual"] < tol


def lam_of(lat, x) -> np.ndarray:
    """Stretch per axis from the as-prepared state (homogeneous samples)."""
    return lat.extent(x) / lat.extent(lat.X) * lat.pre[0]


def glsm_run_steps(raw: dict, **kw):
    """gLSM with the state after every step: (lattice, x, pU, record, [(T, x), ...])."""
    sc = parse_scene(raw)
    lat = build_lattice(sc)
    seen: list[tuple[float, np.ndarray]] = []
    _, x, pU, rec = glsm_solve(sc, lattice=lat, on_step=lambda k, x, pU, s: seen.append((s["T"], x.copy())), **kw)
    return lat, x, pU, rec, seen


def fem_problem(raw_or_scene):
    from fem.run import make_problem

    sc = raw_or_scene if not isinstance(raw_or_scene, dict) else parse_scene(raw_or_scene)
    return sc, make_problem(sc, 1, 1, 2)


def fem_continuation(raw_or_scene):
    """FEM with the state at the end of every protocol step: (lattice, pb, record, [(T, x)])."""
    from fem.run import lattice_positions

    sc, pb = fem_problem(raw_or_scene)
    seen: list[tuple[float, np.ndarray]] = []

    def on_step(p, s):
        if s.fraction >= 1.0 - 1e-12:
            seen.append((s.T, lattice_positions(p)))

    rec = pb.continuation(sc.steps, sc.T_init, on_step=on_step)
    return pb.fm.lattice, pb, rec, seen


def check_fem(pb, rec) -> None:
    from fem.run import lattice_element_fields, lattice_positions

    lat = pb.fm.lattice
    x = lattice_positions(pb)
    check_state(lat, x, lattice_element_fields(pb)["phi"])
    ok = [s for s in rec.steps if s.converged]
    assert ok and all(np.isfinite(s.residual) for s in ok)
    if rec.rupture_force is None:
        assert rec.steps[-1].converged
    else:  # a ramp ends with failed attempts; the state kept is the last equilibrium
        assert ok[-1].force == rec.rupture_force


# --- 1. a temperature step across the volume transition, one increment each way --------
def test_glsm_temperature_jump_across_transition():
    raw = homogeneous(5.0, 30.0, [{"T": 34.0, "increments": 1}, {"T": 30.0, "increments": 1}])
    lat, x, pU, rec, seen = glsm_run_steps(raw)
    check_glsm(lat, x, pU, rec)
    mat = lat.laws[0].mat
    for T, xs in seen:
        (root,) = [r for r in isotropic_roots(T, mat) if r.stable]  # one stable root at 30 and 34 C
        np.testing.assert_allclose(lam_of(lat, xs), root.lam, rtol=1e-6)
    assert lam_of(lat, seen[0][1])[0] < 0.95 < 1.35 < lam_of(lat, seen[1][1])[0]  # collapsed, swollen
    # the jump is subdivided inside the solve (Newton steps capped and cut by the line search)
    assert rec["steps"][0]["increments"][0]["cuts"] > 0


def test_glsm_step_cutting_subdivides_a_failed_increment():
    """With few Newton iterations allowed, the one-increment jump fails and is cut in halves
    until it passes; the end state is still the analytic one."""
    raw = homogeneous(5.0, 30.0, [{"T": 34.0, "increments": 1}, {"T": 30.0, "increments": 1}])
    raw["solver"] = {"glsm": {"max_iter": 6}}
    lat, x, pU, rec, seen = glsm_run_steps(raw)
    check_glsm(lat, x, pU, rec)
    up = rec["steps"][0]
    assert up["cuts"] >= 1 and len(up["increments"]) >= 2
    assert up["increments"][-1]["fraction"] == 1.0 and up["T"] == 34.0
    assert all(len(a["residual_history"]) >= 1 for a in up["failed_attempts"])
    mat = lat.laws[0].mat
    for T, xs in seen:
        (root,) = [r for r in isotropic_roots(T, mat) if r.stable]
        np.testing.assert_allclose(lam_of(lat, xs), root.lam, rtol=1e-6)


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_temperature_jump_across_transition():
    raw = homogeneous(5.0, 30.0, [{"T": 34.0, "increments": 1}, {"T": 30.0, "increments": 1}])
    lat, pb, rec, seen = fem_continuation(raw)
    check_fem(pb, rec)
    np.testing.assert_allclose([T for T, _ in seen], [34.0, 30.0], atol=1e-9)
    mat = lat.laws[0].mat
    for T, xs in seen:
        (root,) = [r for r in isotropic_roots(T, mat) if r.stable]
        np.testing.assert_allclose(lam_of(lat, xs), root.lam, rtol=1e-6)


# --- 2. the bistable window: a hysteresis loop -------------------------------------------
def bistable_scene() -> dict:
    return homogeneous(5.0, 25.4, [{"T": T} for T in T_COOL + T_HEAT], K=K_BISTABLE)


@functools.cache
def _roots(T: float):
    """isotropic_roots of the bistable gel (cached: each T is solved once per session)."""
    return isotropic_roots(T, parse_scene(bistable_scene()).materials["gel"])


def _three_roots_in_window():
    mat = parse_scene(bistable_scene()).materials["gel"]
    for T in (24.5, 24.7, 24.9):
        roots = _roots(T)
        assert len(roots) == 3 and [r.stable for r in roots] == [True, False, True]
    for T in (24.4, 25.0):
        assert len(_roots(T)) == 1
    return mat


def _check_hysteresis(seen, lat, mat):
    np.testing.assert_allclose([T for T, _ in seen], T_COOL + T_HEAT, atol=1e-9)
    _, lc, _ = isotropic_branch(T_COOL, mat, direction="cooling", roots_by_T=[_roots(T) for T in T_COOL])
    _, lh, _ = isotropic_branch(T_HEAT, mat, direction="heating", roots_by_T=[_roots(T) for T in T_HEAT])
    lam = np.array([lam_of(lat, xs) for _, xs in seen])
    np.testing.assert_allclose(lam, np.repeat(np.r_[lc, lh][:, None], 3, axis=1), rtol=1e-6)
    cool = dict(zip(T_COOL, lam[: len(T_COOL), 0]))
    heat = dict(zip(T_HEAT, lam[len(T_COOL) :, 0]))
    for T in (24.5, 24.7, 24.9):  # inside the window the two paths are on different branches
        assert heat[T] - cool[T] > 0.08
    for T in (24.1, 24.3, 25.1, 25.3):  # outside it they coincide
        assert abs(heat[T] - cool[T]) < 1e-6


def test_glsm_bistable_window_hysteresis():
    mat = _three_roots_in_window()
    lat, x, pU, rec, seen = glsm_run_steps(bistable_scene())
    check_glsm(lat, x, pU, rec)
    _check_hysteresis(seen, lat, mat)


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
@pytest.mark.parametrize("kernel", ["quadrature", "ufl"])
def test_fem_bistable_window_hysteresis(kernel):
    """Natural continuation stalls at a fold of the branch it follows (the end of the collapsed
    branch on cooling, of the swollen one on heating); pseudo-transient continuation takes the jump,
    just past the fold.  Whether Newton escapes the stagnation near a fold by itself depends on the
    last bits of the state (the two kernels' iterates agree to 1e-12 for six iterations at 24.4 C,
    then one escapes): at least one of the two jumps needs PTC, each PTC jump is just past a fold."""
    mat = _three_roots_in_window()
    raw = bistable_scene()
    raw.setdefault("solver", {}).setdefault("fem", {})["kernel"] = kernel
    lat, pb, rec, seen = fem_continuation(raw)
    check_fem(pb, rec)
    _check_hysteresis(seen, lat, mat)
    jumps = [s for s in rec.steps if s.method == "ptc" and s.converged]
    assert 1 <= len(jumps) == rec.ptc <= 2
    cooling = [s.T for s in jumps if s.step < len(T_COOL)]
    heating = [s.T for s in jumps if s.step >= len(T_COOL)]
    assert len(cooling) <= 1 and len(heating) <= 1
    assert all(24.4 <= T < 24.5 for T in cooling)  # just past the fold
    assert all(24.9 < T <= 25.0 for T in heating)


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
@pytest.mark.parametrize("kernel", ["quadrature", "ufl"])
def test_fem_without_pseudo_transient_stops_at_the_fold(kernel):
    """The same protocol with PTC switched off fails cleanly at a fold (the fold is real: no
    equilibrium continues the branch; which of the two folds Newton cannot pass by itself depends
    on the last bits, see above), with the last good state kept."""
    raw = bistable_scene()
    raw.setdefault("solver", {}).setdefault("fem", {}).update(pseudo_transient=False, kernel=kernel)
    with pytest.raises(SolverError) as ei:
        fem_continuation(raw)
    assert "did not converge" in str(ei.value)
    ok = [s for s in ei.value.record.steps if s.converged]
    T_last = ok[-1].T
    if ok[-1].step < len(T_COOL):  # on cooling: just above the end of the collapsed branch
        assert 24.4 < T_last < 24.5
    else:  # on heating: just below the end of the swollen branch
        assert 24.9 < T_last < 25.0


# --- 3. approach to full chain extension: rupture -----------------------------------------
@pytest.mark.parametrize("l", [0.0, 5.0])
def test_glsm_quasistatic_force_ramp_ruptures(l):  # noqa: E741
    lat, x, pU, rec, _ = glsm_run_steps(force_ramp(l, rate=2.0))
    s = rec["steps"][0]
    assert s["rupture"] is True
    F = s["force_at_rupture"]
    assert np.isfinite(F) and 20.0 < F < 1e3
    assert s["chain_extension"] >= 0.99 and "rupture_x" in s["cause"]
    f = fields_of(lat, x, pU)
    check_state(lat, x, f["phi"])
    assert s["residual"] < TOL and all(inc["converged"] for inc in s["increments"])
    lam = lam_of(lat, x)
    assert lam[0] > 3.0 * lam[1]  # strongly stretched along the force


def test_glsm_dynamic_force_ramp_ruptures():
    lat, x, pU, rec, _ = glsm_run_steps(force_ramp(0.0, rate=0.01, dynamics=True))
    s = rec["steps"][0]
    assert s["rupture"] is True and np.isfinite(s["force_at_rupture"]) and s["force_at_rupture"] > 0.5
    assert np.all(np.isfinite(x))


def test_cli_force_ramp_reports_rupture(tmp_path):
    scene = write_scene(tmp_path / "ramp.toml", force_ramp(0.0, rate=2.0))
    out = tmp_path / "out"
    r = subprocess.run(
        [PY, "-m", "loopgel", "run", str(scene), "--solver", "glsm", "--out", str(out), "--quiet"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["finite"] is True
    F = res["force_at_rupture"]
    assert isinstance(F, float) and 20.0 < F < 1e3
    assert res["steps"][0]["rupture"] is True
    assert "full extension" in res["steps"][0]["cause"]


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_quasistatic_force_ramp_ruptures():
    """Kernel "ufl": its Newton fails near the pole (x_n ~ 0.997, line search) and that ends the ramp.
    The exact law of the quadrature kernel has an equilibrium for every force (x -> 1 only as F -> inf):
    it follows the branch to the cap F_max (x_n = 0.9989), so a FEM rupture criterion (the gLSM's
    rupture_x) is still to be decided; until then this test pins the ufl kernel."""
    from fem.run import lattice_positions

    raw = force_ramp(0.0, rate=2.0) | {"grid": {"elements": [1, 1, 1]}}
    raw.setdefault("solver", {}).setdefault("fem", {})["kernel"] = "ufl"
    sc, pb = fem_problem(raw)
    rec = pb.continuation(sc.steps, sc.T_init)
    F = rec.rupture_force
    assert F is not None and np.isfinite(F) and 20.0 < F < 1e3  # below the ramp's cap F_max = 1e3
    check_fem(pb, rec)
    lat = pb.fm.lattice
    lam = lam_of(lat, lattice_positions(pb))
    assert lam[0] > 3.0 * lam[1]


# --- 4. checkerboard holes: hinges, non-unique equilibria ----------------------------------
def test_glsm_checkerboard_holes():
    sc = load_scene(ROOT / "scenes" / "fig7b_checkerboard.toml")
    lat, x, pU, rec = glsm_solve(sc)
    check_glsm(lat, x, pU, rec)
    assert float(np.ptp(x[:, 2])) > 0.0
    assert rec["steps"][0]["increments"][-1]["T"] == 15.0


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_checkerboard_holes():
    from fem.run import lattice_positions

    lat, pb, rec, seen = fem_continuation(load_scene(ROOT / "scenes" / "fig7b_checkerboard.toml"))
    check_fem(pb, rec)
    assert seen and seen[-1][0] == pytest.approx(15.0, abs=1e-9)
    x = lattice_positions(pb)
    assert float(np.ptp(x[:, 2])) > 0.0


# --- 5. a thin strip; extreme K and gamma0 --------------------------------------------------
@pytest.mark.parametrize("loops", EXTREMES, ids=EXTREME_IDS)
def test_glsm_thin_strip_extreme_parameters(loops):
    lat, x, pU, rec, seen = glsm_run_steps(strip(**loops))
    check_glsm(lat, x, pU, rec)
    assert seen[-1][0] == 15.0
    sel = lat.cell_mat == 1
    assert np.all((pU[sel] >= 0) & (pU[sel] <= 1)) and np.all(pU[~sel] == 0)
    if loops.get("K") == 1e12 or loops.get("gamma0") == 0.0:
        assert pU[sel].mean() < 1e-3  # loops stay closed
    else:
        assert pU[sel].mean() > 0.99  # loops open at 15 C


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
@pytest.mark.parametrize("loops", EXTREMES, ids=EXTREME_IDS)
def test_fem_thin_strip_extreme_parameters(loops):
    lat, pb, rec, seen = fem_continuation(strip(**loops))
    check_fem(pb, rec)
    assert seen[-1][0] == pytest.approx(15.0, abs=1e-9)


# --- faults: a failed solve exits 3; SIGTERM keeps completed steps; --resume ---------------
def _run_cli(scene: Path, out: Path, *extra, timeout=120):
    return subprocess.run(
        [PY, "-m", "loopgel", "run", str(scene), "--solver", "glsm", "--out", str(out), "--quiet", *extra],
        capture_output=True, text=True, cwd=ROOT, timeout=timeout,
    )


def test_cli_failed_static_solve_exits_3(tmp_path):
    """Newton allowed one iteration, two cuts: step 1 cannot converge.  Exit 3, one line on
    stderr; result.json reports the step, the attempts' residual histories and the last good
    state (written as last_good_state.npz / last_good.vtu)."""
    raw = homogeneous(5.0, 30.0, [{"T": 29.9999, "increments": 1}, {"T": 25.0, "increments": 1}])
    raw["solver"] = {"glsm": {"max_iter": 1, "max_cuts": 2}}
    out = tmp_path / "out"
    r = _run_cli(write_scene(tmp_path / "fail.toml", raw), out)
    assert r.returncode == 3, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("loopgel: error: glsm: step 1 failed after 2 step cuts")
    res = json.loads((out / "result.json").read_text())
    assert res["converged"] is False and res["failed_step"] == 1
    assert len(res["failed_attempts"]) == 3  # the increment, then two halvings
    assert all(a["residual_history"] and np.all(np.isfinite(a["residual_history"])) for a in res["failed_attempts"])
    assert res["last_good"]["T"] == pytest.approx(29.9999)
    assert res["finite"] is True and [s["step"] for s in res["steps"]] == [0]
    assert (out / "state_000.npz").exists() and (out / "step_000.vtu").exists() and (out / "last_good.vtu").exists()
    with np.load(out / "last_good_state.npz") as d:
        with np.load(out / "state_000.npz") as d0:
            np.testing.assert_array_equal(d["x"], d0["x"])
    assert not list(out.glob(".*tmp*"))  # no half-written files left


def test_cli_failed_dynamics_exits_3(tmp_path):
    """Dynamics with a tiny max_steps: the step cannot finish.  Exit 3, one line."""
    raw = homogeneous(0.0, 30.0, [{"T": 25.0, "time": 50.0}])
    raw["effects"] = {"dynamics": True}
    raw["solver"] = {"glsm": {"max_steps": 3}}
    out = tmp_path / "out"
    r = _run_cli(write_scene(tmp_path / "dyn.toml", raw), out)
    assert r.returncode == 3, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "max_steps = 3" in lines[0]
    res = json.loads((out / "result.json").read_text())
    assert res["converged"] is False and res["failed_step"] == 0 and res["finite"] is True


def _multistep_scene(tmp_path: Path) -> Path:
    """The thin strip cooled 30 -> 14 C in 8 steps of 3 increments (about 0.1-0.3 s a step)."""
    raw = strip()
    raw["protocol"]["step"] = [{"T": 30.0 - 2.0 * (i + 1), "increments": 3} for i in range(8)]
    return write_scene(tmp_path / "multi.toml", raw)


@pytest.mark.parametrize(
    "sig, code, msg", [(signal.SIGTERM, 143, "terminated (SIGTERM)"), (signal.SIGINT, 130, "interrupted")],
    ids=["SIGTERM", "SIGINT"],
)
def test_signal_keeps_completed_steps_and_resume_matches(tmp_path, sig, code, msg):
    import meshio

    scene = _multistep_scene(tmp_path)
    n_steps = len(load_scene(scene).steps)
    ref = tmp_path / "ref"
    r = _run_cli(scene, ref)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    cmd = [PY, "-m", "loopgel", "run", str(scene), "--solver", "glsm", "--out", str(out), "--quiet"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not (out / "state_000.npz").exists():
        assert p.poll() is None, p.communicate()
        assert time.time() - t0 < 60
        time.sleep(0.005)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode != 0
    assert p.returncode == code and msg in err and len(err.strip().splitlines()) == 1
    done = sorted(int(f.stem[6:]) for f in out.glob("state_*.npz"))
    assert done and done == list(range(len(done))) and len(done) < n_steps
    steps = json.loads((out / "steps.json").read_text())["steps"]
    assert [s["step"] for s in steps] == done
    for k in done:  # every completed step's output is intact
        with np.load(out / f"state_{k:03d}.npz") as d:
            assert np.all(np.isfinite(d["x"])) and int(d["step"]) == k
        assert np.all(np.isfinite(meshio.read(out / f"step_{k:03d}.vtu").points))
    assert not (out / "result.json").exists()
    r = _run_cli(scene, out, "--resume")
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["resumed_from_step"] == done[-1] + 1
    assert [s["step"] for s in res["steps"]] == list(range(n_steps))
    last = f"state_{n_steps - 1:03d}.npz"
    with np.load(ref / last) as a, np.load(out / last) as b:
        assert np.max(np.abs(a["x"] - b["x"])) < 1e-8
        assert np.max(np.abs(a["pU"] - b["pU"])) < 1e-8
    ref_res = json.loads((ref / "result.json").read_text())
    assert res["delta_z"] == pytest.approx(ref_res["delta_z"], abs=1e-8)


def test_fresh_run_discards_stale_states(tmp_path):
    """A run without --resume into a folder with an earlier run's states starts afresh, so a
    later --resume cannot continue from a different run."""
    out = tmp_path / "out"
    out.mkdir()
    np.savez(out / "state_007.npz", x=np.zeros((1, 3)), pU=np.zeros(1), step=7, T=0.0, force=0.0)
    raw = homogeneous(5.0, 30.0, [{"T": 29.0}])
    r = _run_cli(write_scene(tmp_path / "s.toml", raw), out)
    assert r.returncode == 0, r.stderr
    assert sorted(f.name for f in out.glob("state_*.npz")) == ["state_000.npz"]

