"""The quick gallery's verdicts, statement by statement and solver by solver (the page's columns
as assertions), and what it says where a solver cannot run a scene.

Every figure of compare/gallery is run with the quick settings (gLSM, FEM k = 1) and every
statement's verdict per solver must be the one in EXPECTED: a statement that holds must hold
by its margin, one that does not hold (Fig. 7a's level edges, Fig. 7's Delta z with holes) must
keep failing, and a solver that refuses a scene (the FEM and loop kinetics) must say "not run"
with its reason.  The cheap figures (CHEAP) run in the suite; the others are marked slow and
run only with LOOPGEL_GALLERY_TESTS=1 (each takes minutes: the suite must stay under ~20 min).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests.conftest import HAVE_DOLFINX

pytestmark = [pytest.mark.fem, pytest.mark.skipif(not HAVE_DOLFINX, reason="dolfinx missing")]

from compare.gallery import FIGURE_SCENES, MAKERS, run_samples  # noqa: E402
from compare.gallery.checks import FAILS, HOLDS, NA, NOT_RUN  # noqa: E402
from compare.gallery.page import html_page, json_data, overall  # noqa: E402
from compare.gallery.runs import QUICK, Runner, load, raw_scene, scene_from  # noqa: E402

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
}
CHEAP = ("fig4", "fig9")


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


@pytest.mark.parametrize("fig", [pytest.param(k, marks=() if k in CHEAP else SLOW) for k in MAKERS])
def test_quick_gallery_verdicts(fig):
    if fig not in EXPECTED:
        pytest.skip(f"{fig}: quick verdicts not recorded yet")
    samples, runner = run_samples(True, [fig], log=None)
    s = samples[0]
    assert tuple(s.scenes) == FIGURE_SCENES[fig]
    got = {st.key: tuple(o.verdict for o in outs) for st, outs in s.rows}
    assert got == EXPECTED[fig]
    for st, outs in s.rows:
        assert [o.solver for o in outs] == list(QUICK)
        for o in outs:
            if o.verdict == HOLDS:  # held by the margin, computed from the effect shown
                assert st.passes(o.effect)
            elif o.verdict in (FAILS, NOT_RUN):
                assert o.reason, (st.key, o.solver)
    # every scene of the figure by both solvers, in the page and in gallery.json
    meta = {"quick": True, "solvers": runner.variants, "settings": {}, "settings_text": "", "wall_s": 0.0,
            "cpu_s": 0.0, "load_start": [], "load_end": []}
    data = json_data(samples, meta, runner.runs)
    for name in FIGURE_SCENES[fig]:
        scene = load(name).name
        assert set(data["scenes"][scene]) == set(QUICK), name
    assert {d["key"] for d in data["statements"]} == set(EXPECTED[fig])
    page = html_page(samples, meta)
    for st, _ in s.rows:
        assert st.key in page
