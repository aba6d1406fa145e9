"""A paper statement as a check that can fail: the measured quantity, its margin, its control.

A :class:`Statement` names what the paper says, what is measured (``measure``, with units),
the test (the measured *effect* beyond a ``threshold`` by at least ``margin``) and, where the
statement is about a cause (loops, force), the control run without that cause:

* ``cause`` set: the effect is the value minus the control's value (``effect = "diff"``) or
  their ratio minus 1 (``"ratio"``), so a statement that holds just as well without its cause
  does not hold;
* ``cause`` None: the effect is the value itself; a control, if any, is shown beside it (and a
  statement that also holds in it says so in its reason).

Verdicts per solver (:func:`verdict`): ``holds``, ``does not hold``, ``failed`` (the solver did
not finish the sample: the reason is its message), ``not run`` (the solver refused the scene up
front, e.g. the FEM and loop kinetics: the reason is its message), ``n/a`` (nothing the scene can
measure).
The *spread* of a statement is the range of its effect over the solvers (discretisations) that
ran; where it exceeds the margin, the row says so: the margin does not cover the gap between the
discretisations there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

HOLDS, FAILS, FAILED, NOT_RUN, NA = "holds", "does not hold", "failed", "not run", "n/a"


@dataclass(frozen=True)
class Statement:
    key: str  # "fig5a.bends"
    figure: str  # "Fig. 5a-b"
    paper: str  # the paper's words (or a close paraphrase)
    measure: str  # what is computed, with units
    test: str  # ">", "<" or "within"
    threshold: float
    margin: float
    margin_why: str  # why this margin: tolerance, discretisation gap, the paper's rounding
    cause: str | None = None  # "loops", "force" or None
    effect: str = "value"  # "value" (no cause), "diff" or "ratio" (against the control)
    fmt: str = ".3g"  # number format of value, control and effect on the page
    unit: str = ""  # unit of the effect as shown
    known: str = ""  # a documented reason why it does not hold, shown when it does not

    def passes(self, e: float) -> bool:
        if not math.isfinite(e):
            return False
        if self.test == ">":
            return e > self.threshold + self.margin
        if self.test == "<":
            return e < self.threshold - self.margin
        if self.test == "within":
            return abs(e - self.threshold) <= self.margin
        raise ValueError(self.test)

    def effect_of(self, value: float, control: float | None) -> float:
        if self.effect == "value":
            return value
        if control is None or not math.isfinite(control):
            return float("nan")
        if self.effect == "diff":
            return value - control
        if self.effect == "ratio":
            return value / control - 1.0
        raise ValueError(self.effect)

    def criterion(self) -> str:
        """The test in words, e.g. 'effect > 0 + 0.5'."""
        what = {"value": "value", "diff": "value - control", "ratio": "value / control - 1"}[self.effect]
        m = format(self.margin, ".3g")
        t = format(self.threshold, ".3g")
        if self.test == "within":
            return f"|{what} - {t}| <= {m}"
        return f"{what} {self.test} {t} {'+' if self.test == '>' else '-'} {m}"

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "figure": self.figure, "paper": self.paper, "measure": self.measure,
                "test": self.test, "threshold": self.threshold, "margin": self.margin,
                "margin_why": self.margin_why, "cause": self.cause, "effect": self.effect,
                "criterion": self.criterion(), "unit": self.unit}


@dataclass
class Outcome:
    """One statement measured by one solver."""

    solver: str
    value: float | None = None
    control: float | None = None
    effect: float | None = None
    verdict: str = FAILED
    reason: str = ""
    detail: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"solver": self.solver, "value": _num(self.value), "control": _num(self.control),
                "effect": _num(self.effect), "verdict": self.verdict, "reason": self.reason,
                "detail": {k: _num(v) if isinstance(v, float) else v for k, v in self.detail.items()}}


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def verdict(st: Statement, solver: str, value: float | None, control: float | None = None, *,
            failure: str | None = None, not_run: bool = False, detail: dict[str, Any] | None = None) -> Outcome:
    """The outcome of ``st`` for ``solver``: ``failure`` (a solver message) makes it ``failed``
    (``not run`` with ``not_run``: the solver refused the scene); a cause without a control run
    (it failed) is ``failed`` too: the cause cannot be tested."""
    o = Outcome(solver, value, control, detail=dict(detail or {}))
    if failure:
        o.verdict, o.reason = (NOT_RUN if not_run else FAILED), failure
        return o
    if value is None:
        o.verdict, o.reason = NA, "nothing to measure"
        return o
    if st.effect != "value" and (control is None or not math.isfinite(control)):
        o.verdict, o.reason = FAILED, f"the control run without {st.cause} did not finish"
        return o
    o.effect = st.effect_of(value, control)
    ok = st.passes(o.effect)
    o.verdict = HOLDS if ok else FAILS
    if not ok:
        o.reason = _why_not(st, o.effect)
        if st.known:
            o.reason += "; " + st.known
    elif st.cause is None and control is not None and math.isfinite(control) and st.passes(control):
        o.reason = "holds in the control too (not caused by what the control removes)"
    return o


def _why_not(st: Statement, e: float) -> str:
    if not math.isfinite(e):
        return "the measurement is undefined here"
    f = st.fmt
    if st.test == "within":
        return f"{format(e, f)} is {format(abs(e - st.threshold), f)} from {format(st.threshold, f)} (margin " \
               f"{format(st.margin, f)})"
    side = "above" if st.test == ">" else "below"
    return f"{format(e, f)} is not {side} {format(st.threshold, f)} by the margin {format(st.margin, f)}"


def spread(outcomes: list[Outcome]) -> float | None:
    """Range of the effect over the solvers that measured it (None with fewer than two)."""
    e = [o.effect for o in outcomes if o.effect is not None and math.isfinite(o.effect)]
    return float(max(e) - min(e)) if len(e) >= 2 else None
