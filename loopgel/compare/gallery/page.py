"""The gallery's outputs: index.html (pictures embedded) and gallery.json."""

from __future__ import annotations

import base64
import html
import math
import os
from typing import Any

from loopgel.compare.gallery.checks import FAILED, FAILS, HOLDS, NA, NOT_RUN, spread
from loopgel.compare.gallery.runs import LABELS
from loopgel.compare.gallery.sample import Sample

_COLOURS = {HOLDS: "#d9f2d9", FAILS: "#f8d7d7", FAILED: "#f3e2c0", NOT_RUN: "#dde6f3", NA: "#e6e6e6"}
_CSS = """
body{font-family:sans-serif;max-width:1400px;margin:auto;padding:0 12px;font-size:14px}
table{border-collapse:collapse;margin:6px 0}
td,th{border:1px solid #bbb;padding:4px 7px;vertical-align:top}
th{background:#eee}
td.num{text-align:right;white-space:nowrap}
.small{font-size:12px;color:#444}
.imgs{display:flex;flex-wrap:wrap;gap:4px}
figure{margin:0}
figcaption{font-size:11px;color:#555;text-align:center}
"""


def _fmt(v: float | None, f: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    out = format(v, f)
    if out.startswith("-") and not any(c in "123456789" for c in out.split("e")[0]):
        out = out[1:]  # -0.0000: a tiny negative rounded to zero shows as 0.0000
    return out


def _img(cap: str, png: bytes, width: int | None = None) -> str:
    w = f' width="{width}"' if width else ""
    return (f'<figure><img alt="{html.escape(cap)}"{w} src="data:image/png;base64,'
            f'{base64.b64encode(png).decode()}"/><figcaption>{html.escape(cap)}</figcaption></figure>')


def _cell(st, o) -> str:
    f = st.fmt
    bg = _COLOURS.get(o.verdict, "#fff")
    lines = []
    if o.verdict in (HOLDS, FAILS):
        lines.append(f"value {_fmt(o.value, f)}")
        if o.control is not None:
            lines.append(f"control {_fmt(o.control, f)}")
        if st.effect != "value":
            lines.append(f"effect {_fmt(o.effect, f)}{(' ' + st.unit) if st.unit else ''}")
    lines.append(f"<b>{html.escape(o.verdict)}</b>")
    if o.reason:
        lines.append(f"<span class='small'>{html.escape(o.reason)}</span>")
    return f"<td style='background:{bg}'>" + "<br>".join(lines) + "</td>"


def statements_table(s: Sample, variants: tuple[str, ...]) -> str:
    head = ("<tr><th>paper statement</th><th>measured, test, margin</th>"
            + "".join(f"<th>{html.escape(LABELS[v])}</th>" for v in variants) + "<th>holds</th></tr>")
    body = []
    for st, outs in s.rows:
        by = {o.solver: o for o in outs}
        sp = spread(outs)
        crit = (f"{html.escape(st.measure)}<br><b>{html.escape(st.criterion())}</b>"
                f"<br><span class='small'>margin: {html.escape(st.margin_why)}</span>")
        if sp is not None:
            crit += f"<br><span class='small'>spread over the solvers: {_fmt(sp, st.fmt)}"
            crit += " (exceeds the margin)" if sp > st.margin and st.margin > 0 else ""
            crit += "</span>"
        cells = "".join(_cell(st, by[v]) if v in by else "<td>-</td>" for v in variants)
        summary = ", ".join(f"{LABELS[v]}: {by[v].verdict}" for v in variants if v in by)
        ok = overall([by[v].verdict for v in variants if v in by])
        bg = {"yes": _COLOURS[HOLDS], "no": _COLOURS[FAILS]}.get(ok, _COLOURS[NA])
        body.append(f"<tr><td><i>{html.escape(st.figure)}</i>: {html.escape(st.paper)}</td><td>{crit}</td>"
                    f"{cells}<td style='background:{bg}'>"
                    f"<b>{ok}</b><br><span class='small'>{html.escape(summary)}</span></td></tr>")
    return "<table>" + head + "".join(body) + "</table>"


def overall(verdicts: list[str]) -> str:
    """The "holds" column: "yes" when every solver that ran holds and at least one did and none
    failed; "yes where run" when some solvers did not run (refused the scene); "n/a" when there
    is nothing to measure; "no" otherwise (a solver that does not hold or failed)."""
    ran = [q for q in verdicts if q != NOT_RUN]
    if ran and all(q == NA for q in ran):
        return "n/a"
    if ran and all(q == HOLDS for q in ran):
        return "yes" if len(ran) == len(verdicts) else "yes where run"
    return "no"


def runs_table(samples: list[Sample], variants: tuple[str, ...]) -> str:
    """Every scene of the gallery by every solver: status, time."""
    rows: dict[str, dict[str, Any]] = {}
    for s in samples:
        for r in s.runs:
            if "(control" in r.scene.name or ", " in r.scene.name and "=" in r.scene.name:
                continue
            rows.setdefault(r.scene.name, {})
            if r.variant not in rows[r.scene.name] or not rows[r.scene.name][r.variant].cached:
                rows[r.scene.name].setdefault(r.variant, r)
    head = "<tr><th>scene</th>" + "".join(f"<th>{html.escape(LABELS[v])}</th>" for v in variants) + "</tr>"
    body = []
    for name in sorted(rows):
        cells = []
        for v in variants:
            r = rows[name].get(v)
            if r is None:
                cells.append("<td>not run</td>")
                continue
            if r.ok:
                dofs = r.sol.info.get("dofs")
                txt = (f"ok, {r.wall_s:.0f} s (cpu {r.cpu_s:.0f} s)" if not r.cached else "ok (same run as above)")
                if dofs:
                    txt += f", {dofs} dofs"
                if r.sol.rupture is not None:
                    txt += f", rupture at F = {r.sol.rupture.force:.5g}"
                cells.append(f"<td style='background:{_COLOURS[HOLDS]}'>{txt}</td>")
            else:
                what = NOT_RUN if r.not_run else FAILED
                cells.append(f"<td style='background:{_COLOURS[what]}'><b>{what}</b><br>"
                             f"<span class='small'>{html.escape(r.failure or '')[:400]}</span></td>")
        body.append(f"<tr><td>{html.escape(name)}</td>{''.join(cells)}</tr>")
    return "<table>" + head + "".join(body) + "</table>"


def html_page(samples: list[Sample], meta: dict[str, Any]) -> str:
    variants = tuple(meta["solvers"])
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>loopgel gallery</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>loopgel gallery{' (quick)' if meta['quick'] else ''}</h1>",
        "<p>Every sample of the paper, solved by "
        + ", ".join(html.escape(LABELS[v]) for v in variants)
        + ". Each statement of the paper is a test of a measured effect against a stated margin; "
        "where it is about a cause (loops, force, holes) the effect is measured against a control run "
        "without that cause (the same scene with every material's l = 0, without force, or without holes). "
        "Lengths in lattice spacings, V/V0 the volume over the as-prepared volume, F in F0 = c0v0 size^2. "
        "Colours: <span style='background:#d9f2d9'>holds</span> "
        "<span style='background:#f8d7d7'>does not hold</span> "
        "<span style='background:#f3e2c0'>the solver failed</span> "
        "<span style='background:#dde6f3'>not run (the solver refuses the scene; reason given)</span>. "
        "Measurements: loopgel/compare/measures.py; statements and margins: loopgel/compare/gallery/.</p>",
        f"<p class='small'>{html.escape(meta['settings_text'])}</p>",
        f"<p class='small'>wall time {meta['wall_s']:.0f} s, cpu {meta['cpu_s']:.0f} s; load average at the start "
        f"{meta['load_start']}, at the end {meta['load_end']}"
        + (f"; {meta['reused_runs']} solves reused from OUT/runs/ (their own times in the table below; the "
           f"solves took {meta['solve_wall_s']:.0f} s in all)" if meta.get("reused_runs") else "") + ".</p>",
        "<h2>Scenes and solvers</h2>",
        runs_table(samples, variants),
        "<h2>Summary</h2>",
        summary_table(samples, variants),
    ]
    for s in samples:
        parts.append(f"<h2 id='{s.key}'>{html.escape(s.title)}</h2>")
        parts.append("<div class='imgs'>" + "".join(_img(c, p) for c, p in s.images if p) + "</div>")
        for n in s.notes:
            parts.append(f"<p><i>{html.escape(n)}</i></p>")
        if s.rows:
            parts.append(statements_table(s, variants))
        parts.append(f"<p class='small'>wall time {s.wall_s:.1f} s (cpu {s.cpu_s:.1f} s)</p>")
    parts.append("</body></html>")
    return "\n".join(parts)


def summary_table(samples: list[Sample], variants: tuple[str, ...]) -> str:
    head = ("<tr><th>statement</th>" + "".join(f"<th>{html.escape(LABELS[v])}</th>" for v in variants)
            + "</tr>")
    body = []
    for s in samples:
        for st, outs in s.rows:
            by = {o.solver: o for o in outs}
            cells = "".join(
                f"<td style='background:{_COLOURS.get(by[v].verdict, '#fff')}'>{html.escape(by[v].verdict)}"
                + (f" ({_fmt(by[v].effect, st.fmt)})" if by[v].effect is not None else "") + "</td>"
                if v in by else "<td>-</td>" for v in variants)
            body.append(f"<tr><td><a href='#{s.key}'>{html.escape(st.key)}</a>: {html.escape(st.paper[:90])}"
                        f"{'...' if len(st.paper) > 90 else ''}</td>{cells}</tr>")
    return "<table>" + head + "".join(body) + "</table>"


def json_data(samples: list[Sample], meta: dict[str, Any], runs: list) -> dict[str, Any]:
    """gallery.json: every scene with every solver, every statement with value, margin, control, verdict."""
    scenes: dict[str, dict[str, Any]] = {}
    for r in runs:
        d = scenes.setdefault(r.scene.name, {})
        if r.variant not in d or d[r.variant]["status"] != "ok" and r.ok:
            d[r.variant] = r.summary()
    statements = []
    for s in samples:
        for st, outs in s.rows:
            sp = spread(outs)
            statements.append({**st.to_dict(), "sample": s.key, "spread": sp,
                               "outcomes": {o.solver: o.to_dict() for o in outs}})
    return {"quick": meta["quick"], "solvers": list(meta["solvers"]), "labels": {v: LABELS[v] for v in meta["solvers"]},
            "settings": meta["settings"], "wall_s": meta["wall_s"], "cpu_s": meta["cpu_s"],
            "load_start": meta["load_start"], "load_end": meta["load_end"],
            "reused_runs": meta.get("reused_runs", 0), "solver_code": meta.get("solver_code"),
            "solve_wall_s": meta.get("solve_wall_s"),
            "scenes": scenes, "statements": statements,
            "samples": [s.to_dict() for s in samples]}


def load_average() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []
