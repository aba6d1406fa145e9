"""Outputs (issue 15): the FEM's XDMF time series, load_result for both solvers, the curvature
sign and the per-axis stretches of result.json."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from helpers import HAVE_DOLFINX, ROOT

from loopgel import load_result
from loopgel.core.lattice import build_lattice
from loopgel.core.results import curvature_sign
from loopgel.core.scene import load_scene, parse_scene
from loopgel.runner.run import run


def _small_bilayer() -> dict:
    raw = tomllib.loads((ROOT / "scenes" / "fig5a_bilayer.toml").read_text())
    raw["protocol"]["step"] = [{"T": 27.0, "increments": 3}]
    raw["grid"] = {"elements": [6, 2, 2]}
    raw["boundary"]["fix"] = [{"nodes": {"i": 3}, "dofs": ["x"]}, {"nodes": {"i": 3, "j": 0, "k": 0},
                              "dofs": ["y", "z"]}, {"nodes": {"i": 3, "j": 2, "k": 0}, "dofs": ["z"]}]
    return raw


def _per_material_means(fields: dict, name: str) -> list[float]:
    m = np.rint(fields["material"]).astype(int)
    return [float(np.mean(fields[name][m == k])) for k in range(int(m.max()) + 1)]


def _check_load_result(out, res: dict) -> None:
    """load_result returns every saved state; the last one is the state result.json summarises."""
    r = load_result(out)
    assert [s.step for s in r] == [s["step"] for s in res["snapshots"]] and r[0].step == -1
    assert [s.T for s in r] == [s["T"] for s in res["snapshots"]]
    last = r[-1]
    np.testing.assert_allclose(last.x.max(axis=0) - last.x.min(axis=0), res["extent"], rtol=1e-12)
    names = list(res["parameters"])
    np.testing.assert_allclose(_per_material_means(last.fields, "phi"),
                               [res["materials"][n]["phi_mean"] for n in names], rtol=1e-12)
    assert last.fields["material"].dtype.kind == "i"
    assert r.X.shape == last.x.shape and r.cells.shape[1] == 8


def _check_pvd_frames(out, res: dict, times: list[float]) -> None:
    """series.pvd: one frame per accepted point, in protocol order, timestep = the protocol's
    variable; every frame a VTU with p_U (the XDMF's name), material as integers, T/force/time."""
    import xml.etree.ElementTree as ET

    import meshio

    sets = ET.parse(out / "series.pvd").getroot().find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in sets] == times
    assert len(sets) == len(res["steps"])
    for d, rec in zip(sets, res["steps"]):
        m = meshio.read(out / d.get("file"))
        assert sorted(m.cell_data) == ["lam_bar", "material", "p_U", "phi"]
        assert m.cell_data["material"][0].dtype.kind == "i"
        text = (out / d.get("file")).read_text()
        for k, v in (("T", rec["T"]), ("force", rec["force"]), ("time", rec["time"])):
            assert f'Name="{k}" NumberOfTuples="1" format="ascii">{v:.17g}<' in text


def test_load_result_glsm(tmp_path):
    res = run(parse_scene(_small_bilayer(), "small"), "glsm", tmp_path, progress=False)
    _check_load_result(tmp_path, res)
    _check_pvd_frames(tmp_path, res, [30.0, 29.0, 28.0, 27.0])


@pytest.mark.parametrize("name, axis", [("fig4_homogeneous", "temperature"), ("fig7a_bilayer", "temperature"),
                                        ("fig11a_force_ramp", "force"), ("fig10_force_pattern", "force"),
                                        ("fig8a_checkerboard", "time"), ("fig9_uniaxial", "path")])
def test_series_axis_is_the_protocols_variable(name, axis):
    from loopgel.core.results import series_axis

    assert series_axis(load_scene(ROOT / "scenes" / f"{name}.toml"))[0] == axis


_READ_XDMF = """
import json, sys
import meshio
import numpy as np
from loopgel.core.results import read_xdmf_series
with meshio.xdmf.TimeSeriesReader(sys.argv[1]) as r:
    X = np.asarray(r.read_points_cells()[0])
out = []
for t, pd, cd in read_xdmf_series(sys.argv[1]):
    x = X + pd["displacement"]
    out.append({"t": t, "point": sorted(pd), "cell": sorted(cd), "material": sorted(set(cd["material"].tolist())),
                "phi_by_material": [float(np.mean(cd["phi"][cd["material"] == k])) for k in (0, 1)],
                "x_extent": (x.max(0) - x.min(0)).tolist()})
print(json.dumps(out))
"""


def _read_xdmf(path) -> list[dict]:
    """meshio reads the XDMF (h5py) in a fresh process: h5py's HDF5 and dolfinx's clash in one."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", _READ_XDMF, str(path)], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_fem_xdmf_time_series_and_load_result(tmp_path):
    res = run(parse_scene(_small_bilayer(), "small"), "fem", tmp_path, progress=False)
    _check_load_result(tmp_path, res)
    ser = _read_xdmf(tmp_path / "fem_series.xdmf")
    # one time step per accepted point (initial state + 3 increments), time value = its temperature
    assert [s["t"] for s in ser] == [r["T"] for r in res["steps"]] == [30.0, 29.0, 28.0, 27.0]
    for s in ser:
        assert s["point"] == ["displacement"] and s["cell"] == ["lam_bar", "material", "p_U", "phi"]
        assert s["material"] == [0.0, 1.0]
    _check_pvd_frames(tmp_path, res, [30.0, 29.0, 28.0, 27.0])
    # the last time step is the state of result.json (refine 1: FEM cells = lattice elements)
    names = list(res["parameters"])
    np.testing.assert_allclose(ser[-1]["phi_by_material"], [res["materials"][n]["phi_mean"] for n in names],
                               rtol=1e-12)
    np.testing.assert_allclose(ser[-1]["x_extent"], res["extent"], rtol=1e-12)
    assert ser[0]["phi_by_material"] != ser[-1]["phi_by_material"]  # the fields change over the series
    # in this process (dolfinx loaded: h5py would meet a second HDF5) load_result reads it too
    import dolfinx  # noqa: F401

    here = load_result(tmp_path).xdmf_series()
    assert [t for t, _, _ in here] == [s["t"] for s in ser]
    cd = here[-1][2]
    np.testing.assert_allclose([float(np.mean(cd["phi"][cd["material"] == k])) for k in (0, 1)],
                               ser[-1]["phi_by_material"], rtol=1e-15)


# --- curvature sign, stretches per axis -----------------------------------------------------------
def _fig7a_short() -> dict:
    raw = tomllib.loads((ROOT / "scenes" / "fig7a_bilayer.toml").read_text())
    raw["protocol"]["step"] = [{"T": 20.0, "increments": 5}]
    return raw


@pytest.mark.parametrize("h", [0.05, -0.05, 0.0])
def test_curvature_sign_of_a_paraboloid(h):
    lat = build_lattice(load_scene(ROOT / "scenes" / "fig7a_bilayer.toml"))
    X = lat.X
    c = X[:, :2] - X[:, :2].mean(axis=0)
    x = X.copy()
    x[:, 2] += h * (c[:, 0] ** 2 + 0.5 * c[:, 1] ** 2) / lat.size
    assert curvature_sign(lat, x) == int(np.sign(h))


@pytest.mark.parametrize("solver", ["glsm", pytest.param("fem", marks=[pytest.mark.fem, pytest.mark.skipif(
    not HAVE_DOLFINX, reason="dolfinx missing")])])
def test_fig7a_bends_concave_up_like_fig5a(solver, tmp_path):
    """Fig. 7a (loops in the bottom layer, as in Fig. 5a) is concave up: the same sign as
    Fig. 5a's +1 (tests/test_glsm.py, tests/test_fem.py); lambda_axis is the element stretch,
    between the two layers' stretches, not the bounding box (which holds the bending)."""
    res = run(parse_scene(_fig7a_short(), "fig7a_short"), solver, tmp_path, progress=False)
    assert res["converged"] and res["delta_z"] > 0.3
    assert res["curvature_sign"] == 1
    for ax in range(3):
        lo = min(res["materials"][n]["stretch_mean"][ax] for n in ("plain", "loops"))
        hi = max(res["materials"][n]["stretch_mean"][ax] for n in ("plain", "loops"))
        assert lo - 1e-12 <= res["lambda_axis"][ax] <= hi + 1e-12


# --- the compile note -------------------------------------------------------------------------
def test_compile_note_once_and_waiting_note(tmp_path, monkeypatch):
    """A slow form load (a compile) gives one "compiling forms" note per process, a lock held
    by another process one "waiting" note; a fast load none (loopgel/fem/jitcache.py)."""
    import fcntl
    import threading
    import time

    from loopgel.fem import jitcache

    notes: list[str] = []
    monkeypatch.setattr(jitcache, "SLOW_S", 0.05)
    monkeypatch.setattr(jitcache, "_noted", set())
    jitcache.set_note(notes.append)
    try:
        name = "libffcx_forms_test"
        with jitcache.module_lock(tmp_path, name):
            pass
        assert notes == []
        for _ in range(2):
            with jitcache.module_lock(tmp_path, name):
                time.sleep(0.3)
        assert len(notes) == 1 and notes[0].startswith("compiling forms (first run only")
        with open(tmp_path / f"{name}.lock", "a") as other:  # another open file: another holder
            fcntl.flock(other, fcntl.LOCK_EX)
            threading.Timer(0.2, fcntl.flock, (other, fcntl.LOCK_UN)).start()
            with jitcache.module_lock(tmp_path, name):
                pass
        assert len(notes) == 2 and notes[1].startswith("waiting for another process's form compile")
    finally:
        jitcache.set_note(None)


# --- progress lines -------------------------------------------------------------------------
class _Stream:
    def __init__(self, tty: bool) -> None:
        self.text, self._tty = "", tty

    def write(self, s: str) -> None:
        self.text += s

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return self._tty


@pytest.mark.parametrize("tty", [False, True])
def test_progress_has_rate_and_eta_and_plain_lines_in_a_log(tty):
    from loopgel.runner.progress import Progress

    st = _Stream(tty)
    bar = Progress("fem fig7a", stream=st, unit="increment")
    for k in range(1, 6):
        bar.update(k / 5, f"T={30 - k} C")
    bar.close()
    assert ("\r" in st.text) == tty
    last = st.text.replace("\r", "\n").strip().splitlines()[-1]
    assert "100.0%" in last and "ETA 00:00" in last and "s/increment" in last and "T=25 C" in last
    if not tty:  # a log: whole lines, one per 10 % at most
        assert all(line.startswith("fem fig7a: ") for line in st.text.splitlines())
    off = _Stream(tty)
    Progress("x", enabled=False, stream=off).update(0.5)
    assert off.text == ""  # rank != 0 / --quiet: nothing


# --- command-line help -------------------------------------------------------------------------
def test_every_subcommand_has_an_example_and_every_option_its_default():
    import argparse

    from loopgel.cli.main import _parser

    ap = _parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, p in sub.choices.items():
        assert "example:\n  loopgel " + name in p.format_help() or f"loopgel {name}" in p.epilog, name
        for a in p._actions:
            if not a.option_strings or a.required or isinstance(a, argparse._HelpAction):
                continue
            if "default" not in (a.help or ""):
                missing.append(f"{name} {a.option_strings[0]}")
    assert not missing, missing


def test_python_m_loopgel_runs_the_command_line():
    """python -m loopgel = the loopgel command (the way to run it under mpirun): the run flags
    (e.g. --petsc, --linear, --stop-after); a gLSM flag with --solver fem is refused in one line."""
    cmd = [sys.executable, "-m", "loopgel"]
    r = subprocess.run([*cmd, "run", "--help"], capture_output=True, text=True, check=False)
    assert r.returncode == 0, r.stderr
    for flag in ("--petsc", "--linear", "--stop-after", "--refine", "--quiet", "--resume"):
        assert flag in r.stdout
    r = subprocess.run([*cmd, "run", str(ROOT / "scenes" / "fig4_homogeneous.toml"), "--solver", "fem", "--out",
                        "/nonexistent/x", "--mode", "gauss"], capture_output=True, text=True, check=False)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "--mode: is a glsm setting" in err[0], r.stderr


def test_compiler_chatter_is_silenced_during_a_compile(tmp_path, monkeypatch):
    """setuptools' build_ext sets the root logger to INFO and logs every gcc call there; inside
    the compile guard those lines are dropped, warnings pass, the level is restored after."""
    import logging

    from loopgel.fem import jitcache

    seen: list[str] = []

    class H(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            seen.append(record.getMessage())

    root = logging.getLogger()
    h, before = H(), root.level
    root.addHandler(h)
    try:
        with jitcache.quiet_compiler():
            root.setLevel(logging.INFO)  # what build_ext does
            logging.info("x86_64-linux-gnu-gcc -c libffcx_forms.c")
            logging.warning("a real warning")
        assert seen == ["a real warning"] and root.level == before
    finally:
        root.removeHandler(h)
        root.setLevel(before)


def test_glsm_vtu_warped_by_its_displacement_is_the_deformed_state_once(tmp_path):
    """ParaView habit: the VTU holds reference points + displacement, so Warp By Vector (pyvista's
    warp_by_vector, scale 1) lands on the solver's deformed positions (not twice the deformation)."""
    pytest.importorskip("pyvista")
    from helpers import solve

    sc = parse_scene(_small_bilayer(), "small")
    run(sc, "glsm", tmp_path, progress=False)
    x = solve("glsm", sc).x
    code = ("import sys, numpy as np, pyvista as pv; g = pv.read(sys.argv[1]); "
            "np.save(sys.argv[2], np.stack([g.points, g.warp_by_vector('displacement').points]))")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "step_000.vtu"), str(tmp_path / "w.npy")],
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    ref, warped = np.load(tmp_path / "w.npy")
    L = float(np.max(x.max(axis=0) - x.min(axis=0)))
    assert np.max(np.abs(warped - x)) < 1e-9 * L
    assert np.max(np.abs(ref - x)) > 1e-2 * L  # the points themselves are the reference, not the deformed state
