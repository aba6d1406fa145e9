"""The gallery's force plot (issue 25): one legend under the panels (off the curves), a few ticks
per axis, units on every axis label."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from loopgel.compare.gallery import force
from loopgel.compare.gallery.sample import Sample
from loopgel.core.contract import StepRecord


def test_force_plot_legend_below_the_axes_and_units(monkeypatch):
    figs = []
    monkeypatch.setattr("loopgel.compare.gallery.force.figure_bytes", lambda fig: figs.append(fig) or b"png")
    recs = [StepRecord(0, "time_step", 30.0, 1e-3 * k, 1e4 * k, 0.0, 3, 1e-10, "newton", chain_extension=0.5 + 0.04 * k)
            for k in range(12)]
    run = SimpleNamespace(ok=True, sol=SimpleNamespace(records=recs, rupture=SimpleNamespace(time=1.1e5, force=0.011)),
                          scene=SimpleNamespace(rupture_x=0.99))
    s = Sample("fig11", "t", [])
    force._force_plot(s, {30.0: {"glsm": run}, 20.0: {"glsm": run}})
    assert s.images[-1] == ("force and chain extension against time", b"png")
    fig = figs[0]
    assert len(fig.legends) == 1 and not any(ax.get_legend() for ax in fig.axes)  # one legend, on no axes
    renderer = fig.canvas.get_renderer()
    leg = fig.legends[0].get_window_extent(renderer)
    assert all(leg.y1 <= ax.get_window_extent(renderer).y0 for ax in fig.axes)  # under every panel
    for ax in fig.axes:
        for label in (ax.get_ylabel(), *([ax.get_xlabel()] if ax.get_xlabel() else [])):
            assert "[" in label and "]" in label, label  # units
        assert len(ax.get_xticks()) <= 7 and len(ax.get_yticks()) <= 7
    assert np.isfinite(leg.width)
