"""The gallery's solves: every scene by every solver variant, controls without a cause, cached.

Solver variants:

* ``glsm``: the gel lattice spring model as published (element averages, ``mode = "average"``);
* ``fem1``: FEM Q1, refine 1, 2x2x2 quadrature (the lattice's own mesh);
* ``fem2``: FEM Q1, one refinement (refine 2: every element split into 8), full gallery only.

The FEM's linear solver is GMRES + GAMG from :data:`GAMG_DOFS` dofs on, MUMPS below: the FEM's own
crossover of ``solver.fem.linear = "auto"`` at Q1 (``FemSettings.GAMG_MIN_DOFS``,
bench/fem_linear_bench.py).  A run is cached by (variant, the scene's physics and protocol), so a
scene that is the same sample as another (Fig. 8a is Fig. 7b) and controls shared by several
statements are solved once.  A solver that fails on a sample leaves a :class:`Run`
with ``failure`` (its message) instead of a solution: the page shows it as failing, the other
solvers still run.

Controls (:func:`without_loops`, :func:`without_force`): the same scene with every material's
l = 0 (no loops), or with no force sets (force factor 0; a ramp to rupture becomes a hold at
the same temperature for the time the forced run took).
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.core.contract import Rupture, Snapshot, Solution, StepRecord
from loopgel.core.datafile import DataFileError, pack, unpack
from loopgel.core.errors import LoopgelError, SettingError, printable
from loopgel.core.lattice import build_lattice
from loopgel.core.resources import scenes_dir
from loopgel.core.results import atomic_write_bytes
from loopgel.core.scene import Scene, parse_scene
from loopgel.core.settings import FemSettings
from loopgel.runner import registry

ROOT = Path(__file__).resolve().parents[2]  # the loopgel package
SCENES = scenes_dir()
SOLVER_CODE = ("core", "glsm", "fem")  # the sources a stored solve depends on
GAMG_DOFS = FemSettings.GAMG_MIN_DOFS[1]
LABELS = {"glsm": "gLSM", "fem1": "FEM k=1", "fem2": "FEM refined (k=2)"}
FULL = ("glsm", "fem1", "fem2")
QUICK = ("glsm", "fem1")


class RunFailed(Exception):
    """A solve the statement needs did not finish; ``str(e)`` is the reason shown, ``not_run``
    says the solver refused the scene up front (a setting it cannot run) rather than failing in it."""

    def __init__(self, reason: str, not_run: bool = False) -> None:
        super().__init__(reason)
        self.not_run = not_run


@dataclass
class Run:
    variant: str
    scene: Scene
    sol: Any = None  # loopgel.core.contract.Solution
    failure: str | None = None
    wall_s: float = 0.0
    cpu_s: float = 0.0
    settings: dict = field(default_factory=dict)
    cached: bool = False
    not_run: bool = False  # the solver refused the scene before solving (failure: its reason)
    reused: bool = False  # loaded from the run store (solved by an earlier gallery run)

    @property
    def ok(self) -> bool:
        return self.sol is not None and self.failure is None

    def need(self) -> Run:
        """This run, or RunFailed with its reason."""
        if not self.ok:
            what = "not run" if self.not_run else "failed"
            raise RunFailed(f"{LABELS[self.variant]} {what} on {self.scene.name}: {self.failure}", self.not_run)
        return self

    @property
    def lat(self):
        return self.sol.lattice

    @property
    def x(self) -> np.ndarray:
        return self.sol.x

    @property
    def fields(self) -> dict[str, np.ndarray]:
        return self.sol.fields

    def summary(self) -> dict[str, Any]:
        out = {"scene": self.scene.name, "solver": self.variant, "label": LABELS[self.variant],
               "status": "ok" if self.ok else ("not run" if self.not_run else "failed"),
               "reason": self.failure or "",
               "wall_s": self.wall_s, "cpu_s": self.cpu_s, "settings": self.settings}
        if self.sol is not None:
            out["records"] = len(self.sol.records)
            out["dofs"] = self.sol.info.get("dofs")
            out["end"] = {"T": self.sol.final.T, "force": self.sol.final.force, "time": self.sol.final.time}
            if self.sol.rupture is not None:
                out["rupture"] = self.sol.rupture.to_dict()
        return out


# --- scenes and controls ------------------------------------------------------------------
def raw_scene(name: str) -> dict:
    return tomllib.loads((SCENES / f"{name}.toml").read_text())


def scene_from(raw: dict, name: str, suffix: str = "") -> Scene:
    raw = copy.deepcopy(raw)
    if suffix:
        raw["name"] = f"{raw.get('name', name)} ({suffix})"
    return parse_scene(raw, str(SCENES / f"{name}.toml"))


def load(name: str, **material_overrides: dict) -> Scene:
    """Scene ``name`` of scenes/, with materials' values overridden (e.g. gel={"l": 0})."""
    raw = raw_scene(name)
    for m, kv in material_overrides.items():
        raw.setdefault("materials", {}).setdefault(m, {}).update(kv)
    tag = ", ".join(f"{m} {k} = {v}" for m, kv in material_overrides.items() for k, v in kv.items())
    return scene_from(raw, name, tag)


def without_loops(name: str) -> Scene:
    """The control without loops: every material of scene ``name`` with l = 0."""
    raw = raw_scene(name)
    for m in raw.get("materials", {}).values():
        m["l"] = 0
    return scene_from(raw, name, "control: no loops")


def without_force(name: str, hold_time: float | None = None) -> Scene:
    """The control without force: no force sets, force factor 0 in every step; a ramp to rupture
    becomes a hold at its temperature for ``hold_time`` (dynamics)."""
    raw = raw_scene(name)
    raw.get("boundary", {}).pop("force", None)
    raw.setdefault("effects", {})["force"] = False
    for st in raw.get("protocol", {}).get("step", []):
        st.pop("force", None)
        st.pop("force_rate", None)
        if st.pop("until", "end") == "rupture":
            if hold_time is None or not hold_time > 0:
                raise RunFailed("the control of a ramp to rupture needs the forced run's duration")
            st["time"] = float(hold_time)
    return scene_from(raw, name, "control: no force")


# --- solving ------------------------------------------------------------------------------
def refined_dofs(scene: Scene, refine: int) -> int:
    """Displacement dofs of the Q1 mesh with every kept element split into refine^3."""
    keep = np.argwhere(scene.element_material >= 0)
    a = np.arange(refine + 1)
    off = np.stack(np.meshgrid(a, a, a, indexing="ij"), axis=-1).reshape(-1, 3)
    pts = (keep[:, None, :] * refine + off[None, :, :]).reshape(-1, 3)
    return 3 * int(np.unique(pts, axis=0).shape[0])


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def code_hash() -> str:
    """A hash of the solvers' sources (loopgel/core, loopgel/glsm, loopgel/fem): a stored solve is reused only by
    the code that made it (the gallery's own checks and page may change)."""
    h = hashlib.sha256()
    for pkg in SOLVER_CODE:
        for f in sorted((ROOT / pkg).rglob("*.py")):
            h.update(str(f.relative_to(ROOT)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def _plain(o: Any) -> Any:
    """JSON-ready (numpy scalars and arrays to Python; non-finite floats kept: JSON's NaN)."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if o is None or isinstance(o, (bool, int, float, str)):
        return o
    return str(o)


RUN_SCHEMA = "loopgel.gallery-run/1"


def run_to_data(r: Run) -> bytes:
    """A run as data (:mod:`loopgel.core.datafile`: JSON header + numeric arrays + sha256).
    The scene and the lattice are not stored (the reader has the scene and rebuilds the
    lattice); the snapshots' node positions and element fields are, their checkpoints not."""
    head: dict[str, Any] = {"schema": RUN_SCHEMA, "variant": r.variant, "scene": r.scene.fingerprint(),
                            "failure": r.failure, "wall_s": r.wall_s, "cpu_s": r.cpu_s,
                            "settings": _plain(r.settings), "not_run": r.not_run, "sol": None}
    arrays: dict[str, np.ndarray] = {}
    s = r.sol
    if s is not None:
        snaps = []
        for i, sn in enumerate(s.snapshots):
            names = sorted(sn.fields) if sn.fields is not None else None
            snaps.append({"step": sn.step, "T": sn.T, "force": sn.force, "time": sn.time,
                          "x": sn.x is not None, "fields": names})
            if sn.x is not None:
                arrays[f"s{i}_x"] = np.asarray(sn.x, dtype=float)
            for k in names or []:
                arrays[f"s{i}_f_{k}"] = np.asarray(sn.fields[k])
        head["sol"] = {"solver": s.solver, "settings": _plain(s.settings),
                       "records": [_plain(rec.to_dict()) for rec in s.records], "snapshots": snaps,
                       "rupture": None if s.rupture is None else _plain(s.rupture.to_dict()),
                       "failed_attempts": _plain(s.failed_attempts), "info": _plain(s.info),
                       "wall_s": s.wall_s, "resumed_from_step": s.resumed_from_step}
    return pack(head, arrays)


def _need(cond: bool, what: str) -> None:
    if not cond:
        raise DataFileError(f"schema: {what}")


def run_from_data(data: bytes, variant: str, scene: Scene) -> Run:
    """The :class:`Run` of :func:`run_to_data`'s bytes for ``scene``; :class:`DataFileError` when
    the bytes fail their checksum or do not hold a run of this variant and scene."""

    head, arrays = unpack(data)
    _need(head.get("schema") == RUN_SCHEMA, f"not a {RUN_SCHEMA} entry")
    _need(head.get("variant") == variant and head.get("scene") == scene.fingerprint(),
          "a run of another variant or scene")
    try:
        r = Run(variant, scene, failure=head["failure"], wall_s=float(head["wall_s"]), cpu_s=float(head["cpu_s"]),
                settings=dict(head["settings"]), not_run=bool(head["not_run"]))
        _need(r.failure is None or isinstance(r.failure, str), "failure is not text")
        sd = head["sol"]
        if sd is not None:
            snaps = []
            for i, d in enumerate(sd["snapshots"]):
                x = arrays[f"s{i}_x"] if d["x"] else None
                _need(x is None or (x.ndim == 2 and x.shape[1] == 3 and np.all(np.isfinite(x))),
                      f"snapshot {i}: positions are not finite (N, 3) numbers")
                fl = None if d["fields"] is None else {str(k): arrays[f"s{i}_f_{k}"] for k in d["fields"]}
                snaps.append(Snapshot(int(d["step"]), float(d["T"]), float(d["force"]), float(d["time"]), x, fl))
            _need(len(snaps) > 0, "a solution without snapshots")
            records = [StepRecord(**rec) for rec in sd["records"]]
            rup = None if sd["rupture"] is None else Rupture(**sd["rupture"])
            lat = build_lattice(scene)
            for sn in snaps:
                _need(sn.x is None or sn.x.shape[0] == lat.n_nodes, "positions of another lattice")
            r.sol = Solution(str(sd["solver"]), scene, lat, dict(sd["settings"]), records, snaps, rup,
                             list(sd["failed_attempts"]), dict(sd["info"]), float(sd["wall_s"]),
                             sd["resumed_from_step"])
    except DataFileError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        raise DataFileError(f"schema: {type(e).__name__}: {e}") from None
    return r


class RunStore:
    """Finished solves on disk, one data file per (variant, scene, settings, solver code), so an
    interrupted gallery resumes and figures run apart (``--only``) assemble into one page.

    An entry is data only (:mod:`loopgel.core.datafile`: JSON and numeric arrays with a sha256;
    never a pickle, so a file planted in a shared folder cannot run code).  An entry that fails
    its checksum or its schema is reported in one line (``warn``) and solved again.  Written to a
    temporary name and renamed: a killed run never leaves a half-written entry."""

    SUFFIX = ".npz"

    def __init__(self, folder: str | Path, warn: Callable[[str], None] | None = None) -> None:
        self.folder = Path(folder)
        self.code = code_hash()
        self.warn = warn or (lambda m: print(m, file=sys.stderr, flush=True))

    def path(self, variant: str, scene: Scene, settings: dict) -> Path:
        key = json.dumps({"settings": settings, "code": self.code}, sort_keys=True, default=str)
        tag = hashlib.sha256(key.encode()).hexdigest()[:12]
        return self.folder / f"{variant}-{scene.fingerprint()}-{tag}{self.SUFFIX}"

    def get(self, variant: str, scene: Scene, settings: dict) -> Run | None:
        p = self.path(variant, scene, settings)
        if not p.is_file():  # (is_file: a FIFO or device is not read)
            return None
        try:
            return run_from_data(p.read_bytes(), variant, scene)
        except (DataFileError, OSError) as e:
            self.warn(f"loopgel: warning: {printable(p)}: stored run not used, solving again ({printable(e)})")
            return None

    def put(self, r: Run) -> None:

        p = self.path(r.variant, r.scene, r.settings)
        try:
            data = run_to_data(r)
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(p, data)
        except (OSError, TypeError, ValueError):
            pass  # not stored: the gallery still has the run in memory


class Runner:
    """Solves scenes by variant with the gallery's settings (``quick`` or full), cached in memory
    and, with ``store``, on disk (``resume``: reuse what the store holds)."""

    def __init__(self, quick: bool, variants: tuple[str, ...] | None = None,
                 log: Callable[[str], None] | None = print, store: RunStore | None = None,
                 resume: bool = False) -> None:
        self.quick = quick
        self.variants = variants or (QUICK if quick else FULL)
        self.log = log or (lambda s: None)
        self._cache: dict[tuple[str, str], Run] = {}
        self.runs: list[Run] = []
        self.store = store
        self.resume = resume

    def settings(self, variant: str, scene: Scene) -> tuple[str, dict, dict]:
        """(solver, overrides, stepping overrides) of ``variant`` on ``scene``."""
        stepping: dict = {}
        if variant == "glsm":
            kw: dict = {"mode": "average"}
            if self.quick:
                kw["tol"] = QUICK_GLSM_TOL
            solver = "glsm"
        else:
            k = 1 if variant == "fem1" else 2
            kw = {"refine": k, "degree": 1, "quadrature": 2,
                  "linear": "gamg" if refined_dofs(scene, k) >= GAMG_DOFS else "mumps"}
            if self.quick:
                kw["tol"] = QUICK_FEM_TOL
            solver = "fem"
        if self.quick and scene.effects.dynamics:
            stepping["dt_tol"] = QUICK_DT_TOL
        return solver, kw, stepping

    def run(self, variant: str, scene: Scene) -> Run:
        key = (variant, scene.fingerprint())
        if key in self._cache:
            hit = self._cache[key]
            r = Run(variant, scene, hit.sol, hit.failure, 0.0, 0.0, hit.settings, cached=True, not_run=hit.not_run)
            self.runs.append(r)
            return r
        solver, kw, stepping = self.settings(variant, scene)
        settings = {**kw, **({"stepping": stepping} if stepping else {})}
        stored = self.store.get(variant, scene, settings) if self.store and self.resume else None
        if stored is not None:
            stored.scene, stored.cached, stored.reused = scene, False, True
            self._cache[key] = stored
            self.runs.append(stored)
            self.log(f"  {LABELS[variant]:18s} {scene.name}: stored run reused "
                     f"({stored.wall_s:.1f} s when solved)")
            return stored
        t, c = time.perf_counter(), _cpu()
        r = Run(variant, scene, settings=settings)
        try:
            registry.check(solver, scene, registry.settings_of(solver, scene, **kw))
        except SettingError as e:  # refused up front: "not run", with the solver's reason
            r.failure, r.not_run = str(e), True
        try:
            if not r.not_run:
                r.sol = registry.solve(solver, scene, stepping=stepping, **kw)
        except LoopgelError as e:
            r.failure = str(e)
        except Exception as e:  # noqa: BLE001 - a crash of one solver is shown, the gallery goes on
            r.failure = f"{type(e).__name__}: {e}"
        r.wall_s, r.cpu_s = time.perf_counter() - t, _cpu() - c
        self._cache[key] = r
        if self.store is not None:
            self.store.put(r)
        self.runs.append(r)
        status = "ok" if r.ok else ("NOT RUN" if r.not_run else "FAILED")
        self.log(f"  {LABELS[variant]:18s} {scene.name}: {status} "
                 f"{r.wall_s:.1f} s (cpu {r.cpu_s:.1f} s)" + ("" if r.ok else f": {r.failure[:160]}"))
        return r


# quick settings (docs/gallery.md: the quick verdicts equal the full ones at these)
QUICK_GLSM_TOL = 1e-5
QUICK_FEM_TOL = 1e-7
QUICK_DT_TOL = 1e-2
