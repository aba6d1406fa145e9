"""The secant predictor of the gLSM's static increments (loopgel/glsm/predictor.py, issue 14): the
extrapolated start, when it applies, and that Newton from it reaches the same equilibria in
fewer iterations (GlsmBackend.reach)."""

from __future__ import annotations

import numpy as np
from helpers import bilayer_raw

from loopgel.core.lattice import build_lattice
from loopgel.core.scene import parse_scene
from loopgel.glsm.backend import GlsmBackend
from loopgel.glsm.predictor import THETA_MAX, SecantPredictor


def test_secant_guess_only_along_the_last_increment():
    x1, x2, x3 = np.zeros((4, 3)), np.ones((4, 3)), np.full((4, 3), 5.0)
    p = SecantPredictor()
    p.accept(30.0, 0.0, x1)
    assert p.guess(29.0, 0.0, x1) is None  # one equilibrium: no secant
    p.accept(29.0, 0.0, x2)
    np.testing.assert_array_equal(p.guess(28.0, 0.0, x2), 2.0 * x2 - x1)
    np.testing.assert_array_equal(p.guess(28.5, 0.0, x2), 1.5 * x2 - 0.5 * x1)  # half the increment
    assert p.guess(28.0, 0.0, x3) is None  # the current state is not the last equilibrium
    assert p.guess(30.0, 0.0, x2) is None  # reversed direction
    assert p.guess(28.0, 1.0, x2) is None  # another direction (a load step after cooling)
    assert p.guess(29.0 - 1.01 * THETA_MAX, 0.0, x2) is None  # too far
    assert p.guess(29.0, 0.0, x2) is None  # the same point
    p.accept(28.0, 0.0, x3)  # the history moves on: (29, x2), (28, x3)
    np.testing.assert_array_equal(p.guess(27.0, 0.0, x3), 2.0 * x3 - x2)


def _cooling(predict: bool):
    raw = bilayer_raw((8, 4, 2), T_end=22.0, increments=8) | {"solver": {"glsm": {"linear": "superlu"}}}
    lat = build_lattice(parse_scene(raw))
    b = GlsmBackend(lat, lat.scene.glsm)
    b.predict = predict
    assert b.begin(30.0).ok
    its, states = 0, []
    for T in np.linspace(29.0, 22.0, 8):
        att = b.reach(float(T), 0.0, None)
        assert att.ok and att.residual < b.tolerance()
        its += att.iterations
        states.append(b.positions().copy())
    return its, np.array(states), lat


def test_predicted_starts_reach_the_same_equilibria_in_fewer_newton_iterations():
    """Cooling a bilayer in 8 increments: the same states (to what the tolerance 1e-7 on the
    force resolves: |dx| ~ tol c0v0 size^2 / stiffness, bounded here by 1e-5 lattice spacings)
    with a fifth fewer Newton iterations at least."""
    its0, s0, lat = _cooling(False)
    its1, s1, _ = _cooling(True)
    assert np.max(np.abs(s1 - s0)) < 1e-5 * lat.size
    assert np.ptp(s1[-1][:, 2]) > 0.1 * lat.size  # it bends (the test has something to predict)
    assert its1 <= 0.8 * its0  # (measured: 38 -> 28)


def test_history_through_a_checkpoint_gives_the_same_guess():
    """export / restore (GlsmBackend.snapshot / load): a resumed run predicts as the uninterrupted
    one; a history whose last equilibrium is not the state exports nothing."""
    x1, x2 = np.zeros((4, 3)), np.arange(12.0).reshape(4, 3)
    p = SecantPredictor()
    p.accept(30.0, 0.0, x1)
    p.accept(29.0, 0.5, x2)
    ck = p.export(x2)
    assert p.export(x1) == {} and set(ck) == {"predictor_p", "predictor_x_prev"}
    q = SecantPredictor()
    q.restore(ck, x2)
    np.testing.assert_array_equal(q.guess(28.0, 1.0, x2), p.guess(28.0, 1.0, x2))
    q.restore({}, x2)
    assert q.guess(28.0, 1.0, x2) is None
