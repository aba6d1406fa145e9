"""The solver contract: what every solver is given, what it returns, and how it fails.

A solver is a module with ``NAME`` and ``solve(scene, settings, *, resume=None, observer=None)
-> Solution`` (``glsm.api``, ``fem.api``; looked up through ``compare.registry``).  Inside,
it builds a :class:`Backend` (its discretisation of the loop-gel energy, eqs. 13-15 and 23) and
lets :func:`loopgel.core.stepper.walk` drive it through the scene's protocol: the stepper owns
increments, cutting, growth, holds, time steps, force ramps and rupture, so both solvers pass
through the same (T, F, t) points and mean the same thing by "converged" and "rupture".

* :class:`StepRecord`: one accepted point of the path (an increment, a time step, the
  rupture point), with the solver's iterations and residual;
* :class:`Snapshot`: the state after a completed protocol step (node positions at the lattice
  nodes, per-element fields, and the arrays a resumed run restarts from);
* :class:`Solution`: everything a run produced;
* :class:`SolveFailure`: a step that failed after all cutting, with the failed attempts'
  residual histories and the last good snapshot.

Residuals are always relative to the force scale of the discretisation (c0v0 h^2, h the
node spacing), so tolerances mean the same at any sample size.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from loopgel.core.errors import SolverError
from loopgel.core.lattice import Lattice

__all__ = [
    "Attempt",
    "Backend",
    "Observer",
    "Resume",
    "Rupture",
    "Snapshot",
    "Solution",
    "SolveFailure",
    "StepRecord",
]


@dataclass
class Attempt:
    """What a backend reports for one try to reach a point (T, F[, dt])."""

    ok: bool
    iterations: int = 0
    residual: float = float("nan")  # relative to the force scale
    reason: str = ""
    history: list[float] = field(default_factory=list)
    method: str = "newton"
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class StepRecord:
    """One accepted point of the path through the protocol.

    ``kind``: "initial" (the start at T_init), "increment" (quasi-static), "time_step"
    (dynamics), "rupture" (the located rupture point), "relaxation" (reached by pseudo-transient
    relaxation).  ``cuts``: failed attempts before this one.  ``chain_extension``: the rupture
    measure, x = lam_bar / sqrt(N) of a load-bearing chain (N = n + l for loop gels, n
    otherwise), by default its largest rms over a lattice cell (``loopgel.core.rupture``)."""

    step: int
    kind: str
    T: float
    force: float
    time: float
    fraction: float
    iterations: int
    residual: float
    method: str
    cuts: int = 0
    chain_extension: float = 0.0
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Rupture:
    """A chain reached ``protocol.rupture_x`` (docs/stepping.md): where and when."""

    step: int
    T: float
    force: float
    time: float
    chain_extension: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Snapshot:
    """The state at the end of a protocol step (``step = -1``: the initial state).

    ``x`` (N, 3) node positions at the lattice nodes and ``fields`` per element (phi, p_U,
    lam_bar, material) as the solver computes them; ``checkpoint`` the solver's full state
    (arrays) for a resumed run.  On MPI ranks other than 0, ``x`` and ``fields`` are None."""

    step: int
    T: float
    force: float
    time: float
    x: np.ndarray | None
    fields: dict[str, np.ndarray] | None
    checkpoint: dict[str, np.ndarray] | None = None


@dataclass
class Solution:
    """A finished (or ruptured) run of one solver on one scene."""

    solver: str
    scene: Any  # loopgel.core.scene.Scene
    lattice: Lattice
    settings: dict[str, Any]  # {"stepping": {...}, "<solver>": {...}}
    records: list[StepRecord]
    snapshots: list[Snapshot]
    rupture: Rupture | None
    failed_attempts: list[dict[str, Any]]
    info: dict[str, Any]  # solver-specific: timers, dofs, mode, ...
    wall_s: float
    resumed_from_step: int | None = None

    @property
    def final(self) -> Snapshot:
        return self.snapshots[-1]

    @property
    def x(self) -> np.ndarray | None:
        return self.final.x

    @property
    def fields(self) -> dict[str, np.ndarray] | None:
        return self.final.fields

    @property
    def pU(self) -> np.ndarray | None:
        return None if self.final.fields is None else self.final.fields["pU"]

    def points(self) -> list[tuple[float, float, float]]:
        """(T, F, t) of every accepted record, the path both solvers must share."""
        return [(r.T, r.force, r.time) for r in self.records]


class SolveFailure(SolverError):
    """A protocol step that failed after all cutting (exit code 3).

    ``step``: the protocol step; ``attempts``: every failed attempt of it (T, F, time, reason,
    residual history); ``last_good``: the last good snapshot (state before the failed
    increment); ``records``/``snapshots``: the path up to there."""

    def __init__(self, message: str, *, step: int, attempts: list[dict[str, Any]], last_good: Snapshot | None,
                 records: list[StepRecord] | None = None, snapshots: list[Snapshot] | None = None) -> None:
        super().__init__(message)
        self.step, self.attempts, self.last_good = step, attempts, last_good
        self.records = records or []
        self.snapshots = snapshots or []
        self.solution: Solution | None = None  # filled in by the solver: the partial run


@dataclass
class Resume:
    """Where a resumed run starts: after protocol step ``step``, from ``checkpoint``."""

    step: int
    T: float
    force: float
    time: float
    checkpoint: dict[str, np.ndarray]
    records: list[StepRecord] = field(default_factory=list)


class Backend(Protocol):
    """A solver's discretisation as the stepper sees it (all ranks call every method)."""

    def begin(self, T: float) -> Attempt:
        """The initial state at T_init: equilibrate (``as_prepared``) or check it (stress-free)."""
        ...

    def state(self) -> Any:
        """An opaque copy of the current state (positions, loop state, time-step history)."""
        ...

    def restore(self, state: Any) -> None: ...

    def reach(self, T: float, force: float, dt: float | None) -> Attempt:
        """From the current state: equilibrium at (T, F) (``dt`` None) or one time step of
        eq. (15) (and eq. 1 with kinetics) of length dt ending at (T, F).  On failure the
        state is undefined (the stepper restores it)."""
        ...

    def residual(self, T: float, force: float) -> float:
        """Equilibrium residual of the current state at (T, F), relative to the force scale."""
        ...

    def tolerance(self) -> float:
        """The equilibrium tolerance of ``residual``."""
        ...

    def chain_extension(self) -> float:
        """Largest relative extension of a load-bearing chain over the evaluation points."""
        ...

    def positions(self) -> np.ndarray:
        """Node positions at the lattice nodes (N, 3), on every rank (time-step error control)."""
        ...

    def dt_scale(self) -> float:
        """A time step resolving the fastest relaxation of the current state (first step size)."""
        ...

    def max_dt(self) -> float:
        """The largest admissible time step (the stability limit of an explicit scheme, else inf)."""
        ...

    def snapshot(self, step: int, T: float, force: float, time: float, checkpoint: bool) -> Snapshot: ...

    def load(self, checkpoint: dict[str, np.ndarray]) -> None:
        """Restore a checkpoint written by :meth:`snapshot`."""
        ...


class Observer(Protocol):
    """What a caller (the command line, a study) hears while a solver runs."""

    def on_record(self, record: StepRecord, progress: float) -> None:
        """After every accepted point; ``progress`` in [0, 1] of the protocol."""
        ...

    def on_snapshot(self, snapshot: Snapshot, records: list[StepRecord]) -> None:
        """After every completed protocol step (and the initial state)."""
        ...

    # optional: an observer with ``wants_frames = True`` also gets ``on_frame(record, snapshot)``
    # after every accepted point, with the state there (no checkpoint): the run folder's series
