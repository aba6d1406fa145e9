"""``loopgel run``: one scene, one solver, one output folder (docs/output.md).

Files in ``--out`` (all written atomically: a temporary name, then a rename):

* ``result.json``: the schema of ``loopgel.results.result_dict`` (same keys for both solvers);
* ``initial.vtu``, ``step_XXX.vtu`` (initial lattice points + ``displacement``, per-element
  phi, p_U, lam_bar, material) and ``series.pvd`` (timestep = temperature, or time in dynamics);
* ``state_XXX.npz`` after every completed protocol step (the solver's full state, the path so
  far and the run's fingerprint): ``--resume`` continues after the last one;
* ``steps.json``: the accepted points so far (rewritten after every protocol step);
* on a failed solve ``last_good.vtu`` and ``last_good_state.npz`` (exit code 3);
* ``.loopgel-run.json``: which scene, solver and fingerprint the folder belongs to.

A folder is used by one run at a time (an advisory lock, released when the process ends, even
by kill -9).  A fresh run clears the files an earlier loopgel run wrote there and refuses a
non-empty folder that loopgel did not write.  Under mpirun rank 0 writes; the gLSM refuses to
run on several ranks.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.contract import Resume, Snapshot, Solution, SolveFailure, StepRecord
from loopgel.errors import LoopgelError
from loopgel.results import (
    atomic_save_npz,
    atomic_write_json,
    result_dict,
    write_pvd,
    write_vtu,
)
from loopgel.scene import Scene
from loopgel_cli.progress import Progress

MANIFEST = ".loopgel-run.json"
LOCK = ".loopgel.lock"
OWNED = ("result.json", "steps.json", "series.pvd", "initial.vtu", "step_*.vtu", "state_*.npz", "last_good.vtu",
         "last_good_state.npz", "fem_series.xdmf", "fem_series.h5", ".*.tmp", ".*.tmp.vtu", MANIFEST)


class OutputError(LoopgelError):
    """A problem with the output folder (busy, foreign, unwritable, a bad checkpoint)."""

    exit_code = 2


@contextlib.contextmanager
def _signals_deferred():
    """SIGINT / SIGTERM wait until the block is done (then they are delivered)."""
    sigs = {signal.SIGINT, signal.SIGTERM}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, ValueError, OSError):  # not the main thread / no pthreads
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _is_root(comm) -> bool:
    return comm is None or comm.rank == 0


class RunFolder:
    """The output folder of one run: lock, ownership, checkpoints (rank 0 only touches files)."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self._lock_fd: int | None = None

    def open(self) -> None:
        out = self.out
        if out.exists() and not out.is_dir():
            raise OutputError(f"{out}: --out is a file, not a folder")
        for parent in out.parents:
            if parent.exists():
                if not parent.is_dir():
                    raise OutputError(f"{out}: --out lies under {parent}, which is a file")
                break
        try:
            out.mkdir(parents=True, exist_ok=True)
            fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise OutputError(f"{out}: cannot write there ({e.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            other = self._manifest() or {}
            raise OutputError(f"{out}: another loopgel run (pid {other.get('pid', '?')}, scene "
                              f"{other.get('scene', '?')}) is writing into this folder; wait for it or use "
                              "another --out") from None
        self._lock_fd = fd

    def close(self) -> None:
        if self._lock_fd is not None:
            try:
                fcntl.flock(self._lock_fd, fcntl.LOCK_UN)
            finally:
                os.close(self._lock_fd)
                self._lock_fd = None

    def _manifest(self) -> dict | None:
        try:
            return json.loads((self.out / MANIFEST).read_text())
        except (OSError, ValueError):
            return None

    def owned_files(self) -> list[Path]:
        return sorted({p for pat in OWNED for p in self.out.glob(pat)})

    def clear(self) -> None:
        """Start afresh: remove what an earlier loopgel run wrote; refuse a foreign folder."""
        others = [p for p in self.out.iterdir() if p.name != LOCK]
        if not others:
            return
        if self._manifest() is None:
            raise OutputError(f"{self.out}: the folder is not empty and was not written by loopgel run "
                              f"({others[0].name}, ...); use an empty or new --out")
        for p in self.owned_files():
            p.unlink(missing_ok=True)

    def write_manifest(self, scene: Scene, solver: str, fingerprint: str) -> None:
        atomic_write_json(self.out / MANIFEST, {"scene": scene.name, "scene_file": scene.path, "solver": solver,
                                                "fingerprint": fingerprint, "pid": os.getpid(),
                                                "started": time.strftime("%Y-%m-%dT%H:%M:%S")})

    # --- checkpoints -------------------------------------------------------------------------
    def save_checkpoint(self, snap: Snapshot, records: list[StepRecord], fingerprint: str) -> None:
        meta = {"fingerprint": fingerprint, "step": snap.step, "T": snap.T, "force": snap.force, "time": snap.time,
                "records": [r.to_dict() for r in records]}
        arrays = {f"ck_{k}": v for k, v in (snap.checkpoint or {}).items()}
        atomic_save_npz(self.out / f"state_{snap.step:03d}.npz", meta=np.array(json.dumps(meta)), **arrays)

    def last_checkpoint(self, fingerprint: str) -> Resume | None:
        files = sorted(self.out.glob("state_*.npz"))
        if not files:
            return None
        f = files[-1]
        try:
            with np.load(f) as d:
                meta = json.loads(str(d["meta"]))
                ck = {k[3:]: d[k] for k in d.files if k.startswith("ck_")}
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
            raise OutputError(f"{f}: not a readable loopgel checkpoint ({type(e).__name__}: {e}); run without "
                              "--resume to start afresh") from None
        if meta.get("fingerprint") != fingerprint:
            raise OutputError(f"{f}: this checkpoint belongs to another scene or discretisation (fingerprint "
                              f"{meta.get('fingerprint')}, this run {fingerprint}); run without --resume to "
                              "start afresh")
        recs = [StepRecord(**r) for r in meta["records"]]
        return Resume(int(meta["step"]), float(meta["T"]), float(meta["force"]), float(meta["time"]), ck, recs)


class _Writer:
    """The observer of a run: progress, snapshots to VTU / PVD / checkpoints, steps.json."""

    def __init__(self, folder: RunFolder, scene: Scene, solver: str, fingerprint: str, progress: Progress,
                 root: bool, series: list | None = None) -> None:
        self.f, self.sc, self.solver, self.fp = folder, scene, solver, fingerprint
        self.bar, self.root = progress, root
        self.series: list[tuple[Snapshot, str]] = series or []
        self.files: dict[int, str] = {}
        self.lat = None

    def on_record(self, rec: StepRecord, progress: float) -> None:
        info = f"T={rec.T:.4g} C F={rec.force:.4g}"
        if self.sc.effects.dynamics:
            info += f" t={rec.time:.4g}"
        self.bar.update(progress, f"{info} its={rec.iterations}")

    def on_snapshot(self, snap: Snapshot, records: list[StepRecord]) -> None:
        if not self.root:
            return
        with _signals_deferred():  # a protocol step's files are written all or none
            self._write_snapshot(snap, records)

    def _write_snapshot(self, snap: Snapshot, records: list[StepRecord]) -> None:
        name = "initial.vtu" if snap.step < 0 else f"step_{snap.step:03d}.vtu"
        every = int(self.sc.outputs.get("every", 1))
        last = snap.step == len(self.sc.steps) - 1
        if self.sc.outputs.get("vtu", True) and (snap.step < 0 or last or (snap.step + 1) % every == 0):
            write_vtu(self.f.out / name, self.lat, snap.x, snap.fields)
            self.files[snap.step] = name
            self.series.append((snap, name))
            self._pvd()
        if snap.checkpoint is not None:
            self.f.save_checkpoint(snap, records, self.fp)
        atomic_write_json(self.f.out / "steps.json", {"steps": [r.to_dict() for r in records]})

    def _pvd(self) -> None:
        snaps = [s for s, _ in self.series]
        if self.sc.effects.dynamics:
            var, vals = "time", [s.time for s in snaps]
        else:
            T = [s.T for s in snaps]
            d = np.diff(T)
            if len(T) > 1 and (np.all(d > 0) or np.all(d < 0)):
                var, vals = "temperature [C]", T
            else:
                var, vals = "protocol step (T not monotonic)", [float(s.step) for s in snaps]
        write_pvd(self.f.out / "series.pvd", sorted(zip(vals, [n for _, n in self.series])), var)


def run(scene: Scene, solver_name: str, out: str | Path, *, overrides: dict | None = None,
        stepping: dict | None = None, resume: bool = False, progress: bool = True, comm: Any = None,
        stop_after: int | None = None) -> dict | None:
    """Run ``scene`` with a solver into ``out`` (module docstring); returns the result dict on
    rank 0.  Raises LoopgelError subclasses (exit 2 bad input / folder, 3 a failed solve)."""
    from compare.registry import solver as get_solver

    t0 = time.perf_counter()
    mod = get_solver(solver_name)
    settings = getattr(scene, solver_name).replace(**(overrides or {}))
    st = scene.stepping.replace(**(stepping or {}))
    n_steps = len(scene.steps)
    if stop_after is not None:
        if not 1 <= stop_after <= len(scene.steps):
            raise OutputError(f"--stop-after {stop_after}: the scene has {len(scene.steps)} protocol step(s)")
        scene = _truncated(scene, stop_after)
    fp = scene.fingerprint(mod.discretisation(scene, settings))
    root = _is_root(comm)
    folder = RunFolder(out)
    decision: Any = None
    if root:
        try:
            folder.open()
            decision = _prepare(folder, scene, solver_name, fp, resume)
        except LoopgelError as e:
            decision = e
    if comm is not None:
        decision = comm.bcast(decision, root=0)
    if isinstance(decision, LoopgelError):
        folder.close()
        raise decision
    kind, res = decision
    if kind == "done":
        folder.close()
        if root and progress:
            print(f"{solver_name}: {out}: the run is already complete; result.json left as it is")
        return res
    bar = Progress(f"{solver_name} {scene.name}", enabled=progress and root)
    writer = _Writer(folder, scene, solver_name, fp, bar, root)
    from loopgel.lattice import build_lattice

    writer.lat = build_lattice(scene)
    if kind == "resume" and root:
        bar.note(f"resuming after protocol step {res.step}")
        writer.series = _earlier_series(folder, res)
    try:
        try:
            sol = mod.solve(scene, settings, stepping=st, resume=res if kind == "resume" else None,
                            observer=writer, comm=comm)
        except SolveFailure as e:
            bar.close()
            if root:
                _write_failure(folder, writer, e, fp, t0)
            raise
        bar.close()
        result = None
        if root:
            result = _result(sol, writer, fp, time.perf_counter() - t0)
            result["partial"] = stop_after is not None and stop_after < n_steps
            atomic_write_json(folder.out / "result.json", result)
        return result
    finally:
        folder.close()


def _earlier_series(folder: RunFolder, res: Resume) -> list[tuple[Snapshot, str]]:
    """The VTU files of the protocol steps before a resume point, as (snapshot stub, file)."""
    out = []
    for k in range(-1, res.step + 1):
        name = "initial.vtu" if k < 0 else f"step_{k:03d}.vtu"
        recs = [r for r in res.records if r.step == k]
        if (folder.out / name).exists() and recs:
            r = recs[-1]
            out.append((Snapshot(k, r.T, r.force, r.time, None, None), name))
    return out


def _truncated(scene: Scene, n: int) -> Scene:
    import copy

    sc = copy.copy(scene)
    sc.steps = scene.steps[:n]
    return sc


def _prepare(folder: RunFolder, scene: Scene, solver: str, fp: str, resume: bool):
    """('fresh', None), ('resume', Resume) or ('done', result dict)."""
    man = folder._manifest()
    if resume and man is not None:
        if man.get("fingerprint") != fp or man.get("solver") != solver:
            raise OutputError(f"{folder.out}: holds a run of scene {man.get('scene')!r} with {man.get('solver')} "
                              f"(fingerprint {man.get('fingerprint')}), not this one ({scene.name!r} with {solver}, "
                              f"{fp}); run without --resume to start afresh")
        rj = folder.out / "result.json"
        if rj.exists():
            try:
                old = json.loads(rj.read_text())
            except ValueError:
                old = {}
            if old.get("converged") and not old.get("partial") and old.get("fingerprint") == fp:
                return "done", old
        ck = folder.last_checkpoint(fp)
        if ck is not None:
            (folder.out / "result.json").unlink(missing_ok=True)
            return "resume", ck
    folder.clear()
    folder.write_manifest(scene, solver, fp)
    return "fresh", None


def _result(sol: Solution, writer: _Writer, fp: str, wall: float) -> dict:
    res = result_dict(sol.solver, sol.scene, sol.lattice, records=sol.records, snapshots=sol.snapshots,
                      rupture=sol.rupture, failed_attempts=sol.failed_attempts, settings=sol.settings,
                      info=sol.info, wall_s=wall, fingerprint=fp, resumed_from_step=sol.resumed_from_step,
                      snapshot_files=writer.files)
    if writer.series:  # every protocol step of the folder, also those before a resume
        res["snapshots"] = [{"step": s.step, "T": s.T, "force": s.force, "time": s.time, "file": name}
                            for s, name in writer.series]
    return res


def _write_failure(folder: RunFolder, writer: _Writer, e: SolveFailure, fp: str, t0: float) -> None:
    sol = e.solution
    lg = e.last_good
    if lg is not None and lg.x is not None:
        write_vtu(folder.out / "last_good.vtu", writer.lat, lg.x, lg.fields)
        atomic_save_npz(folder.out / "last_good_state.npz", x=lg.x, pU=lg.fields["pU"], step=lg.step, T=lg.T,
                        force=lg.force, time=lg.time)
    if sol is None:
        return
    res = result_dict(sol.solver, sol.scene, sol.lattice, records=sol.records, snapshots=sol.snapshots,
                      rupture=None, failed_attempts=e.attempts, settings=sol.settings, info=sol.info,
                      wall_s=time.perf_counter() - t0, fingerprint=fp, resumed_from_step=sol.resumed_from_step,
                      error=str(e), failed_step=e.step, last_good=lg, snapshot_files=writer.files)
    if res.get("last_good") is not None:
        res["last_good"]["file"] = "last_good_state.npz"
    atomic_write_json(folder.out / "result.json", res)
