"""The quick gallery's verdicts, statement by statement and solver by solver (the page's columns
as assertions), and what it says where a solver cannot run a scene.

Every figure of loopgel/compare/gallery is run with the quick settings (gLSM, FEM k = 1) and every
statement's verdict per solver must be the one in EXPECTED: a statement that holds must hold
by its margin, one that does not hold (Fig. 7a's level edges, Fig. 7's gains from the holes,
Fig. 11's whole-sample swelling at rupture) must keep failing, and a solver that refuses a scene
(the FEM and loop kinetics) must say "not run" with its reason.

The default suite asserts every statement of every figure: both solvers where both are cheap,
and for the four expensive figures the cheaper solver (SUITE: the gLSM for Figs. 5c, 5e and 11,
the FEM k = 1 for Fig. 6, which the gLSM solves in 1.6 times its time).  The other solver on those
four figures is marked slow and runs only with LOOPGEL_GALLERY_TESTS=1 (minutes each).  The
settings are the quick gallery's own (no reduced sample or tolerance): what is asserted is what
docs/gallery_quick/ shows.  One runner serves every figure of the module, so a scene two figures
share (Fig. 8a is Fig. 7b) is solved once.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from helpers import HAVE_DOLFINX

pytestmark = [pytest.mark.fem, pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")]

from loopgel.compare.gallery import FIGURE_SCENES, MAKERS  # noqa: E402
from loopgel.compare.gallery.checks import FAILS, HOLDS, NA, NOT_RUN  # noqa: E402
from loopgel.compare.gallery.page import html_page, json_data, overall  # noqa: E402
from loopgel.compare.gallery.runs import FULL, QUICK, Runner, load, raw_scene, scene_from  # noqa: E402
from loopgel.compare.gallery.sample import Context  # noqa: E402

H, F, N, X = HOLDS, FAILS, NA, NOT_RUN
# statement key -> (gLSM, FEM k = 1) verdicts of the quick gallery
EXPECTED: dict[str, dict[str, tuple[str, str]]] = {
    "fig4": {"fig4.ratio": (H, H), "fig4.volume": (H, H), "fig4.analytic": (H, H)},
    "fig9": {"fig9.force": (H, H), "fig9.analytic": (H, H)},
    "fig5a": {"fig5a.bends": (H, H)},
    "fig5c": {"fig5c.bulge": (H, H), "fig5c.interior": (H, H)},
    "fig5e": {"fig5e.bulge": (H, H), "fig5e.interior": (H, H)},
    # Fig. 7a's edges are not level (a bowl); the holes' gains in Delta z and |H| are inside the
    # 10 % gap between the discretisations
    "fig7": {"fig7a.edges_highest": (H, H), "fig7a.edges_level": (F, F), "fig7.dz_holes": (F, F),
             "fig7.curvature_holes": (F, F)},
    "fig8": {"fig8a.hole_shapes": (H, H), "fig8b.central_columns": (N, N), "fig8d.up": (H, H),
             "fig8d.down": (H, H)},
    "fig6": {"fig6.core_dome": (H, H), "fig6.petals": (H, H)},
    "fig10": {"fig10.unfold": (H, H), "fig10.swelling_difference": (H, H), "fig10.curves": (H, H)},
    # at rupture the pulled bilayer is less swollen than without force (finite extensibility pulls
    # the lateral stretches in near full extension); the force's swelling is in the ramp's peak
    "fig11": {"fig11a.rupture": (H, H), "fig11b.rupture": (H, H), "fig11a.swelling": (F, F),
              "fig11.higher_at_30": (H, H), "fig11b.swelling": (F, F), "fig11b.unfold": (H, H),
              "fig11b.loop_layer": (H, H)},
}
# the solvers the default suite runs per figure (every statement at least once); the rest: slow
SUITE: dict[str, tuple[str, ...]] = {k: QUICK for k in MAKERS}
SUITE.update({"fig5c": ("glsm",), "fig5e": ("glsm",), "fig6": ("fem1",), "fig11": ("glsm",)})


def test_every_scene_of_scenes_is_in_the_gallery():
    scenes = {p.stem for p in (Path(__file__).resolve().parents[1] / "scenes").glob("*.toml")}
    listed = [n for names in FIGURE_SCENES.values() for n in names]
    assert sorted(listed) == sorted(scenes)
    assert set(FIGURE_SCENES) == set(MAKERS) and set(EXPECTED) <= set(MAKERS)


def test_the_fem_says_not_run_for_loop_kinetics():
    """A scene the FEM refuses (loop kinetics with the UFL kernel) is a "not run" entry with the
    reason, not a crash."""
    raw = raw_scene("fig11a_force_ramp")
    raw["effects"]["kinetics"] = True  # eq. (1) in time: the FEM's UFL kernel refuses it up front
    raw.setdefault("solver", {}).setdefault("fem", {})["kernel"] = "ufl"
    r = Runner(True, ("fem1",), log=None).run("fem1", scene_from(raw, "fig11a_force_ramp", "kinetics"))
    assert r.not_run and not r.ok and "kinetics" in r.failure
    assert r.summary()["status"] == "not run"


def test_overall_column():
    assert overall([H, H]) == "yes"
    assert overall([H, X]) == "yes where run"
    assert overall([H, F]) == "no" and overall([X, X]) == "no"
    assert overall([N, N]) == "n/a"


SLOW = [pytest.mark.slow, pytest.mark.skipif(not os.environ.get("LOOPGEL_GALLERY_TESTS"),
                                              reason="minutes per figure: set LOOPGEL_GALLERY_TESTS=1")]
# the suite's figures: minutes together, the second (slow) step of make test (README, Tests)
CASES = [pytest.param(k, SUITE[k], id=f"{k}-{'+'.join(SUITE[k])}", marks=pytest.mark.slow) for k in MAKERS]
CASES += [pytest.param(k, rest, id=f"{k}-{'+'.join(rest)}", marks=SLOW) for k in MAKERS
          if (rest := tuple(v for v in QUICK if v not in SUITE[k]))]


@pytest.fixture(scope="module")
def runners():
    """One quick-gallery runner per solver set, shared by the module's figures (its cache)."""
    out: dict[tuple[str, ...], Runner] = {}
    yield out
    out.clear()


def test_every_figure_and_solver_is_asserted():
    """EXPECTED covers every figure, and the suite's cases with the slow ones every solver of each."""
    assert set(EXPECTED) == set(MAKERS) and set(SUITE) == set(MAKERS)
    for k in MAKERS:
        assert set(SUITE[k]) <= set(QUICK) and SUITE[k]
        assert all(len(v) == len(QUICK) for v in EXPECTED[k].values()), k


@pytest.mark.parametrize(("fig", "variants"), CASES)
def test_quick_gallery_verdicts(fig, variants, runners):
    runner = runners.setdefault(variants, Runner(True, variants, log=None))
    s = MAKERS[fig](Context(runner))
    assert tuple(s.scenes) == FIGURE_SCENES[fig]
    col = [QUICK.index(v) for v in variants]
    got = {st.key: tuple(o.verdict for o in outs) for st, outs in s.rows}
    assert got == {k: tuple(v[i] for i in col) for k, v in EXPECTED[fig].items()}
    for st, outs in s.rows:
        assert [o.solver for o in outs] == list(variants)
        for o in outs:
            if o.verdict == HOLDS:  # held by the margin, computed from the effect shown
                assert st.passes(o.effect)
            else:  # does not hold, not run, n/a: always with the reason shown on the page
                assert o.reason, (st.key, o.solver)
                if o.verdict == FAILS:  # a known reason beside the numbers (issue 12)
                    assert st.known and st.known in o.reason, (st.key, o.solver)
    # every scene of the figure by the solvers run, in the page and in gallery.json
    meta = {"quick": True, "solvers": variants, "settings": {}, "settings_text": "", "wall_s": 0.0,
            "cpu_s": 0.0, "load_start": [], "load_end": []}
    data = json_data([s], meta, s.runs)
    for name in FIGURE_SCENES[fig]:
        scene = load(name).name
        assert set(data["scenes"][scene]) == set(variants), name
    assert {d["key"] for d in data["statements"]} == set(EXPECTED[fig])
    page = html_page([s], meta)
    for st, _ in s.rows:
        assert st.key in page


FULL_JSON = Path(__file__).resolve().parents[1] / "docs" / "gallery" / "gallery.json"
FULL_EXPECTED: dict[str, tuple[str, str, str]] = {  # (gLSM, FEM k = 1, FEM k = 2) of docs/gallery/
    k: v + (v[1],) for fig in EXPECTED.values() for k, v in fig.items()}


def test_the_committed_full_gallery_lists_every_scene_by_every_solver():
    """docs/gallery/ (the full gallery: scene-default tolerances, FEM refined too) lists every
    scene of scenes/ by gLSM, FEM k = 1 and FEM k = 2, each ok."""
    data = json.loads(FULL_JSON.read_text())
    assert data["quick"] is False and data["solvers"] == list(FULL)
    for name in (n for names in FIGURE_SCENES.values() for n in names):
        runs = data["scenes"][load(name).name]
        assert set(runs) == set(FULL), name
        assert all(r["status"] == "ok" for r in runs.values()), (name, runs)
        assert runs["fem2"]["settings"]["refine"] == 2 and runs["fem2"]["dofs"] > runs["fem1"]["dofs"]
        assert "tol" not in runs["glsm"]["settings"]  # the scene's own (converged) tolerances


def test_the_quick_verdicts_are_the_converged_ones():
    """The quick gallery's claim (docs/gallery.md): at its looser tolerances every verdict equals
    the full gallery's; and the refined FEM gives the FEM k = 1 verdict on every statement."""
    data = json.loads(FULL_JSON.read_text())
    got = {st["key"]: tuple(st["outcomes"][v]["verdict"] for v in FULL) for st in data["statements"]}
    assert got == FULL_EXPECTED
