"""The pip route finds a Python 3.12 the way the README says (issue 25): python3.12 on PATH, else
a pyenv 3.12.x by its full path ($PYENV_VERSION first, then the newest); the documented extras
include `fast` (numba)."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest
from helpers import ROOT

FIND = ROOT / "scripts" / "find_python312.sh"


def _fake_pyenv(tmp_path: Path, versions: list[str]) -> dict:
    """A PATH with a stub `pyenv` (root, versions --bare) and stub interpreters under its root."""
    root, bindir = tmp_path / "pyenv", tmp_path / "bin"
    bindir.mkdir()
    for v in versions:
        py = root / "versions" / v / "bin" / f"python{'.'.join(v.split('.')[:2])}"
        py.parent.mkdir(parents=True)
        minor = v.split(".")[1]
        py.write_text(f'#!/bin/sh\ncase "$*" in *"(3, {minor})"*) exit 0;; esac\nexit 1\n')
        py.chmod(0o755)
    stub = bindir / "pyenv"
    stub.write_text(f'#!/bin/sh\ncase "$1" in root) echo {root};; versions) printf "%s\\n" {" ".join(versions)};; '
                    'esac\n')
    stub.chmod(0o755)
    env = {k: v for k, v in os.environ.items() if k != "PYENV_VERSION"}
    env["PATH"] = f"{bindir}:/usr/bin:/bin"
    return env


def _find(env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(FIND)], env=env, capture_output=True, text=True, timeout=30)


@pytest.mark.skipif(Path("/usr/bin/python3.12").exists() or Path("/bin/python3.12").exists(),
                    reason="a system python3.12 answers first")
def test_finds_the_newest_pyenv_312_or_the_one_selected(tmp_path):
    env = _fake_pyenv(tmp_path, ["3.11.7", "3.12.1", "3.12.10", "3.13.0"])
    r = _find(env)
    assert r.returncode == 0 and r.stdout.strip().endswith("versions/3.12.10/bin/python3.12"), r
    r = _find({**env, "PYENV_VERSION": "3.12.1"})
    assert r.returncode == 0 and r.stdout.strip().endswith("versions/3.12.1/bin/python3.12"), r
    r = _find({**env, "PYENV_VERSION": "3.11.7"})  # not a 3.12: the newest 3.12 instead
    assert r.stdout.strip().endswith("versions/3.12.10/bin/python3.12"), r


@pytest.mark.skipif(Path("/usr/bin/python3.12").exists() or Path("/bin/python3.12").exists(),
                    reason="a system python3.12 answers first")
def test_no_312_is_exit_1(tmp_path):
    env = _fake_pyenv(tmp_path, ["3.11.7", "3.13.0"])
    r = _find(env)
    assert r.returncode == 1 and r.stdout == "", r


def test_the_documented_pip_route_uses_the_finder_and_the_fast_extra():
    readme = (ROOT / "README.md").read_text()
    script = (ROOT / "scripts" / "setup_dolfinx011.sh").read_text()
    assert "scripts/find_python312.sh" in readme and "scripts/find_python312.sh" in script
    for text in (readme, script):
        for extras in re.findall(r'-e "\.\[([a-z,$A-Z_]+)\]"', text):
            if "$" not in extras:
                assert {"fem", "render", "fast", "dev"} <= set(extras.split(",")), extras
    assert 'EXTRAS="fem,render,fast,dev"' in script
    assert "dolfinx_solver" in readme  # why it is imported before dolfinx on this route
