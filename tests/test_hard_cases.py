"""Hard cases (issue 7): numerically hard protocols stay finite, converged and conservative.

Every case asserts finite node positions, converged residuals (from the solver's record) and
polymer conservation per element, phi V = phi0_eff V_ref, with phi as the solver reports it and
V from :func:`loopgel.core.geometry.hex_invariants` (independent geometry code), V_ref = (size/pre)^3.
FEM cases carry the ``fem`` marker and are skipped without dolfinx.  Measured numbers and the
choices behind each case: ``docs/hard-cases.md``.
"""

from __future__ import annotations

import functools
import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import HAVE_DOLFINX, LOOPGEL, SYM_FIX, lam_of, solve, step_states

from loopgel.core.analytic import isotropic_branch, isotropic_roots
from loopgel.core.errors import SolverError
from loopgel.core.geometry import hex_invariants
from loopgel.core.results import element_fields
from loopgel.core.scene import load_scene, parse_scene

ROOT = Path(__file__).resolve().parents[1]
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


def check_solution(sol) -> None:
    """Finite fields and polymer conservation in the final state; every accepted point of the
    path below the solver's tolerance (the rupture record too)."""
    lat, x, f = sol.lattice, sol.x, sol.fields
    check_state(lat, x, f["phi"])
    J, I1 = hex_invariants(x, lat.cells, lat.size)  # the independent geometry gives the same phi
    np.testing.assert_allclose(element_fields(lat, J, I1, f["pU"])["phi"], f["phi"], rtol=1e-10)
    tol = sol.settings[sol.solver]["tol"]
    assert sol.records and all(np.isfinite(r.residual) and r.residual < tol for r in sol.records
                               if r.method != "explicit")


def glsm_run_steps(raw: dict, **kw):
    """gLSM with the state after every protocol step: (solution, [(T, x), ...])."""
    sol = solve("glsm", raw, **kw)
    return sol, step_states(sol)


def fem_run_steps(raw_or_scene, **kw):
    sol = solve("fem", raw_or_scene, **kw)
    return sol, step_states(sol)


# --- 1. a temperature step across the volume transition, one increment each way --------
def test_glsm_temperature_jump_across_transition():
    raw = homogeneous(5.0, 30.0, [{"T": 34.0, "increments": 1}, {"T": 30.0, "increments": 1}])
    sol, seen = glsm_run_steps(raw)
    check_solution(sol)
    lat = sol.lattice
    mat = lat.laws[0].mat
    for T, xs in seen:
        (root,) = [r for r in isotropic_roots(T, mat) if r.stable]  # one stable root at 30 and 34 C
        np.testing.assert_allclose(lam_of(lat, xs), root.lam, rtol=1e-6)
    assert lam_of(lat, seen[0][1])[0] < 0.95 < 1.35 < lam_of(lat, seen[1][1])[0]  # collapsed, swollen
    # the jump is subdivided inside the solve (Newton steps capped and cut by the line search)
    assert sol.records[1].extra["cuts"] > 0


def test_glsm_step_cutting_subdivides_a_failed_increment():
    """With few Newton iterations allowed, the one-increment jump fails and is cut in halves
    until it passes; the end state is still the analytic one."""
    raw = homogeneous(5.0, 30.0, [{"T": 34.0, "increments": 1}, {"T": 30.0, "increments": 1}])
    raw["solver"] = {"glsm": {"max_iter": 6}}
    sol, seen = glsm_run_steps(raw)
    check_solution(sol)
    up = [r for r in sol.records if r.step == 0]
    assert len(up) >= 2 and up[0].cuts >= 1
    assert up[-1].fraction == 1.0 and up[-1].T == 34.0
    failed = [a for a in sol.failed_attempts if a["step"] == 0]
    assert failed and all(len(a["residual_history"]) >= 1 for a in failed)
    mat = sol.lattice.laws[0].mat
    for T, xs in seen:
        (root,) = [r for r in isotropic_roots(T, mat) if r.stable]
        np.testing.assert_allclose(lam_of(sol.lattice, xs), root.lam, rtol=1e-6)


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_temperature_jump_across_transition():
    raw = homogeneous(5.0, 30.0, [{"T": 34.0, "increments": 1}, {"T": 30.0, "increments": 1}])
    sol, seen = fem_run_steps(raw)
    check_solution(sol)
    np.testing.assert_allclose([T for T, _ in seen], [34.0, 30.0], atol=1e-9)
    mat = sol.lattice.laws[0].mat
    for T, xs in seen:
        (root,) = [r for r in isotropic_roots(T, mat) if r.stable]
        np.testing.assert_allclose(lam_of(sol.lattice, xs), root.lam, rtol=1e-6)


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
    sol, seen = glsm_run_steps(bistable_scene())
    check_solution(sol)
    _check_hysteresis(seen, sol.lattice, mat)


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
@pytest.mark.parametrize("kernel", ["quadrature", "ufl"])
def test_fem_bistable_window_hysteresis(kernel):
    """The FEM follows both branches and jumps at both folds (the states match the analytic
    branches at every protocol step), with either kernel.  Where Newton cannot pass a fold from
    the ending branch, pseudo-transient relaxation takes the jump, just past that fold; whether
    Newton needs it at a given fold depends on the last bits of the state (its basin reaches
    across there; the two kernels' iterates agree to ~1e-12, not to the last bit)."""
    mat = _three_roots_in_window()
    sol, seen = fem_run_steps(bistable_scene(), kernel=kernel)
    check_solution(sol)
    _check_hysteresis(seen, sol.lattice, mat)
    jumps = [r for r in sol.records if r.kind == "relaxation"]
    assert len(jumps) == sol.info["relaxations"] <= 2
    cooling = [r.T for r in jumps if r.step < len(T_COOL)]
    heating = [r.T for r in jumps if r.step >= len(T_COOL)]
    assert all(24.4 <= T < 24.5 for T in cooling)  # just past the fold
    assert all(24.9 < T <= 25.0 for T in heating)


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
@pytest.mark.parametrize("kernel", ["quadrature", "ufl"])
def test_fem_without_relaxation_stops_at_the_fold(kernel):
    """The same protocol with relaxation switched off fails cleanly at a fold (the folds are
    real: no equilibrium continues the ending branch, and Newton does not find the other one
    from there every time), with the last good state kept just before that fold."""
    raw = bistable_scene()
    raw["solver"] = {"stepping": {"relax": False}}
    with pytest.raises(SolverError) as ei:
        fem_run_steps(raw, kernel=kernel)
    assert "failed after" in str(ei.value)
    T_last = ei.value.last_good.T
    assert 24.4 < T_last < 24.5 or 24.9 < T_last < 25.0


# --- 3. approach to full chain extension: rupture -----------------------------------------
def _check_rupture(sol, rupture_x: float = 0.99, xtol: float = 1e-4) -> None:
    r = sol.rupture
    assert r is not None and np.isfinite(r.force)
    assert rupture_x - xtol <= r.chain_extension <= rupture_x
    assert sol.records[-1].kind == "rupture"
    assert all(rec.chain_extension <= rupture_x for rec in sol.records)  # nothing past rupture accepted


@pytest.mark.parametrize("l", [0.0, 5.0])
def test_glsm_quasistatic_force_ramp_ruptures(l):  # noqa: E741
    sol, _ = glsm_run_steps(force_ramp(l, rate=2.0))
    _check_rupture(sol)
    assert 20.0 < sol.rupture.force < 1e3
    check_solution(sol)
    lam = lam_of(sol.lattice, sol.x)
    assert lam[0] > 3.0 * lam[1]  # strongly stretched along the force


def test_glsm_coarse_quasistatic_ramp_is_cut_not_ruptured():
    """A force_rate far too coarse for Newton: the ramp's increments are cut like any other
    (no 'rupture' at the first failure), and the rupture is located at rupture_x."""
    fine, _ = glsm_run_steps(force_ramp(0.0, rate=2.0))
    coarse, _ = glsm_run_steps(force_ramp(0.0, rate=500.0))
    _check_rupture(coarse)
    assert coarse.rupture.force == pytest.approx(fine.rupture.force, rel=2e-3)


def test_glsm_dynamic_force_ramp_ruptures():
    """A dynamic ramp without kinetics (issue 13, item 2): the rupture is located at rupture_x,
    no state past it is kept."""
    sol, _ = glsm_run_steps(force_ramp(0.0, rate=0.01, dynamics=True))
    _check_rupture(sol)
    assert sol.rupture.force > 0.5 and np.all(np.isfinite(sol.x))
    assert sol.rupture.force == pytest.approx(0.01 * sol.rupture.time, rel=1e-9)


DT_RAMP = [0.02, 0.01, 0.005, 0.0025]  # fixed time steps of the fast dynamic ramp (rupture at t ~ 0.57)


def fast_dynamic_ramp(n=(1, 1, 1)) -> dict:
    """The loop gel pulled at force_rate 300 per unit time: it lags behind the load (rupture at
    F = 171.62, the quasi-static ramp at 170.75), so the rupture force depends on the time step."""
    raw = force_ramp(5.0, rate=300.0, dynamics=True)
    raw["grid"]["elements"] = list(n)
    return raw


@pytest.mark.slow
def test_glsm_dynamic_rupture_force_converges_at_first_order_in_dt():
    """Issue 12: the rupture force converges with dt.  Backward Euler with fixed steps dt, the
    rupture located inside the last step (regula falsi in time, to rupture_xtol = 1e-10, so the
    location error is far below the time-step error): F_rupture(dt) - F_rupture(dt/2) falls as
    dt^1 (fitted order 0.8 .. 1.4), the located rupture lies strictly inside a step (t not a
    multiple of dt), F = force_rate t there, and at the finest dt the change is far below 1 %."""
    F = []
    for dt in DT_RAMP:
        sol, _ = glsm_run_steps(fast_dynamic_ramp(), mode="gauss", tol=1e-10,
                                stepping={"dt": dt, "rupture_xtol": 1e-10})
        _check_rupture(sol, xtol=1e-10)
        r = sol.rupture
        assert r.force == pytest.approx(300.0 * r.time, rel=1e-12)
        steps = r.time / dt
        assert abs(steps - round(steps)) > 1e-6  # inside a step, not at its end point
        F.append(r.force)
    d = np.abs(np.diff(F))
    order = np.polyfit(np.log(DT_RAMP[:-1]), np.log(d), 1)[0]
    assert 0.8 < order < 1.4, (F, order)
    assert d[-1] < 1e-4 * F[-1]


def test_cli_force_ramp_reports_rupture(tmp_path):
    scene = write_scene(tmp_path / "ramp.toml", force_ramp(0.0, rate=2.0))
    out = tmp_path / "out"
    r = subprocess.run(
        [LOOPGEL, "run", str(scene), "--solver", "glsm", "--out", str(out), "--quiet"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["finite"] is True
    F = res["rupture"]["force"]
    assert isinstance(F, float) and 20.0 < F < 1e3
    assert res["steps"][-1]["kind"] == "rupture"
    assert 0.99 - 1e-4 <= res["rupture"]["chain_extension"] <= 0.99 == res["rupture_x"]


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_quasistatic_force_ramp_ruptures():
    raw = force_ramp(0.0, rate=2.0) | {"grid": {"elements": [1, 1, 1]}}
    sol, _ = fem_run_steps(raw)
    _check_rupture(sol)
    assert 20.0 < sol.rupture.force < 1e3
    check_solution(sol)
    lam = lam_of(sol.lattice, sol.x)
    assert lam[0] > 3.0 * lam[1]
    g, _ = glsm_run_steps(raw)  # the same definition of rupture in both solvers
    assert sol.rupture.force == pytest.approx(g.rupture.force, rel=1e-3)


# --- 4. checkerboard holes: hinges, non-unique equilibria ----------------------------------
def test_glsm_checkerboard_holes():
    sc = load_scene(ROOT / "scenes" / "fig7b_checkerboard.toml")
    sol = solve("glsm", sc)
    check_solution(sol)
    assert float(np.ptp(sol.x[:, 2])) > 0.0
    assert sol.records[-1].T == 15.0


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_checkerboard_holes():
    sol, seen = fem_run_steps(load_scene(ROOT / "scenes" / "fig7b_checkerboard.toml"))
    check_solution(sol)
    assert seen and seen[-1][0] == pytest.approx(15.0, abs=1e-9)
    assert float(np.ptp(sol.x[:, 2])) > 0.0


# --- 5. a thin strip; extreme K and gamma0 --------------------------------------------------
@pytest.mark.parametrize("loops", EXTREMES, ids=EXTREME_IDS)
def test_glsm_thin_strip_extreme_parameters(loops):
    sol, seen = glsm_run_steps(strip(**loops))
    check_solution(sol)
    assert seen[-1][0] == 15.0
    lat, pU = sol.lattice, sol.pU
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
    sol, seen = fem_run_steps(strip(**loops))
    check_solution(sol)
    assert seen[-1][0] == pytest.approx(15.0, abs=1e-9)


# --- faults: a failed solve exits 3; SIGTERM keeps completed steps; --resume ---------------
def _run_cli(scene: Path, out: Path, *extra, timeout=120):
    return subprocess.run(
        [LOOPGEL, "run", str(scene), "--solver", "glsm", "--out", str(out), "--quiet", *extra],
        capture_output=True, text=True, cwd=ROOT, timeout=timeout,
    )


def test_cli_failed_static_solve_exits_3(tmp_path):
    """Newton allowed one iteration, two cuts: step 1 cannot converge.  Exit 3, one line on
    stderr; result.json reports the step, the attempts' residual histories and the last good
    state (written as last_good_state.npz / last_good.vtu)."""
    raw = homogeneous(5.0, 30.0, [{"T": 29.9999, "increments": 1}, {"T": 25.0, "increments": 1}])
    raw["solver"] = {"glsm": {"max_iter": 1}, "stepping": {"max_cuts": 2, "relax": False}}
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
    assert res["finite"] is True and sorted({s["step"] for s in res["steps"]}) == [-1, 0]
    assert (out / "state_000.npz").exists() and (out / "step_000.vtu").exists() and (out / "last_good.vtu").exists()
    with np.load(out / "last_good_state.npz") as d:
        with np.load(out / "state_000.npz") as d0:
            np.testing.assert_array_equal(d["x"], d0["ck_x"])
    assert not list(out.glob(".*tmp*"))  # no half-written files left


def test_cli_failed_dynamics_exits_3(tmp_path):
    """Dynamics with a tiny max_steps: the step cannot finish.  Exit 3, one line."""
    raw = homogeneous(0.0, 30.0, [{"T": 25.0, "time": 50.0}])
    raw["effects"] = {"dynamics": True}
    raw["solver"] = {"stepping": {"max_steps": 3}}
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


def _vtu_x(path) -> np.ndarray:
    import meshio

    m = meshio.read(path)
    return m.points + m.point_data["displacement"]


@pytest.mark.parametrize(
    "sig, code, msg", [(signal.SIGTERM, 143, "terminated (SIGTERM)"), (signal.SIGINT, 130, "interrupted")],
    ids=["SIGTERM", "SIGINT"],
)
def test_signal_keeps_completed_steps_and_resume_matches(tmp_path, sig, code, msg):
    scene = write_scene(tmp_path / "multi.toml", json.loads(json.dumps(strip())) | {
        "protocol": {"T_init": 30.0, "step": [{"T": 30.0 - 2.0 * (i + 1), "increments": 3} for i in range(8)]}})
    n_steps = len(load_scene(scene).steps)
    ref = tmp_path / "ref"
    r = _run_cli(scene, ref)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    cmd = [LOOPGEL, "run", str(scene), "--solver", "glsm", "--out", str(out), "--quiet"]
    # SIGINT's default disposition in the child whatever the test's own (a background job of a shell
    # starts with SIGINT ignored, which Python leaves ignored)
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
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
    assert sorted({s["step"] for s in steps} - {-1}) == done
    for k in done:  # every completed step's output is intact
        with np.load(out / f"state_{k:03d}.npz") as d:
            assert np.all(np.isfinite(d["ck_x"])) and json.loads(str(d["meta"]))["step"] == k
        assert np.all(np.isfinite(_vtu_x(out / f"step_{k:03d}.vtu")))
    assert not (out / "result.json").exists()
    r = _run_cli(scene, out, "--resume")
    assert r.returncode == 0, r.stderr
    res = json.loads((out / "result.json").read_text())
    assert res["resumed_from_step"] == done[-1] + 1
    assert sorted({s["step"] for s in res["steps"]}) == list(range(-1, n_steps))
    last = f"state_{n_steps - 1:03d}.npz"
    with np.load(ref / last) as a, np.load(out / last) as b:
        assert np.max(np.abs(a["ck_x"] - b["ck_x"])) < 1e-8
        assert np.max(np.abs(a["ck_pU"] - b["ck_pU"])) < 1e-8
    ref_res = json.loads((ref / "result.json").read_text())
    assert res["delta_z"] == pytest.approx(ref_res["delta_z"], abs=1e-8)


def test_fresh_run_discards_stale_states(tmp_path):
    """A run without --resume into a folder of an earlier loopgel run starts afresh (its own
    files cleared), so a later --resume cannot continue from a different run; a folder loopgel
    did not write is refused."""
    out = tmp_path / "out"
    raw = homogeneous(5.0, 30.0, [{"T": 29.0}])
    scene = write_scene(tmp_path / "s.toml", raw)
    assert _run_cli(scene, out).returncode == 0
    (out / "state_007.npz").write_bytes((out / "state_000.npz").read_bytes())
    r = _run_cli(scene, out)
    assert r.returncode == 0, r.stderr
    assert sorted(f.name for f in out.glob("state_*.npz")) == ["state_000.npz"]
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    r = _run_cli(scene, foreign)
    assert r.returncode == 2 and "not written by loopgel" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert (foreign / "notes.txt").read_text() == "mine"
