"""One section of the gallery page: a figure of the paper, its scenes, runs, statements, pictures."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from loopgel.compare.gallery.checks import Outcome, Statement, spread, verdict
from loopgel.compare.gallery.runs import LABELS, Run, RunFailed, Runner
from loopgel.compare.metrics import element_fields_from_positions
from loopgel.compare.render import common_frame, render_many


@dataclass
class Sample:
    key: str  # "fig5a"
    title: str
    scenes: list[str]
    rows: list[tuple[Statement, list[Outcome]]] = field(default_factory=list)
    runs: list[Run] = field(default_factory=list)
    images: list[tuple[str, bytes | None]] = field(default_factory=list)  # (caption, png)
    # renders waiting for the one render worker of the gallery: (index into images, (x, cells, options))
    jobs: list[tuple[int, tuple]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    cpu_s: float = 0.0

    def assess(self, st: Statement, variants: tuple[str, ...],
               measure: Callable[[str], tuple[float | None, float | None, dict[str, Any]]]) -> list[Outcome]:
        """Measure ``st`` for every solver variant: ``measure(variant)`` returns (value, control,
        detail) or raises RunFailed (a solve it needs did not finish)."""
        outs = []
        for v in variants:
            try:
                value, control, detail = measure(v)
                outs.append(verdict(st, v, value, control, detail=detail))
            except RunFailed as e:
                outs.append(verdict(st, v, None, failure=str(e), not_run=e.not_run))
        self.rows.append((st, outs))
        return outs

    def to_dict(self) -> dict[str, Any]:
        rows = []
        for st, outs in self.rows:
            sp = spread(outs)
            rows.append({**st.to_dict(), "spread": sp, "spread_exceeds_margin": bool(sp is not None
                                                                                    and sp > st.margin),
                         "outcomes": [o.to_dict() for o in outs]})
        return {"key": self.key, "title": self.title, "scenes": self.scenes, "statements": rows,
                "runs": [r.summary() for r in self.runs], "notes": self.notes, "wall_s": self.wall_s,
                "cpu_s": self.cpu_s}


class Context:
    """What a figure's maker gets: the runner (its variants) and picture helpers."""

    def __init__(self, runner: Runner) -> None:
        self.r = runner

    @property
    def variants(self) -> tuple[str, ...]:
        return self.r.variants

    def run(self, s: Sample, variant: str, scene) -> Run:
        run = self.r.run(variant, scene)
        if run not in s.runs:
            s.runs.append(run)
        return run

    def runs(self, s: Sample, scene) -> dict[str, Run]:
        """``scene`` by every variant."""
        return {v: self.run(s, v, scene) for v in self.variants}


# --- pictures ---------------------------------------------------------------------------------

def _time_label(t: float | None) -> str:
    """', t = 668485' in a picture title (plain digits, not 6.685e+05); nothing for a static state."""
    if not t:
        return ""
    return f", t = {t:.0f}" if t >= 1e4 else f", t = {t:.4g}"


def pictures(s: Sample, start: Run | None, ends: dict[str, Run], *, what: str = "", views=("iso",),
             size=(380, 270)) -> None:
    """Start state (materials) and the end state of every variant that finished (phi, one colour
    range for all), in ``views`` ("iso", "xz" side view, "xy" top view), queued for
    :func:`render_all` (one render worker for the whole gallery)."""
    jobs, caps = [], []
    tag = f" ({what})" if what else ""
    ok = {v: r for v, r in ends.items() if r.ok}
    if start is None:  # the gLSM not among the variants: the start state of the first that finished
        start = next(iter(ok.values()), None)
    if start is not None and start.ok:
        lat = start.lat
        names = lat.scene.material_names
        for view in views:
            jobs.append((lat.X, lat.cells, {"cell_scalars": lat.cell_mat.astype(float), "label": "material",
                                            "title": f"start, T = {lat.scene.T_init:g} C{tag}", "size": size,
                                            "view": view, "categories": list(names)}))
            caps.append(f"start{tag}, {view}")
    phis = {v: element_fields_from_positions(r.lat, r.x, r.fields["pU"])["phi"] for v, r in ok.items()}
    if phis:
        lo = min(float(p.min()) for p in phis.values())
        hi = max(float(p.max()) for p in phis.values())
        if hi - lo < 1e-3 * hi:  # a homogeneous state: show it as one colour, not its round-off pattern
            lo, hi = 0.98 * lo, 1.02 * hi
        for v, r in ok.items():
            fin = r.sol.final
            for view in views:
                jobs.append((r.x, r.lat.cells, {"cell_scalars": phis[v], "label": "phi", "clim": (lo, hi),
                                                "title": f"{LABELS[v]}: T = {fin.T:g} C"
                                                         + _time_label(fin.time) + tag,
                                                "size": size, "view": view}))
                caps.append(f"{LABELS[v]} end{tag}, {view}")
    for cap, job in zip(caps, jobs):
        s.jobs.append((len(s.images), job))
        s.images.append((cap, None))


def render_all(samples: list[Sample]) -> None:
    """Render every queued picture of ``samples`` in one child process (compare.render)."""
    for s in samples:  # one camera and one scale bar for the pictures of a figure, per view
        views = {job[2].get("view", "iso") for _, job in s.jobs}
        for view in views:
            mine = [job for _, job in s.jobs if job[2].get("view", "iso") == view]
            frame, bar = common_frame([x for x, _, _ in mine])
            for _, _, kw in mine:
                kw.setdefault("frame", frame)
                kw.setdefault("scale_bar", bar)
    queue = [(s, i, job) for s in samples for i, job in s.jobs]
    if not queue:
        return
    pngs = render_many([job for _, _, job in queue])
    for (s, i, _), png in zip(queue, pngs):
        s.images[i] = (s.images[i][0], png)
    for s in samples:
        s.jobs.clear()
