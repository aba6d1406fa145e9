"""``loopgel study accuracy``: what accuracy costs in time, for every solver knob.

Every point (a solver and its settings: FEM degree, refinement, linear solver, Newton
tolerance, quadrature, kernel, MPI ranks; gLSM mode, lattice refinement, tolerance, linear
solver) is run ``repeats`` times on the same scene; its **solve time** (wall time minus the
FFCx compile, which the FEM reports separately) is reported as min and median over the
repeats, the compile time on its own (a warm-started point, :func:`warm_start`, adds its
coarse levels' walks to its solve time).  Its errors are measured against a **reference
extrapolated beyond every point** (:func:`reference`): Richardson extrapolation
(loopgel/compare/richardson.py) of Delta z = max z - min z and of the node positions at the lattice
nodes from FEM Q1 (k = 1 .. 4) and Q2 (k = 1, 2, 3; the finest levels warm-started, plan
``q2ref``), the finest three levels of each:

* A = Q1 three-level extrapolation, rate fitted;
* B = Q2 three-level extrapolation, rate p2 fitted (with two Q2 levels: the rate bracket [3, 4]);
  B(p2 - 1/2), B(p2 + 1/2) = its finest two levels extrapolated at the neighbouring rates;
* reference = B; its error estimate = max(|A - B|, |B(p2 - 1/2) - B(p2 + 1/2)| / 2) (two
  independent extrapolations that must agree within it, and B's sensitivity to its rate).

Errors: ``err_dz`` = |Delta z - Delta z_ref| / Delta z_ref, ``err_rms`` = node RMS distance to
the reference positions / sample size.  An error below the reference's own error estimate is
not resolved (marked in the tables).  The gLSM is refined as a finer lattice of the same
sample (loopgel/compare/study_scene.py) and its limit extrapolated the same way: does the published
model converge to the continuum, i.e. to the FEM's reference?

Points are run in-process (1 rank) or under ``mpirun -n R`` (``python -m loopgel.compare.study point
...``, the same code).  Every point's record is kept in ``OUT/runs/<key>.json`` and reused by a
later run (``--resume``), so a study can be run in pieces.  Output: ``study.csv``,
``study.json`` (reference, fits, rows, the cheapest setting per target), ``study.md`` (tables),
``study.png`` (loopgel/compare/study_plot.py).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.compare.gallery.runs import code_hash
from loopgel.compare.metrics import compare_positions, pareto
from loopgel.compare.richardson import richardson
from loopgel.compare.study_plot import plot
from loopgel.compare.study_scene import coarse_nodes, prolong_checkpoint, refined_scene, with_increments
from loopgel.core.contract import Resume
from loopgel.core.errors import LoopgelError, SceneError, SettingError, printable
from loopgel.core.lattice import build_lattice
from loopgel.core.results import FileSet, atomic_write_text, ensure_folder
from loopgel.core.scene import Scene, load_scene
from loopgel.runner.progress import Progress
from loopgel.runner.registry import check, solve

TARGETS = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3)  # relative errors (10 %, 3 %, 1 %, 0.3 %, 0.1 %)
Q2_RATES = (3.0, 4.0)  # the bracket of Q2's nodal convergence rate


@dataclass(frozen=True)
class Point:
    """One setting of one solver on one scene: ``setting`` are the solver's overrides;
    ``lattice`` refines the gLSM's lattice (the same sample, loopgel/compare/study_scene.py);
    ``increments`` the protocol's increments per step (0: the scene's own)."""

    solver: str
    setting: dict = field(default_factory=dict)
    lattice: int = 1
    ranks: int = 1
    increments: int = 1
    repeats: int = 3
    role: str = "point"  # "point" (timed, judged) or "reference" (input of the reference only)
    warm: int = 0  # FEM: start from the end state at this refinement, prolonged (0: from the scene's start)

    def key(self) -> str:
        d = asdict(self)
        d.pop("repeats")
        d.pop("role")
        if not d["warm"]:  # (keys of the points before warm starts existed stay)
            d.pop("warm")
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]

    def label(self) -> str:
        s = dict(self.setting)
        if self.solver == "glsm":
            out = f"{s.pop('mode', 'average')} lattice x{self.lattice} {s.pop('linear', 'auto')}"
        else:
            out = f"Q{s.pop('degree', 1)} k={s.pop('refine', 1)} {s.pop('linear', 'mumps')}"
        out += "".join(f" {k}={v:g}" if isinstance(v, float) else f" {k}={v}" for k, v in sorted(s.items()))
        if self.ranks > 1:
            out += f" -n {self.ranks}"
        if self.increments != 1:
            out += f" inc={self.increments or 'scene'}"
        if self.warm:
            out += f" warm k={self.warm}"
        return out

    def family(self) -> str:
        """What the plot groups by: solver, FEM degree and linear solver, ranks."""
        if self.solver == "glsm":
            return f"gLSM {self.setting.get('mode', 'average')}"
        f = f"FEM Q{self.setting.get('degree', 1)} {self.setting.get('linear', 'mumps').upper()}"
        return f + (f" -n {self.ranks}" if self.ranks > 1 else "")

    def level(self) -> int:
        """The refinement (k or lattice multiple): the plot's marker."""
        return self.lattice if self.solver == "glsm" else int(self.setting.get("refine", 1))

    def est_dofs(self, scene: Scene) -> int:
        m = self.level() * (1 if self.solver == "glsm" else int(self.setting.get("degree", 1)))
        nx, ny, nz = scene.shape
        return 3 * (m * nx + 1) * (m * ny + 1) * (m * nz + 1)


def _fem(degree, refine, linear="mumps", **kw):
    return {"degree": degree, "refine": refine, "linear": linear, **kw}


def plan(name: str) -> list[Point]:
    """The points of a study: "full" (every knob, the Fig. 5a study), "small" (a second scene:
    the gLSM refined, FEM Q1 k = 1, 2, 3 and the reference's levels), "q2ref" (the reference's
    finest levels: Q2 k = 2, 3 and Q1 k = 4, warm-started), "extra", "tiny" (the tests)."""
    if "+" in name:  # e.g. "full+extra"
        return [p for part in name.split("+") for p in plan(part)]
    if name == "tiny":
        return [Point("fem", _fem(1, 1), repeats=1), Point("fem", _fem(1, 2), repeats=1),
                Point("glsm", {"mode": "average"}, repeats=1), Point("glsm", {"mode": "average"}, lattice=2, repeats=1)]
    pts: list[Point] = []
    if name == "small":
        pts += [Point("fem", _fem(1, k)) for k in (1, 2)] + [Point("fem", _fem(2, 1))] + plan("q2ref")
        pts += [Point("glsm", {"mode": "average"}, lattice=m) for m in (1, 2)]
        pts += [Point("glsm", {"mode": "gauss"}, lattice=1)]
        pts += [Point("fem", _fem(1, 3), repeats=1), Point("glsm", {"mode": "average"}, lattice=3, repeats=1)]
        return pts
    if name == "q2ref":  # the reference's finest levels, warm-started level by level (cold Q2 k = 2: > 30 min)
        return [Point("fem", _fem(2, 2), ranks=2, repeats=1, role="reference", warm=1),
                Point("fem", _fem(1, 4), ranks=2, repeats=1, role="reference", warm=1),
                Point("fem", _fem(2, 3), ranks=2, repeats=1, role="reference", warm=1)]
    if name == "extra":
        return [Point("fem", _fem(1, 3, lin), ranks=2) for lin in ("gamg", "mumps")] + [
            Point("glsm", {"mode": "average", "linear": "gamg"}, lattice=3)]
    if name != "full":
        raise SettingError("study plan", f"unknown plan {name!r} (full, small, extra, q2ref, tiny; joined by +)")
    # the reference's inputs first (Q1 k = 1, 2, 3 and Q2 k = 1 with MUMPS, then the finest levels
    # of plan q2ref), then the rest roughly by cost, so that a study cut short still has its
    # reference (the gLSM on the lattice x3: one run, 30 min on the machine of docs/study/)
    pts += [Point("fem", _fem(1, k)) for k in (1, 2, 3)]
    pts += [Point("fem", _fem(2, 1))] + plan("q2ref")
    # gLSM: tolerance and linear solver at the published lattice, then the lattice refined
    pts += [Point("glsm", {"mode": "average", "tol": t, "linear": "superlu"}) for t in (1e-3, 1e-5, 1e-7, 1e-9)]
    pts += [Point("glsm", {"mode": "average", "linear": lin}) for lin in ("mumps", "gamg")]
    pts += [Point("glsm", {"mode": "gauss", "tol": t, "linear": "superlu"}) for t in (1e-3, 1e-7)]
    pts += [Point("glsm", {"mode": "gauss", "linear": "mumps"}), Point("glsm", {"mode": "average"}, increments=0)]
    # FEM knobs at k = 1, every linear solver at every refinement, 2-rank points
    pts += [Point("fem", _fem(1, 1, tol=t)) for t in (1e-5, 1e-7)]
    pts += [Point("fem", _fem(1, 1, quadrature=3)), Point("fem", _fem(1, 1, kernel="ufl")),
            Point("fem", _fem(1, 1), increments=0)]
    pts += [Point("fem", _fem(1, k, "gamg")) for k in (1, 2)]
    pts += [Point("glsm", {"mode": "average", "linear": "mumps"}, lattice=2)]
    pts += [Point("glsm", {"mode": "average", "linear": "mumps"}, lattice=3, repeats=1)]
    pts += [Point("fem", _fem(2, 1, "gamg"))]
    pts += [Point("glsm", {"mode": "average", "linear": lin}, lattice=2) for lin in ("superlu", "gamg")]
    pts += [Point("glsm", {"mode": "gauss", "linear": "mumps"}, lattice=2)]
    pts += [Point("fem", _fem(1, 2, lin), ranks=2) for lin in ("mumps", "gamg")] + [Point("fem", _fem(2, 1), ranks=2)]
    pts += [Point("fem", _fem(1, 3, "gamg"))]
    # nested iteration as a knob: the end state of k - 1, k - 2, ... prolonged (time: all levels)
    pts += [Point("fem", _fem(1, k), warm=1) for k in (2, 3)]
    # (k = 3 under mpirun and the gLSM lattice x3 with GAMG: left out of the run of docs/study/;
    # ``extra`` plans them)
    return pts


def refuse(scene: Scene) -> None:
    """What a study cannot measure, refused before its first solve: a scene the FEM (the
    reference) cannot run (SettingError, e.g. no dolfinx), or one whose lattice is not valid; a
    study compares end states at the same (T, F), so no ramp to rupture (its end point differs
    from setting to setting), no dynamics and no loop kinetics (the reference runs the protocol
    in one increment per step: the end state must not depend on the path)."""
    build_lattice(scene)
    check("fem", scene, scene.fem)
    check("glsm", scene, scene.glsm)
    if any(s.until == "rupture" for s in scene.steps):
        raise SceneError(scene.path, "protocol.step", "a study compares end states at the same (T, F): a ramp "
                         "to rupture ends at a different force in every setting")
    if scene.effects.dynamics or scene.effects.kinetics:
        raise SceneError(scene.path, "effects", "a study compares quasi-static end states: dynamics and loop "
                         "kinetics make the end state depend on the path")


# --- running one point ---------------------------------------------------------------------------

def run_point(scene: Scene, pt: Point, comm: Any = None, progress=None) -> dict:
    """Run ``pt`` ``pt.repeats`` times; positions at ``scene``'s lattice nodes (rank 0)."""
    sc = scene if pt.increments == 0 else with_increments(scene, pt.increments)
    sc = refined_scene(sc, pt.lattice) if pt.solver == "glsm" else sc
    coarse = build_lattice(scene)
    times, x, info, spread = [], None, {}, 0.0
    for r in range(pt.repeats):
        load = os.getloadavg()[0]
        resume, warm = warm_start(sc, pt, comm) if pt.warm else (None, {})
        s = solve(pt.solver, sc, comm=comm, resume=resume, **pt.setting)
        comp = float(s.info.get("compile_s", 0.0))
        times.append({"wall_s": s.wall_s, "compile_s": comp, "solve_s": s.wall_s - comp, "load1": load, **warm})
        if s.x is not None:
            xs = s.x if pt.lattice == 1 else s.x[coarse_nodes(coarse, s.lattice, pt.lattice)]
            # repeats need not agree to round-off (a loose tolerance stops at a different iterate
            # when the linear solves differ in the last bits): their spread is recorded
            if x is not None:
                spread = max(spread, float(np.max(np.linalg.norm(xs - x, axis=1))) / scene.size)
            else:
                x = xs
            info = {k: v for k, v in s.info.items() if isinstance(v, (int, float, str))}
        if progress is not None:
            progress(r + 1)
    if x is None:  # not rank 0
        return {}
    return {"point": asdict(pt), "key": pt.key(), "label": pt.label(), "family": pt.family(), "times": times,
            # which solver code measured it (a hash of loopgel/, glsm/, fem/) and when
            "code": code_hash(), "date": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
            "x": x.tolist(), "dz": float(np.ptp(x[:, 2])), "info": info, "repeat_spread": spread,
            "dofs": int(info.get("dofs", 3 * len(s.lattice.X)))}


def warm_start(scene: Scene, pt: Point, comm: Any = None) -> tuple[Resume, dict]:
    """Nested iteration for an expensive FEM point: the same FEM walks the protocol at refinement
    ``pt.warm``, its end state is prolonged onto the next refinement's grid
    (:func:`compare.study_scene.prolong_checkpoint`), which starts its protocol from there, and
    so on up to ``pt``'s refinement (Newton at the end state from a guess a coarser
    discretisation's error away, instead of from the flat sheet).  Only for end states that do
    not depend on the path (:func:`refuse`).  Returns ``pt``'s Resume and the coarse runs' times
    (``warm_s``, ``warm_newton``: summed over the levels)."""
    refine = int(pt.setting.get("refine", 1))
    if pt.solver != "fem" or not 0 < pt.warm < refine:
        raise SettingError("study point", f"{pt.label()}: a warm start needs the FEM and a coarser refinement")
    deg = int(pt.setting.get("degree", 1))
    resume, wall, its = None, 0.0, 0
    for k in range(pt.warm, refine):
        s = solve("fem", scene, comm=comm, resume=resume, **{**pt.setting, "refine": k})
        wall += s.wall_s
        its += int(s.info.get("newton_total", 0))
        ck = s.snapshots[-1].checkpoint
        fine = None if ck is None else prolong_checkpoint(ck, scene.node_shape, k * deg, (k + 1) * deg)
        if comm is not None and comm.size > 1:  # the stepper reads the checkpoint on every rank
            fine = comm.bcast(fine, root=0)
        resume = Resume(step=-1, T=float(scene.T_init), force=0.0, time=0.0, checkpoint=fine)
    return resume, {"warm_s": wall, "warm_newton": its}


def _run_mpi(scene_path: str, pt: Point, path: Path) -> dict:
    """``pt`` under ``mpirun -n pt.ranks`` (``python -m loopgel.compare.study point``); its record."""
    mpirun = shutil.which("mpirun") or shutil.which("mpiexec")
    if mpirun is None:
        raise SettingError("study", f"{pt.label()} needs mpirun, which is not on PATH")
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "PYTHONHASHSEED": os.environ.get("PYTHONHASHSEED", "0")}
    cmd = [mpirun, "-n", str(pt.ranks), sys.executable, "-m", "loopgel.compare.study", "point", scene_path,
           json.dumps(asdict(pt)), str(path)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if p.returncode != 0 or not path.exists():
        lines = (p.stderr + "\n" + p.stdout).strip().splitlines()
        # the Python exception's own line (mpirun's banner follows it), else the last lines
        why = [ln.strip() for ln in lines if re.match(r"^[\w.]*(Error|Failure|Exception)\b.*: ", ln.strip())]
        tail = why[-1:] or lines[-3:]
        raise LoopgelError(f"study: {pt.label()} under mpirun failed (exit {p.returncode}): {' / '.join(tail)}")
    rec = read_record(path, pt)
    if rec is None:
        raise LoopgelError(f"study: {pt.label()} under mpirun wrote no readable record ({path})")
    return rec


RECORD_SCHEMA = "loopgel.study-record/1"


def _record_sum(rec: dict) -> str:
    return hashlib.sha256(json.dumps(rec, sort_keys=True).encode()).hexdigest()


def write_record(path: Path, rec: dict) -> None:
    """A point's record with its sha256, written atomically (temporary file, then rename)."""

    atomic_write_text(path, json.dumps({"schema": RECORD_SCHEMA, "sha256": _record_sum(rec), "record": rec}))


def read_record(path: Path, pt: Point, warn=None) -> dict | None:
    """The record of ``pt`` in ``path``, or None (with one ``warn`` line) when the file is not a
    complete record of this point: truncated, not JSON, another point's, a failed checksum."""
    why = ""
    try:
        if not path.is_file():
            raise OSError("not a regular file")
        d = json.loads(path.read_bytes().decode("utf-8"))
        rec = d.get("record") if isinstance(d, dict) else None
        if not isinstance(d, dict) or d.get("schema") != RECORD_SCHEMA or not isinstance(rec, dict):
            why = "not a study record"
        elif d.get("sha256") != _record_sum(rec):
            why = "checksum mismatch"
        elif rec.get("key") != pt.key():
            why = "the record of another point"
        elif not (isinstance(rec.get("times"), list) and all(isinstance(t, dict) for t in rec["times"])
                  or isinstance(rec.get("failed"), str)):
            why = "incomplete record"
        else:
            return rec
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as e:
        why = f"{type(e).__name__}: {e}"
    if warn is not None:
        warn(f"loopgel: warning: {printable(path)}: record not used, running the point again ({printable(why)})")
    return None


# --- the reference ---------------------------------------------------------------------------------

def _asymptotic(v: list) -> bool:
    """Three levels in the asymptotic range: both differences of one sign, the second smaller."""
    d1, d2 = float(v[1] - v[0]), float(v[2] - v[1])
    return d1 * d2 > 0 and abs(d2) < abs(d1)


def reference(q1: dict[int, Any], q2: dict[int, Any], mode: str | None = None) -> dict:
    """The extrapolated reference of a quantity (a number or an array) from Q1 at refinements
    ``q1`` {k: q} (>= 3) and Q2 at ``q2`` (>= 1); see the module docstring.  With more levels
    than a fit needs, the finest ones are used (the asymptotic range): Q1's finest three (rate
    fitted); Q2's finest three (rate fitted; its rate spread: the finest two extrapolated at the
    fitted rate -/+ 0.5), or its two (rate bracket [3, 4]).

    ``mode`` (decided on a number, then passed for the arrays of the same levels):

    * ``"q2"``: Q2's extrapolation, error max(|Q1 limit - Q2 limit|, Q2's rate spread);
    * ``"q1"``: Q1's extrapolation, error |Q1 limit - finest Q2| (one Q2 level, or Q2's levels not
      in the asymptotic range: :func:`_asymptotic`);
    * ``"bracket"``: the two families converge from opposite sides and the extrapolation that
      would be taken lies outside the interval of their finest levels (or none is asymptotic):
      the interval's midpoint, error its half width (the limit lies in it when both converge
      monotonically)."""
    k1 = sorted(q1)[-3:]
    k2 = sorted(q2)[-3:]
    if len(k1) < 3 or len(k2) < 1:
        raise SettingError("study reference", f"needs Q1 at >= 3 refinements and Q2 at >= 1 (got {k1}, {k2})")
    v1 = [np.asarray(q1[k], dtype=float) for k in k1]
    v2 = [np.asarray(q2[k], dtype=float) for k in k2]
    A = richardson([1.0 / k for k in k1], v1)
    out = {"q1_limit": A.limit, "q1_rate": A.rate, "q1_residual": A.residual, "q2_limits": [], "q2_rates": [],
           "q2_rate": None}
    Bp = None
    if len(k2) >= 2:
        h2 = [1.0 / k for k in k2]
        if len(k2) >= 3:
            Bp = richardson(h2, v2)
            rates = (max(Bp.rate - 0.5, 0.25), Bp.rate + 0.5)
        else:
            rates = Q2_RATES
            Bp = richardson(h2, v2, rate=float(np.mean(Q2_RATES)))
        B = [richardson(h2[-2:], v2[-2:], rate=p) for p in rates]
        out.update(q2_limits=[b.limit for b in B], q2_rates=list(rates), q2_rate=Bp.rate,
                   spread_q2_rate=np.abs(np.asarray(B[0].limit) - np.asarray(B[1].limit)) / 2)
    lo, hi = np.minimum(v1[-1], v2[-1]), np.maximum(v1[-1], v2[-1])
    if mode is None:
        if np.ndim(v1[0]) != 0:
            raise SettingError("study reference", "the mode is decided on a number (Delta z), then passed")
        a_ok = _asymptotic(v1)
        b_ok = Bp is not None and (len(k2) == 2 or _asymptotic(v2))
        opposite = len(k2) >= 2 and float(v1[-1] - v1[-2]) * float(v2[-1] - v2[-2]) < 0
        take = Bp.limit if b_ok else (A.limit if a_ok else None)
        if opposite and (take is None or not lo <= take <= hi):
            mode = "bracket"
        else:
            mode = "q2" if b_ok else "q1"
    if mode == "q2":
        value = Bp.limit
        parts = [np.abs(np.asarray(A.limit) - np.asarray(Bp.limit)), out["spread_q2_rate"]]
    elif mode == "q1":
        value = A.limit
        parts = [np.abs(np.asarray(A.limit) - v2[-1])]
    elif mode == "bracket":
        value = (lo + hi) / 2 if np.ndim(lo) else float((lo + hi) / 2)
        parts = [(hi - lo) / 2]
    else:
        raise SettingError("study reference", f"unknown mode {mode!r}")
    out.update(value=value, mode=mode, error_parts=parts,
               spread_q1_q2=np.abs(np.asarray(A.limit) - np.asarray(Bp.limit if Bp is not None else v2[-1])))
    out.setdefault("spread_q2_rate", 0.0 * np.asarray(parts[0]))
    return out


def _reference_of(records: list[dict], lat) -> dict:
    q1, q2 = {}, {}
    for r in records:
        p = r["point"]
        s = p["setting"]
        if p["solver"] != "fem" or s.get("linear", "mumps") != "mumps" or set(s) - {"degree", "refine", "linear"} \
                or p["increments"] != 1 or "failed" in r:
            continue
        d = q1 if s["degree"] == 1 else q2
        if s["refine"] not in d or p["ranks"] == 1:
            d[s["refine"]] = r
    dz = reference({k: r["dz"] for k, r in q1.items()}, {k: r["dz"] for k, r in q2.items()})
    xs = reference({k: np.array(r["x"]) for k, r in q1.items()}, {k: np.array(r["x"]) for k, r in q2.items()},
                   mode=dz["mode"])
    xref = xs["value"]
    L = float(np.max(lat.extent(xref)))

    def rms(d):
        return float(np.sqrt(np.mean(np.sum(np.asarray(d) ** 2, axis=1))) / L)

    dzv = float(dz["value"])
    out = {
        "from": {"Q1": sorted(q1)[-3:], "Q2": sorted(q2)[-3:]},
        "dz": dzv,
        "mode": dz["mode"],
        "dz_q1_finest": float(q1[sorted(q1)[-1]]["dz"]),
        "dz_q2_finest": float(q2[sorted(q2)[-1]]["dz"]),
        "dz_q1_limit": float(dz["q1_limit"]),
        "dz_q1_rate": float(dz["q1_rate"]),
        "dz_q2_limits": [float(v) for v in dz["q2_limits"]],
        "dz_q2_rates": [float(v) for v in dz["q2_rates"]],
        "dz_q2_rate": None if dz["q2_rate"] is None else float(dz["q2_rate"]),
        # the rate at which Q2 k = 1, 2 would meet the Q1 limit (a consistency check)
        "dz_q2_rate_implied": _implied_rate(q2, dz["q1_limit"]) if len(q2) > 1 else None,
        "err_dz": max(float(v) for v in dz["error_parts"]) / dzv,
        "x_q1_rate": float(xs["q1_rate"]),
        "x_q1_fit_residual_rel": float(xs["q1_residual"]) / L,
        "err_rms": max(rms(v) for v in xs["error_parts"]),
        "size": L,
    }
    return {**out, "x": xref}


def _implied_rate(q2: dict, lim: float) -> float | None:
    k = sorted(q2)[:2]
    a, b = abs(q2[k[0]]["dz"] - lim), abs(q2[k[1]]["dz"] - lim)
    if a <= 0 or b <= 0:
        return None
    return float(np.log(a / b) / np.log(k[1] / k[0]))


def glsm_limit(rows: list[dict], mode: str = "average") -> dict | None:
    """Richardson of the gLSM's Delta z over its lattice refinements (default settings): the
    published model's continuum limit and rate (None with fewer than 3 lattices)."""
    by = {}
    for r in rows:
        p = r["point"]
        if p["solver"] == "glsm" and p["setting"].get("mode", "average") == mode and p["increments"] == 1 \
                and set(p["setting"]) <= {"mode", "linear"}:
            by.setdefault(p["lattice"], r["dz"])
    if len(by) < 2:
        return None
    ms = sorted(by)
    e = richardson([1.0 / m for m in ms], [by[m] for m in ms]) if len(ms) >= 3 else None
    e2 = richardson([1.0 / m for m in ms[-2:]], [by[m] for m in ms[-2:]], rate=2.0)
    return {"lattices": ms, "dz": [by[m] for m in ms], "limit": None if e is None else float(e.limit),
            "rate": None if e is None else float(e.rate), "limit_rate2_last_two": float(e2.limit)}


# --- tables ----------------------------------------------------------------------------------------

def solver_group(r: dict) -> str:
    p = r["point"]
    return "gLSM" if p["solver"] == "glsm" else ("FEM" if p["ranks"] == 1 else f"FEM -n {p['ranks']}")


def cheapest(rows: list[dict], err_key: str, targets=TARGETS) -> dict[str, dict[str, dict | None]]:
    """Per solver group and target: the point of least median solve time with error <= target."""
    out: dict[str, dict[str, dict | None]] = {}
    for g in sorted({solver_group(r) for r in rows}):
        sel = [r for r in rows if solver_group(r) == g]
        out[g] = {}
        for t in targets:
            ok = [r for r in sel if r[err_key] <= t]
            out[g][f"{t:g}"] = min(ok, key=lambda r: r["solve_median_s"]) if ok else None
    return out


def _finite(o):
    """JSON has no inf: a failed setting's error becomes null."""
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_finite(v) for v in o]
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


def summarise(scene: Scene, records: list[dict]) -> dict:
    """Rows (errors against the extrapolated reference, times), reference, fits, cheapest tables."""
    lat = build_lattice(scene)
    ref = _reference_of(records, lat)
    xref = ref.pop("x")
    rows = []
    for rec in records:
        if "failed" in rec:
            continue
        x = np.array(rec["x"])
        # a warm-started point's cost includes its coarse levels' walks
        ts = [t["solve_s"] + t.get("warm_s", 0.0) for t in rec["times"]]
        rows.append({
            "point": rec["point"], "label": rec["label"], "family": rec["family"], "role": rec["point"]["role"],
            "solver": rec["point"]["solver"], "ranks": rec["point"]["ranks"], "dofs": rec["dofs"],
            "repeats": len(ts), "solve_min_s": float(np.min(ts)), "solve_median_s": float(np.median(ts)),
            "compile_s": float(max(t["compile_s"] for t in rec["times"])),
            "wall_median_s": float(np.median([t["wall_s"] for t in rec["times"]])),
            "load1": float(np.mean([t["load1"] for t in rec["times"]])),
            "code": rec.get("code", "-"),
            "dz": rec["dz"], "err_dz": abs(rec["dz"] - ref["dz"]) / ref["dz"],
            "repeat_spread": float(rec.get("repeat_spread", 0.0)),
            "err_rms": compare_positions(lat, x, xref)["rms_rel"],
        })
    judged = [r for r in rows if r["role"] == "point"]
    for key in ("err_dz", "err_rms"):
        t, e = np.array([r["solve_median_s"] for r in judged]), np.array([r[key] for r in judged])
        front = set(pareto(t, e).tolist())
        for i, r in enumerate(judged):
            r[f"pareto_{key[4:]}"] = i in front
    failed = [{"label": r["label"], "error": r["failed"]} for r in records if "failed" in r]
    return {"scene": scene.name, "reference": ref, "rows": rows, "failed": failed,
            "glsm_limit": {m: glsm_limit(rows, m) for m in ("average", "gauss")},
            "cheapest_dz": cheapest(judged, "err_dz"), "cheapest_rms": cheapest(judged, "err_rms")}


def _pct(v: float) -> str:
    return f"{100 * v:.3g} %"


def markdown(summary: dict) -> str:
    """study.md: the reference, the cheapest-setting tables and every row."""
    ref = summary["reference"]
    q1 = f"Q1 k = {', '.join(map(str, ref['from']['Q1']))}"
    q2 = f"Q2 k = {', '.join(map(str, ref['from']['Q2']))}"
    mode = ref.get("mode", "q2" if len(ref["from"]["Q2"]) > 1 else "q1")
    q1lim = f"{q1} extrapolate to {ref['dz_q1_limit']:.6g} at fitted rate {ref['dz_q1_rate']:.3g}"
    if mode == "bracket":
        how = (f"the midpoint of the finest levels, Q1 {ref['dz_q1_finest']:.6g} and Q2 {ref['dz_q2_finest']:.6g}, "
               f"which converge from opposite sides; error: half the interval. {q2} are not in the asymptotic "
               f"range (their differences do not shrink) and {q1lim}, outside the interval")
    elif mode == "q1" and len(ref["from"]["Q2"]) > 1:
        how = (f"{q1lim}; {q2} are not in the asymptotic range (their differences do not shrink): the error "
               "bound is the distance to the finest Q2")
    elif len(ref["from"]["Q2"]) > 2:
        r0, r1 = ref["dz_q2_rates"]
        how = (f"{q2} extrapolated at fitted rate {ref['dz_q2_rate']:.3g} "
               f"(the finest two at rates {r0:.3g} / {r1:.3g}: "
               + " / ".join(f"{v:.6g}" for v in ref["dz_q2_limits"]) + f"); {q1lim}")
    elif len(ref["from"]["Q2"]) > 1:
        how = (f"{q2} extrapolated at rate 3.5 (rates 3 / 4: "
               + " / ".join(f"{v:.6g}" for v in ref["dz_q2_limits"]) + f"); {q1lim}")
    else:
        how = f"{q1} extrapolated at fitted rate {ref['dz_q1_rate']:.3g}; the error bound is the distance to Q2 k = 1"
    L = [f"# {summary['scene']}: accuracy against solve time (generated by loopgel/compare/study.py)", "",
         f"Reference: Delta z = {ref['dz']:.6g} ({how}); estimated error {_pct(ref['err_dz'])} in Delta z, "
         f"{ref['err_rms']:.2g} in node RMS / size. Errors below these are not resolved (marked *).", ""]
    for key, title in (("err_dz", "relative error of Delta z"), ("err_rms", "node RMS error / size")):
        tab = summary[f"cheapest_{key[4:]}"]
        L += [f"## Cheapest setting for each target ({title}; median solve time, compile excluded)", ""]
        L += ["| solver | " + " | ".join(f"<= {_pct(float(t))}" for t in TARGETS) + " |",
              "| --- |" + " --- |" * len(TARGETS)]
        for g, row in tab.items():
            cells = []
            for t in TARGETS:
                r = row[f"{t:g}"]
                if r is None:
                    cells.append("none")
                else:
                    star = "*" if t < ref[key] else ""
                    cells.append(f"{r['label']}{star} ({r['solve_median_s']:.3g} s)")
            L.append(f"| {g} | " + " | ".join(cells) + " |")
        L.append("")
    L += ["## Every point (solve time min / median over the repeats; compile separate)", "",
          "| setting | dofs | repeats | solve min [s] | median [s] | compile [s] | Delta z | err Delta z | err RMS | "
          "repeat spread | load | code |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in sorted(summary["rows"], key=lambda r: (r["solver"], r["family"], r["dofs"], r["solve_median_s"])):
        role = " (reference input)" if r["role"] == "reference" else ""
        L.append(f"| {r['label']}{role} | {r['dofs']} | {r['repeats']} | {r['solve_min_s']:.3g} | "
                 f"{r['solve_median_s']:.3g} | {r['compile_s']:.3g} | {r['dz']:.6g} | {r['err_dz']:.2e} | "
                 f"{r['err_rms']:.2e} | {r.get('repeat_spread', 0.0):.1e} | {r.get('load1', float('nan')):.1f} | "
                 f"{r.get('code', '-')} |")
    for f in summary["failed"]:
        L.append(f"| {f['label']} | failed: {f['error']} | | | | | | | | | | |")
    L += ["", "(load: the machine's 1-minute load average during the point, 2 cores; code: a hash of the solvers' "
          "sources, loopgel/ glsm/ fem/, that measured it, - where not recorded)"]
    if summary.get("not_run"):
        L += ["", "Planned but not run (no record): " + "; ".join(summary["not_run"]) + "."]
    for mode, g in summary["glsm_limit"].items():
        if g:
            fit = (f"extrapolates to {g['limit']:.6g} (fitted rate {g['rate']:.3g}); " if g["rate"] is not None
                   else "(two lattices: no rate fitted); ")
            L += ["", f"gLSM {mode}, lattices x{g['lattices']}: Delta z {', '.join(f'{v:.6g}' for v in g['dz'])} "
                  f"{fit}the last two extrapolated at rate 2: {g['limit_rate2_last_two']:.6g}; the FEM reference is "
                  f"{ref['dz']:.6g}."]
    return "\n".join(L) + "\n"


def _csv(rows: list[dict]) -> str:
    keys = ["label", "family", "role", "ranks", "dofs", "repeats", "solve_min_s", "solve_median_s", "compile_s",
            "wall_median_s", "load1", "code", "dz", "err_dz", "err_rms", "repeat_spread", "pareto_dz", "pareto_rms"]
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


# --- the study -------------------------------------------------------------------------------------

def accuracy_study(path: str, out: str | Path, plan_name: str = "full", resume: bool = True,
                   progress: bool = True, points: list[Point] | None = None, run: bool = True) -> dict:
    """Run every point of ``plan_name`` (or ``points``) on scene ``path``; write OUT/study.*.
    ``run`` False: only the points already recorded in OUT/runs (the tables of a study cut short)."""
    scene = load_scene(path)
    refuse(scene)
    out = ensure_folder(out)
    runs = out / "runs"
    runs.mkdir(exist_ok=True)
    pts = points if points is not None else plan(plan_name)
    cost = [pt.repeats * (pt.est_dofs(scene) / 1e3) ** 1.4 * (1.0 if pt.increments else 2.5) for pt in pts]
    total, done = float(sum(cost)), 0.0
    bar = Progress(f"study {scene.name}", enabled=progress)
    records = []
    for q, (pt, c) in enumerate(zip(pts, cost)):
        f = runs / f"{pt.key()}.json"
        if resume and f.exists():
            rec = read_record(f, pt, warn=lambda m: (bar.close(), print(m, file=sys.stderr, flush=True)))
            if rec is not None and (len(rec.get("times", [])) >= pt.repeats or "failed" in rec):
                records.append(rec)
                done += c
                continue
        if not run:
            bar.note(f"[{q + 1}/{len(pts)}] {pt.label()}: not run (no record)")
            continue
        bar.note(f"[{q + 1}/{len(pts)}] {pt.label()}")

        def tick(r, c=c, q=q, pt=pt, before=done):
            bar.update((before + c * r / pt.repeats) / total, f"[{q + 1}/{len(pts)}] {pt.label()} repeat {r}")

        try:
            if pt.ranks > 1:
                rec = _run_mpi(str(path), pt, f)
            else:
                rec = run_point(scene, pt, progress=tick)
        except LoopgelError as e:  # a setting that does not converge is a result too
            rec = {"point": asdict(pt), "key": pt.key(), "label": pt.label(), "failed": str(e)}
            bar.note(f"  failed: {e}")
        write_record(f, rec)
        records.append(rec)
        done += c
        bar.update(done / total, f"[{q + 1}/{len(pts)}] done")
    bar.close()
    summary = summarise(scene, records)
    summary["not_run"] = [pt.label() for pt in pts if pt.key() not in {r["key"] for r in records}]
    summary["plan"] = plan_name
    # from the records (what the points saw and cost), so that --tables-only writes the same file
    seen = [t for r in records for t in r.get("times", [])]
    pl = [t["load1"] for t in seen] or [float("nan")]
    summary["load_avg"] = {"min1": float(min(pl)), "max1": float(max(pl)), "mean1": float(np.mean(pl)),
                           "cores": os.cpu_count(), "of": "the 1-minute load average at every repeat of every point"}
    summary["solves_wall_s"] = float(sum(t["wall_s"] + t.get("warm_s", 0.0) for t in seen))

    with FileSet() as fs:  # study.csv, study.json, study.md and study.png together
        fs.add_text(out / "study.csv", _csv(summary["rows"]))
        fs.add_json(out / "study.json", _finite(summary))
        fs.add_text(out / "study.md", markdown(summary))
        plot(summary, fs, out / "study.png")
    print(f"study: wrote {out / 'study.md'}, study.csv, study.json, study.png", flush=True)
    ref = summary["reference"]
    print(f"  reference Delta z = {ref['dz']:.6g} +- {_pct(ref['err_dz'])}, node RMS error {ref['err_rms']:.2g}")
    for g, row in summary["cheapest_dz"].items():
        print(f"  {g}: " + "; ".join(f"<= {_pct(float(t))}: " + (f"{r['label']} ({r['solve_median_s']:.3g} s)"
                                                                  if r else "none") for t, r in row.items()))
    return summary


def _point_main(argv: list[str]) -> int:
    """``python -m loopgel.compare.study point SCENE POINT_JSON OUT_JSON``: one point (under mpirun)."""
    # lazy: optional dependency (mpi4py, only under mpirun)
    from mpi4py import MPI

    ap = argparse.ArgumentParser(prog="python -m loopgel.compare.study point")
    ap.add_argument("scene")
    ap.add_argument("point")
    ap.add_argument("out")
    a = ap.parse_args(argv)
    pt = Point(**json.loads(a.point))
    rec = run_point(load_scene(a.scene), pt, comm=MPI.COMM_WORLD)
    if MPI.COMM_WORLD.rank == 0:
        write_record(Path(a.out), rec)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "point":
        sys.exit(_point_main(sys.argv[2:]))
    sys.exit("usage: python -m loopgel.compare.study point SCENE POINT_JSON OUT_JSON (or: loopgel study accuracy)")
