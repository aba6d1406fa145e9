"""Progress guards of the protocol stepper (docs/stepping.md, "Progress guards").

A walk through a protocol must end: at the protocol's end, at a rupture, or with exit 3 and a
reason.  Three guards make sure it cannot stall, whatever a solver does:

* **a point that does not move is a failure**: an accepted point with the same (T, F, t) as the
  one before it while the protocol step asks for a change, or (quasi-static) with node
  positions bit for bit unchanged although T or F changed, is treated like a failed attempt
  (restored, the increment cut, eventually SolveFailure): :func:`no_progress`;
* **a smallest increment**: a quasi-static ramp's force increment is never cut below
  ``force_rate * 0.5**max_cuts`` (the same floor as a quasi-static step's), so a run of
  failures and successes cannot shrink it to nothing;
* **a budget per protocol step**: at most ``solver.stepping.max_solves`` solves (every
  equilibrium, time step and pseudo step the stepper asks of the backend) and, when set,
  ``solver.stepping.max_wall`` seconds of wall-clock time; past either the step ends with
  SolveFailure (exit 3) naming the budget.  :class:`BudgetedBackend` counts them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["BudgetedBackend", "no_progress"]


def no_progress(prev: tuple[float, float, float], new: tuple[float, float, float], x_before: np.ndarray | None,
                x_after: np.ndarray | None, target_moves: bool) -> str | None:
    """Why an accepted point made no progress (None: it did).  ``prev``/``new``: (T, F, t) before
    and after; ``x_before``/``x_after``: node positions (None: not compared, e.g. dynamics, where
    a gel at rest legitimately stays put); ``target_moves``: the protocol step asks for a change
    (False for a step that re-solves the same point: a snapshot)."""
    if not target_moves:
        return None
    if tuple(map(float, prev)) == tuple(map(float, new)):
        return "no change of T, F or t"
    if x_before is not None and x_after is not None and np.array_equal(x_before, x_after):
        return "zero update (the node positions did not change although T or F did)"
    return None


class BudgetedBackend:
    """A backend whose ``reach`` is counted against the budget of the current protocol step.

    Every other attribute is the wrapped backend's.  :meth:`new_step` resets the count and the
    clock; past ``max_solves`` solves or ``max_wall`` seconds (0: no limit) ``exceeded(msg)`` is
    called, which returns the exception to raise (the stepper's SolveFailure)."""

    def __init__(self, backend: Any, max_solves: int, max_wall: float, exceeded: Callable[[str], Exception]) -> None:
        self._b = backend
        self._max_solves, self._max_wall, self._exceeded = int(max_solves), float(max_wall), exceeded
        self.solves = 0
        self._t0 = time.perf_counter()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._b, name)

    def new_step(self) -> None:
        self.solves, self._t0 = 0, time.perf_counter()

    def reach(self, T: float, force: float, dt: float | None):
        if self._max_solves and self.solves >= self._max_solves:
            raise self._exceeded(f"used its budget of max_solves = {self._max_solves} solves "
                                 f"(solver.stepping.max_solves)")
        if self._max_wall > 0.0 and time.perf_counter() - self._t0 > self._max_wall:
            raise self._exceeded(f"used its wall-clock budget of max_wall = {self._max_wall:g} s "
                                 f"(solver.stepping.max_wall)")
        self.solves += 1
        return self._b.reach(T, force, dt)
