"""Provenance (issue 25): result.json records the loopgel version, the git commit of a clone,
the stack's versions and the PETSc options actually used; PETSc options come from the scene
(solver.fem.petsc), the Python API and --petsc."""

from __future__ import annotations

import json
import re

import pytest
from helpers import HAVE_DOLFINX, ROOT

import loopgel
from loopgel.core.errors import SettingError
from loopgel.core.provenance import git_state, provenance
from loopgel.core.settings import FemSettings, petsc_options

TINY = ROOT / "tests" / "data" / "tiny_homogeneous.toml"


def test_petsc_options_parse_and_refuse():
    assert petsc_options("-ksp_monitor -snes_rtol 1e-12 -snes_linesearch_damping -0.5 -ksp_view") == [
        ("ksp_monitor", ""), ("snes_rtol", "1e-12"), ("snes_linesearch_damping", "-0.5"), ("ksp_view", "")]
    assert petsc_options("") == []
    with pytest.raises(SettingError, match=r"solver\.fem\.petsc: expected an option like -ksp_monitor, got 'ksp'"):
        FemSettings(petsc="ksp monitor")
    with pytest.raises(SettingError, match="--petsc"):
        petsc_options("-a 'unclosed", "--petsc")


def test_provenance_names_version_and_commit():
    p = provenance()
    assert p["loopgel"] == loopgel.__version__ and p["numpy"]
    g = git_state()
    if (ROOT / ".git").exists() and g is not None:
        assert re.fullmatch(r"[0-9a-f]{40}", p["git_commit"]) and p["git_commit"] == g["commit"]
    assert git_state(ROOT / "tests") is None  # not a clone's root


def test_glsm_result_has_provenance(tmp_path):
    from loopgel.core.scene import load_scene
    from loopgel.runner.run import run

    res = run(load_scene(TINY), "glsm", tmp_path, progress=False)
    saved = json.loads((tmp_path / "result.json").read_text())
    assert saved["provenance"]["loopgel"] == loopgel.__version__ and "dolfinx" in saved["provenance"]
    assert res["settings"]["glsm"]["tol"] > 0 and "stepping" in res["settings"]


@pytest.mark.fem
@pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")
def test_petsc_options_from_scene_and_command_line_are_used_and_recorded(tmp_path, capsys):
    from loopgel.cli.main import main

    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.read_text() + '\n[solver.fem]\npetsc = "-snes_rtol 1e-30"\n')
    rc = main(["run", str(scene), "--solver", "fem", "--out", str(tmp_path / "out"), "--quiet",
               "--petsc", "-ksp_monitor"])
    assert rc == 0
    text = (tmp_path / "out" / "result.json").read_text()
    assert text.count("petsc") > 0
    res = json.loads(text)
    assert res["settings"]["fem"]["petsc"] == "-snes_rtol 1e-30 -ksp_monitor"
    used = res["fem"]["petsc_options"]
    assert used["ksp_monitor"] == "" and used["snes_rtol"] == "1e-30" and used["snes_type"] == "newtonls"
    assert "KSP Residual norm" in capsys.readouterr().out  # the monitor ran
    from petsc4py import PETSc

    assert not PETSc.Options().hasName("gel_snes_rtol")  # released: the next problem does not inherit it
    prov = res["provenance"]
    assert prov["loopgel"] == loopgel.__version__ and prov["dolfinx"] and prov["petsc"]
    assert (prov["git_commit"] is not None) == (git_state() is not None)
    # a bad option: one line naming the flag, exit 2
    rc = main(["run", str(scene), "--solver", "fem", "--out", str(tmp_path / "bad"), "--petsc", "ksp_monitor"])
    assert rc == 2 and "--petsc: expected an option" in capsys.readouterr().err
