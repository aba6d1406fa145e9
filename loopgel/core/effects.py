"""Which physics a scene calls for.  Solvers build and compute only these terms."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Effects:
    """Effects a scene declares (``[effects]`` table).

    loops
        Chains store l Kuhn segments in loops that open with p_U (eqs. 6, 11, 23).
        Off: every material is a plain gel (l ignored, phi0 the plain value).
    kinetics
        p_U follows eq. (1) in time (needs ``dynamics``); off: steady state, eq. (6).
    finite_extensibility
        FJC chains, eq. (10); off: the Gaussian limit, eqs. (9)/(19).
    force
        Node sets carry total forces (``[[boundary.force]]``).
    dynamics
        Relaxational dynamics of eq. (15) in time; off: equilibrium at every protocol step.
    """

    loops: bool = True
    kinetics: bool = False
    finite_extensibility: bool = True
    force: bool = False
    dynamics: bool = False

    def to_dict(self) -> dict[str, bool]:
        return asdict(self)

    def names(self) -> list[str]:
        return [k for k, v in asdict(self).items() if v]
