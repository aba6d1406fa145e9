"""Figs. 10 and 11: loops opened by a force.

Fig. 10: a 10x10x2 sheet with a loop pattern in the top layer pulled with F = 80 at 30 C.
Controls: the same sheet without force (the stress-free state at 30 C) and the same sheet
pulled without loops (a plain sheet, symmetric through its thickness: it stays flat).

Fig. 11: a 7x7x2 bilayer (loops at the bottom) under a force ramp (force_rate per unit time)
until a chain reaches protocol.rupture_x, at 30 C and 33.5 C.  Controls: the same bilayer
without force held at the same temperature for the time the ramp took (the stress-free state:
the gel is already swollen at 30 C and collapsed at 33.5 C).  "Degree of swelling" is V/V0,
the volume over the as-prepared volume (phi0_eff / phi).
"""

from __future__ import annotations

import numpy as np

from loopgel.compare import measures as ms
from loopgel.compare.gallery.checks import Statement
from loopgel.compare.gallery.runs import LABELS, RunFailed, load, without_force, without_loops
from loopgel.compare.gallery.sample import Context, Sample, pictures
from loopgel.compare.render import figure_bytes

FIG10_UNFOLD = Statement(
    "fig10.unfold", "Fig. 10",
    "as the force starts to stretch the gel, the probability of unfolding increases and the elements with "
    "loops unfold",
    "mean p_U of the loop elements with the force, against the control without force (30 C: p_U = 0.045)",
    ">", 0.0, 0.1,
    "0.1 in p_U: above the spread between the discretisations",
    cause="force", effect="diff", fmt=".3f")
FIG10_SWELL = Statement(
    "fig10.swelling_difference", "Fig. 10",
    "this causes a difference in swelling between elements with and without loops",
    "V/V0 of the top layer's loop elements / V/V0 of its plain elements, with the force minus without",
    ">", 0.0, 0.05,
    "0.05 in the ratio of volumes: above the spread between the discretisations",
    cause="force", effect="diff", fmt=".3f")
FIG10_CURVE = Statement(
    "fig10.curves", "Fig. 10b-c",
    "the two layers show different curvatures: the loops with the force transform the flat sheet into a "
    "curved structure",
    "range of the mid-surface height (lattice spacings; 0 for a flat sheet of any thickness) with loops, "
    "against the control pulled without loops",
    ">", 0.0, 0.1,
    "0.1 lattice spacings, above the spread between the discretisations",
    cause="loops", effect="diff", fmt=".3f")

FIG11_RUPTURE = {T: Statement(
    f"fig11{ab}.rupture", f"Fig. 11{ab}",
    f"the force ramp at {T:g} C ends in rupture (the final configuration before rupture is shown)",
    f"force factor F at which a chain reaches rupture_x ({'located in the time step'}), F0 = c0v0 size^2",
    ">", 0.0, 0.0,
    "a rupture either is located (x within rupture_xtol of rupture_x) or not",
    fmt=".5g") for T, ab in ((30.0, "a"), (33.5, "b"))}
FIG11_SWELL30 = Statement(
    "fig11a.swelling", "Fig. 11a",
    "the degree of swelling is very high for the sample below the critical temperature (30 C)",
    "V/V0 of the whole sample at rupture / V/V0 of the control without force at 30 C - 1",
    ">", 0.0, 0.1,
    "10 % of the volume: the force's part of the swelling must be more than a small change",
    cause="force", effect="ratio", fmt=".3f", known=(
        "near full extension the stiffening chains pull the lateral stretches in: the force swells the "
        "bilayer on the way (gLSM: V/V0 3.08 at F = 50, control 2.09) and deswells it before rupture "
        "(1.60); a homogeneous gel alike (docs/fig11_swelling.py)"))
FIG11_HIGHER = Statement(
    "fig11.higher_at_30", "Fig. 11a-b",
    "the degree of swelling is very high at 30 C, lower above the critical temperature (33.5 C)",
    "V/V0 at rupture at 30 C / V/V0 at rupture at 33.5 C - 1 (control: the same without force)",
    ">", 0.0, 0.1,
    "10 %: far above the spread between the discretisations",
    fmt=".3f")
FIG11_SWELL33 = Statement(
    "fig11b.swelling", "Fig. 11b",
    "even above the critical temperature, at 33.5 C, the sample swells due to unfolding the loops by the "
    "applied force",
    "V/V0 of the whole sample at rupture / V/V0 of the control without force at 33.5 C - 1",
    ">", 0.0, 0.1,
    "10 % of the volume, as at 30 C",
    cause="force", effect="ratio", fmt=".3f", known=(
        "as at 30 C: the force swells the bilayer on the way (gLSM: V/V0 1.68 at F = 100, control "
        "0.66) and deswells it before rupture (0.61), the plain layer most (docs/fig11_swelling.py)"))
FIG11_UNFOLD33 = Statement(
    "fig11b.unfold", "Fig. 11b",
    "(at 33.5 C) ... due to unfolding the loops by the applied force",
    "mean p_U of the loop layer at rupture, against the control without force at 33.5 C",
    ">", 0.0, 0.1,
    "0.1 in p_U, as in Fig. 10",
    cause="force", effect="diff", fmt=".3f")
FIG11_LAYER33 = Statement(
    "fig11b.loop_layer", "Fig. 11b",
    "the loop-containing bottom layer is swollen relative to the (plain) layer in the presence of force "
    "at 33.5 C",
    "V/V0 of the loop layer / V/V0 of the plain layer at rupture, minus the same ratio in the control "
    "without force",
    ">", 0.0, 0.05,
    "0.05 in the ratio of volumes, as in Fig. 10",
    cause="force", effect="diff", fmt=".3f")


def _loops(run):
    return run.lat.cell_mat == run.scene.material_names.index("loops")


def fig10(c: Context) -> Sample:
    s = Sample("fig10", "Fig. 10: 10x10x2 sheet, a loop pattern in the top layer, pulled with F = 80 at 30 C",
               ["fig10_force_pattern"])
    main = c.runs(s, load("fig10_force_pattern"))
    free = c.runs(s, without_force("fig10_force_pattern"))
    plain = c.runs(s, without_loops("fig10_force_pattern"))

    def unfold(v):
        a, b = main[v].need(), free[v].need()
        return float(np.mean(a.fields["pU"][_loops(a)])), float(np.mean(b.fields["pU"][_loops(b)])), {}

    def swell_ratio(run):
        top = run.lat.cell_ijk[:, 2] == run.scene.shape[2] - 1
        lo = _loops(run)
        return (ms.volume_ratio(run.lat, run.fields["phi"], top & lo)
                / ms.volume_ratio(run.lat, run.fields["phi"], top & ~lo))

    def swell(v):
        a, b = main[v].need(), free[v].need()
        return swell_ratio(a), swell_ratio(b), {}

    def curve(v):
        a, b = main[v].need(), plain[v].need()
        return ms.mid_surface_range(a.lat, a.x), ms.mid_surface_range(b.lat, b.x), {
            "delta_z": float(np.ptp(a.x[:, 2])), "bending_x": ms.bending_angle(a.lat, a.x, 0),
            "bending_y": ms.bending_angle(a.lat, a.x, 1)}

    s.assess(FIG10_UNFOLD, c.variants, unfold)
    s.assess(FIG10_SWELL, c.variants, swell)
    s.assess(FIG10_CURVE, c.variants, curve)
    pictures(s, main.get("glsm"), main, views=("iso", "xy"))
    return s


def _state(run) -> dict[str, float]:
    lo = _loops(run)
    phi = run.fields["phi"]
    return {"V": ms.volume_ratio(run.lat, phi), "V_loops": ms.volume_ratio(run.lat, phi, lo),
            "V_plain": ms.volume_ratio(run.lat, phi, ~lo), "pU_loops": float(np.mean(run.fields["pU"][lo]))}


def fig11(c: Context) -> Sample:
    s = Sample("fig11", "Fig. 11: 7x7x2 bilayer (loops at the bottom) under a force ramp to rupture at 30 C "
               "and 33.5 C", ["fig11a_force_ramp", "fig11b_force_ramp"])
    names = {30.0: "fig11a_force_ramp", 33.5: "fig11b_force_ramp"}
    ramp = {T: c.runs(s, load(n)) for T, n in names.items()}
    ctrl: dict[float, dict] = {T: {} for T in names}
    for T, n in names.items():
        for v in c.variants:
            r = ramp[T][v]
            if r.ok and r.sol.rupture is not None:
                ctrl[T][v] = c.run(s, v, without_force(n, r.sol.rupture.time))

    def pair(T, v):
        a = ramp[T][v].need()
        if a.sol.rupture is None:
            raise RunFailed(f"{LABELS[v]}: the ramp at {T:g} C ended without a rupture")
        if v not in ctrl[T]:
            raise RunFailed(f"{LABELS[v]}: no control at {T:g} C")
        return _state(a), _state(ctrl[T][v].need())

    def rupture(T):
        def f(v):
            a = ramp[T][v].need()
            if a.sol.rupture is None:
                return float("nan"), None, {"end_force": a.sol.final.force}
            rp = a.sol.rupture
            return rp.force, None, {"time": rp.time, "chain_extension": rp.chain_extension}
        return f

    def swelling(T):
        def f(v):
            a, b = pair(T, v)
            return a["V"], b["V"], {"V_loops": a["V_loops"], "V_plain": a["V_plain"]}
        return f

    def higher(v):
        a30, b30 = pair(30.0, v)
        a33, b33 = pair(33.5, v)
        return a30["V"] / a33["V"] - 1.0, b30["V"] / b33["V"] - 1.0, {
            "V_30": a30["V"], "V_33.5": a33["V"], "V_30_control": b30["V"], "V_33.5_control": b33["V"]}

    def unfold(v):
        a, b = pair(33.5, v)
        return a["pU_loops"], b["pU_loops"], {}

    def layer(v):
        a, b = pair(33.5, v)
        return a["V_loops"] / a["V_plain"], b["V_loops"] / b["V_plain"], {
            "V_loops": a["V_loops"], "V_plain": a["V_plain"], "V_loops_control": b["V_loops"],
            "V_plain_control": b["V_plain"]}

    s.assess(FIG11_RUPTURE[30.0], c.variants, rupture(30.0))
    s.assess(FIG11_RUPTURE[33.5], c.variants, rupture(33.5))
    s.assess(FIG11_SWELL30, c.variants, swelling(30.0))
    s.assess(FIG11_HIGHER, c.variants, higher)
    s.assess(FIG11_SWELL33, c.variants, swelling(33.5))
    s.assess(FIG11_UNFOLD33, c.variants, unfold)
    s.assess(FIG11_LAYER33, c.variants, layer)
    for T in names:
        pictures(s, ramp[T].get("glsm"), ramp[T], what=f"{T:g} C")
    _force_plot(s, ramp)
    return s


def _force_plot(s: Sample, ramp: dict[float, dict]) -> None:
    """The force factor and the largest chain extension against time, up to the rupture."""
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib

    matplotlib.use("Agg")
    # lazy: start-up time (matplotlib loads only when a figure is drawn)
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
    styles = {"glsm": "-", "fem1": "--", "fem2": ":"}
    handles: dict[str, object] = {}
    for ax, (T, runs) in zip(axes, ramp.items()):
        ax2 = ax.twinx()
        for v, r in runs.items():
            if not r.ok:
                continue
            rec = [q for q in r.sol.records if q.kind in ("time_step", "rupture")]
            t = np.array([q.time for q in rec])
            (h,) = ax.plot(t, [q.force for q in rec], styles[v], color="C0", label=f"F, {LABELS[v]}")
            handles.setdefault(h.get_label(), h)
            (h,) = ax2.plot(t, [q.chain_extension for q in rec], styles[v], color="C3", label=f"x, {LABELS[v]}")
            handles.setdefault(h.get_label(), h)
            if r.sol.rupture is not None:
                (h,) = ax.plot([r.sol.rupture.time], [r.sol.rupture.force], "o", color="C0", mfc="none",
                               label="rupture")
                handles.setdefault("rupture", h)
        ax.set_xlabel("time t [the kinetics' time unit, docs/model.md]")
        ax.set_ylabel("force factor F [F0 = c0v0 size^2]", color="C0")
        ax2.set_ylabel("largest chain extension x [R / (N b), 1 = full]", color="C3")
        ax2.axhline(r.scene.rupture_x if runs else 0.99, color="C3", lw=0.6, alpha=0.5)
        ax.set_title(f"{T:g} C: force ramp to rupture")
        for a in (ax, ax2):  # a few readable ticks; large or small numbers with one shared power of ten
            for axis in (a.xaxis, a.yaxis):
                axis.set_major_locator(MaxNLocator(5))
                fmt = ScalarFormatter(useMathText=True)
                fmt.set_powerlimits((-3, 4))
                axis.set_major_formatter(fmt)
        ax.grid(alpha=0.3)
    # one legend for both panels, under them: never over a curve
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(len(handles), 4), fontsize=8,
               frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    s.images.append(("force and chain extension against time", figure_bytes(fig)))
