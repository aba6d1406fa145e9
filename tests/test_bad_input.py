"""Bad input, hostile command lines and faults (issue 13): every case is refused up front, or
stopped, with its documented exit code and exactly one line on stderr naming the problem
(``file: key: problem`` where a scene key is involved), never a traceback; and nothing that was
already in ``--out`` is lost or left half-written.

Each table row is one case; docs/hard-cases.md ("Faults") lists what the user sees and what is
on disk for the process-level faults (kill -9, SIGTERM, two runs, a full disk).
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import DATA, HAVE_DOLFINX, LOOPGEL

from loopgel.cli.main import main

ROOT = Path(__file__).resolve().parents[1]

BASE = (DATA / "bad_input_base.toml").read_text()
SYM = BASE[BASE.index("[[boundary.fix]]"):]
# a loaded sample: a face force along x on x_max, applied by the second step
FORCE = BASE.replace("[protocol]", "[effects]\nforce = true\n[protocol]").replace(
    "T = 28.0", "T = 28.0\nforce = 1.0") + '[[boundary.force]]\nnodes = "x_max"\ntotal = [TOTAL]\nunit = "face"\n'
DYN = BASE.replace("[protocol]", "[effects]\ndynamics = true\n[protocol]").replace(
    "T = 29.0", "T = 29.0\ntime = 5.0").replace("T = 28.0", "T = 28.0\ntime = 5.0")
RAMP = BASE.replace("[protocol]", "[effects]\nforce = true\n[protocol]").replace(
    "[[protocol.step]]\nT = 29.0\n[[protocol.step]]\nT = 28.0\n",
    '[[protocol.step]]\nforce_rate = 20.0\nuntil = "rupture"\n') \
    + '[[boundary.force]]\nnodes = "x_max"\ntotal = [1.0, 0.0, 0.0]\nunit = "face"\n'


def with_solver(text: str, table: str) -> str:
    return text + f"[solver.{table}]\n"


# --- helpers ------------------------------------------------------------------------------------
def digest(folder: Path) -> dict[str, str]:
    """Every file of a folder (hidden ones too) with a hash of its bytes."""
    if not folder.exists():
        return {}
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def call(argv: list[str], capsys) -> tuple[int, str, str]:
    """main(argv) in this process: (exit code, stdout, stderr)."""
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse
        rc = e.code
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_one_line(rc: int, err: str, code: int = 2, *words: str) -> str:
    lines = err.strip().splitlines()
    assert rc == code, err
    assert len(lines) == 1, err
    assert "Traceback" not in err and "Warning" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def complete_run(tmp_path_factory) -> Path:
    """A finished gLSM run of BASE: the folder every refused command must leave as it is."""
    d = tmp_path_factory.mktemp("complete")
    scene = d / "base.toml"
    scene.write_text(BASE)
    assert main(["run", str(scene), "--out", str(d / "out"), "--quiet"]) == 0
    return d / "out"


@pytest.fixture(scope="module")
def partial_run(tmp_path_factory) -> Path:
    """A gLSM run of BASE stopped after its first protocol step (to be resumed)."""
    d = tmp_path_factory.mktemp("partial")
    scene = d / "base.toml"
    scene.write_text(BASE)
    assert main(["run", str(scene), "--out", str(d / "out"), "--quiet", "--stop-after", "1"]) == 0
    return d / "out"


@pytest.fixture
def used_out(tmp_path, complete_run) -> Path:
    out = tmp_path / "out"
    shutil.copytree(complete_run, out)
    return out


# --- 1. scene values: `loopgel check` and `loopgel run` both refuse them ---------------------------
# (name, scene text (str, or bytes written as they are), key named, words in the message)
SCENES = [
    # issue 13, listed
    ("not_utf8", ("# stored at 4 \xb0C\n" + BASE).encode("latin-1"), "file", "not UTF-8"),
    ("force_nan", FORCE.replace("TOTAL", "nan, 0.0, 0.0"), "boundary.force[0].total", "finite"),
    ("force_inf", FORCE.replace("TOTAL", "inf, 0.0, 0.0"), "boundary.force[0].total", "finite"),
    ("force_zero_vector", FORCE.replace("TOTAL", "0.0, 0.0, 0.0"), "boundary.force[0].total", "zero vector"),
    ("n_at_pole", BASE.replace("l = 5", "l = 5\nn = 1"), "materials.gel.n", "must be > 1"),
    ("n_below_pole", BASE.replace("l = 5", "l = 5\nn = 0.5"), "materials.gel.n", "must be > 1"),
    ("fixed_and_loaded", FORCE.replace("TOTAL", "0.0, 0.0, 1.0").replace('nodes = "x_max"', 'nodes = "z_min"'),
     "boundary.force[0].nodes", "fixed in z and loaded in that direction"),
    ("empty_protocol", BASE.replace("[[protocol.step]]\nT = 29.0\n[[protocol.step]]\nT = 28.0\n", ""),
     "protocol.step", "at least one"),
    ("empty_file", "", "grid", "missing"),
    # hunted: values that would fail later or mean nothing
    ("material_in_no_element", BASE.replace("[materials.gel]", "[materials.unused]\nl = 3\n[materials.gel]")
     .replace("[protocol]", '[layout]\ndefault = "gel"\n[protocol]'), "materials.unused", "used by no element"),
    ("region_selects_nothing", BASE.replace("[protocol]", '[layout]\n[[layout.region]]\ni = 0\nj = 0\nchecker = 1\n'
                                            'material = "void"\n[protocol]'), "layout.region[0]", "selects no element"),
    ("fix_set_fixes_nothing_new", BASE + '[[boundary.fix]]\nnodes = { i = 0, j = 1 }\ndofs = ["x"]\n',
     "boundary.fix[3]", "fixes nothing new"),
    ("fix_everything", BASE + '[[boundary.fix]]\nnodes = { i = [0, 2] }\n', "boundary.fix", "nothing can move"),
    ("force_with_translation_free", FORCE.replace("TOTAL", "1.0, 0.0, 0.0").replace(
        '[[boundary.fix]]\nnodes = "x_min"\ndofs = ["x"]\n', ""), "boundary.fix", "no node is fixed in x"),
    ("face_force_without_a_face", FORCE.replace("TOTAL", "1.0, 0.0, 0.0").replace(
        'nodes = "x_max"', "nodes = { i = 2, j = 1, k = 1 }"), "boundary.force[0].unit", "'face' needs element faces"),
    ("force_never_applied", FORCE.replace("TOTAL", "1.0, 0.0, 0.0").replace("force = 1.0\n", ""),
     "boundary.force", "no protocol step applies them"),
    ("no_stable_state_at_T_init", BASE.replace("l = 5", "l = 5\nchi1 = 30.0"), "materials.gel",
     "no stable free-swelling state at T_init"),
    ("no_stable_state_at_a_step", BASE.replace("l = 5", "l = 5\nh = 400.0\ns = 0.0\nT0 = 30.0").replace(
        "T = 28.0", "T = -20.0"), "protocol.step[1].T", "no stable free-swelling state at T = -20 C"),
    ("absolute_temperature_below_zero", BASE.replace("l = 5", "l = 5\nT0 = 10.0").replace("T = 28.0", "T = -15.0"),
     "materials.gel.T0", "T + T0 must be > 0"),
    ("kinetics_without_loops", DYN.replace("l = 5", "l = 0").replace("dynamics = true", "dynamics = true\n"
                                                                     "kinetics = true"),
     "effects.kinetics", "no material has loops"),
    ("dynamic_step_too_short", DYN.replace("time = 5.0\n[[protocol.step]]", "time = 1.0e6\n[[protocol.step]]")
     .replace("T = 28.0\ntime = 5.0", "T = 28.0\ntime = 1.0e-6"), "protocol.step[1].time", "too short to resolve"),
    ("dt_without_dynamics", with_solver(BASE, "stepping") + "dt = 0.1\n", "solver.stepping.dt",
     "means nothing without effects.dynamics"),
    ("integrator_without_dynamics", with_solver(BASE, "glsm") + 'integrator = "explicit"\n',
     "solver.glsm.integrator", "means nothing without effects.dynamics"),
    ("dt_tol_with_fixed_dt", with_solver(DYN, "stepping") + "dt = 0.1\ndt_tol = 1e-4\n", "solver.stepping.dt_tol",
     "means nothing with a fixed time step"),
    ("fixed_dt_beyond_max_steps", with_solver(DYN, "stepping") + "dt = 1e-3\nmax_steps = 100\n",
     "solver.stepping.dt", "more than max_steps = 100"),
    ("dt_init_above_dt_max", with_solver(DYN, "stepping") + "dt_init = 1.0\ndt_max = 0.1\n",
     "solver.stepping.dt_init", "larger than dt_max"),
    ("rupture_settings_without_ramp", with_solver(BASE, "stepping") + "rupture_xtol = 1e-3\n",
     "solver.stepping.rupture_xtol", "without a protocol step until = 'rupture'"),
    ("rupture_xtol_above_rupture_x", RAMP.replace("T_init = 30.0", "T_init = 30.0\nrupture_x = 0.05")
     + "[solver.stepping]\nrupture_xtol = 0.06\n", "solver.stepping.rupture_xtol", "smaller than protocol.rupture_x"),
    ("ramp_starts_past_rupture_x", RAMP.replace("l = 5", "l = 0\nn = 1.5").replace(
        "T_init = 30.0", "T_init = 30.0\nrupture_x = 0.8"), "protocol.rupture_x", "start at x = 0.8"),
    ("escape_codes_in_a_name", BASE.replace("[materials.gel]", '[materials."g\\u001b[2J\\nel"]\nl = 1\n'
                                            "[materials.gel]").replace("[protocol]", '[layout]\ndefault = "gel"\n'
                                                                       "[protocol]"),
     "materials.g\\x1b[2J\\nel", "used by no element"),
]


@pytest.mark.parametrize("name,text,key,words", SCENES, ids=[c[0] for c in SCENES])
def test_bad_scene_is_refused_by_check_and_run(tmp_path, capsys, used_out, name, text, key, words):
    p = tmp_path / f"{name}.toml"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    rc, _, err = call(["check", str(p)], capsys)
    line = assert_one_line(rc, err, 2, f"{p}: {key}: ", words)
    assert "\x1b" not in line
    before = digest(used_out)
    rc, _, err = call(["run", str(p), "--out", str(used_out), "--quiet"], capsys)
    assert_one_line(rc, err, 2, f"{p}: {key}: ", words)
    assert digest(used_out) == before  # the earlier run's files are untouched


def test_escape_codes_in_a_scene_name_are_shown_escaped(tmp_path, capsys):
    p = tmp_path / "named.toml"
    p.write_text('name = "\\u001b[31mred\\nsecond line"\n' + BASE.split("\n", 1)[1])
    rc, out, err = call(["check", str(p)], capsys)
    assert rc == 0 and err == ""
    assert "\x1b" not in out and "scene \\x1b[31mred\\nsecond line:" in out


def test_a_directory_as_scene(tmp_path, capsys):
    rc, _, err = call(["check", str(tmp_path)], capsys)
    assert_one_line(rc, err, 2, f"{tmp_path}: file: cannot be read")


def test_check_stops_at_the_first_bad_file_with_one_line(tmp_path, capsys):
    good, bad = tmp_path / "good.toml", tmp_path / "bad.toml"
    good.write_text(BASE)
    bad.write_text(BASE.replace("T = 28.0", "T = 500.0"))
    rc, out, err = call(["check", str(good), str(bad)], capsys)
    assert_one_line(rc, err, 2, f"{bad}: protocol.step[1].T: must be <= 100")
    assert "scene base" in out


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_file_that_never_ends(device):
    if not os.path.exists(device):
        pytest.skip(f"no {device}")
    r = subprocess.run([LOOPGEL, "check", device], capture_output=True, text=True, timeout=60)
    # refused from its status, before it is opened (a regular file longer than 16 MiB: read no further)
    assert_one_line(r.returncode, r.stderr, 2, f"{device}: file: cannot be read: it is a character device")


# --- 2. command-line values -----------------------------------------------------------------------
# (name, argv after "run SCENE --out OUT --quiet" ({file}: a regular file), exit code, words)
FLAGS = [
    ("refine_0", ["--solver", "fem", "--refine", "0"], "--refine: must be >= 1, got 0 (scene key solver.fem.refine)"),
    ("refine_negative", ["--solver", "fem", "--refine", "-2"], "--refine: must be >= 1, got -2"),
    ("refine_not_a_number", ["--solver", "fem", "--refine", "two"], "argument --refine: invalid int value: 'two'"),
    ("degree_0", ["--solver", "fem", "--degree", "0"], "argument --degree: invalid choice: 0 (choose from 1, 2)"),
    ("degree_3", ["--solver", "fem", "--degree", "3"], "argument --degree: invalid choice: 3"),
    ("tol_zero", ["--tol", "0"], "--tol: must be > 0"),
    ("tol_nan", ["--tol", "nan"], "--tol: must be finite"),
    ("max_cuts_negative", ["--max-cuts", "-1"], "--max-cuts: must be >= 0"),
    ("dt_tol_zero", ["--dt-tol", "0"], "--dt-tol: must be > 1e-12"),
    ("dt_without_dynamics", ["--dt", "0.1"], "--dt: means nothing without effects.dynamics"),
    ("fem_flag_with_glsm", ["--refine", "2"], "--refine: is a fem setting; it does nothing with --solver glsm"),
    ("petsc_with_glsm", ["--petsc=-snes_monitor"], "--petsc: is a fem setting"),
    ("mode_unknown", ["--mode", "exact"], "argument --mode: invalid choice: 'exact'"),
    ("stop_after_0", ["--stop-after", "0"], "--stop-after 0: the scene has 2 protocol step(s)"),
    ("stop_after_too_many", ["--stop-after", "3"], "--stop-after 3: the scene has 2 protocol step(s)"),
    ("out_is_a_file", ["--out", "{file}"], "--out is a file, not a folder"),
    ("out_under_a_file", ["--out", "{file}/sub/dir"], "--out lies under"),
    ("out_empty", ["--out", ""], "--out: is empty"),
]


@pytest.mark.parametrize("name,extra,words", FLAGS, ids=[c[0] for c in FLAGS])
def test_bad_command_line_value(tmp_path, capsys, used_out, name, extra, words):
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    afile = tmp_path / "afile"
    afile.write_text("mine")
    extra = [a.replace("{file}", str(afile)) for a in extra]
    before = digest(used_out)
    rc, _, err = call(["run", str(scene), "--out", str(used_out), "--quiet", *extra], capsys)
    assert_one_line(rc, err, 2, words)
    assert digest(used_out) == before and afile.read_text() == "mine"


def test_no_command_is_one_line(capsys):
    rc, _, err = call([], capsys)
    assert_one_line(rc, err, 2, "loopgel: error: the following arguments are required: COMMAND")


def test_unwritable_out_is_one_line(tmp_path, capsys, monkeypatch):
    """No permission to write (simulated: root may write anywhere): refused before anything runs."""
    import loopgel.core.results as results

    def denied(path, suffix=".tmp"):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    monkeypatch.setattr(results, "_tmp_name", denied)
    for argv in (["run", str(scene), "--out", str(tmp_path / "o"), "--quiet"],
                 ["curves", "fig3", "--out", str(tmp_path / "c")],
                 ["study", "accuracy", str(scene), "--out", str(tmp_path / "s")]):
        if argv[0] == "study" and not HAVE_DOLFINX:
            continue
        rc, _, err = call(argv, capsys)
        assert_one_line(rc, err, 2, "cannot write there (Permission denied)")


def test_out_in_a_read_only_place(capsys, tmp_path):
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    rc, _, err = call(["run", str(scene), "--out", "/proc/version/out", "--quiet"], capsys)
    assert_one_line(rc, err, 2, "--out lies under /proc/version, which is a file")


def test_fem_without_dolfinx_is_one_line(tmp_path, capsys, monkeypatch):
    import importlib

    import loopgel.runner.registry as registry

    real = importlib.import_module

    def no_dolfinx(name, *a, **k):
        if name == "loopgel.fem.api":
            raise ModuleNotFoundError("No module named 'dolfinx'", name="dolfinx")
        return real(name, *a, **k)

    monkeypatch.setattr(registry.importlib, "import_module", no_dolfinx)
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    rc, _, err = call(["run", str(scene), "--solver", "fem", "--out", str(tmp_path / "o"), "--quiet"], capsys)
    assert_one_line(rc, err, 2, "--solver fem: needs dolfinx")
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_what_the_fem_cannot_run_is_refused_before_the_folder_is_touched(tmp_path, capsys, used_out):
    kin = tmp_path / "kin.toml"
    # loop kinetics need the quadrature kernel's internal p_U: the UFL kernel refuses them
    kin.write_text(with_solver(DYN.replace("dynamics = true", "dynamics = true\nkinetics = true"), "fem")
                   + 'kernel = "ufl"\n')
    before = digest(used_out)
    rc, _, err = call(["run", str(kin), "--solver", "fem", "--out", str(used_out), "--quiet"], capsys)
    assert_one_line(rc, err, 2, "effects.kinetics: loop kinetics in the FEM")
    assert digest(used_out) == before
    for cmd in (["compare", str(kin)], ["study", "accuracy", str(kin)]):  # refused before minutes of solves
        rc, _, err = call([*cmd, "--out", str(tmp_path / "c")], capsys)
        assert_one_line(rc, err, 2, "effects.kinetics")
    ramp = tmp_path / "ramp.toml"
    ramp.write_text(RAMP)
    rc, _, err = call(["study", "accuracy", str(ramp), "--out", str(tmp_path / "s")], capsys)
    assert_one_line(rc, err, 2, "a ramp to rupture ends at a different force")
    assert not (tmp_path / "c").exists() and not (tmp_path / "s").exists()


def test_broken_pipe_is_silent(tmp_path):
    """`loopgel check ... | head -1`: the reader leaves; loopgel stops quietly (exit 0)."""
    scenes = [str(p) for p in sorted((ROOT / "scenes").glob("*.toml"))] * 4
    p = subprocess.Popen([LOOPGEL, "check", *scenes], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = p.stdout.readline()
    p.stdout.close()  # as head -1 does
    err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert first.startswith(b"scene ")
    assert p.returncode == 0 and err == ""


def test_full_standard_output_is_one_line():
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    with open("/dev/full", "w") as full:
        r = subprocess.run([LOOPGEL, "check", str(ROOT / "scenes" / "fig4_homogeneous.toml")], stdout=full,
                           stderr=subprocess.PIPE, text=True, timeout=60)
    assert_one_line(r.returncode, r.stderr, 2, "standard output: cannot be written (No space left on device)")


# --- 3. --resume with states that do not fit -------------------------------------------------------
def _state(out: Path) -> dict:
    with np.load(out / "state_000.npz") as d:
        return {k: d[k] for k in d.files}


def _meta(arrays: dict) -> dict:
    return json.loads(str(arrays["meta"]))


def _save(out: Path, arrays: dict, **meta) -> None:
    if meta:
        arrays = dict(arrays, meta=np.array(json.dumps({**_meta(arrays), **meta})))
    np.savez(out / "state_000.npz", **arrays)


def _drop(d: dict, key: str) -> dict:
    return {k: v for k, v in d.items() if k != key}


# (name, how the folder is spoiled (out, state arrays), words)
CHECKPOINTS = [
    ("truncated", lambda o, a: (o / "state_000.npz").write_bytes((o / "state_000.npz").read_bytes()[:300]),
     "not a readable loopgel checkpoint (BadZipFile"),
    ("garbage", lambda o, a: (o / "state_000.npz").write_bytes(b"\x00garbage" * 10), "not a readable loopgel checkpoint"),
    ("empty", lambda o, a: (o / "state_000.npz").write_bytes(b""), "not a readable loopgel checkpoint"),
    ("metadata_not_json", lambda o, a: _save(o, dict(a, meta=np.array("{broken"))), "JSONDecodeError"),
    ("metadata_incomplete", lambda o, a: _save(o, dict(a, meta=np.array(json.dumps(_drop(_meta(a), "records"))))),
     "incomplete metadata"),
    ("metadata_other_step", lambda o, a: _save(o, a, step=5), "it says it holds protocol step 5"),
    ("array_missing", lambda o, a: _save(o, _drop(a, "ck_x")), "glsm: the checkpoint has no x"),
    ("array_wrong_shape", lambda o, a: _save(o, dict(a, ck_x=a["ck_x"][:5])), "the checkpoint holds 5 nodes"),
    ("array_not_finite", lambda o, a: _save(o, dict(a, ck_x=a["ck_x"] * np.nan)), "array 'x' is not finite"),
    ("state_inadmissible", lambda o, a: _save(o, dict(a, ck_x=a["ck_x"] * 0.1)), "state is not admissible"),
    ("state_of_another_scene", lambda o, a: _save(o, a, fingerprint="0123456789abcdef"),
     "belongs to another scene or discretisation"),
    ("folder_of_another_scene", lambda o, a: (o / ".loopgel-run.json").write_text(json.dumps(
        {**json.loads((o / ".loopgel-run.json").read_text()), "fingerprint": "0123456789abcdef", "scene": "other"})),
     "holds a run of scene 'other'"),
    ("manifest_unreadable", lambda o, a: (o / ".loopgel-run.json").write_text("{"),
     "its .loopgel-run.json is unreadable"),
    ("manifest_missing", lambda o, a: (o / ".loopgel-run.json").unlink(), "was not written by loopgel run"),
]


@pytest.mark.parametrize("name,spoil,words", CHECKPOINTS, ids=[c[0] for c in CHECKPOINTS])
def test_resume_refuses_states_that_do_not_fit(tmp_path, capsys, partial_run, name, spoil, words):
    out = tmp_path / "out"
    shutil.copytree(partial_run, out)
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    spoil(out, _state(out))
    before = digest(out)
    rc, _, err = call(["run", str(scene), "--out", str(out), "--quiet", "--resume"], capsys)
    assert_one_line(rc, err, 2, words)
    assert digest(out) == before  # the partial result.json and every state file are kept


@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_resume_with_the_other_solver(tmp_path, capsys, partial_run):
    out = tmp_path / "out"
    shutil.copytree(partial_run, out)
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    before = digest(out)
    rc, _, err = call(["run", str(scene), "--solver", "fem", "--out", str(out), "--quiet", "--resume"], capsys)
    assert_one_line(rc, err, 2, "holds a run of scene 'base' with glsm", "not this one ('base' with fem")
    assert digest(out) == before


def test_resume_after_stop_after_beyond_it_is_refused(tmp_path, capsys, complete_run):
    """A folder whose last state is beyond what this run would solve (--stop-after smaller)."""
    out = tmp_path / "out"
    shutil.copytree(complete_run, out)
    (out / "result.json").unlink()
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    before = digest(out)
    rc, _, err = call(["run", str(scene), "--out", str(out), "--quiet", "--resume", "--stop-after", "1"], capsys)
    assert_one_line(rc, err, 2, "already holds protocol step 1, beyond the 1 step(s)")
    assert digest(out) == before


# --- 4. a full disk ------------------------------------------------------------------------------------
def _full_disk_at(monkeypatch, pattern: str):
    """Every write of a file whose name contains ``pattern`` fails with ENOSPC (as on a full disk)."""
    import loopgel.core.results as results

    real = results.FileSet._stage

    def stage(self, path, write, suffix=".tmp"):
        if pattern in Path(path).name:
            def full(tmp):
                write(tmp)
                raise OSError(errno.ENOSPC, "No space left on device", str(tmp))
            return real(self, path, full, suffix)
        return real(self, path, write, suffix)

    monkeypatch.setattr(results.FileSet, "_stage", stage)


def _loadable(out: Path) -> None:
    import meshio

    for f in out.glob("*.npz"):
        with np.load(f) as d:
            assert all(np.all(np.isfinite(d[k])) for k in d.files if k != "meta")
    for f in out.glob("*.vtu"):
        assert np.all(np.isfinite(meshio.read(f).point_data["displacement"]))
    assert not list(out.glob(".*tmp*"))


@pytest.mark.parametrize("where", ["state_001", "result.json"])
def test_full_disk_keeps_the_steps_before_and_resume_completes(tmp_path, capsys, monkeypatch, complete_run, where):
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    out = tmp_path / "out"
    _full_disk_at(monkeypatch, where)
    rc, _, err = call(["run", str(scene), "--out", str(out), "--quiet"], capsys)
    assert_one_line(rc, err, 2, "could not be written (No space left on device)")
    _loadable(out)
    states = sorted(f.name for f in out.glob("state_*.npz"))
    assert states == (["state_000.npz"] if where == "state_001" else ["state_000.npz", "state_001.npz"])
    assert not (out / "result.json").exists()
    if where == "state_001":  # the step's VTU went with its state: all or none
        assert not (out / "step_001.vtu").exists()
    monkeypatch.undo()
    rc, _, err = call(["run", str(scene), "--out", str(out), "--quiet", "--resume"], capsys)
    assert rc == 0, err
    res = json.loads((out / "result.json").read_text())
    ref = json.loads((complete_run / "result.json").read_text())
    assert res["converged"] is True and res["partial"] is False
    np.testing.assert_allclose(res["lambda_axis"], ref["lambda_axis"], rtol=1e-12)
    assert [s["step"] for s in res["snapshots"]] == [-1, 0, 1]
    # the resumed series.pvd lists every accepted point once, as the uninterrupted run's
    assert (out / "series.pvd").read_text() == (complete_run / "series.pvd").read_text()


def test_full_disk_while_resuming_leaves_the_folder_as_it_was(tmp_path, capsys, monkeypatch, partial_run):
    out = tmp_path / "out"
    shutil.copytree(partial_run, out)
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    before = digest(out)
    _full_disk_at(monkeypatch, ".vtu")
    rc, _, err = call(["run", str(scene), "--out", str(out), "--quiet", "--resume"], capsys)
    # the first thing the resumed run writes (the next accepted point's frame) finds the disk full
    assert_one_line(rc, err, 2, "could not be written (No space left on device)", "are kept")
    assert digest(out) == before


def test_full_disk_for_curves_keeps_the_old_figure(tmp_path, capsys, monkeypatch):
    out = tmp_path / "curves"
    assert call(["curves", "fig3", "--out", str(out)], capsys)[0] == 0
    before = digest(out)
    _full_disk_at(monkeypatch, ".png")
    rc, _, err = call(["curves", "fig3", "--out", str(out)], capsys)
    assert_one_line(rc, err, 2, f"{out / 'fig3.png'}: No space left on device")
    assert digest(out) == before  # the same CSV rewritten, the old PNG intact, no temporary left


# --- 5. processes: kill -9, two runs into one folder -----------------------------------------------
def _slow_scene(tmp_path: Path) -> Path:
    """A loop gel strip cooled in 8 protocol steps (a few seconds)."""
    steps = "".join(f"[[protocol.step]]\nT = {30.0 - 2.0 * (i + 1)}\nincrements = 3\n" for i in range(8))
    text = ("[grid]\nelements = [40, 2, 1]\n[materials.plain]\nl = 0\n[materials.loops]\nl = 5\n"
            '[layout]\ndefault = "plain"\n[[layout.region]]\ni = [0, 19]\nmaterial = "loops"\n'
            "[protocol]\nT_init = 30.0\n" + steps
            + "[[boundary.fix]]\nnodes = { i = 0, j = 0, k = 0 }\n"
              '[[boundary.fix]]\nnodes = { i = 1, j = 0, k = 0 }\ndofs = ["y", "z"]\n'
              '[[boundary.fix]]\nnodes = { i = 0, j = 1, k = 0 }\ndofs = ["z"]\n')
    p = tmp_path / "strip.toml"
    p.write_text(text)
    return p


def _start(scene: Path, out: Path, *extra) -> subprocess.Popen:
    return subprocess.Popen([LOOPGEL, "run", str(scene), "--out", str(out), "--quiet", *extra], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path: Path, p: subprocess.Popen) -> None:
    t0 = time.time()
    while not path.exists():
        assert p.poll() is None, p.communicate()
        assert time.time() - t0 < 120
        time.sleep(0.005)


def test_kill_9_then_resume_matches_an_uninterrupted_run(tmp_path):
    scene = _slow_scene(tmp_path)
    ref = tmp_path / "ref"
    r = subprocess.run([LOOPGEL, "run", str(scene), "--out", str(ref), "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "out"
    p = _start(scene, out)
    _wait_for(out / "state_001.npz", p)
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=60)
    assert p.returncode == -signal.SIGKILL
    done = sorted(int(f.stem[6:]) for f in out.glob("state_*.npz"))
    assert done == list(range(len(done))) and 2 <= len(done) < 8
    assert not (out / "result.json").exists()
    r = subprocess.run([LOOPGEL, "run", str(scene), "--out", str(out), "--quiet", "--resume"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and r.stderr == "", r.stderr  # the lock died with the process
    res = json.loads((out / "result.json").read_text())
    assert res["resumed_from_step"] == done[-1] + 1 and not list(out.glob(".*tmp*"))
    with np.load(ref / "state_007.npz") as a, np.load(out / "state_007.npz") as b:
        np.testing.assert_allclose(b["ck_x"], a["ck_x"], rtol=0, atol=1e-10)


def test_two_runs_into_one_folder(tmp_path):
    """The second run is refused with one line naming the first; the first finishes unharmed."""
    scene = _slow_scene(tmp_path)
    out = tmp_path / "out"
    first = _start(scene, out)
    _wait_for(out / "state_000.npz", first)
    first.send_signal(signal.SIGSTOP)  # held mid-run while the others try
    try:
        second, resumed = _two_more(scene, out)
    finally:
        first.send_signal(signal.SIGCONT)
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    for r in (second, resumed):
        assert_one_line(r.returncode, r.stderr, 2, f"{out}: another loopgel run (pid {first.pid}, scene strip)")
    res = json.loads((out / "result.json").read_text())
    assert res["scene"] == "strip" and res["converged"] and [s["step"] for s in res["snapshots"]] == list(range(-1, 8))


def _two_more(scene: Path, out: Path):
    second = subprocess.run([LOOPGEL, "run", str(ROOT / "scenes" / "fig4_homogeneous.toml"), "--out", str(out),
                             "--quiet"], capture_output=True, text=True, timeout=120)
    resumed = subprocess.run([LOOPGEL, "run", str(scene), "--out", str(out), "--quiet", "--resume"],
                             capture_output=True, text=True, timeout=120)
    return second, resumed


def test_a_held_lock_refuses_even_a_foreign_manifest(tmp_path, capsys, used_out):
    """The lock is what counts (not the manifest): a folder locked by another process is busy."""
    code = ("import fcntl, os, sys, time\nfd = os.open(sys.argv[1], os.O_RDWR)\nfcntl.flock(fd, fcntl.LOCK_EX)\n"
            "print('locked', flush=True)\ntime.sleep(60)\n")
    holder = subprocess.Popen([sys.executable, "-c", code, str(used_out / ".loopgel.lock")], stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        scene = used_out.parent / "base.toml"
        scene.write_text(BASE)
        before = digest(used_out)
        rc, _, err = call(["run", str(scene), "--out", str(used_out), "--quiet"], capsys)
        assert_one_line(rc, err, 2, "another loopgel run")
        assert digest(used_out) == before
    finally:
        holder.kill()
        holder.wait()
    fd = os.open(used_out / ".loopgel.lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released with the holder
    finally:
        os.close(fd)


# --- 6. hostile input through every command (issue 24) ------------------------------------------------
BIG = "1" * 401  # no float holds it (OverflowError before)
DSCENE = BASE.replace("[materials.gel]\nl = 5", "[materials.plain]\nl = 0\n[materials.loops]\nl = 5").replace(
    "[protocol]", '[layout]\ndefault = "plain"\n[[layout.region]]\nk = 0\nmaterial = "loops"\n[protocol]')
DESIGN = """\
name = "tiny"
scene = "base.toml"
check = "none"
[[target]]
kind = "delta_z"
value = 0.1
[projection]
beta = [1.0]
iterations = [2]
"""


def _npz_object(p: Path) -> None:
    np.savez(p, rho=np.array([object()] * 8, dtype=object))


# (name, argv ({d}: the case's folder), files to write {name: text | bytes | callable(path) | "fifo"},
#  exit code, words in the one line)
HOSTILE = [
    ("size_401_digits", ["check", "{d}/s.toml"], {"s.toml": BASE.replace("[2, 2, 2]", f"[2, 2, 2]\nsize = {BIG}")},
     2, "grid.size: must be below 2^63 in magnitude, got an integer of 401 digits"),
    ("T_401_digits", ["run", "{d}/s.toml", "--out", "{d}/o", "--quiet"], {"s.toml": BASE.replace("T = 28.0", f"T = {BIG}")},
     2, "protocol.step[1].T: must be below 2^63 in magnitude"),
    ("n_401_digits", ["check", "{d}/s.toml"], {"s.toml": BASE.replace("l = 5", f"l = 5\nn = {BIG}")},
     2, "materials.gel.n: must be below 2^63 in magnitude"),
    ("max_iter_401_digits", ["check", "{d}/s.toml"], {"s.toml": BASE + f"[solver.glsm]\nmax_iter = {BIG}\n"},
     2, "solver.glsm.max_iter: must be below 2^63 in magnitude"),
    ("max_cuts_401_digits", ["check", "{d}/s.toml"], {"s.toml": BASE + f"[solver.stepping]\nmax_cuts = {BIG}\n"},
     2, "solver.stepping.max_cuts: must be below 2^63 in magnitude"),
    ("design_iterations_401_digits", ["design", "{d}/d.toml", "--out", "{d}/o"],
     {"base.toml": DSCENE, "d.toml": DESIGN.replace("iterations = [2]", f"iterations = [{BIG}]")},
     2, "projection.iterations[0]: must be below 2^63 in magnitude"),
    ("face_as_list", ["check", "{d}/s.toml"], {"s.toml": BASE.replace('nodes = "z_min"', 'nodes = { face = ["z_min"] }')},
     2, "boundary.fix[2].nodes.face: must be one face name"),
    ("face_as_table", ["run", "{d}/s.toml", "--out", "{d}/o"],
     {"s.toml": BASE.replace('nodes = "z_min"', "nodes = { face = { a = 1 } }")}, 2, "nodes.face: must be one face name"),
    ("nested_toml", ["check", "{d}/s.toml"], {"s.toml": "a = " + "[" * 3002 + "]" * 3002 + "\n"},
     2, "toml: arrays or tables nested too deeply"),
    ("nested_design", ["design", "{d}/d.toml", "--out", "{d}/o"], {"d.toml": "a = " + "[" * 3002 + "]" * 3002 + "\n"},
     2, "toml: arrays or tables nested too deeply"),
    ("nested_compare", ["compare", "{d}/s.toml", "--out", "{d}/o"], {"s.toml": "a = " + "{b = " * 2000 + "1" + "}" * 2000},
     2, "toml: arrays or tables nested too deeply"),
    ("initial_file_is_text", ["design", "{d}/d.toml", "--out", "{d}/o"],
     {"base.toml": DSCENE, "rho.npz": "rho = 0.5\n", "d.toml": DESIGN + '[initial]\nfile = "rho.npz"\n'},
     2, "initial.file: cannot be read as an .npz with an array 'rho'"),
    ("initial_file_without_rho", ["design", "{d}/d.toml", "--out", "{d}/o"],
     {"base.toml": DSCENE, "rho.npz": lambda p: np.savez(p, f=np.zeros(8)), "d.toml": DESIGN + '[initial]\nfile = "rho.npz"\n'},
     2, "initial.file: has no array 'rho' (it holds: f)"),
    ("initial_file_object_array", ["design", "{d}/d.toml", "--out", "{d}/o"],
     {"base.toml": DSCENE, "rho.npz": _npz_object, "d.toml": DESIGN + '[initial]\nfile = "rho.npz"\n'},
     2, "initial.file: cannot be read as an .npz with an array 'rho' (an object array or pickled data"),
    ("byte_order_mark", ["check", "{d}/s.toml"], {"s.toml": b"\xef\xbb\xbf" + BASE.encode()},
     2, "file: starts with a byte-order mark (UTF-8 BOM, bytes EF BB BF)"),
    ("byte_order_mark_design", ["design", "{d}/d.toml", "--out", "{d}/o"],
     {"base.toml": DSCENE, "d.toml": b"\xef\xbb\xbf" + DESIGN.encode()}, 2, "file: starts with a byte-order mark"),
    ("fifo_as_scene_check", ["check", "{d}/s.toml"], {"s.toml": "fifo"}, 2, "file: cannot be read: it is a FIFO"),
    ("fifo_as_scene_run", ["run", "{d}/s.toml", "--out", "{d}/o"], {"s.toml": "fifo"}, 2, "it is a FIFO"),
    ("fifo_as_scene_compare", ["compare", "{d}/s.toml", "--out", "{d}/o"], {"s.toml": "fifo"}, 2, "it is a FIFO"),
    ("fifo_as_scene_study", ["study", "accuracy", "{d}/s.toml", "--out", "{d}/o"], {"s.toml": "fifo"}, 2,
     "it is a FIFO"),
    ("fifo_as_design", ["design", "{d}/d.toml", "--out", "{d}/o"], {"d.toml": "fifo"}, 2, "it is a FIFO"),
    ("fifo_as_design_scene", ["design", "{d}/d.toml", "--out", "{d}/o"], {"d.toml": DESIGN, "base.toml": "fifo"}, 2,
     "is not a regular file"),
    ("device_as_scene", ["check", "/dev/null"], {}, 2, "/dev/null: file: cannot be read: it is a character device"),
    ("fifo_as_curves_out", ["curves", "fig3", "--out", "{d}/o"], {"o": "fifo"}, 2, "--out is a file, not a folder"),
    ("escape_codes_in_gallery_only", ["gallery", "--only", "fig4,\x1b[2J", "--out", "{d}/o"], {}, 2,
     "--only: unknown figure \\x1b[2J"),
]


@pytest.mark.parametrize("name,argv,files,code,words", HOSTILE, ids=[c[0] for c in HOSTILE])
def test_hostile_input_is_one_line(tmp_path, name, argv, files, code, words):
    for fname, content in files.items():
        p = tmp_path / fname
        if content == "fifo":
            os.mkfifo(p)
        elif callable(content):
            content(p)
        else:
            p.write_bytes(content if isinstance(content, bytes) else content.encode())
    args = [a.replace("{d}", str(tmp_path)) for a in argv]
    r = subprocess.run([LOOPGEL, *args], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    line = assert_one_line(r.returncode, r.stderr, code, words)
    assert "\x1b" not in line and r.stdout == ""
    assert not (tmp_path / "o").exists() or (tmp_path / "o").is_fifo()  # refused before the folder


@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_unknown_petsc_option_value_is_one_line(tmp_path):
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    r = subprocess.run([LOOPGEL, "run", str(scene), "--solver", "fem", "--out", str(tmp_path / "o"), "--quiet",
                        "--petsc=-snes_monitor -pc_type nosuchpc"], capture_output=True, text=True, timeout=300)
    assert_one_line(r.returncode, r.stderr, 2, "--petsc: PETSc refuses '-pc_type nosuchpc': unknown type")
    assert not (tmp_path / "o").exists()


def test_an_unexpected_error_is_one_line_and_a_traceback_file(tmp_path, capsys, monkeypatch):
    """The last resort: any exception the code did not foresee is one line naming it and the file
    holding its traceback, exit 1."""
    import loopgel.core.scene as scene_mod

    def broken(path):
        raise TypeError("an unforeseen mistake")

    monkeypatch.setattr(scene_mod, "load_scene", broken)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)
    rc, _, err = call(["check", str(tmp_path / "x.toml")], capsys)
    line = assert_one_line(rc, err, 1, "internal error (TypeError: an unforeseen mistake)", "the traceback is in")
    (tb,) = tmp_path.glob("loopgel-traceback-*.txt")
    assert str(tb) in line and "Traceback (most recent call last)" in tb.read_text()
    assert "an unforeseen mistake" in tb.read_text()


@pytest.mark.parametrize("mname", ["\u200b", "\x7f", "g\x1b[2J\nel", "", 'q"\\x'])
def test_a_material_name_that_prints_badly_reads_back_from_a_written_scene(mname):
    """design_scene.toml is written with every non-printable character escaped (TOML refuses a
    raw U+007F; a zero-width name would be invisible): the scene reads back with the same name."""
    import tomllib

    from loopgel.core.scene import parse_scene
    from loopgel.design.scene_out import dumps

    raw = tomllib.loads(BASE)
    raw["materials"] = {mname: {"l": 5}}
    raw["name"] = mname + "_design"
    text = dumps(raw)
    assert all(ch.isprintable() or ch == "\n" for ch in text)
    sc = parse_scene(tomllib.loads(text), "design_scene.toml")
    assert sc.material_names == [mname] and sc.name == mname + "_design"


# --- 7. exit codes that mean what they say (issue 24) -------------------------------------------------
def test_a_closed_pipe_does_not_stop_a_design(tmp_path):
    """`loopgel design ... | head -1`: the reader leaves after the first line; the design still
    finishes and writes its files, and only then exits 0 (a closed pipe hid a missing design)."""
    (tmp_path / "base.toml").write_text(DSCENE)
    (tmp_path / "d.toml").write_text(DESIGN)
    out = tmp_path / "o"
    p = subprocess.Popen([LOOPGEL, "design", str(tmp_path / "d.toml"), "--out", str(out), "--no-render"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = p.stdout.readline()
    p.stdout.close()  # as head -1 does
    err = p.stderr.read().decode()
    p.wait(timeout=300)
    assert first.startswith(b"design: tiny")
    assert p.returncode == 0 and err == "", err
    assert (out / "design.json").is_file() and (out / "design_scene.toml").is_file()


def test_no_render_does_not_claim_a_report(tmp_path, capsys):
    (tmp_path / "base.toml").write_text(DSCENE)
    (tmp_path / "d.toml").write_text(DESIGN)
    rc, out, err = call(["design", str(tmp_path / "d.toml"), "--out", str(tmp_path / "o"), "--no-render"], capsys)
    assert rc == 0, err
    last = out.strip().splitlines()[-1]
    assert "design: wrote" in last and "design.json" in last and "report.html" not in last
    assert not (tmp_path / "o" / "report.html").exists()


# --- 8. bounded work (issue 24) ---------------------------------------------------------------------
def test_a_lattice_too_large_for_memory_is_refused_before_allocation(tmp_path):
    """1e6 elements: the gLSM's estimate (28 kB per element with the compiled kernels, 64 kB with
    numpy) against the budget (LOOPGEL_MEMORY_BUDGET, here 16 GB: the same on every machine), one
    line and exit 3 before the tangent's pattern is built (a numpy MemoryError traceback after 34 s)."""
    scene = tmp_path / "big.toml"
    scene.write_text(BASE.replace("[2, 2, 2]", "[100, 100, 100]"))
    env = dict(os.environ, LOOPGEL_MEMORY_BUDGET="16e9")
    r = subprocess.run([LOOPGEL, "run", str(scene), "--out", str(tmp_path / "o"), "--quiet"], capture_output=True,
                       text=True, timeout=300, env=env)
    assert_one_line(r.returncode, r.stderr, 3, "glsm: the 100x100x100 lattice (1000000 elements) needs about",
                    "more than the 16 GB available")


def test_fire_without_progress_ends(tmp_path):
    """A gel collapsing to phi -> 1 (chi1 = 15): Newton stalls at a residual round-off holds above
    tol, and FIRE makes no progress either; the bursts end after FIRE_PATIENCE steps without a 10 %
    drop (before: 8 bursts of 20000 steps per try, no progress in 300 s) and the run fails with one
    line, exit 3 (as the FEM does)."""
    from loopgel.glsm.solver import FIRE_BURST_STEPS, FIRE_PATIENCE

    scene = tmp_path / "collapse.toml"
    scene.write_text(BASE.replace("l = 5", "l = 5\nchi1 = 15.0"))
    r = subprocess.run([LOOPGEL, "run", str(scene), "--out", str(tmp_path / "o"), "--quiet"], capture_output=True,
                       text=True, timeout=600)
    line = assert_one_line(r.returncode, r.stderr, 3, "Newton stalled at residual", "FIRE made no progress in")
    steps = int(line.split("FIRE made no progress in ")[1].split()[0])
    assert FIRE_PATIENCE <= steps < FIRE_BURST_STEPS


def test_curvature_pieces_beyond_the_grid_are_refused(tmp_path):
    (tmp_path / "base.toml").write_text(DSCENE)
    d = DESIGN.replace('kind = "delta_z"\nvalue = 0.1', "kind = \"curve\"\ncurvature = [" + ", ".join(["0.01"] * 200000)
                       + "]")
    (tmp_path / "d.toml").write_text(d)
    r = subprocess.run([LOOPGEL, "design", str(tmp_path / "d.toml"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert_one_line(r.returncode, r.stderr, 2, "target[0].curvature: 200000 pieces, more than the sample's 2 element")
    assert not (tmp_path / "o").exists()


# --- 9. small hardening (issue 24) ----------------------------------------------------------------------
def test_a_symlinked_lock_file_is_refused_and_its_target_untouched(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    target = tmp_path / "elsewhere" / "victim"
    target.parent.mkdir()
    (out / ".loopgel.lock").symlink_to(target)
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    rc, _, err = call(["run", str(scene), "--out", str(out), "--quiet"], capsys)
    assert_one_line(rc, err, 2, ".loopgel.lock is a symbolic link")
    assert not target.exists() and (out / ".loopgel.lock").is_symlink()


def test_written_files_have_the_usual_permissions_without_touching_the_umask(tmp_path, monkeypatch):
    """0666 minus the umask, given by the kernel at creation: os.umask (process-wide, racing with
    other threads) is never called."""
    from loopgel.core.results import atomic_write_text

    def no_umask(mask):
        raise AssertionError("os.umask called")

    old = os.umask(0o027)
    try:
        monkeypatch.setattr(os, "umask", no_umask)
        atomic_write_text(tmp_path / "a.txt", "x")
    finally:
        monkeypatch.undo()
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640


# --- 10. checkpoints that help (issue 24) --------------------------------------------------------------
@pytest.mark.parametrize("spoil", ["truncated", "garbage"])
def test_a_damaged_last_checkpoint_falls_back_to_the_one_before(tmp_path, capsys, complete_run, spoil):
    """A kill or a full disk while the newest state file was written: --resume warns in one line and
    continues from the state before it, to the end state of an uninterrupted run."""
    out = tmp_path / "out"
    shutil.copytree(complete_run, out)
    (out / "result.json").unlink()
    f = out / "state_001.npz"
    f.write_bytes(f.read_bytes()[:300] if spoil == "truncated" else b"\x00garbage" * 10)
    scene = tmp_path / "base.toml"
    scene.write_text(BASE)
    rc, _, err = call(["run", str(scene), "--out", str(out), "--quiet", "--resume"], capsys)
    line = assert_one_line(rc, err.replace("Warning", "warning"), 0, "state_001.npz: not a readable loopgel checkpoint",
                           "resuming from state_000.npz, the one before it")
    assert line.startswith("loopgel: warning: ")
    res = json.loads((out / "result.json").read_text())
    ref = json.loads((complete_run / "result.json").read_text())
    assert res["resumed_from_step"] == 1 and res["converged"]
    np.testing.assert_allclose(res["lambda_axis"], ref["lambda_axis"], rtol=1e-12)
    with np.load(f) as d:  # rewritten, readable
        assert "meta" in d.files


def test_a_kill_inside_a_long_step_loses_at_most_one_increment(tmp_path):
    """One protocol step of 12 increments (as fig5a's 15 in one step): a checkpoint after every
    increment (partial_000.npz); kill -9 mid-step, --resume continues inside the step from the
    last increment kept and ends at the uninterrupted run's state; the step's own state file
    replaces the partial one."""
    text = _slow_scene(tmp_path).read_text()
    head, _, tail = text.partition("[[protocol.step]]")
    tail = tail[tail.index("[[boundary.fix]]"):]
    scene = tmp_path / "long.toml"
    scene.write_text(head + "[[protocol.step]]\nT = 14.0\nincrements = 12\n" + tail)
    ref = tmp_path / "ref"
    r = subprocess.run([LOOPGEL, "run", str(scene), "--out", str(ref), "--quiet"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert not (ref / "partial_000.npz").exists() and (ref / "state_000.npz").exists()
    out = tmp_path / "out"
    p = _start(scene, out)
    _wait_for(out / "partial_000.npz", p)
    time.sleep(0.3)
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=60)
    if (out / "state_000.npz").exists():
        pytest.skip("the run finished its step before the kill (a very fast machine)")
    with np.load(out / "partial_000.npz") as d:
        kept = json.loads(str(d["meta"]))["records"]
    assert 1 < len(kept) < 13  # the initial state and at least one increment
    r = subprocess.run([LOOPGEL, "run", str(scene), "--out", str(out), "--quiet", "--resume"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    res = json.loads((out / "result.json").read_text())
    refres = json.loads((ref / "result.json").read_text())
    assert res["resumed_from_step"] == 0 and len(res["steps"]) == len(refres["steps"])
    assert [s["fraction"] for s in res["steps"]] == [s["fraction"] for s in refres["steps"]]
    assert not (out / "partial_000.npz").exists()
    with np.load(ref / "state_000.npz") as a, np.load(out / "state_000.npz") as b:
        np.testing.assert_allclose(b["ck_x"], a["ck_x"], rtol=0, atol=1e-10)


def test_a_design_with_invisible_material_names_reads_its_scene_back(tmp_path):
    """Material names U+007F and U+200B (zero width): the design runs to its end and its
    design_scene.toml reads back (a raw DEL made it unreadable after the whole optimisation)."""
    import tomllib

    scene = DSCENE.replace("[materials.plain]", '[materials."\\u007f"]').replace(
        "[materials.loops]", '[materials."\\u200b"]').replace('default = "plain"', 'default = "\\u007f"').replace(
        'material = "loops"', 'material = "\\u200b"')
    (tmp_path / "base.toml").write_text(scene)
    (tmp_path / "d.toml").write_text(DESIGN)
    r = subprocess.run([LOOPGEL, "design", str(tmp_path / "d.toml"), "--out", str(tmp_path / "o"), "--no-render"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "\x7f" not in r.stdout and "\u200b" not in r.stdout  # escaped in the log lines
    text = (tmp_path / "o" / "design_scene.toml").read_text()
    assert "\x7f" not in text and "\u200b" not in text and "\\u007F" in text
    assert set(tomllib.loads(text)["materials"]) == {"\x7f", "\u200b"}


def test_escape_codes_in_a_scene_name_are_escaped_in_progress_lines(tmp_path):
    """The progress lines (stderr, not a terminal here) and the final line name the scene escaped:
    a name cannot clear the screen or forge an error line."""
    p = tmp_path / "named.toml"
    p.write_text('name = "\\u001b[2J\\nloopgel: error: forged"\n' + BASE.split("\n", 1)[1])
    r = subprocess.run([LOOPGEL, "run", str(p), "--out", str(tmp_path / "o")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "\x1b" not in r.stderr + r.stdout and "\\x1b[2J\\nloopgel: error: forged" in r.stderr
    assert not any(line.startswith("loopgel: error") for line in r.stderr.splitlines())
