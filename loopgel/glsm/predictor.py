"""Secant predictor of the gLSM's static increments: the start of Newton at a new load point.

Along a protocol step the equilibria x(T, F) of eqs. (13-14) change smoothly with the load
point p = (T, F).  From the last two converged equilibria (p1, x1), (p2, x2) the start for the
next point p3 = p2 + theta (p2 - p1) (same direction, theta > 0) is the linear extrapolation

    x3_0 = x2 + theta (x2 - x1),

taken when it is admissible (phi < 1, no inverted element; :meth:`glsm.solver.GLSMProblem.admissible`);
otherwise, and when the solve from it fails, Newton starts from x2 as before
(:meth:`glsm.backend.GlsmBackend.reach`).  Newton converges to the same tolerance, so the
equilibrium is the same to that tolerance; the predictor removes most of the first, capped
Newton steps of every increment (docs/glsm.md: 40x40x8 in 1 C increments).  Off the secant (a
new direction, a relaxation or a time step in between, a restored state that is not the last
equilibrium) there is no prediction.  (A guard on the residual, max |F|, of the prediction
against that of x2 was measured and dropped: it refused the predictions of the increments where
the bilayer's shape changes fastest, where they save the most Newton iterations.)
"""

from __future__ import annotations

import numpy as np

__all__ = ["SecantPredictor", "THETA_MAX"]

THETA_MAX = 2.0  # extrapolate at most twice the last increment
COLLINEAR = 1e-9  # |sin| of the angle between the last and the new load increments


class SecantPredictor:
    """History of converged equilibria (load point, positions) and the secant start."""

    def __init__(self) -> None:
        self._hist: list[tuple[np.ndarray, np.ndarray]] = []

    def accept(self, T: float, force: float, x: np.ndarray) -> None:
        """Record the converged equilibrium x at (T, force)."""
        self._hist = self._hist[-1:] + [(np.array([T, force], dtype=float), np.array(x, dtype=float))]

    def export(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """The history as checkpoint arrays (a resumed run then starts its next increment as the
        uninterrupted one would): the two load points and the older equilibrium, when the newer is
        the current state x; else nothing."""
        if len(self._hist) < 2 or not np.array_equal(self._hist[-1][1], x):
            return {}
        (p1, x1), (p2, _) = self._hist
        return {"predictor_p": np.stack([p1, p2]), "predictor_x_prev": x1.copy()}

    def restore(self, ck: dict, x: np.ndarray) -> None:
        """The history from :meth:`export`'s arrays in checkpoint ``ck`` with the current state x
        (none in ``ck``: an empty history)."""
        self._hist = []
        if "predictor_p" in ck and "predictor_x_prev" in ck:
            p = np.asarray(ck["predictor_p"], dtype=float)
            self._hist = [(p[0].copy(), np.array(ck["predictor_x_prev"], dtype=float)), (p[1].copy(), np.array(x))]

    def guess(self, T: float, force: float, x: np.ndarray) -> np.ndarray | None:
        """The extrapolated start for (T, force) from the current state x, or None (no secant:
        fewer than two equilibria recorded, x not the last of them, a change of direction)."""
        if len(self._hist) < 2 or not np.array_equal(self._hist[-1][1], x):
            return None
        (p1, x1), (p2, x2) = self._hist
        d1 = p2 - p1
        d2 = np.array([T, force], dtype=float) - p2
        n1, n2 = float(np.linalg.norm(d1)), float(np.linalg.norm(d2))
        if n1 == 0.0 or n2 == 0.0:
            return None
        cos = float(d1 @ d2) / (n1 * n2)
        if cos <= 0.0 or 1.0 - cos * cos > COLLINEAR**2:
            return None
        theta = n2 / n1
        if theta > THETA_MAX:
            return None
        return x2 + theta * (x2 - x1)
