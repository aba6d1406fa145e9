"""The gallery's run store (loopgel/compare/gallery/runs.py, RunStore): a stored solve is reused by the
same settings and solver code only, a resumed gallery gives the same verdicts, nothing half-written."""

from __future__ import annotations

import numpy as np

from loopgel.compare.gallery import run_samples
from loopgel.compare.gallery.runs import Runner, RunStore, load


def test_a_stored_run_is_reused_with_the_same_state(tmp_path):
    store = RunStore(tmp_path / "runs")
    scene = load("fig4_homogeneous")
    first = Runner(True, ("glsm",), log=None, store=store).run("glsm", scene)
    assert first.ok and not first.reused
    files = list((tmp_path / "runs").glob("*.npz"))
    assert len(files) == 1 and not list((tmp_path / "runs").glob("*.tmp*"))
    again = Runner(True, ("glsm",), log=None, store=store, resume=True).run("glsm", scene)
    assert again.reused and again.ok
    np.testing.assert_array_equal(again.x, first.x)
    assert again.wall_s == first.wall_s  # the time it took when solved, shown as such
    # without resume: solved afresh
    assert not Runner(True, ("glsm",), log=None, store=store).run("glsm", scene).reused
    # other settings (full tolerances) or another scene: a different entry
    assert store.path("glsm", scene, {"mode": "average"}) != store.path("glsm", scene, {"mode": "average", "tol": 1e-5})
    other = load("fig4_homogeneous", gel={"l": 0})
    assert store.get("glsm", other, first.settings) is None


def test_solver_code_is_part_of_the_key(tmp_path):
    store = RunStore(tmp_path)
    scene = load("fig4_homogeneous")
    p = store.path("glsm", scene, {})
    store.code = "changed"
    assert store.path("glsm", scene, {}) != p


def test_an_unreadable_entry_is_solved_again(tmp_path):
    store = RunStore(tmp_path)
    scene = load("fig4_homogeneous")
    r = Runner(True, ("glsm",), log=None, store=store)
    settings = r.settings("glsm", scene)
    p = store.path("glsm", scene, {**settings[1]})
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(b"truncated")
    again = Runner(True, ("glsm",), log=None, store=store, resume=True).run("glsm", scene)
    assert again.ok and not again.reused


def test_a_resumed_gallery_gives_the_same_verdicts(tmp_path):
    store = RunStore(tmp_path)
    a, _ = run_samples(True, ["fig4"], ("glsm",), log=None, store=store)
    b, runner = run_samples(True, ["fig4"], ("glsm",), log=None, store=store, resume=True)
    assert all(r.reused for r in runner.runs if not r.cached)
    va = [(st.key, [(o.solver, o.verdict, o.value) for o in outs]) for st, outs in a[0].rows]
    vb = [(st.key, [(o.solver, o.verdict, o.value) for o in outs]) for st, outs in b[0].rows]
    assert va == vb and va
