"""The gallery's verdict logic (loopgel/compare/gallery/checks.py) and its controls (loopgel/compare/gallery/runs.py),
without solving anything."""

from __future__ import annotations

import pytest

from loopgel.compare.gallery.checks import FAILED, FAILS, HOLDS, Statement, spread, verdict
from loopgel.compare.gallery.runs import RunFailed, load, refined_dofs, without_force, without_loops


def _st(**kw):
    base = dict(key="k", figure="F", paper="p", measure="m", test=">", threshold=0.0, margin=0.5, margin_why="w")
    return Statement(**(base | kw))


def test_a_margin_is_required_beyond_the_threshold():
    st = _st()
    assert verdict(st, "glsm", 0.6).verdict == HOLDS
    assert verdict(st, "glsm", 0.4).verdict == FAILS  # above the threshold, not by the margin
    assert verdict(st, "glsm", float("nan")).verdict == FAILS
    lo = _st(test="<", threshold=0.1, margin=0.0)
    assert verdict(lo, "glsm", 0.09).verdict == HOLDS and verdict(lo, "glsm", 0.11).verdict == FAILS
    w = _st(test="within", threshold=0.38, margin=0.01)
    assert verdict(w, "glsm", 0.385).verdict == HOLDS and verdict(w, "glsm", 0.395).verdict == FAILS


def test_a_cause_is_measured_against_its_control():
    st = _st(cause="loops", effect="diff")
    # large value, but just as large without the cause: does not hold
    o = verdict(st, "glsm", 2.0, 1.8)
    assert o.verdict == FAILS and o.effect == pytest.approx(0.2)
    assert verdict(st, "glsm", 2.0, 0.0).verdict == HOLDS
    r = _st(cause="force", effect="ratio", margin=0.1)
    assert verdict(r, "glsm", 1.15, 1.0).verdict == HOLDS and verdict(r, "glsm", 1.05, 1.0).verdict == FAILS
    # no control: the cause cannot be tested
    assert verdict(st, "glsm", 2.0, None).verdict == FAILED


def test_failures_and_spread():
    st = _st()
    o = verdict(st, "fem1", None, failure="fem: step 0 failed")
    assert o.verdict == FAILED and "step 0" in o.reason
    outs = [verdict(st, "glsm", 1.0), verdict(st, "fem1", 0.7), o]
    assert spread(outs) == pytest.approx(0.3)
    assert spread(outs[:1]) is None
    no_cause = verdict(_st(), "glsm", 1.0, 0.9)  # holds in the control too: said so
    assert no_cause.verdict == HOLDS and "control" in no_cause.reason


def test_controls_remove_exactly_their_cause():
    sc = without_loops("fig5a_bilayer")
    assert all(m.l == 0 for m in sc.materials.values())
    assert sc.steps == load("fig5a_bilayer").steps
    f = without_force("fig10_force_pattern")
    assert not f.forces and not f.effects.force
    assert [s.T for s in f.steps] == [s.T for s in load("fig10_force_pattern").steps]
    ramp = without_force("fig11a_force_ramp", 123.0)
    assert ramp.steps[0].time == 123.0 and ramp.steps[0].until == "end" and ramp.effects.dynamics
    with pytest.raises(RunFailed):
        without_force("fig11a_force_ramp")


def test_refined_dofs():
    sc = load("fig5a_bilayer")  # 18x6x2, no holes
    assert refined_dofs(sc, 1) == 3 * 19 * 7 * 3
    assert refined_dofs(sc, 2) == 3 * 37 * 13 * 5
    cb = load("fig7b_checkerboard")  # 7x7x2, (i + j) odd removed: the kept elements touch every node
    assert refined_dofs(cb, 1) == 3 * 8 * 8 * 3
    # refined (5 node levels in z), unused per level: the centre node of each of the 24 removed
    # columns, and the outer mid-edge node of the 12 removed columns on the sides (no kept neighbour)
    assert refined_dofs(cb, 2) == 3 * (15 * 15 - 24 - 12) * 5
