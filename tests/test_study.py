"""The accuracy study's machinery (loopgel/compare/study.py, richardson.py, study_scene.py) on
synthetic data and a tiny scene.  Nothing here times anything: the study's times are data."""

import json

import numpy as np
import pytest
from helpers import DATA

from loopgel.compare.richardson import ExtrapolationError, richardson
from loopgel.compare.study import TARGETS, Point, cheapest, markdown, reference
from loopgel.compare.study_scene import coarse_nodes, refined_scene, with_increments
from loopgel.core.errors import LoopgelError
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import load_scene

TINY = (DATA / "study_tiny_bilayer.toml").read_text()


@pytest.fixture
def tiny(tmp_path):
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


@pytest.mark.parametrize("limit,C,p", [(3.0, 0.5, 2.0), (-1.0, 2.0, 1.3), (6.33, -0.4, 3.7)])
def test_richardson_recovers_limit_and_rate(limit, C, p):
    h = 1.0 / np.array([1.0, 2.0, 3.0, 4.0])
    e = richardson(h, limit + C * h**p)
    assert e.limit == pytest.approx(limit, abs=1e-8)
    assert e.rate == pytest.approx(p, abs=1e-6)
    assert e.residual < 1e-9
    # three sizes, exact fit; two sizes with the rate given
    assert richardson(h[:3], limit + C * h[:3] ** p).limit == pytest.approx(limit, abs=1e-7)
    assert richardson(h[:2], limit + C * h[:2] ** p, rate=p).limit == pytest.approx(limit, abs=1e-12)


def test_richardson_vectors_share_one_rate():
    h = 1.0 / np.array([1.0, 2.0, 3.0])
    lim = np.array([[1.0, 2.0], [3.0, -4.0]])
    C = np.array([[0.3, -0.2], [1.0, 0.1]])
    e = richardson(h, lim[None] + C[None] * h[:, None, None] ** 2)
    assert np.allclose(e.limit, lim, atol=1e-8) and e.rate == pytest.approx(2.0, abs=1e-6)
    # components with different rates cannot share one: the residual says so
    q = lim[None] + C[None] * h[:, None, None] ** np.array([[1.0, 2.0], [3.0, 2.0]])[None]
    assert richardson(h, q).residual > 1e-3


def test_richardson_refuses_what_it_cannot_fit():
    with pytest.raises(ExtrapolationError, match="rate"):
        richardson([1.0, 0.5], [1.0, 2.0])
    with pytest.raises(ExtrapolationError, match="distinct"):
        richardson([1.0, 1.0, 0.5], [1.0, 2.0, 3.0])
    assert issubclass(ExtrapolationError, LoopgelError)


def test_reference_and_its_error_estimate():
    L = 6.3
    q1 = {k: L - 0.9 / k**2 for k in (1, 2, 3)}
    q2 = {k: L + 0.05 / k**3.5 for k in (1, 2)}
    r = reference(q1, q2)
    assert r["value"] == pytest.approx(L, abs=1e-12) and r["q1_limit"] == pytest.approx(L, abs=1e-8)
    assert r["q1_rate"] == pytest.approx(2.0, abs=1e-6)
    assert r["spread_q1_q2"] < 1e-8
    # the rate bracket [3, 4] of Q2 spreads its two-level extrapolation: a real error estimate
    b3, b4 = r["q2_limits"]
    assert b3 < L < b4 and r["spread_q2_rate"] == pytest.approx((b4 - b3) / 2)
    # a Q1 limit that disagrees with Q2's shows up as the spread
    r2 = reference({k: v + 0.01 for k, v in q1.items()}, q2)
    assert r2["spread_q1_q2"] == pytest.approx(0.01, abs=1e-6)
    # one Q2 level: the Q1 limit, its error bounded by the distance to that Q2 point
    r3 = reference(q1, {1: q2[1]})
    assert r3["value"] == pytest.approx(L, abs=1e-8) and r3["spread_q1_q2"] == pytest.approx(0.05, abs=1e-8)
    # more levels: the finest three of each; Q2's rate fitted (k = 1 of Q1 off the asymptotic range
    # by a higher-order term that the finest three do not see)
    q1b = {k: L - 0.9 / k**2 + (0.3 if k == 1 else 0.0) for k in (1, 2, 3, 4)}
    q2b = {k: L + 0.05 / k**2.7 for k in (1, 2, 3)}
    r4 = reference(q1b, q2b)
    assert r4["value"] == pytest.approx(L, abs=1e-9) and r4["q2_rate"] == pytest.approx(2.7, abs=1e-5)
    assert r4["q1_limit"] == pytest.approx(L, abs=1e-8) and r4["spread_q1_q2"] < 1e-8
    lo, hi = r4["q2_limits"]  # the finest two at rates 2.2 / 3.2 bracket the limit
    assert r4["q2_rates"] == pytest.approx([2.2, 3.2]) and lo < L < hi
    assert r4["spread_q2_rate"] == pytest.approx((hi - lo) / 2)
    assert r4["mode"] == "q2"


def test_reference_falls_back_when_q2_is_not_asymptotic():
    """Q2 levels whose differences grow (pre-asymptotic, as Fig. 7a's) are not extrapolated: Q1's
    extrapolation is taken (error: the distance to the finest Q2) unless the families converge from
    opposite sides and it lies outside the interval of their finest levels: then the midpoint of
    that interval, error its half width."""
    L = 3.63
    q1 = {k: L - 0.4 / k**2.5 for k in (1, 2, 3, 4)}
    above = {1: L + 0.0080, 2: L + 0.0060, 3: L + 0.0035}  # differences 2e-3 then 2.5e-3: not asymptotic
    r = reference(q1, above)
    assert r["mode"] == "q1" and r["value"] == pytest.approx(L, abs=1e-8)
    assert max(r["error_parts"]) == pytest.approx(0.0035, abs=1e-8)
    past = {1: L + 0.0030, 2: L + 0.0010, 3: L - 0.0015}  # from above, its finest already below Q1's limit
    rb = reference(q1, past)
    lo, hi = q1[4], past[3]
    assert rb["mode"] == "bracket" and lo < hi < L
    assert rb["value"] == pytest.approx((lo + hi) / 2) and max(rb["error_parts"]) == pytest.approx((hi - lo) / 2)
    # positions: the mode decided on the number is passed for the arrays
    ra = reference({k: np.full((2, 3), v) for k, v in q1.items()}, {k: np.full((2, 3), v) for k, v in past.items()},
                   mode=rb["mode"])
    assert np.allclose(ra["value"], rb["value"]) and np.allclose(ra["error_parts"][0], (hi - lo) / 2)
    below = {1: L - 0.0080, 2: L - 0.0060, 3: L - 0.0035}  # the same side as Q1: no bracket
    r2 = reference(q1, below)
    assert r2["mode"] == "q1" and r2["value"] == pytest.approx(L, abs=1e-8)
    with pytest.raises(LoopgelError):
        reference({k: np.zeros(3) for k in q1}, {k: np.zeros(3) for k in above})


def _row(solver, label, t, e, ranks=1):
    return {"point": {"solver": solver, "ranks": ranks}, "label": label, "solve_median_s": t, "err_dz": e,
            "err_rms": e / 5}


def test_cheapest_per_solver_and_target():
    rows = [_row("glsm", "a", 1.0, 0.2), _row("glsm", "b", 2.0, 0.05), _row("fem", "c", 3.0, 0.02),
            _row("fem", "d", 30.0, 0.002), _row("fem", "e", 10.0, 0.002), _row("fem", "f", 5.0, 0.02, ranks=2)]
    tab = cheapest(rows, "err_dz")
    assert set(tab) == {"gLSM", "FEM", "FEM -n 2"}
    assert tab["gLSM"]["0.1"]["label"] == "b" and tab["gLSM"]["0.03"] is None
    assert tab["FEM"]["0.03"]["label"] == "c" and tab["FEM"]["0.003"]["label"] == "e"
    assert tab["FEM"]["0.001"] is None and tab["FEM -n 2"]["0.03"]["label"] == "f"


def test_point_keys_and_labels():
    a = Point("fem", {"degree": 1, "refine": 2, "linear": "gamg"}, ranks=2)
    assert a.key() == Point("fem", {"refine": 2, "linear": "gamg", "degree": 1}, ranks=2, repeats=5).key()
    assert a.key() != Point("fem", {"degree": 1, "refine": 2, "linear": "mumps"}, ranks=2).key()
    assert a.label() == "Q1 k=2 gamg -n 2" and a.family() == "FEM Q1 GAMG -n 2"
    assert Point("glsm", {"mode": "gauss"}, lattice=3).label() == "gauss lattice x3 auto"


def test_refined_scene_is_the_same_sample(tiny):
    sc = load_scene(str(tiny))
    f = refined_scene(sc, 2)
    assert f.shape == (8, 4, 4) and f.size == pytest.approx(sc.size / 2)
    # the loop layer k = 0 becomes the two bottom fine layers
    assert np.array_equal(f.element_material[:, :, :2], np.repeat(np.repeat(np.repeat(
        sc.element_material[:, :, :1], 2, 0), 2, 1), 2, 2))
    lc, lf = build_lattice(sc), build_lattice(f)
    # the same sample: same extent; coarse nodes found at the same places
    assert np.allclose(lc.extent(lc.X), lf.extent(lf.X))
    idx = coarse_nodes(lc, lf, 2)
    assert np.allclose(lf.X[idx] - lf.X.min(0), lc.X - lc.X.min(0))
    # fixed sets: the plane i = 2 stays the whole plane I = 4 (5 x 5 nodes), the pinned nodes stay nodes
    ijk = [f.node_ijk(fx.nodes) for fx in f.fixes]
    assert len(f.fixes[0].nodes) == 5 * 5 and np.all(ijk[0][:, 0] == 4)
    assert ijk[1].tolist() == [[4, 0, 0]] and ijk[2].tolist() == [[4, 4, 0]]
    assert [fx.dofs for fx in f.fixes] == [fx.dofs for fx in sc.fixes]
    assert [s.increments for s in with_increments(sc, 1).steps] == [1] and sc.steps[0].increments == 4


def test_markdown_marks_targets_below_the_reference_error():
    ref = {"dz": 6.3, "dz_q1_limit": 6.31, "dz_q1_rate": 2.0, "err_dz": 2e-3, "err_rms": 1e-3,
           "dz_q2_limits": [6.29, 6.31], "from": {"Q1": [1, 2, 3], "Q2": [1, 2]}}
    rows = [dict(_row("fem", "d", 30.0, 0.0008), family="FEM Q1 MUMPS", role="point", dofs=10, repeats=3,
                 solve_min_s=29.0, compile_s=0.1, dz=6.29, solver="fem")]
    s = {"scene": "x", "reference": ref, "rows": rows, "failed": [], "glsm_limit": {},
         "cheapest_dz": cheapest(rows, "err_dz"), "cheapest_rms": cheapest(rows, "err_rms")}
    md = markdown(s)
    assert "| FEM | " in md and "d* (30 s)" in md  # target 0.1 % < the reference error 0.2 %: not resolved
    assert "| FEM | d (30 s) |" in md  # the 10 % target is resolved: no mark
    assert md.count("<= ") >= 2 * len(TARGETS)
    json.dumps(s)


@pytest.mark.fem
@pytest.mark.slow
def test_tiny_study_end_to_end(tiny, tmp_path):
    """gLSM Gauss on the lattice refined twice is the Q1 FEM with refine 2 (the same discrete
    energy); the study writes its table; the gLSM's error falls with the lattice."""
    from loopgel.compare.study import accuracy_study, plan

    pts = [Point("fem", {"degree": d, "refine": k, "linear": "mumps"}, repeats=1)
           for d, ks in ((1, (1, 2, 3)), (2, (1, 2))) for k in ks]
    pts += [Point("glsm", {"mode": "gauss", "linear": "superlu"}, lattice=2, repeats=1)]
    pts += [Point("glsm", {"mode": "average"}, lattice=m, repeats=2) for m in (1, 2, 3)]
    assert [p.solver for p in plan("tiny")]
    s = accuracy_study(str(tiny), tmp_path / "study", points=pts, progress=False)
    rows = {r["label"]: r for r in s["rows"]}
    q1k2, gauss2 = rows["Q1 k=2 mumps"], rows["gauss lattice x2 superlu"]
    assert gauss2["dz"] == pytest.approx(q1k2["dz"], rel=1e-6)
    assert rows["average lattice x3 auto"]["err_dz"] < rows["average lattice x1 auto"]["err_dz"]
    ref = s["reference"]
    # Q1 converges at about rate 2; the reference is closer to Q2 k = 2 than Q1 k = 3 is
    assert 1.5 < ref["dz_q1_rate"] < 2.6
    assert rows["Q2 k=2 mumps"]["err_dz"] < rows["Q1 k=3 mumps"]["err_dz"]
    assert rows["average lattice x1 auto"]["repeats"] == 2
    assert (tmp_path / "study" / "study.png").exists()
    md = (tmp_path / "study" / "study.md").read_text()
    assert "| gLSM |" in md and "| FEM |" in md
    # a second run reuses every point's record
    s2 = accuracy_study(str(tiny), tmp_path / "study", points=pts, progress=False)
    assert s2["reference"]["dz"] == ref["dz"]


def test_prolong_checkpoint_is_exact_for_cubics_and_fills_holes():
    """The nested-iteration guess (compare.study_scene.prolong_checkpoint): cubic splines along
    every axis reproduce a cubic field exactly (4+ points per axis); a hole in the coarse state is
    filled from its neighbours; the fine keys are the fine grid's (sorted, as the FEM loads them)."""
    from loopgel.compare.study_scene import prolong_checkpoint

    shape, mc, mf = (4, 2, 2), 2, 6  # node shape; coarse grid 7x3x3 -> axis y, z linear
    nc = (np.array(shape) - 1) * mc + 1
    g = np.stack(np.meshgrid(*[np.arange(n) / mc for n in nc], indexing="ij"), -1).reshape(-1, 3)

    def field(p):
        return np.stack([p[:, 0] ** 3 - 2 * p[:, 0], 0.5 * p[:, 1] + p[:, 2], 0.1 * p[:, 0] ** 2 * (1 + p[:, 2])], -1)

    keys = np.ravel_multi_index(tuple(np.rint(g * mc).astype(int).T), tuple(nc))
    out = prolong_checkpoint({"keys": keys, "u": field(g)}, shape, mc, mf)
    nf = (np.array(shape) - 1) * mf + 1
    assert out["keys"].size == np.prod(nf) and np.all(np.diff(out["keys"]) > 0)
    pf = np.stack(np.unravel_index(out["keys"], tuple(nf)), -1) / mf
    # cubic along x (7 points), quadratic along y and z (3 points): exact for this field
    assert np.allclose(out["u"], field(pf), atol=1e-12)
    keep = np.ones(keys.size, bool)
    keep[keys.size // 2] = False  # a hole
    holed = prolong_checkpoint({"keys": keys[keep], "u": field(g)[keep]}, shape, mc, mf)
    assert np.all(np.isfinite(holed["u"])) and np.max(np.abs(holed["u"] - out["u"])) < 1.0


@pytest.mark.fem
@pytest.mark.slow
def test_warm_start_reaches_the_cold_end_state_in_fewer_newton_steps():
    """A study point warm-started from the coarser refinement's end state (nested iteration)
    converges to the same discrete solution as from the flat sheet (Delta z within the Newton
    tolerance's effect) in fewer Newton iterations."""
    pytest.importorskip("dolfinx")
    from helpers import bilayer_raw, scene_of

    from loopgel.compare.study import Point, _fem, run_point

    sc = scene_of(bilayer_raw((8, 4, 2), T_end=20.0))
    cold = run_point(sc, Point("fem", _fem(1, 2), repeats=1))
    warm = run_point(sc, Point("fem", _fem(1, 2), repeats=1, warm=1))
    assert abs(warm["dz"] - cold["dz"]) < 1e-7 * cold["dz"]
    assert np.max(np.abs(np.array(warm["x"]) - np.array(cold["x"]))) < 1e-7 * sc.size * 8
    assert warm["info"]["newton_total"] < cold["info"]["newton_total"]
    assert warm["times"][0]["warm_newton"] > 0 and warm["label"].endswith("warm k=1")
    # a chain of levels (k = 1 -> 2 -> 3) and one level (k = 2 -> 3) end at the same state
    chain = run_point(sc, Point("fem", _fem(1, 3), repeats=1, warm=1))
    one = run_point(sc, Point("fem", _fem(1, 3), repeats=1, warm=2))
    assert abs(chain["dz"] - one["dz"]) < 1e-7 * one["dz"] and chain["dz"] > cold["dz"]
    assert chain["times"][0]["warm_newton"] > 0 and one["info"]["newton_total"] < cold["info"]["newton_total"]
