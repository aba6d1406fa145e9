"""The gLSM's Newton linear solves (loopgel/glsm/linear.py): every strategy gives the same step and the
same equilibrium as SuperLU, the memory estimate refuses or switches, SIGTERM is honoured
inside a long factorisation."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import bilayer_raw

from loopgel.core.errors import MemoryLimitError, SceneError, SettingError
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import load_scene, parse_scene
from loopgel.core.settings import GlsmSettings
from loopgel.glsm.backend import GlsmBackend
from loopgel.glsm.linear import GAMG_FROM, GAMG_RTOL, LinearSolver
from loopgel.glsm.solver import GLSMProblem

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def bilayer(shape, T_end: float = 15.0, increments: int = 1, linear: str | None = None) -> dict:
    """A bilayer-like sample: loops in the bottom layer, the mid-plane x fixed
    in x, one node line pinned (as scenes/fig5a_bilayer.toml)."""
    nx, ny, nz = shape
    raw = {"name": f"bilayer_{nx}x{ny}x{nz}", **bilayer_raw(shape, T_end, increments),
           "solver": {"glsm": {"method": "newton"}}}
    if linear is not None:
        raw["solver"]["glsm"]["linear"] = linear
    return raw


def write_scene(path: Path, raw: dict) -> Path:
    def val(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {val(w)}" for k, w in v.items()) + " }"
        if isinstance(v, list):
            return "[" + ", ".join(val(w) for w in v) + "]"
        return repr(v)

    lines: list[str] = []

    def table(prefix: str, d: dict) -> None:
        scalars = {k: v for k, v in d.items() if not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict))}
        if prefix and scalars:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {val(v)}")
        for k, v in d.items():
            name = f"{prefix}.{k}" if prefix else k
            if isinstance(v, dict):
                table(name, v)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    lines.append(f"[[{name}]]")
                    lines.extend(f"{a} = {val(b)}" for a, b in item.items())

    table("", raw)
    path.write_text("\n".join(lines) + "\n")
    return path


def problem(shape=(8, 4, 2), linear: str = "superlu") -> GLSMProblem:
    return GLSMProblem(build_lattice(parse_scene(bilayer(shape))), T=30.0, linear=linear)


@pytest.fixture(scope="module")
def tangent():
    """A Newton tangent of the 8x4x2 bilayer on the way from 30 C to 27 C (after one step of
    the cooled state: bent, so the p_U term makes K non-symmetric) and its right-hand side."""
    pb = problem()
    pb.T = 29.0
    x, _ = pb.equilibrate(pb.lat.X.copy(), "newton", 1e-9)
    pb.T = 27.0
    _, pU, F = pb._eval(x)
    K = pb.tangent_free(x, pU)
    return pb, K, F.ravel()[pb.fdofs]


def test_tangent_is_non_symmetric(tangent):
    _, K, _ = tangent
    assert sp.linalg.norm(K - K.T) > 1e-8 * sp.linalg.norm(K)  # the case the solvers must handle


@pytest.mark.parametrize("strategy", ["superlu", "mumps", "gamg"])
def test_every_strategy_gives_the_newton_step(tangent, strategy):
    """The step against a dense LU: 1e-8 relative for the direct solvers; GAMG meets its own
    tolerance |K dx - rhs| <= rtol |rhs|, and at rtol 1e-12 the step to cond(K) * rtol."""
    pb, K, rhs = tangent
    ref = np.linalg.solve(K.toarray(), rhs)
    ls = LinearSolver(strategy, pb.lat.X, pb.fdofs)
    for shift in (0.0, 1e-3):  # K + c I: scipy drops K's stored zeros, the pattern must be mapped
        Ks = K + shift * float(np.mean(np.abs(K.diagonal()))) * sp.identity(K.shape[0], format="csc")
        ref = np.linalg.solve(Ks.toarray(), rhs)
        dx = ls.solve(Ks, rhs)
        assert ls.chosen == strategy
        err = np.linalg.norm(dx - ref) / np.linalg.norm(ref)
        if strategy == "gamg":
            assert np.linalg.norm(Ks @ dx - rhs) <= GAMG_RTOL * np.linalg.norm(rhs) * (1 + 1e-6)
        else:
            assert err < 1e-8
    if strategy == "gamg":
        tight = LinearSolver("gamg", pb.lat.X, pb.fdofs, rtol=1e-12)
        dx = tight.solve(K, rhs)
        ref = np.linalg.solve(K.toarray(), rhs)
        cond = np.linalg.cond(K.toarray())
        assert np.linalg.norm(dx - ref) / np.linalg.norm(ref) < 10 * cond * 1e-12


NEWTON_TOL = 1e-10


def position_tolerance(pb: GLSMProblem, x: np.ndarray) -> float:
    """How far apart two Newton solutions of one problem may lie, each converged to
    max |G| < NEWTON_TOL c0v0 size^2 (G the residual): linearised, |dx|_inf <= |dx|_2 <=
    |K^-1|_2 |dG|_2 <= sqrt(n) |dG|_inf / sigma_min(K), |dG|_inf < 2 NEWTON_TOL c0v0 size^2;
    a factor 2 for the curvature between them."""
    _, pU, _ = pb._eval(x)
    K = pb.tangent_free(x, pU).toarray()
    sigma_min = float(np.linalg.svd(K, compute_uv=False)[-1])
    return 2.0 * np.sqrt(K.shape[0]) * 2.0 * NEWTON_TOL * pb.scale / sigma_min


@pytest.fixture(scope="module")
def superlu_equilibrium():
    pb = problem(linear="superlu")
    pb.T = 27.0
    x, rec = pb.equilibrate(pb.lat.X.copy(), "newton", NEWTON_TOL)
    return pb.lat.X, x, position_tolerance(pb, x)


@pytest.mark.parametrize("strategy", ["mumps", "gamg", "auto"])
def test_every_strategy_reaches_the_superlu_equilibrium(superlu_equilibrium, strategy):
    """A static increment 30 -> 27 C of the 8x4x2 bilayer: the same positions as with SuperLU,
    to the tolerance that the Newton tolerance implies (position_tolerance)."""
    X, x_ref, tol_x = superlu_equilibrium
    pb = problem(linear=strategy)
    pb.T = 27.0
    x, rec = pb.equilibrate(X.copy(), "newton", NEWTON_TOL)
    assert rec.converged and pb.linear.chosen == (strategy if strategy != "auto" else "superlu")
    assert pb.linear.stats["solves"] == rec.iterations  # every Newton step went through the strategy
    u = np.max(np.abs(x_ref - X))
    assert u > 0.1 and tol_x < 1e-4 * u  # the sample moved, far more than the tolerance
    assert np.max(np.abs(x - x_ref)) < tol_x


@pytest.fixture(scope="module")
def superlu_time_step():
    """One backward-Euler step (eq. 15) of the 8x4x2 bilayer cooled 30 -> 27 C, dt = 20 relaxation
    times of a typical mode (the friction term matters, the sample moves)."""
    pb = problem(linear="superlu")
    be = GlsmBackend.__new__(GlsmBackend)
    be.pb, be.x = pb, pb.lat.X.copy()
    pb.T = 27.0
    dt = 20.0 * be.dt_scale()
    x, rec = pb.implicit_step(pb.lat.X.copy(), dt, NEWTON_TOL)
    pb.dyn = (pb.lat.X.copy(), np.repeat((1.0 / (dt * pb.mobility(pb.lat.X)))[:, None], 3, axis=1))
    tol_x = position_tolerance(pb, x)  # with the friction term in the tangent
    pb.dyn = None
    return dt, x, tol_x


@pytest.mark.parametrize("strategy", ["mumps", "gamg"])
def test_every_strategy_takes_the_superlu_time_step(superlu_time_step, strategy):
    dt, x_ref, tol_x = superlu_time_step
    pb = problem(linear=strategy)
    pb.T = 27.0
    X = pb.lat.X
    x, rec = pb.implicit_step(X.copy(), dt, NEWTON_TOL)
    assert rec.converged and pb.linear.chosen == strategy and pb.linear.stats["solves"] == rec.iterations
    u = np.max(np.abs(x_ref - X))
    assert u > 1e-3 and tol_x < 1e-4 * u
    assert np.max(np.abs(x - x_ref)) < tol_x


def test_scene_key_selects_the_strategy(tmp_path):
    sc = parse_scene(bilayer((4, 2, 2), linear="gamg"))
    assert sc.glsm.linear == "gamg"
    assert parse_scene(bilayer((4, 2, 2))).glsm.linear == GlsmSettings().linear == "auto"
    pb = GLSMProblem(build_lattice(sc))
    assert pb.linear.strategy == "gamg"
    assert GlsmBackend(build_lattice(sc), sc.glsm.replace(linear="mumps")).pb.linear.strategy == "mumps"
    msg = r"solver\.glsm\.linear: must be one of auto, superlu, mumps, gamg, got 'cholesky'"
    bad = write_scene(tmp_path / "bad.toml", bilayer((4, 2, 2), linear="cholesky"))
    with pytest.raises(SceneError, match=msg):
        load_scene(bad)
    for v in ("cholesky", 3):  # a study's or the API's override: the same one line
        with pytest.raises(SettingError, match=r"solver\.glsm\.linear: must be"):
            sc.glsm.replace(linear=v)
    with pytest.raises(SettingError, match=msg):
        LinearSolver("cholesky")
    r = subprocess.run([PY, "-m", "loopgel", "check", str(bad)], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "solver.glsm.linear: must be one of" in r.stderr


def test_without_petsc4py_auto_is_superlu_and_petsc_strategies_are_refused():
    """petsc4py blocked (a fresh interpreter): auto takes SuperLU above the GAMG crossover too
    and a Newton solve works; mumps / gamg are refused with one line naming the setting."""
    code = f"""
import sys
sys.modules["petsc4py"] = None
import numpy as np, scipy.sparse as sp
from loopgel.glsm.linear import LinearSolver
from loopgel.core.errors import SettingError
n = {GAMG_FROM} + 3
K = sp.random(n, n, density=3.0 / n, format="csc", random_state=1) + 4.0 * sp.identity(n, format="csc")
rhs = np.arange(n, dtype=float)
ls = LinearSolver("auto", np.zeros((n // 3 + 1, 3)), np.arange(n))
dx = ls.solve(K.tocsc(), rhs)
print(ls.chosen, float(np.linalg.norm(K @ dx - rhs) / np.linalg.norm(rhs)))
for s in ("mumps", "gamg"):
    try:
        LinearSolver(s)
    except SettingError as e:
        print(e)
print("petsc4py.PETSc" in sys.modules)
"""
    r = subprocess.run([PY, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    out = r.stdout.strip().splitlines()
    chosen, res = out[0].split()
    assert chosen == "superlu" and float(res) < 1e-12
    for s, line in zip(("mumps", "gamg"), out[1:3]):
        assert line.startswith(f"solver.glsm.linear: '{s}' needs petsc4py") and "superlu" in line
    assert out[3] == "False"


# --- memory -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def thick():
    """The 8x8x6 bilayer's first Newton tangent (1.6k free dofs, below the GAMG crossover: auto
    takes SuperLU): thick enough that a direct factor needs more memory than GAMG."""
    pb = problem((8, 8, 6))
    pb.T = 29.0
    _, pU, F = pb._eval(pb.lat.X)
    return pb, pb.tangent_free(pb.lat.X, pU), F.ravel()[pb.fdofs]


def test_memory_estimate_refuses_or_switches(thick):
    pb, K, rhs = thick
    assert K.shape[0] < GAMG_FROM
    est = {s: LinearSolver(s, pb.lat.X, pb.fdofs).estimate_memory(K) for s in ("superlu", "mumps", "gamg")}
    assert est["mumps"] > est["gamg"] and est["superlu"] > est["gamg"]
    budget = 0.5 * (est["gamg"] + min(est["mumps"], est["superlu"]))
    for s in ("superlu", "mumps"):  # an explicit direct strategy that does not fit: one clear line
        ls = LinearSolver(s, pb.lat.X, pb.fdofs, memory_budget=budget, label="gLSM 8x8x6 lattice, 384 elements")
        with pytest.raises(MemoryLimitError) as e:
            ls.solve(K, rhs)
        msg = str(e.value)
        assert "\n" not in msg and "8x8x6" in msg and f"{K.shape[0]} free dofs" in msg and "GB" in msg
    ls = LinearSolver("auto", pb.lat.X, pb.fdofs, memory_budget=budget)  # auto: switches to GAMG
    dx = ls.solve(K, rhs)
    assert ls.chosen == "gamg" and np.linalg.norm(K @ dx - rhs) <= GAMG_RTOL * np.linalg.norm(rhs) * (1 + 1e-6)
    with pytest.raises(MemoryLimitError, match="GAMG"):  # nothing fits
        LinearSolver("auto", pb.lat.X, pb.fdofs, memory_budget=0.5 * est["gamg"]).solve(K, rhs)


def test_cli_refuses_a_sample_too_big_for_the_memory(tmp_path):
    scene = write_scene(tmp_path / "big.toml", bilayer((8, 4, 2), T_end=29.0))
    env = dict(os.environ, LOOPGEL_MEMORY_BUDGET="1000")
    r = subprocess.run([PY, "-m", "loopgel", "run", str(scene), "--solver", "glsm", "--out", str(tmp_path / "out"),
                        "--quiet"], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert r.returncode == 3
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "8x4x2 lattice" in lines[0] and "GB" in lines[0], r.stderr


# --- signals ------------------------------------------------------------------------------
def _in_released_call(pid: int) -> bool:
    """The main thread waits (S) while another thread computes (R): inside a long C call."""
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
        states = {int(t): open(f"/proc/{pid}/task/{t}/stat").read().rsplit(")", 1)[1].split()[0] for t in tasks}
    except OSError:
        return False
    return states.get(pid) == "S" and any(s == "R" for t, s in states.items() if t != pid)


def _cpu_seconds(pid: int) -> float:
    try:
        f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


@pytest.mark.parametrize(
    "strategy, sig, code, msg",
    [("superlu", signal.SIGTERM, 143, "terminated (SIGTERM)"), ("auto", signal.SIGINT, 130, "interrupted")],
    ids=["superlu-SIGTERM", "auto-SIGINT"],
)
def test_signal_inside_a_long_solve_ends_the_run_at_once(tmp_path, strategy, sig, code, msg):
    """32x32x4 (16k free dofs), 30 -> 15 C in one jump (Newton takes minutes).  superlu: one
    factorisation takes ~2 s of CPU, a single C call; the signal arrives while the main thread
    waits for the worker.  auto (GAMG): the signal arrives in the Newton iterations (GMRES with
    its Python monitor, set-ups in the worker, the tangent assembly), once the run has used 4 s
    of CPU.  The CLI's exit code (143 / 130), one line on stderr, and the process uses less than
    0.5 s of CPU after the signal (no waiting for the factorisation to end; CPU time, not wall
    time, so that a loaded machine does not decide the test)."""
    scene = write_scene(tmp_path / "s.toml", bilayer((32, 32, 4), T_end=15.0, linear=strategy))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = [PY, "-m", "loopgel", "run", str(scene), "--solver", "glsm", "--out", str(tmp_path / "out"), "--quiet"]
    # the child gets SIGINT's default disposition whatever the test's own (a shell's background job
    # starts with SIGINT ignored, which Python then leaves ignored)
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        held = 0
        while held < 15:  # superlu: 15 samples in a row in the worker (not a passing page fault)
            assert p.poll() is None, p.communicate()
            assert _cpu_seconds(p.pid) < 60.0, "the solve never entered a factorisation"
            if strategy == "auto":
                held = 15 if _cpu_seconds(p.pid) > 4.0 else 0
            else:
                held = held + 1 if _in_released_call(p.pid) else 0
            time.sleep(0.02)
        cpu_sig = _cpu_seconds(p.pid)
        p.send_signal(sig)
        err = p.stderr.read()  # until the process closes it (exits)
        _, status, usage = os.wait4(p.pid, 0)
        p.returncode = os.waitstatus_to_exitcode(status)
    finally:
        if p.returncode is None and p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == code, err
    assert usage.ru_utime + usage.ru_stime - cpu_sig < 0.5
    lines = err.strip().splitlines()
    assert len(lines) == 1 and msg in lines[0]
