"""Model parameters (section II.C of the paper, corrected as in docs/model.md).

Frozen dataclasses with range checks: an impossible value raises
:class:`~loopgel.core.errors.ParameterError` naming the parameter.

Defaults: phi0 = 0.129, c0 v0 = 5.4e-4, n = 4, chi1 = 0.518, h = -1246.0,
s = -4.717 (the paper prints +4.717; docs/model.md section 2), kB = 1.3807, T0 = 273.15,
gamma0/b = 2.15, Lambda0 = 100.  K = k_f0/k_r0 is not in the paper; the default
DEFAULT_K is chosen in ``docs/choice-of-K.md`` (script ``docs/choose_K.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from loopgel.core.errors import ParameterError

# Chosen in docs/choice-of-K.md: the majority of the loops (n = 4, l = 5) closed at
# 30 C, phi ~= 0.105 there (Fig. 5 caption), jumps for l = 3, 4, 5 in Fig. 4 on cooling.
DEFAULT_K = 1.0e6


@dataclass(frozen=True)
class Material:
    """One gel material: a chain population of n Kuhn segments with loops of l segments.

    ``phi0`` is the as-prepared volume fraction of the *plain* gel; a loop gel has
    ``phi0_eff = phi0 (1 + l/n)`` (section II.C) and the same c0 v0.
    """

    n: float = 4.0
    l: float = 0.0  # noqa: E741  (the paper's symbol)
    phi0: float = 0.129
    c0v0: float = 5.4e-4
    chi1: float = 0.518
    h: float = -1246.0
    s: float = -4.717
    kB: float = 1.3807
    T0: float = 273.15
    gamma0: float = 2.15
    b: float = 1.0
    K: float = DEFAULT_K
    kr0: float = 1.0e-2
    Lambda0: float = 100.0

    def __post_init__(self) -> None:
        checks: list[tuple[str, bool, str]] = [
            ("n", self.n > 1.0, "must be > 1 (n <= 1 segments: fully extended in the reference state)"),
            ("l", self.l >= 0.0, "must be >= 0"),
            ("phi0", 0.0 < self.phi0 < 1.0, "must lie in (0, 1)"),
            ("c0v0", self.c0v0 > 0.0, "must be > 0"),
            ("kB", self.kB > 0.0, "must be > 0"),
            ("T0", self.T0 > 0.0, "must be > 0"),
            ("gamma0", self.gamma0 >= 0.0, "must be >= 0"),
            ("b", self.b > 0.0, "must be > 0"),
            ("K", self.K > 0.0, "must be > 0 (K = k_f0/k_r0)"),
            ("kr0", self.kr0 > 0.0, "must be > 0"),
            ("Lambda0", self.Lambda0 > 0.0, "must be > 0"),
        ]
        for name, ok, why in checks:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ParameterError(f"parameter {name} = {value!r}: must be a finite number")
            if not ok:
                raise ParameterError(f"parameter {name} = {value!r}: {why}")
        if self.phi0_eff >= 1.0:
            raise ParameterError(
                f"parameter phi0 (1 + l/n) = {self.phi0_eff:.4g}: the loop gel's polymer volume fraction must be < 1"
            )

    @property
    def has_loops(self) -> bool:
        return self.l > 0.0

    @property
    def phi0_eff(self) -> float:
        """As-prepared polymer fraction, phi0 (1 + l/n) (section II.C)."""
        return self.phi0 * (1.0 + self.l / self.n)

    def without_loops(self) -> Material:
        """The same material with the loop length set to zero (effect 'loops' off)."""
        return replace(self, l=0.0)

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    def chi0(self, T_celsius):
        """chi0(T) = (h - Tk s)/(kB Tk), Tk = T + T0 (section II.C, s < 0)."""
        Tk = T_celsius + self.T0
        return (self.h - Tk * self.s) / (self.kB * Tk)


PLAIN = Material()
LOOP5 = Material(l=5.0)
