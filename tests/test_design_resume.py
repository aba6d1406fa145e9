"""Designs are runs (issue 24): ``loopgel design`` refuses a folder holding a ``loopgel run``,
keeps a checkpoint after every continuation stage and resumes from it (``--resume``) to the same
design as an uninterrupted run; a non-finite objective, a decreasing beta list are refused in one
line; no numpy warning reaches the user."""

from __future__ import annotations

import copy
import hashlib
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers import LOOPGEL, bilayer_raw

from loopgel.design.scene_out import dumps

SHEET = bilayer_raw((4, 2, 2), T_end=27.0, increments=3)


def _files(tmp_path: Path, **projection) -> Path:
    (tmp_path / "sheet.toml").write_text(dumps(copy.deepcopy(SHEET)))
    design = {"name": "resume_small", "scene": "sheet.toml", "check": "none",
              "solver": {"name": "glsm", "glsm": {"tol": 1e-9}},
              "target": [{"kind": "curve", "curvature": [0.02]}],
              "filter": {"radius": 1.0}, "projection": {"beta": [1.0, 8.0], "iterations": [3, 3], **projection},
              "initial": {"value": 0.5, "noise": 0.1, "seed": 2}}
    p = tmp_path / "d.toml"
    p.write_text(dumps(design))
    return p


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([LOOPGEL, *args], capture_output=True, text=True, timeout=600)


def _one_line(r: subprocess.CompletedProcess, code: int, words: str) -> None:
    lines = r.stderr.strip().splitlines()
    assert r.returncode == code and len(lines) == 1 and words in lines[0], r.stderr
    assert "Traceback" not in r.stderr and "Warning" not in r.stderr


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def test_a_design_into_a_run_folder_is_refused(tmp_path):
    d = _files(tmp_path)
    out = tmp_path / "run"
    r = _cli("run", str(tmp_path / "sheet.toml"), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    before = digest(out)
    _one_line(_cli("design", str(d), "--out", str(out)), 2, "holds a loopgel run (scene")
    assert digest(out) == before  # the run's manifest and files as they were: it can still be resumed
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    _one_line(_cli("design", str(d), "--out", str(foreign)), 2, "was not written by loopgel design (notes.txt")


def test_resume_after_a_kill_mid_stage_gives_the_same_design(tmp_path, monkeypatch):
    """The reference runs both stages; a second run is killed (KeyboardInterrupt, as SIGINT / SIGTERM
    raise) at its third evaluation of stage 1, after stage 0's checkpoint was written; ``--resume``
    continues at stage 1 and ends with the same rho, binary design and history as the reference."""
    from loopgel.design import optimize
    from loopgel.design.run import CHECKPOINT, run_design

    d = _files(tmp_path)
    ref = run_design(d, tmp_path / "ref", log=lambda m: None, render=False)
    assert [h["stage"] for h in ref["history"]][-1] == 1 and ref["history"][-1]["iteration"] >= 4
    out = tmp_path / "out"
    real = optimize.Design.evaluate
    seen = {"stage1": 0}

    def killed(self, rho, beta):
        if beta == 8.0:
            seen["stage1"] += 1
            if seen["stage1"] == 3:
                raise KeyboardInterrupt
        return real(self, rho, beta)

    monkeypatch.setattr(optimize.Design, "evaluate", killed)
    with pytest.raises(KeyboardInterrupt):
        run_design(d, out, log=lambda m: None, render=False)
    monkeypatch.undo()
    assert (out / CHECKPOINT).is_file() and not (out / "design.json").exists()
    said: list[str] = []
    res = run_design(d, out, log=said.append, render=False, resume=True)
    assert any("resumed after stage 0" in m for m in said), said
    assert not (out / CHECKPOINT).exists()  # replaced by the design's files
    with np.load(tmp_path / "ref" / "fraction.npz") as a, np.load(out / "fraction.npz") as b:
        np.testing.assert_array_equal(b["rho"], a["rho"])
        np.testing.assert_array_equal(b["f_binary"], a["f_binary"])
    strip = ("time_s",)
    assert [{k: v for k, v in h.items() if k not in strip} for h in res["history"]] == \
        [{k: v for k, v in h.items() if k not in strip} for h in ref["history"]]
    assert res["evaluations"] == ref["evaluations"]
    assert (out / "design_scene.toml").read_text() == (tmp_path / "ref" / "design_scene.toml").read_text()


def test_resume_without_a_checkpoint_starts_afresh(tmp_path):
    from loopgel.design.run import run_design

    d = _files(tmp_path, beta=[1.0], iterations=[1])
    said: list[str] = []
    run_design(d, tmp_path / "o", log=said.append, render=False, resume=True)
    assert any("no checkpoint" in m for m in said) and (tmp_path / "o" / "design.json").is_file()


def test_a_non_finite_objective_is_refused_at_the_first_evaluation(tmp_path):
    d = _files(tmp_path)
    raw = d.read_text().replace('kind = "curve"\ncurvature = [0.02]', 'kind = "delta_z"\nvalue = 1e300')
    assert raw != d.read_text()
    d.write_text(raw)
    r = _cli("design", str(d), "--out", str(tmp_path / "o"), "--quiet")
    _one_line(r, 2, "target: the objective is not finite (J = inf")
    assert not (tmp_path / "o" / "design.json").exists()


def test_a_decreasing_beta_list_is_refused(tmp_path):
    d = _files(tmp_path, beta=[16.0, 4.0])
    _one_line(_cli("design", str(d), "--out", str(tmp_path / "o")), 2,
              "projection.beta[1]: must not decrease (continuation sharpens the projection towards 0/1), got 4 after 16")
    d = _files(tmp_path, beta=[1.0, 1e308])
    _one_line(_cli("design", str(d), "--out", str(tmp_path / "o")), 2, "projection.beta: must be <= 10000")


def test_a_sharp_projection_prints_no_numpy_warning(tmp_path):
    """beta = 1e4 overflows inside tanh's derivative (cosh^2): no RuntimeWarning on stderr."""
    d = _files(tmp_path, beta=[1.0, 1e4], iterations=[1, 1])
    r = _cli("design", str(d), "--out", str(tmp_path / "o"), "--no-render", "--quiet")
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert json.loads((tmp_path / "o" / "design.json").read_text())["final_beta"] in (1.0, 1e4)
