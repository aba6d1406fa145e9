"""The cross-check ladder (compare/): analytic = gLSM = FEM; gLSM Gauss = FEM Q1; the gap with k."""

import base64
import io
import json
import re

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from helpers import solve  # noqa: E402

from loopgel.compare.metrics import compare_solutions  # noqa: E402
from loopgel.core.analytic import isotropic_roots  # noqa: E402
from loopgel.core.scene import load_scene, parse_scene  # noqa: E402

pytestmark = pytest.mark.fem

PIN = [{"nodes": {"i": 2, "j": 1, "k": 0}}, {"nodes": {"i": 3, "j": 1, "k": 0}, "dofs": ["y", "z"]},
       {"nodes": {"i": 2, "j": 2, "k": 0}, "dofs": ["z"]}]


def bilayer(holes: bool = False):
    """6x3x2 bilayer, loops in the bottom layer; or 6x4x2 with checkerboard holes in the top layer."""
    regions = [{"k": 0, "material": "loops"}]
    if holes:
        regions.append({"checker": 1, "k": 1, "material": "void"})
    raw = {"grid": {"elements": [6, 4, 2] if holes else [6, 3, 2]},
           "materials": {"plain": {}, "loops": {"l": 5}},
           "layout": {"default": "plain", "region": regions},
           "protocol": {"T_init": 30.0, "step": [{"T": 15.0, "increments": 10}]},
           "boundary": {"fix": PIN}}
    return parse_scene(raw, "bilayer_holes" if holes else "bilayer_6x3x2")


def test_step1_homogeneous_analytic_glsm_fem():
    raw = {"grid": {"elements": [2, 2, 2]}, "materials": {"gel": {"l": 5}},
           "protocol": {"T_init": 30.0, "step": [{"T": 20.0, "increments": 5}]},
           "boundary": {"fix": [{"nodes": "x_min", "dofs": ["x"]}, {"nodes": "y_min", "dofs": ["y"]},
                                {"nodes": "z_min", "dofs": ["z"]}]}}
    sc = parse_scene(raw, "homog")
    lam = [r for r in isotropic_roots(20.0, sc.law_materials()[0]) if r.stable][-1].lam
    for sol in (solve("glsm", sc, mode="average", tol=1e-10), solve("fem", sc)):
        lat, x = sol.lattice, sol.x
        got = lat.extent(x) / lat.extent(lat.X) * lat.pre[0]
        assert np.allclose(got, lam, rtol=1e-6)


@pytest.mark.parametrize("holes", [False, True], ids=["bilayer", "checkerboard_holes"])
def test_step2_gauss_mode_equals_fem_q1(holes):
    sc = bilayer(holes)
    g = solve("glsm", sc, mode="gauss", tol=1e-10)
    f = solve("fem", sc, tol=1e-10)
    m = compare_solutions(g.lattice, g.x, g.pU, f.x, f.pU)
    assert m["delta_z_b"] > 1.0  # it bent: the agreement is not that of two flat sheets
    assert m["max_rel"] < 1e-6 and m["rms_rel"] < 1e-6, m
    assert m["pU_max_abs_diff"] < 1e-6


def test_step3_gap_shrinks_with_refinement():
    sc = bilayer()
    a = solve("glsm", sc, mode="average", tol=1e-10)
    gaps, dz = [], []
    for k in (1, 2, 3):
        f = solve("fem", sc, refine=k)
        gaps.append(compare_solutions(a.lattice, a.x, a.pU, f.x, f.pU)["rms_rel"])
        dz.append(float(np.ptp(f.x[:, 2])))
    assert gaps[2] < gaps[1] < gaps[0], gaps
    # the FEM itself converges: successive changes of delta_z shrink
    assert abs(dz[2] - dz[1]) < abs(dz[1] - dz[0]), dz


def test_report_images_decode(tmp_path):
    import matplotlib.image as mpimg

    from loopgel.compare.report import compare_scene

    scene = tmp_path / "small.toml"
    scene.write_text("""
name = "small_bilayer"
[grid]
elements = [6, 3, 2]
[materials.plain]
[materials.loops]
l = 5
[layout]
default = "plain"
[[layout.region]]
k = 0
material = "loops"
[protocol]
T_init = 30.0
[[protocol.step]]
T = 15.0
increments = 10
[[boundary.fix]]
nodes = { i = 2, j = 1, k = 0 }
[[boundary.fix]]
nodes = { i = 3, j = 1, k = 0 }
dofs = ["y", "z"]
[[boundary.fix]]
nodes = { i = 2, j = 2, k = 0 }
dofs = ["z"]
""")
    assert load_scene(scene).name == "small_bilayer"
    compare_scene(str(scene), tmp_path / "out", ks=(1, 2), q2_ks=())
    html = (tmp_path / "out" / "report.html").read_text()
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    assert len(imgs) >= 6
    for b in imgs:
        a = mpimg.imread(io.BytesIO(base64.b64decode(b)), format="png")
        assert a.ndim == 3 and a.shape[0] > 100 and a.shape[1] > 100
        assert a.std() > 0.01  # not a blank picture
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["step2_gauss_vs_fem_q1"]["max_rel"] < 1e-5
    inc = m["step2_every_increment"]  # the identity at every increment, where loops are partly open too
    assert inc["same_points"] is True and len(inc["rows"]) == 11
    assert any(r["partly_open"] > 0 for r in inc["rows"]) and inc["max_rms_rel_partly_open"] < 1e-6
    assert [g["refine"] for g in m["step3_average_vs_fem_refined"]] == [1, 2]
    v = m["verdicts"]  # a verdict per ladder step against its stated tolerance, in the page too
    assert v["step2"]["verdict"] == "PASS" and v["step2"]["tolerance"] == 1e-6
    assert v["step3"]["verdict"] in ("PASS", "FAIL") and v["step3"]["delta_z_converged"] > 0
    assert html.count("PASS</b>") + html.count("FAIL</b>") >= 4 and "rms_rel" not in html
