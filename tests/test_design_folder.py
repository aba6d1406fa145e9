"""``loopgel design``'s output folder (issue 16): one run at a time, files all or none.

As ``loopgel run`` (tests/test_bad_input.py): an advisory lock refuses a second design into a
busy folder with one line naming the first, and a design that fails after its optimisation leaves
the files of an earlier design as they were, without temporaries."""

from __future__ import annotations

import copy
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import ROOT, bilayer_raw

from loopgel.design.scene_out import dumps

# an 4x2x2 bilayer cooled 30 -> 27 C, designed to a curvature in two short L-BFGS-B stages
SHEET = bilayer_raw((4, 2, 2), T_end=27.0, increments=3)


def _files(tmp_path: Path, iterations: list[int]) -> Path:
    (tmp_path / "sheet.toml").write_text(dumps(copy.deepcopy(SHEET)))
    design = {"name": "lock_small", "scene": "sheet.toml", "check": "none",
              "solver": {"name": "glsm", "glsm": {"tol": 1e-9}},
              "target": [{"kind": "curve", "curvature": [0.02]}],
              "filter": {"radius": 1.0}, "projection": {"beta": [1.0, 8.0][:len(iterations)], "iterations": iterations},
              "initial": {"value": 0.5, "noise": 0.1, "seed": 2}}
    p = tmp_path / "d.toml"
    p.write_text(dumps(design))
    return p


def digest(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


OUTPUTS = {"design_scene.toml", "design.json", "history.csv", "fraction.npz", "convergence.png"}


def test_failed_design_keeps_the_earlier_files(tmp_path, monkeypatch):
    """A first design writes its files; a second one into the same folder fails after its
    optimisation (the re-solve of the binary design raises): every file is byte for byte the
    first design's, no temporary is left, and the error is the solver's own."""
    from loopgel.core.errors import SolverError
    from loopgel.design.run import run_design
    from loopgel.runner import registry

    d = _files(tmp_path, [2])
    out = tmp_path / "out"
    run_design(d, out, log=lambda m: None, render=False)
    names = {p.name for p in out.iterdir()}
    assert OUTPUTS <= names and not any(n.endswith(".tmp") for n in names), names
    before = {k: v for k, v in digest(out).items() if k != ".loopgel-run.json"}

    def broken(*a, **k):
        raise SolverError("the binary design did not converge (test)")

    monkeypatch.setattr(registry, "solve", broken)
    with pytest.raises(SolverError, match="test"):
        run_design(_files(tmp_path, [3]), out, log=lambda m: None, render=False)
    # (the failed design's checkpoint after its last stage stays, for --resume: tests/test_design_resume.py)
    after = {k: v for k, v in digest(out).items() if k not in (".loopgel-run.json", "design_checkpoint.npz")}
    assert after == before and (out / "design_checkpoint.npz").is_file()


def test_second_design_into_a_busy_folder_is_refused(tmp_path):
    """A design held mid-run (SIGSTOP) owns its folder: a second ``loopgel design`` into it exits
    with code 2 and one line naming the first (pid, design); the first then finishes unharmed."""
    d = _files(tmp_path, [4, 4])
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONHASHSEED="0", PYTHONPATH=str(ROOT))
    cmd = [sys.executable, "-m", "loopgel", "design", str(d), "--out", str(out), "--no-render"]
    first = subprocess.Popen(cmd + ["--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not (out / ".loopgel-run.json").exists():
            assert first.poll() is None, first.communicate()
            assert time.monotonic() - t0 < 120, "the first design never started"
            time.sleep(0.05)
        first.send_signal(signal.SIGSTOP)
        try:
            second = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
        finally:
            first.send_signal(signal.SIGCONT)
        _, err = first.communicate(timeout=300)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 0, err
    lines = second.stderr.strip().splitlines()
    assert second.returncode == 2 and len(lines) == 1, second.stderr
    assert f"{out}: another loopgel run (pid {first.pid}, scene lock_small)" in lines[0], lines[0]
    assert second.stdout == ""
    assert OUTPUTS <= {p.name for p in out.iterdir()}
