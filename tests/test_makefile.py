"""The Makefile's test targets (issue 25): `make test` runs the pip route also when the suite
fails and still exits non-zero; `make test-baseline` sets the baseline code-path variables."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="no make")


def _stub_tree(tmp_path: Path, suite_rc: int, pip_rc: int) -> Path:
    """A copy of the Makefile with stub set-up scripts and a stub .venv/bin/python (the suite)."""
    shutil.copy(ROOT / "Makefile", tmp_path / "Makefile")
    (tmp_path / "scripts").mkdir()
    (tmp_path / "scripts" / "setup.sh").write_text("exit 0\n")
    (tmp_path / "scripts" / "setup_dolfinx011.sh").write_text(f"touch pip-route-ran\nexit {pip_rc}\n")
    (tmp_path / "scripts" / "smoke_pip.sh").write_text("exit 0\n")
    for venv, rc in ((".venv", suite_rc), (".venv312", 0)):
        py = tmp_path / venv / "bin" / "python"
        py.parent.mkdir(parents=True)
        py.write_text(f"#!/bin/sh\necho \"$@\" >> {venv}-calls\nenv >> {venv}-env\nexit {rc}\n")
        py.chmod(0o755)
    return tmp_path


def _make(tree: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["make", "--no-print-directory", *args], cwd=tree, capture_output=True, text=True,
                          timeout=60)


@pytest.mark.parametrize("suite_rc, pip_rc, want", [(1, 0, 1), (0, 0, 0), (0, 3, 3), (1, 3, 1), (0, 10, 0)])
def test_make_test_runs_the_pip_route_also_after_a_failed_suite(tmp_path, suite_rc, pip_rc, want):
    tree = _stub_tree(tmp_path, suite_rc, pip_rc)
    p = _make(tree, "test")
    assert p.returncode == (0 if want == 0 else 2), (p.stdout, p.stderr)  # make reports a failed recipe as 2
    if want:
        assert f"exit {want}" in p.stdout + p.stderr
    assert (tree / "pip-route-ran").exists()  # the pip route ran whatever the suite gave
    assert "-m pytest -q" in (tree / ".venv-calls").read_text()


def test_make_test_baseline_limits_the_code_paths(tmp_path):
    tree = _stub_tree(tmp_path, 0, 0)
    p = _make(tree, "test-baseline", "TESTS=tests/test_lattice.py")
    assert p.returncode == 0, (p.stdout, p.stderr)
    env = dict(line.split("=", 1) for line in (tree / ".venv-env").read_text().splitlines() if "=" in line)
    assert {"AVX2", "FMA3", "AVX", "SSE42", "AVX512F"} <= set(env["NPY_DISABLE_CPU_FEATURES"].split())
    assert env["OPENBLAS_CORETYPE"] == "Nehalem" and env["NUMBA_CPU_NAME"] == "generic"
    assert (tree / ".venv-calls").read_text().split() == ["-m", "pytest", "-q", "tests/test_lattice.py"]
