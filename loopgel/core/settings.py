"""Typed solver settings: the only place that holds their defaults, ranges and meaning.

Three frozen dataclasses, read from a scene's ``[solver.*]`` tables (``loopgel.core.scene``) and
overridable from the command line or a study (:meth:`Settings.replace`, validated the same way):

* :class:`Stepping` (``[solver.stepping]``): how the protocol is walked, shared by both
  solvers so that they pass through the same (T, F) points (``loopgel.core.stepper``);
* :class:`GlsmSettings` (``[solver.glsm]``): the gel lattice spring model;
* :class:`FemSettings` (``[solver.fem]``): the finite-element model.

Every field carries its documentation, allowed values and range in its metadata; a value
outside them raises :class:`~loopgel.core.errors.SettingError` naming the key.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar

from loopgel.core.errors import SettingError
from loopgel.core.reader import MAX_INT, Reader

# settings have no file of their own: a bad value is SettingError(key, problem) (the scene adds the file)
_READER = Reader("", lambda _path, key, problem: SettingError(key, problem))

__all__ = ["Stepping", "GlsmSettings", "FemSettings", "Settings", "setting"]


def petsc_options(text: str, key: str = "solver.fem.petsc") -> list[tuple[str, str]]:
    """``"-name value -flag ..."`` as [(name, value)] (name without the dash, value "" for a
    flag); anything else is a SettingError naming ``key``."""
    try:
        toks = shlex.split(text)
    except ValueError as e:
        raise SettingError(key, f"cannot be split into options ({e})") from None
    out, i = [], 0
    while i < len(toks):
        t = toks[i]
        if not t.startswith("-") or len(t) < 2 or t[1:2].isdigit():
            raise SettingError(key, f"expected an option like -ksp_monitor, got {t!r}")
        nxt = toks[i + 1] if i + 1 < len(toks) else None
        val = nxt if nxt is not None and (not nxt.startswith("-") or _is_number(nxt)) else ""
        out.append((t.lstrip("-"), val))
        i += 2 if val != "" else 1
    return out


def _is_number(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def setting(default: Any, doc: str, *, choices: tuple | None = None, lo: float | None = None,
            hi: float | None = None, lo_open: bool = False) -> Any:
    """A dataclass field with its documentation and range (see :class:`Settings`)."""
    return field(default=default, metadata={"doc": doc, "choices": choices, "lo": lo, "hi": hi, "lo_open": lo_open})


@dataclass(frozen=True)
class Settings:
    """Base class: validation on construction, ``from_table`` for TOML, ``replace`` for overrides."""

    table: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in fields(self):
            self._check(f, getattr(self, f.name))
        if "petsc" in {f.name for f in fields(self)}:
            petsc_options(self.petsc, self._key("petsc"))

    @classmethod
    def _key(cls, name: str) -> str:
        return f"{cls.table}.{name}"

    def _check(self, f, v: Any) -> None:
        key, md, typ = self._key(f.name), f.metadata, type(f.default)
        if typ is bool:
            if not isinstance(v, bool):
                raise SettingError(key, f"must be true or false, got {v!r}")
            return
        if typ is str:
            if not isinstance(v, str):
                raise SettingError(key, f"must be a string, got {v!r}")
        else:  # a number: the shared reader's checks (loopgel/core/reader.py)
            _READER.number(v, key, kind=int if typ is int else float)
        if md.get("choices") and v not in md["choices"]:
            raise SettingError(key, f"must be one of {', '.join(map(str, md['choices']))}, got {v!r}")
        if typ is not str:
            _READER.number(v, key, kind=int if typ is int else float, lo=md.get("lo"), hi=md.get("hi"),
                           lo_open=bool(md.get("lo_open")))

    @classmethod
    def from_table(cls, table: dict) -> Settings:
        """Settings from a TOML table; unknown keys and bad values raise SettingError."""
        if not isinstance(table, dict):
            raise SettingError(cls.table, f"must be a table, got {type(table).__name__}")
        names = {f.name: f for f in fields(cls)}
        for k in table:
            if k not in names:
                raise SettingError(cls._key(k), f"unknown key (allowed: {', '.join(sorted(names))})")
        kw = {}
        for k, v in table.items():
            if type(names[k].default) is float and isinstance(v, int) and not isinstance(v, bool) and abs(v) <= MAX_INT:
                v = float(v)
            kw[k] = v
        return cls(**kw)

    def replace(self, **overrides: Any) -> Settings:
        """A copy with ``overrides`` (``None`` values are ignored), validated."""
        names = {f.name for f in fields(self)}
        kw = {}
        for k, v in overrides.items():
            if v is None:
                continue
            if k not in names:
                raise SettingError(self._key(k), f"unknown setting (allowed: {', '.join(sorted(names))})")
            if (isinstance(getattr(self, k), float) and isinstance(v, int) and not isinstance(v, bool)
                    and abs(v) <= MAX_INT):
                v = float(v)
            kw[k] = v
        return replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Stepping(Settings):
    """How ``loopgel.core.stepper`` walks a protocol (both solvers; docs/stepping.md)."""

    table: ClassVar[str] = "solver.stepping"

    max_cuts: int = setting(8, "halvings of a failed increment or time step in a row before the run stops",
                            lo=0, hi=40)
    relax: bool = setting(True, "pseudo-transient relaxation (eq. 15 in pseudo-time) where an increment keeps failing")
    relax_after: int = setting(3, "failed attempts of one increment in a row before relaxation is tried", lo=1, hi=40)
    relax_steps: int = setting(300, "pseudo-time steps per relaxation attempt", lo=1, hi=100000)
    rupture_xtol: float = setting(1e-4, "rupture is located where the chain extension is within this of rupture_x",
                                  lo=1e-10, hi=0.1)
    max_increments: int = setting(100000, "increments of a quasi-static ramp to rupture at most", lo=1, hi=10**7)
    dt: float = setting(0.0, "fixed time step of the dynamics (0: adaptive, controlled by dt_tol)", lo=0.0)
    dt_init: float = setting(0.0, "first time step of a dynamic protocol step (0: from the solver's estimate)",
                             lo=0.0)
    dt_tol: float = setting(1e-3, "adaptive dynamics: local error per time step, max node displacement error "
                            "relative to the lattice spacing", lo=1e-12, hi=1.0, lo_open=True)
    dt_max: float = setting(0.0, "largest time step (0: no limit)", lo=0.0)
    scheme: str = setting("backward_euler", "time integration of the dynamics (eqs. 15 and 1): backward Euler "
                          "(first order) or variable-step BDF2 (second order, its local error estimated from the "
                          "last four states and kept below dt_tol; loopgel/core/integrators.py, docs/stepping.md)",
                          choices=("backward_euler", "bdf2"))
    max_steps: int = setting(100000, "time steps of one dynamic protocol step at most", lo=1, hi=10**8)
    max_solves: int = setting(1000000, "budget of one protocol step: solves (equilibria, time steps, pseudo steps, "
                              "failed ones too) at most, then exit 3 (loopgel.core.guards; 0: no limit)",
                              lo=0, hi=10**9)
    max_wall: float = setting(0.0, "budget of one protocol step: wall-clock seconds at most, then exit 3 (0: no "
                              "limit; the result then depends on the machine, so it is off by default)", lo=0.0)


@dataclass(frozen=True)
class GlsmSettings(Settings):
    """The gel lattice spring model (docs/glsm.md)."""

    table: ClassVar[str] = "solver.glsm"
    # max_iter = 0: the iterations per equilibrium solve of each method
    MAX_ITER: ClassVar[dict[str, int]] = {"newton": 200, "fire": 500000, "explicit": 2000000}

    mode: str = setting("average", "element energy: element-averaged invariants (the published gLSM) or 2x2x2 "
                        "Gauss points (the Q1 energy)", choices=("average", "gauss"))
    method: str = setting("newton", "equilibrium solver", choices=("newton", "fire", "explicit"))
    integrator: str = setting("implicit", "dynamics of eq. (15): backward Euler (Newton per step) or forward Euler "
                              "at the stability limit", choices=("implicit", "explicit"))
    tol: float = setting(1e-7, "equilibrium: max nodal force / (c0v0 size^2)", lo=0.0, hi=1.0, lo_open=True)
    max_iter: int = setting(0, "iterations per equilibrium solve (0: the method's default, MAX_ITER)", lo=0, hi=10**8)
    kernel: str = setting("auto", "element kernels: compiled (numba, loopgel/glsm/fastkernel.py) or numpy; auto: numba "
                          "where forces are the work (explicit dynamics, fire, explicit) and for Newton from 200 "
                          "elements when they are in numba's cache (scripts/setup.sh compiles them), numpy otherwise",
                          choices=("auto", "numpy", "numba"))
    linear: str = setting("auto", "Newton's linear solves: SuperLU (scipy), MUMPS or GMRES + GAMG (PETSc via "
                          "petsc4py); auto: SuperLU below 2000 free dofs, GAMG above (loopgel/glsm/linear.py)",
                          choices=("auto", "superlu", "mumps", "gamg"))


@dataclass(frozen=True)
class FemSettings(Settings):
    """The finite-element model (docs/fem.md)."""

    table: ClassVar[str] = "solver.fem"
    # linear = "auto" by size (loopgel/fem/problem.py linear_solver, measured there): GMRES + GAMG from
    # GAMG_MIN_DOFS[degree] global dofs on, below it MUMPS, or PETSc's own LU in serial below LU_MAX_DOFS
    GAMG_MIN_DOFS: ClassVar[dict[int, int]] = {1: 6000, 2: 6000}  # measured: docs/fem.md, fem/problem.py
    LU_MAX_DOFS: ClassVar[int] = 6000

    refine: int = setting(1, "every lattice element split into refine^3 hexahedra", lo=1, hi=8)
    degree: int = setting(1, "Lagrange degree of the displacement (Q1 or Q2)", choices=(1, 2))
    quadrature: int = setting(2, "quadrature degree (2: 2x2x2 Gauss; Q2 uses at least 4)", lo=2, hi=12)
    linear: str = setting("auto", "linear solver: LU (MUMPS; lu: PETSc's own, serial, MUMPS after a failure) or "
                          "GMRES + GAMG with rigid-body modes (MUMPS after a failed GAMG solve); auto: lu below "
                          "6000 dofs in serial, MUMPS below 6000 dofs under MPI, GAMG from there on "
                          "(fem.problem.GAMG_MIN_DOFS, LU_MAX_DOFS, docs/fem.md)",
                          choices=("auto", "mumps", "gamg", "lu"))
    pc_reuse: float = setting(1.5, "GMRES + GAMG: keep the GAMG preconditioner over Newton iterations and increments "
                              "until GMRES needs more than this x its fewest iterations per decade of residual "
                              "reduction since it was built; 0: a new one for every Jacobian (default 1.5, "
                              "docs/fem.md)",
                              lo=0.0, hi=1000.0)
    inexact: bool = setting(True, "GMRES + GAMG: inexact Newton, each step's GMRES tolerance from the residual "
                            "history (fem.problem.FORCING_*); false: ksp_rtol 1e-8 every step (default true, "
                            "docs/fem.md)")
    tol: float = setting(1e-9, "equilibrium: max nodal residual / (c0v0 h^2), h = size / (refine degree)",
                         lo=0.0, hi=1.0, lo_open=True)
    max_it: int = setting(30, "Newton iterations per solve", lo=1, hi=10000)
    kernel: str = setting("quadrature", "constitutive kernel: the numpy law at the quadrature points (fem/qkernel.py; "
                          "one compile for every scene) or the UFL energy (the tested reference)",
                          choices=("quadrature", "ufl"))
    petsc: str = setting("", "PETSc options for the FEM's solvers, e.g. \"-ksp_monitor -snes_rtol 1e-12\", given "
                         "without the solver's prefix (gel_); they win over loopgel's defaults; the command line's "
                         "--petsc adds to them; result.json's fem.petsc_options lists every option used")
    law: str = setting("auto", "the law at the quadrature points (kernel = quadrature): numpy on arrays, or the same "
                       "loopgel kernels compiled on scalars (numba, fem/qlaw.py: 2.5x per update at refine 1, none "
                       "from refine 2; 0.5 s to load per process); auto: numba below 8000 quadrature points per rank "
                       "where numba is installed and the law is in numba's cache (fem.qlaw.MAX_POINTS; default auto)",
                       choices=("auto", "numpy", "numba"))
