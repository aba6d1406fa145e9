"""``loopgel run``: one scene, one solver, one output folder (docs/output.md).

Files in ``--out`` (all written atomically: a temporary name, then a rename):

* ``result.json``: the schema of ``loopgel.core.results.result_dict`` (same keys for both solvers);
* ``initial.vtu``, ``step_XXX.vtu`` (initial lattice points + ``displacement``, per-element
  phi, p_U, lam_bar, material) at the end of every protocol step;
* ``frame_XXXX.vtu``, one per accepted point (the initial state, every increment / time step),
  the same fields plus the frame's T, force, time as field data, and ``series.pvd`` listing them
  in protocol order, timestep = the protocol's variable (``loopgel.core.results.series_axis``:
  temperature for temperature steps, force for ramps, time in dynamics, else the point's
  index): the same frames and time values as the FEM's XDMF;
* ``state_XXX.npz`` after every completed protocol step (the solver's full state, the path so
  far and the run's fingerprint): ``--resume`` continues after the last one;
* fem: ``fem_series.xdmf`` + ``.h5``, the FEM mesh with displacement and cell fields phi, p_U,
  lam_bar, material at every accepted point (loopgel/fem/output.py);
* ``steps.json``: the accepted points so far (rewritten after every protocol step);
* on a failed solve ``last_good.vtu`` and ``last_good_state.npz`` (exit code 3);
* ``.loopgel-run.json``: which scene, solver and fingerprint the folder belongs to.

A protocol step's files (VTU, series.pvd, state, steps.json) are written together or not at
all (:class:`loopgel.core.results.FileSet`): SIGINT / SIGTERM wait until they are, and a write that
fails (a full disk) leaves the previous step's files as they were and stops the run with one
line (exit code 2).  Everything that can be checked before the run (scene, lattice, settings,
solver, folder) is checked before anything in the folder is touched.

A folder is used by one run at a time (an advisory lock, released when the process ends, even
by kill -9).  A fresh run clears the files an earlier loopgel run wrote there and refuses a
non-empty folder that loopgel did not write.  Under mpirun rank 0 writes; the gLSM refuses to
run on several ranks.
"""

from __future__ import annotations

import contextlib
import copy
import errno
import fcntl
import json
import math
import os
import signal
import sys
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from loopgel.core.contract import Resume, Snapshot, Solution, SolveFailure, StepRecord
from loopgel.core.errors import CheckpointError, LoopgelError, OutputError, printable
from loopgel.core.lattice import build_lattice, check_protocol_states
from loopgel.core.results import FileSet, ensure_folder, frame_time, pvd_text, result_dict, series_axis
from loopgel.core.scene import Scene, check_settings, given_settings
from loopgel.runner.progress import Progress
from loopgel.runner.registry import check as check_solver
from loopgel.runner.registry import solver as get_solver

__all__ = ["run", "RunFolder", "OutputError", "CheckpointError"]

MANIFEST = ".loopgel-run.json"
LOCK = ".loopgel.lock"
OWNED = ("result.json", "steps.json", "series.pvd", "initial.vtu", "step_*.vtu", "frame_*.vtu", "state_*.npz",
         "partial_*.npz",
         "last_good.vtu",
         "last_good_state.npz", "fem_series.xdmf", "fem_series.h5", ".*.tmp", ".*.tmp.vtu", MANIFEST)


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


def _write(what: str, folder: Path, stage) -> None:
    """``stage(fs)`` files into a FileSet and commit them together; a failure (a full disk, no
    permission) leaves the files as they were and becomes one OutputError."""
    fs = FileSet()
    try:
        stage(fs)
        fs.commit()
    except OSError as e:
        fs.abort()
        raise OutputError(f"{folder}: {what} could not be written ({e.strerror or e}); the files of the "
                          "steps before it are kept") from None


class _Unreadable(CheckpointError):
    """A checkpoint file that cannot be read (truncated, damaged, incomplete): an older one may do."""

    def __init__(self, message: str, why: str) -> None:
        super().__init__(message)
        self.why = why


class RunFolder:
    """The output folder of one run: lock, ownership, checkpoints (rank 0 only touches files)."""

    def __init__(self, out: str | Path) -> None:
        self.out = Path(out)
        self._lock_fd: int | None = None

    def open(self) -> None:
        out = ensure_folder(self.out)
        try:  # never through a symbolic link (a planted .loopgel.lock would create or lock its target)
            fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | os.O_CLOEXEC, 0o644)
        except OSError as e:
            if e.errno == errno.ELOOP or (out / LOCK).is_symlink():
                raise OutputError(f"{out}: {LOCK} is a symbolic link, not loopgel's lock file; remove it or use "
                                  "another --out") from None
            raise OutputError(f"{out}: cannot write there ({e.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            os.close(fd)
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputError(f"{out}: cannot lock the folder ({e.strerror}); use a local folder for --out") \
                    from None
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
            m = json.loads((self.out / MANIFEST).read_text())
        except (OSError, ValueError):
            return None
        return m if isinstance(m, dict) else None

    def owned_files(self) -> list[Path]:
        return sorted({p for pat in OWNED for p in self.out.glob(pat)})

    def clear(self) -> None:
        """Start afresh: remove what an earlier loopgel run wrote; refuse a foreign folder."""
        others = [p for p in self.out.iterdir() if p.name != LOCK]
        if not others:
            return
        if self._manifest() is None:
            why = "its .loopgel-run.json is unreadable" if (self.out / MANIFEST).exists() else \
                "was not written by loopgel run"
            raise OutputError(f"{self.out}: the folder is not empty and {why} ({others[0].name}, ...); use an empty "
                              "or new --out")
        # the manifest last: a clear interrupted half-way still leaves a folder loopgel owns
        owned = sorted(self.owned_files(), key=lambda p: p.name == MANIFEST)
        with _signals_deferred():
            for p in owned:
                try:
                    p.unlink(missing_ok=True)
                except OSError as e:
                    raise OutputError(f"{p}: cannot remove this file of the earlier run ({e.strerror})") from None

    def write_manifest(self, scene: Scene, solver: str, fingerprint: str) -> None:
        man = {"scene": scene.name, "scene_file": scene.path, "solver": solver, "fingerprint": fingerprint,
               "pid": os.getpid(), "started": time.strftime("%Y-%m-%dT%H:%M:%S")}
        _write(MANIFEST, self.out, lambda fs: fs.add_json(self.out / MANIFEST, man))

    # --- checkpoints -------------------------------------------------------------------------
    def stage_checkpoint(self, fs: FileSet, snap: Snapshot, records: list[StepRecord], fingerprint: str,
                         partial: bool = False) -> None:
        """``state_KKK.npz`` after protocol step KKK, or (``partial``) ``partial_KKK.npz`` after an
        increment inside it (replaced by each later increment, removed with the step's state)."""
        meta = {"fingerprint": fingerprint, "step": snap.step, "T": snap.T, "force": snap.force, "time": snap.time,
                "records": [r.to_dict() for r in records]}
        arrays = {f"ck_{k}": v for k, v in (snap.checkpoint or {}).items()}
        name = f"partial_{snap.step:03d}.npz" if partial else f"state_{snap.step:03d}.npz"
        fs.add_npz(self.out / name, meta=np.array(json.dumps(meta)), **arrays)

    def last_checkpoint(self, fingerprint: str, n_steps: int) -> Resume | None:
        """The newest checkpoint to resume from.  When the newest is unreadable (truncated by a
        kill or a full disk, damaged) and the one before it is good, that one, after a warning
        line; a checkpoint of another scene or discretisation is refused whatever its age."""
        files = sorted(self.out.glob("state_*.npz"))
        full = None
        for i in range(len(files) - 1, -1, -1):
            try:
                full = self._checkpoint(files[i], fingerprint, n_steps)
                break
            except _Unreadable as e:
                if i == 0 or files[i - 1].name != f"state_{int(files[i].stem[6:]) - 1:03d}.npz":
                    raise CheckpointError(str(e)) from None
                print(f"loopgel: warning: {printable(e.why)}; resuming from {files[i - 1].name}, the one before it",
                      file=sys.stderr, flush=True)
        nxt = 0 if full is None else full.step + 1
        part = self.out / f"partial_{nxt:03d}.npz"
        if nxt < n_steps and part.is_file():  # increments of the next step were kept: resume inside it
            try:
                return self._checkpoint(part, fingerprint, n_steps, partial=True)
            except _Unreadable as e:
                where = f"from {files[-1].name}" if full is not None else "from the start"
                print(f"loopgel: warning: {printable(e.why)}; resuming {where}", file=sys.stderr, flush=True)
        return full

    def _checkpoint(self, f: Path, fingerprint: str, n_steps: int, partial: bool = False) -> Resume:
        def bad(why: str) -> CheckpointError:
            return _Unreadable(f"{f}: not a readable loopgel checkpoint ({why}); run without --resume to start "
                               "afresh", f"{f}: not a readable loopgel checkpoint ({why})")

        try:
            with np.load(f) as d:
                meta = json.loads(str(d["meta"]))
                ck = {k[3:]: d[k] for k in d.files if k.startswith("ck_")}
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as e:
            raise bad(f"{type(e).__name__}: {e}") from None
        if not isinstance(meta, dict):
            raise bad("its metadata is not a table")
        if meta.get("fingerprint") != fingerprint:
            raise CheckpointError(f"{f}: this checkpoint belongs to another scene or discretisation (fingerprint "
                                  f"{meta.get('fingerprint')}, this run {fingerprint}); run without --resume to "
                                  "start afresh")
        try:
            step = meta["step"]
            T, F, t = (float(meta[k]) for k in ("T", "force", "time"))
            recs = [StepRecord(**r) for r in meta["records"]]
        except (KeyError, TypeError, ValueError) as e:
            raise bad(f"incomplete metadata: {type(e).__name__} {e}") from None
        if not (isinstance(step, int) and f.name == f"{'partial' if partial else 'state'}_{step:03d}.npz"):
            raise bad(f"it says it holds protocol step {step!r}")
        if partial != ("stepper_partial" in ck):
            raise bad("a partial checkpoint without the step's position" if partial else "a partial checkpoint")
        if not all(map(math.isfinite, (T, F, t))):
            raise bad("non-finite T, force or time")
        if step >= n_steps:
            raise CheckpointError(f"{f}: the folder already holds protocol step {step}, beyond the {n_steps} step(s) "
                                  "of this run (--stop-after?)")
        for k, v in ck.items():
            if not (np.issubdtype(v.dtype, np.number) and np.all(np.isfinite(v))):
                raise bad(f"array {k!r} is not finite numbers")
        return Resume(step - 1 if partial else step, T, F, t, ck, recs)


class _Writer:
    """The observer of a run: progress, snapshots to VTU / PVD / checkpoints, steps.json.

    Under MPI rank 0 writes and tells the other ranks whether it could (so that a full disk
    stops every rank, not only rank 0)."""

    def __init__(self, folder: RunFolder, scene: Scene, solver: str, fingerprint: str, progress: Progress,
                 root: bool, comm: Any = None) -> None:
        self.f, self.sc, self.solver, self.fp = folder, scene, solver, fingerprint
        self.bar, self.root, self.comm = progress, root, comm
        self.series: list[tuple[Snapshot, str]] = []  # the protocol steps' VTU files
        self.frames: list[tuple[float, str]] = []  # (time value, file) of series.pvd
        self.axis, self.axis_label = series_axis(scene)
        self.wants_frames = bool(scene.outputs.get("vtu", True))
        self.files: dict[int, str] = {}
        self.lat = None
        self.xdmf_path: str | None = None  # fem: the FEM's own XDMF series (loopgel/fem/output.py)
        self.stale: list[Path] = []  # removed with the first protocol step written (a resumed run's old result)

    def on_record(self, rec: StepRecord, progress: float) -> None:
        info = f"T={rec.T:.4g} C F={rec.force:.4g}"
        if self.sc.effects.dynamics:
            info += f" t={rec.time:.4g}"
        self.bar.update(progress, f"{info} its={rec.iterations}")

    def on_snapshot(self, snap: Snapshot, records: list[StepRecord]) -> None:
        self._on_root(lambda: self._write_snapshot(snap, records))

    def on_increment(self, snap: Snapshot, records: list[StepRecord]) -> None:
        """After an increment inside a quasi-static step: ``partial_KKK.npz`` (and steps.json), so
        that a kill inside a long step (fig5a: 15 increments in one) loses at most one increment."""
        self._on_root(lambda: _write(f"the checkpoint inside protocol step {snap.step}", self.f.out, lambda fs: (
            self.f.stage_checkpoint(fs, snap, records, self.fp, partial=True),
            fs.add_json(self.f.out / "steps.json", {"steps": [r.to_dict() for r in records]}))))

    def on_frame(self, rec: StepRecord, snap: Snapshot) -> None:
        """Every accepted point: frame_XXXX.vtu and series.pvd (written together)."""
        self._on_root(lambda: self._write_frame(rec, snap))

    def _on_root(self, write) -> None:
        err: OutputError | None = None
        if self.root:
            with _signals_deferred():  # a protocol step's files are written all or none
                try:
                    write()
                except OutputError as e:
                    err = e
        if self.comm is not None and self.comm.size > 1:
            err = self.comm.bcast(err, root=0)
        if err is not None:
            raise err

    def _write_frame(self, rec: StepRecord, snap: Snapshot) -> None:
        k = len(self.frames)
        name = f"frame_{k:04d}.vtu"
        frames = [*self.frames, (frame_time(self.axis, rec.T, rec.force, rec.time, k), name)]

        def stage(fs: FileSet) -> None:
            fs.add_vtu(self.f.out / name, self.lat, snap.x, snap.fields,
                       field_data={"T": rec.T, "force": rec.force, "time": rec.time})
            fs.add_text(self.f.out / "series.pvd", pvd_text(frames, self.axis_label))

        _write(f"the frame of accepted point {k}", self.f.out, stage)
        self.frames = frames

    def _write_snapshot(self, snap: Snapshot, records: list[StepRecord]) -> None:
        name = "initial.vtu" if snap.step < 0 else f"step_{snap.step:03d}.vtu"
        every = int(self.sc.outputs.get("every", 1))
        last = snap.step == len(self.sc.steps) - 1
        series = list(self.series)

        def stage(fs: FileSet) -> None:
            if self.sc.outputs.get("vtu", True) and (snap.step < 0 or last or (snap.step + 1) % every == 0):
                fs.add_vtu(self.f.out / name, self.lat, snap.x, snap.fields,
                           field_data={"T": snap.T, "force": snap.force, "time": snap.time})
                series.append((snap, name))
            if snap.checkpoint is not None:
                self.f.stage_checkpoint(fs, snap, records, self.fp)
            if snap.step >= 0:
                fs.remove(self.f.out / f"partial_{snap.step:03d}.npz")  # the step's increments are in its state
            fs.add_json(self.f.out / "steps.json", {"steps": [r.to_dict() for r in records]})
            for p in self.stale:
                fs.remove(p)

        _write(f"the files of protocol step {snap.step}", self.f.out, stage)
        self.stale = []
        if len(series) > len(self.series):
            self.files[snap.step] = name
        self.series = series


def run(scene: Scene, solver_name: str, out: str | Path, *, overrides: dict | None = None,
        stepping: dict | None = None, resume: bool = False, progress: bool = True, comm: Any = None,
        stop_after: int | None = None) -> dict | None:
    """Run ``scene`` with a solver into ``out`` (module docstring); returns the result dict on
    rank 0.  Raises LoopgelError subclasses (exit 2 bad input / folder, 3 a failed solve)."""
    t0 = time.perf_counter()
    # --- everything that can be refused is refused before the folder is touched ---
    mod = get_solver(solver_name)
    settings = getattr(scene, solver_name).replace(**(overrides or {}))
    st = scene.stepping.replace(**(stepping or {}))
    check_settings(scene, st, given_settings(scene, solver_name, overrides or {}, stepping or {}))
    n_steps = len(scene.steps)
    if stop_after is not None:
        if not 1 <= stop_after <= len(scene.steps):
            raise OutputError(f"--stop-after {stop_after}: the scene has {len(scene.steps)} protocol step(s)")
        scene = _truncated(scene, stop_after)
    lat = build_lattice(scene)  # a material without a stable initial state, unbalanced loads, ...
    check_protocol_states(scene)
    check_solver(solver_name, scene, settings, comm)
    fp = scene.fingerprint(mod.discretisation(scene, settings))
    root = _is_root(comm)
    folder = RunFolder(out)
    try:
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
            raise decision
        kind, res = decision
        if kind == "done":  # (the key marks the returned copy only; result.json stays as it is)
            return {**res, "already_complete": True}
        bar = Progress(f"{solver_name} {scene.name}", enabled=progress and root)
        writer = _Writer(folder, scene, solver_name, fp, bar, root, comm)
        writer.lat = lat
        if hasattr(mod, "compile_note"):
            mod.compile_note(bar.note)
        if getattr(mod, "SERIES", None) and scene.outputs.get("vtu", True):
            writer.xdmf_path = str(folder.out / mod.SERIES)
        if kind == "resume" and root:
            bar.note(f"resuming after protocol step {res.step}")
            writer.series = _earlier_series(folder, res)
            writer.frames = _earlier_frames(folder, res, writer.axis)
            writer.stale = [folder.out / "result.json"]  # it describes an earlier point of this run
        try:
            sol = mod.solve(scene, settings, stepping=st, resume=res if kind == "resume" else None,
                            observer=writer, comm=comm)
        except SolveFailure as e:
            bar.close()
            if root:
                try:
                    _write_failure(folder, writer, e, fp, t0)
                except OutputError as oe:
                    e.args = (f"{e}; and {oe}",)
            raise
        finally:
            bar.close()
        result = None
        if root:
            result = _result(sol, writer, fp, time.perf_counter() - t0)
            result["partial"] = stop_after is not None and stop_after < n_steps
            _write("result.json", folder.out, lambda fs: fs.add_json(folder.out / "result.json", result))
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


def _earlier_frames(folder: RunFolder, res: Resume, axis: str) -> list[tuple[float, str]]:
    """series.pvd's frames of the accepted points before a resume point (their files kept)."""
    out = []
    for k, r in enumerate(res.records):
        name = f"frame_{k:04d}.vtu"
        if not (folder.out / name).exists():
            break
        out.append((frame_time(axis, r.T, r.force, r.time, k), name))
    for stale in folder.out.glob("frame_*.vtu"):  # frames after the checkpoint: written again
        if stale.name >= f"frame_{len(out):04d}.vtu":
            stale.unlink(missing_ok=True)
    return out


def _truncated(scene: Scene, n: int) -> Scene:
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
            except (OSError, ValueError):
                old = {}
            if isinstance(old, dict) and old.get("converged") and not old.get("partial") \
                    and old.get("fingerprint") == fp:
                return "done", old
        ck = folder.last_checkpoint(fp, len(scene.steps))
        if ck is not None:
            for tmp in [*folder.out.glob(".*.tmp"), *folder.out.glob(".*.tmp.vtu")]:
                tmp.unlink(missing_ok=True)  # left by a run killed while writing (we hold the lock)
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
    """last_good.vtu, last_good_state.npz and result.json of a failed solve (all or none)."""
    sol = e.solution
    lg = e.last_good

    def stage(fs: FileSet) -> None:
        if lg is not None and lg.x is not None:
            fs.add_vtu(folder.out / "last_good.vtu", writer.lat, lg.x, lg.fields)
            fs.add_npz(folder.out / "last_good_state.npz", x=lg.x, pU=lg.fields["pU"], step=lg.step, T=lg.T,
                       force=lg.force, time=lg.time)
        if sol is not None:
            res = result_dict(sol.solver, sol.scene, sol.lattice, records=sol.records, snapshots=sol.snapshots,
                              rupture=None, failed_attempts=e.attempts, settings=sol.settings, info=sol.info,
                              wall_s=time.perf_counter() - t0, fingerprint=fp,
                              resumed_from_step=sol.resumed_from_step, error=str(e), failed_step=e.step,
                              last_good=lg, snapshot_files=writer.files)
            if res.get("last_good") is not None:
                res["last_good"]["file"] = "last_good_state.npz"
            fs.add_json(folder.out / "result.json", res)

    _write("the record of the failure", folder.out, stage)
