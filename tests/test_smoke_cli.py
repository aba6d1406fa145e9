"""The command line: curves are written, scenes validate."""

import csv
import subprocess
from pathlib import Path

import pytest
from helpers import LOOPGEL

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("scene", sorted((ROOT / "scenes").glob("*.toml")), ids=lambda p: p.stem)
def test_every_scene_checks(scene):
    r = subprocess.run([LOOPGEL, "check", str(scene)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "elements" in r.stdout


def test_curves_fig3_written(tmp_path):
    r = subprocess.run(
        [LOOPGEL, "curves", "fig3", "--out", str(tmp_path)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    rows = list(csv.reader(open(tmp_path / "fig3.csv")))
    assert rows[0][0] == "lam [-]" and len(rows) == 301
    # p_U rises with extension for every gamma0 (eq. 6)
    for col in range(1, len(rows[0])):
        vals = [float(r[col]) for r in rows[1:]]
        assert vals[-1] > vals[0]
    assert (tmp_path / "fig3.png").stat().st_size > 1000
