"""The protocol stepper (loopgel.core.stepper) on a model problem whose answers are known exactly.

The fake backend is one "node" relaxing to x*(T, F) = a (30 - T) + F / k: equilibrium is exact,
a time step of eq. (15) is dx/dt = -m (x - x*) (backward Euler, solved exactly), and the chain
extension is x / L.  Newton "fails" for jumps larger than ``max_jump`` in T (a too-long increment)
and inside ``no_eq`` unless started within 1e-3 of the equilibrium (like a fold: Newton from
the old branch fails, relaxation gets close enough for Newton to finish).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from loopgel.core.contract import Attempt, Resume, Snapshot, SolveFailure
from loopgel.core.scene import parse_scene
from loopgel.core.settings import Stepping
from loopgel.core.stepper import walk

L = 10.0  # full extension: chain extension = x / L


class Fake:
    name = "fake"

    def __init__(self, a=0.1, k=1.0, m=0.5, max_jump=math.inf, no_eq=None):
        self.a, self.k, self.m, self.max_jump, self.no_eq = a, k, m, max_jump, no_eq
        self.x, self.T, self.F = 0.0, 30.0, 0.0
        self.calls: list[tuple] = []

    def target(self, T, F):
        return self.a * (30.0 - T) + F / self.k

    def begin(self, T):
        self.T, self.x = T, self.target(T, 0.0)
        return Attempt(True, 0, 0.0)

    def state(self):
        return self.x, self.T, self.F

    def restore(self, s):
        self.x, self.T, self.F = s

    def reach(self, T, F, dt):
        self.calls.append((T, F, dt))
        if dt is None:
            far = abs(self.x - self.target(T, F)) > 1e-3  # inside no_eq Newton needs a close start
            if abs(T - self.T) > self.max_jump or (self.no_eq is not None and self.no_eq[0] < T < self.no_eq[1]
                                                   and far):
                return Attempt(False, 5, 1.0, "too far", [1.0, 0.5])
            self.x, self.T, self.F = self.target(T, F), T, F
            return Attempt(True, 3, 1e-12)
        xs = self.target(T, F)
        self.x = (self.x + dt * self.m * xs) / (1.0 + dt * self.m)  # backward Euler, exact solve
        self.T, self.F = T, F
        return Attempt(True, 1, 0.0, method="implicit")

    def residual(self, T, F):
        return abs(self.x - self.target(T, F))

    def tolerance(self):
        return 1e-10

    def chain_extension(self):
        return self.x / L

    def positions(self):
        return np.array([[self.x, 0.0, 0.0]])

    def dt_scale(self):
        return 0.1 / self.m

    def max_dt(self):
        return math.inf

    def snapshot(self, step, T, F, t, checkpoint):
        return Snapshot(step, T, F, t, self.positions(), {"pU": np.zeros(1)},
                        {"x": np.array(self.x)} if checkpoint else None)

    def load(self, ck):
        self.x = float(ck["x"])


def scene(steps, dynamics=False, force=False, rupture_x=0.99):
    raw = {"grid": {"elements": [1, 1, 1]}, "effects": {"dynamics": dynamics, "force": force},
           "protocol": {"T_init": 30.0, "rupture_x": rupture_x, "step": steps}}
    if force:
        raw["boundary"] = {"force": [{"nodes": "x_max", "total": [1.0, 0.0, 0.0]}]}
    return parse_scene(raw)


def test_static_points_are_the_nominal_increments():
    sc = scene([{"T": 20.0, "increments": 4}, {"T": 15.0, "increments": 1}])
    w = walk("fake", sc, Fake(), Stepping())
    assert [r.T for r in w.records] == [30.0, 27.5, 25.0, 22.5, 20.0, 15.0]
    assert [r.kind for r in w.records] == ["initial"] + ["increment"] * 5
    assert [s.step for s in w.snapshots] == [-1, 0, 1]
    assert w.snapshots[-1].x[0, 0] == pytest.approx(0.1 * 15.0)


def test_failed_increment_is_halved_then_grows_back_to_nominal():
    be = Fake(max_jump=0.3)
    w = walk("fake", scene([{"T": 29.0, "increments": 1}]), be, Stepping(relax=False))
    Ts = [r.T for r in w.records[1:]]
    # 1.0 fails, 0.5 fails, 0.25 passes; then 0.5 (doubled) fails... every accepted jump <= 0.3
    assert np.all(np.abs(np.diff([30.0] + Ts)) <= 0.3 + 1e-12)
    assert Ts[-1] == 29.0 and w.records[-1].fraction == 1.0
    assert len(w.failed_attempts) >= 2 and all(a["residual_history"] for a in w.failed_attempts)


def test_too_many_cuts_is_a_solve_failure_with_the_attempts():
    be = Fake(max_jump=0.01)
    with pytest.raises(SolveFailure) as ei:
        walk("fake", scene([{"T": 29.0, "increments": 1}, {"T": 28.0}]), be, Stepping(max_cuts=3, relax=False))
    e = ei.value
    assert e.step == 0 and len(e.attempts) == 4  # the increment and 3 halvings
    assert "step 0 failed after 3 step cuts" in str(e)
    assert e.last_good.T == 30.0 and be.T == 30.0  # the last good state is restored


def test_relaxation_passes_where_newton_cannot():
    be = Fake(no_eq=(24.0, 26.0))
    w = walk("fake", scene([{"T": 20.0, "increments": 10}]), be, Stepping(relax_after=2))
    kinds = {r.T: r.kind for r in w.records}
    assert kinds[25.0] == "relaxation" and kinds[20.0] == "increment"
    assert be.x == pytest.approx(be.target(20.0, 0.0))


def test_quasistatic_ramp_locates_rupture_within_tolerance():
    sc = scene([{"force_rate": 0.7, "until": "rupture"}], force=True)
    st = Stepping(rupture_xtol=1e-6)
    w = walk("fake", sc, Fake(), st)
    # chain extension = F / (k L): rupture at F = 9.9
    assert w.rupture is not None and 0.99 - 1e-6 <= w.rupture.chain_extension <= 0.99
    assert w.rupture.force == pytest.approx(9.9, abs=1e-5)
    assert all(r.chain_extension <= 0.99 for r in w.records)
    # the ramp's points are multiples of force_rate until the crossing
    Fs = [r.force for r in w.records if r.kind == "increment"]
    assert Fs[:14] == pytest.approx([0.7 * (i + 1) for i in range(14)])


def _relaxation(dt, tol=None, t_end=4.0):
    """x(t) after a sudden cooling 30 -> 20 C (x* = 1), BE steps of dt (fixed) or adaptive."""
    st = Stepping(dt=dt) if tol is None else Stepping(dt_tol=tol)
    sc = scene([{"T": 20.0, "time": 1e-9}, {"T": 20.0, "time": t_end}], dynamics=True)
    w = walk("fake", sc, Fake(m=0.5), st)
    return w, w.snapshots[-1].x[0, 0]


def test_backward_euler_converges_at_first_order():
    exact = 1.0 - math.exp(-0.5 * 4.0)
    dts = np.array([0.2, 0.1, 0.05, 0.025])
    errs = np.array([abs(_relaxation(dt)[1] - exact) for dt in dts])
    order = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert 0.9 < order < 1.1, (errs, order)


def test_adaptive_time_steps_meet_the_tolerance():
    exact = 1.0 - math.exp(-0.5 * 4.0)
    errs = []
    for tol in (1e-3, 1e-4):
        w, x = _relaxation(None, tol)
        errs.append(abs(x - exact))
        dts = [r.extra["dt"] for r in w.records if r.kind == "time_step"]
        assert max(dts) > 4 * min(dts)  # the step grows as the relaxation slows down
    assert errs[1] < errs[0] and errs[0] < 100 * 1e-3 * L


def test_dynamic_ramp_locates_rupture_in_time():
    sc = scene([{"force_rate": 1.0, "until": "rupture"}], dynamics=True, force=True)
    w = walk("fake", sc, Fake(m=2.0), Stepping(rupture_xtol=1e-6))
    r = w.rupture
    assert r is not None and 0.99 - 1e-6 <= r.chain_extension <= 0.99
    assert r.force == pytest.approx(r.time, rel=1e-12)  # F = rate * t
    # x lags F by about rate/m = 0.5 at rupture
    assert r.force > 9.9 + 0.4


def test_resume_continues_with_the_same_points():
    sc = scene([{"T": 25.0, "increments": 2}, {"T": 20.0, "increments": 2}, {"T": 15.0}])
    full = walk("fake", sc, Fake(), Stepping())
    snap = full.snapshots[2]  # after protocol step 1
    recs = [r for r in full.records if r.step <= 1]
    res = Resume(1, snap.T, snap.force, snap.time, snap.checkpoint, recs)
    again = walk("fake", sc, Fake(), Stepping(), resume=res)
    assert [(r.T, r.kind) for r in again.records] == [(r.T, r.kind) for r in full.records]


# --- progress guards (issue 26; loopgel.core.guards) -----------------------------------------------


class Frozen(Fake):
    """A backend that reports every solve as converged but never moves (a zero-progress backend)."""

    def reach(self, T, F, dt):
        self.calls.append((T, F, dt))
        return Attempt(True, 0, 0.0)


def test_a_backend_that_never_moves_stops_the_ramp_with_the_reason():
    be = Frozen()
    sc = scene([{"force_rate": 0.7, "until": "rupture"}], force=True)
    with pytest.raises(SolveFailure) as ei:
        walk("fake", sc, be, Stepping(max_cuts=4))
    e = ei.value
    assert "failed after 4 cuts of the ramp" in str(e) and e.step == 0
    assert sum(a["reason"].startswith("no progress: zero update") for a in e.attempts) == 5
    # bounded: the nominal increment, 4 halvings, three relaxations of at most relax_steps
    # pseudo steps (after relax_after failures, relax_after halvings below nominal, and the
    # last try): far from max_increments
    assert len(be.calls) < 3 * Stepping().relax_steps + 20
    assert all(a["reason"].startswith("no progress") or "relaxation" in a["reason"] for a in e.attempts)


def test_a_backend_that_never_moves_stops_a_quasistatic_step():
    be = Frozen()
    with pytest.raises(SolveFailure, match="no progress: zero update"):
        walk("fake", scene([{"T": 25.0, "increments": 5}]), be, Stepping(max_cuts=3, relax=False))
    assert len(be.calls) == 4  # the increment and 3 halvings, then the step ends
    # a step that re-solves the same point (a snapshot) is not a stall
    w = walk("fake", scene([{"T": 30.0}]), Frozen(), Stepping(max_cuts=3, relax=False))
    assert w.records[-1].T == 30.0


def test_no_progress_rules():
    from loopgel.core.guards import no_progress

    x = np.zeros((2, 3))
    assert no_progress((30.0, 1.0, 5.0), (30.0, 1.0, 5.0), None, None, True) == "no change of T, F or t"
    assert no_progress((30.0, 1.0, 5.0), (30.0, 1.0, 5.0), None, None, False) is None  # a snapshot step
    assert no_progress((30.0, 1.0, 0.0), (30.0, 1.5, 0.0), x, x.copy(), True).startswith("zero update")
    assert no_progress((30.0, 1.0, 0.0), (30.0, 1.5, 0.0), x, x + 1e-300, True) is None  # any motion counts
    assert no_progress((30.0, 1.0, 5.0), (30.0, 1.0, 6.0), None, None, True) is None  # dynamics: a gel at rest


class Creeping(Fake):
    """Newton succeeds only for force increments below ``eps`` (the old ramp shrank its
    increment without bound and crept on, accepting points that barely moved)."""

    def __init__(self, eps=1e-3, **kw):
        super().__init__(**kw)
        self.eps = eps

    def reach(self, T, F, dt):
        if dt is None and abs(F - self.F) > self.eps:
            self.calls.append((T, F, dt))
            return Attempt(False, 5, 1.0, "too far", [1.0])
        return super().reach(T, F, dt)


def test_the_ramp_increment_has_a_floor():
    be = Creeping(eps=1e-3)
    sc = scene([{"force_rate": 0.7, "until": "rupture"}], force=True)
    with pytest.raises(SolveFailure, match="failed after 3 cuts of the ramp"):
        walk("fake", sc, be, Stepping(max_cuts=3, relax=False))
    # 0.7 / 2^3 = 0.0875 > eps: never accepted; the run ends after 4 tries instead of creeping
    assert len(be.calls) == 4


class FoldInF(Fake):
    """x*(F) with a fold: the lower branch ends at F = 3 (Newton from it fails past 3 unless it
    starts within 1e-3 of the upper branch x = F + 4), which relaxation reaches."""

    def target(self, T, F):
        return F if (F <= 3.0 and self.x < 3.5) else F + 4.0

    def reach(self, T, F, dt):
        if dt is None and F > 3.0 and self.x < 3.5:
            self.calls.append((T, F, dt))
            return Attempt(False, 5, 1.0, "line search", [1.0])
        return super().reach(T, F, dt)

    def residual(self, T, F):
        return abs(self.x - (F + 4.0 if F > 3.0 else self.target(T, F)))


def test_the_ramp_jumps_a_fold_in_force_by_relaxation_and_reaches_rupture():
    be = FoldInF()
    sc = scene([{"force_rate": 0.7, "until": "rupture"}], force=True)
    w = walk("fake", sc, be, Stepping(rupture_xtol=1e-6))
    kinds = [r.kind for r in w.records]
    assert "relaxation" in kinds  # the jump onto the upper branch
    # chain extension x / L = (F + 4) / 10 reaches 0.99 at F = 5.9
    assert w.rupture is not None and w.rupture.force == pytest.approx(5.9, abs=1e-5)


def test_the_solve_budget_of_a_step_ends_it_with_the_reason():
    sc = scene([{"T": 20.0, "increments": 50}])
    be = Fake()
    with pytest.raises(SolveFailure, match="max_solves = 10"):
        walk("fake", sc, be, Stepping(max_solves=10))
    assert len(be.calls) == 10


class CreepToFold(FoldInF):
    """The fold of FoldInF, and Newton from the lower branch fails for force increments above
    0.3 although an equilibrium exists: failures and successes alternate on the way to the fold."""

    def reach(self, T, F, dt):
        if dt is None and abs(F - self.F) > 0.3:
            self.calls.append((T, F, dt))
            return Attempt(False, 5, 1.0, "too far", [1.0])
        return super().reach(T, F, dt)


def test_alternating_failures_on_the_way_to_a_fold_trigger_relaxation():
    be = CreepToFold()
    sc = scene([{"force_rate": 0.7, "until": "rupture"}], force=True)
    w = walk("fake", sc, be, Stepping(rupture_xtol=1e-6, max_cuts=8))
    relax = [r for r in w.records if r.kind == "relaxation"]
    assert relax and relax[0].force > 3.0  # the jump onto the upper branch, past the fold
    assert w.rupture is not None and w.rupture.force == pytest.approx(5.9, abs=1e-5)
    # the increment never crept below 0.7 / 2^relax_after before relaxation was tried
    Fs = [r.force for r in w.records if r.force <= 3.0]
    assert min(np.diff(Fs)) >= 0.7 / 2**Stepping().relax_after - 1e-12
