"""The ``loopgel`` command line (``loopgel --help``; every subcommand has its own ``--help``).

Exit codes: 0 success; 2 bad input (a scene, a setting, a command-line value, the output
folder or a file that cannot be written: one line ``file: key: problem``); 3 a solve that failed
after all step cutting (the step, its residual history and the last good state are written to
``--out``); 130 SIGINT, 143 SIGTERM (every completed protocol step is kept; ``run --resume``
continues).  Every message is one line on stderr, with control characters of names escaped.
"""

from __future__ import annotations

import argparse
import difflib
import os
import re
import signal
import sys
import tempfile
import traceback
from dataclasses import fields

from loopgel import __version__
from loopgel.core.errors import EXIT_BAD_INPUT, LoopgelError, OutputError, SettingError, printable
from loopgel.core.settings import FemSettings, GlsmSettings, Stepping

EXAMPLES = {
    "curves": "loopgel curves fig4 --out out/curves",
    "check": "loopgel check scenes/*.toml",
    "run": "loopgel run scenes/fig5a_bilayer.toml --solver fem --refine 2 --out out/fig5a_fem\n"
           "  mpirun -n 2 loopgel run scenes/fig7a_bilayer.toml --solver fem --linear gamg --out out/fig7a",
    "compare": "loopgel compare scenes/fig5a_bilayer.toml --out out/compare",
    "study": "loopgel study accuracy scenes/fig5a_bilayer.toml --out out/study",
    "gallery": "loopgel gallery --quick --out out/gallery",
    "design": "loopgel design designs/curl.toml --out out/design_curl",
}

# command-line flag -> (solver or None for both, setting name); help and defaults from loopgel.core.settings
FLAGS = {
    "--mode": ("glsm", "mode"), "--method": ("glsm", "method"), "--integrator": ("glsm", "integrator"),
    "--refine": ("fem", "refine"), "--degree": ("fem", "degree"), "--quadrature": ("fem", "quadrature"),
    "--linear": ("fem", "linear"),
}
STEP_FLAGS = {"--dt": "dt", "--dt-tol": "dt_tol", "--scheme": "scheme", "--max-cuts": "max_cuts"}


def _doc(cls, name: str) -> tuple[str, object, tuple | None]:
    f = {f.name: f for f in fields(cls)}[name]
    return f.metadata.get("doc", ""), f.default, f.metadata.get("choices")


def _add_setting(p: argparse.ArgumentParser, flag: str, cls, name: str, solver: str | None) -> None:
    doc, default, choices = _doc(cls, name)
    typ = type(default)
    who = f"{solver} only; " if solver else ""
    p.add_argument(flag, dest=name, default=None, type=typ, choices=choices,
                   help=f"{who}{doc} (scene key {cls.table}.{name}; default: the scene's, else {default!r})")


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error (usage on --help, not with every mistake)."""

    def __init__(self, *a, **kw) -> None:
        kw.setdefault("allow_abbrev", False)  # --sol is not --solver: a typo is an error, not a guess
        super().__init__(*a, **kw)
        self.commands: dict[str, argparse.ArgumentParser] = {}
        self.argv: list[str] = []

    def error(self, message: str):  # type: ignore[override]
        prog, hint = self.prog, ""
        cmd = next((a for a in self.argv if a in self.commands), None)
        if cmd is not None:
            prog = self.commands[cmd].prog
        m = re.match(r"unrecognized arguments: (.*)", message)
        if m and cmd is not None:
            known = [o for a in self.commands[cmd]._actions for o in a.option_strings]
            for bad in m.group(1).split():
                word = bad.split("=")[0]
                close = [o for o in known if o.startswith(word) and len(word) > 2] \
                    or difflib.get_close_matches(word, known, n=1, cutoff=0.6)
                if bad.startswith("-") and close:
                    hint = f"; did you mean {close[0]}?"
                    break
        self.exit(EXIT_BAD_INPUT, f"{prog}: error: {printable(message)}{hint} (see {prog} --help)\n")


def _parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    ap = _Parser(prog="loopgel", formatter_class=fmt,
                                 description="Polymer gels patterned with loops: a gel lattice spring model (glsm) "
                                 "and a finite-element model (fem), cross-checked.", epilog=__doc__)
    ap.add_argument("--version", action="version", version=f"loopgel {__version__}")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")

    def cmd(name: str, help_: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_, formatter_class=fmt,
                           epilog=f"example:\n  {EXAMPLES[name]}")
        ap.commands[name] = p
        return p

    c = cmd("curves", "the paper's homogeneous curves (Figs. 2, 3, 4, 9) as CSV and PNG")
    c.add_argument("which", choices=["fig2", "fig3", "fig4", "fig9", "all"], help="which figure")
    c.add_argument("--out", default="out/curves", help="output folder (default: %(default)s)")
    k = cmd("check", "validate scene files (and their initial state) and print a summary of each")
    k.add_argument("scenes", nargs="+", metavar="SCENE", help="scene files (TOML)")
    r = cmd("run", "run one scene with one solver into an output folder")
    r.add_argument("scene", help="scene file (TOML)")
    r.add_argument("--solver", choices=["glsm", "fem"], default="glsm", help="solver (default: %(default)s)")
    r.add_argument("--out", required=True, help="output folder (result.json, VTU series, checkpoints)")
    r.add_argument("--resume", action="store_true",
                   help="continue after the last completed protocol step in --out (default: start afresh)")
    r.add_argument("--stop-after", type=int, default=None, metavar="N",
                   help="solve only the first N protocol steps (resume later with --resume; default: all)")
    r.add_argument("--tol", type=float, default=None,
                   help="equilibrium tolerance of the chosen solver (scene key solver.glsm.tol / solver.fem.tol; "
                        f"default: the scene's, else {GlsmSettings().tol:g} for glsm, {FemSettings().tol:g} for fem)")
    for flag, (solver, name) in FLAGS.items():
        _add_setting(r, flag, GlsmSettings if solver == "glsm" else FemSettings, name, solver)
    for flag, name in STEP_FLAGS.items():
        _add_setting(r, flag, Stepping, name, None)
    r.add_argument("--petsc", default=None, metavar="OPTIONS",
                   help="fem only; PETSc options for the FEM solver, e.g. --petsc '-snes_monitor -ksp_view' "
                        "(added to the scene's solver.fem.petsc; the solver's option prefix gel_ is added; "
                        "recorded in result.json; default: none; docs/output.md)")
    r.add_argument("--quiet", action="store_true", help="no progress output (default: progress on stderr, rank 0)")
    m = cmd("compare", "cross-check FEM against gLSM on one scene: the ladder, report.html, metrics.json")
    m.add_argument("scene", nargs="?", default=None, help="scene file (default: scenes/fig5a_bilayer.toml)")
    m.add_argument("--out", default="out/compare", help="output folder (default: %(default)s)")
    m.add_argument("--full", action="store_true",
                   help="the full ladder, FEM Q1 k = 1, 2, 3 and Q2 k = 1 (Q1 k = 3: 22k dofs on the default "
                        "scene, minutes more) (default: Q1 k = 1, 2 and Q2 k = 1, with the gLSM both ways)")
    s = cmd("study", "accuracy against wall time for every solver knob")
    s.add_argument("what", choices=["accuracy"], help="which study")
    s.add_argument("scene", help="scene file")
    s.add_argument("--out", default="out/study", help="output folder (default: %(default)s)")
    s.add_argument("--plan", default="full",
                   help="which points: full (every knob), small (a second scene: gLSM refined, FEM Q1 k = 1-3, "
                        "Q2 k = 1, 2), extra (slow points, with full: full+extra), tiny (default: %(default)s)")
    s.add_argument("--fresh", action="store_true", help="rerun every point (default: reuse OUT/runs/*.json)")
    s.add_argument("--tables-only", action="store_true",
                   help="run nothing: the tables and plot from the points recorded in OUT/runs "
                        "(default: run the points not yet recorded)")
    g = cmd("gallery", "every sample of the paper with both solvers, one HTML page")
    g.add_argument("--out", default="out/gallery", help="output folder (default: %(default)s)")
    g.add_argument("--quick", action="store_true",
                   help="the quick set: gLSM and FEM k = 1, looser tolerances (default: the full set, "
                        "FEM refined too, long)")
    g.add_argument("--only", default=None, help="comma-separated figures (fig4,fig5a,fig5c,fig5e,fig6,fig7,fig8,fig9,"
                   "fig10,fig11; default: all)")
    g.add_argument("--resume", action="store_true",
                   help="reuse the solves stored in OUT/runs/ by an earlier run with the same settings and "
                        "solver code (an interrupted gallery, or figures run apart with --only); default: "
                        "solve afresh (every solve is stored all the same)")
    d = cmd("design", "inverse design: the loop pattern that turns the sample into a target shape "
            "(docs/design.md)")
    d.add_argument("design", metavar="DESIGN", help="design file (TOML): sample scene, target, optimiser")
    d.add_argument("--out", required=True, help="output folder (design_scene.toml, design.json, report.html)")
    d.add_argument("--solver", choices=["glsm", "fem"], default=None,
                   help="design with this solver (default: the design file's; the check solver is then the other one)")
    d.add_argument("--no-check", action="store_true",
                   help="skip the re-run of the binary design by the check solver (default: re-run it)")
    d.add_argument("--no-render", action="store_true",
                   help="no renders, report.html without pictures (default: render)")
    d.add_argument("--resume", action="store_true",
                   help="continue after the last completed continuation stage (beta) of the design in --out "
                        "(design_checkpoint.npz; default: start afresh)")
    d.add_argument("--quiet", action="store_true", help="no progress output (default: progress lines)")
    return ap


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like SIGINT (completed steps are kept); exit code 128 + 15."""

    exit_code = 143  # also read by glsm.linear when a worker thread is left in a C library


def _on_sigterm(signum, frame):  # noqa: ARG001
    raise _Terminated()


def _mpi_size_rank() -> tuple[int, int]:
    """(size, rank) of an MPI launch, read from the launcher's environment (no MPI import)."""
    for size_key, rank_key in (("OMPI_COMM_WORLD_SIZE", "OMPI_COMM_WORLD_RANK"), ("PMI_SIZE", "PMI_RANK"),
                               ("PMIX_SIZE", "PMIX_RANK"), ("MPI_LOCALNRANKS", "MPI_LOCALRANKID")):
        if size_key in os.environ:
            return int(os.environ[size_key]), int(os.environ.get(rank_key, "0"))
    return 1, 0


def _overrides(args: argparse.Namespace) -> tuple[dict, dict]:
    over, wrong = {}, []
    for flag, (solver, name) in FLAGS.items():
        v = getattr(args, name)
        if v is None:
            continue
        if solver != args.solver:
            wrong.append((flag, solver))
        over[name] = v
    if args.petsc is not None and not hasattr(_solver(args.solver), "petsc_options"):
        wrong.append(("--petsc", "fem"))
    if wrong:
        flag, solver = wrong[0]
        raise SettingError(flag, f"is a {solver} setting; it does nothing with --solver {args.solver}")
    if args.tol is not None:
        over["tol"] = args.tol
    stepping = {name: getattr(args, name) for name in STEP_FLAGS.values() if getattr(args, name) is not None}
    return over, stepping


def _solver(name: str):
    """The solver module ``name`` through the registry (what it declares: loopgel/runner/registry.py)."""
    # lazy: start-up time (each command loads only what it runs; the solvers load numpy, dolfinx)
    from loopgel.runner.registry import solver

    return solver(name)


def _flags_given(args: argparse.Namespace) -> dict[str, str]:
    """The scene keys the command line sets, each with its flag (an error about the key names it)."""
    given = {f"{(GlsmSettings if solver == 'glsm' else FemSettings).table}.{name}": flag
             for flag, (solver, name) in FLAGS.items() if getattr(args, name) is not None}
    given.update({f"{Stepping.table}.{name}": flag for flag, name in STEP_FLAGS.items()
                  if getattr(args, name) is not None})
    if args.tol is not None:
        given[f"solver.{args.solver}.tol"] = "--tol"
    return given


def _cmd_run(args: argparse.Namespace) -> int:
    # lazy: start-up time (each command loads only what it runs)
    from loopgel.core.scene import load_scene
    from loopgel.runner.run import run

    size, rank = _mpi_size_rank()
    over, stepping = _overrides(args)
    mod = _solver(args.solver)
    if size > 1 and not getattr(mod, "PARALLEL", False):
        raise SettingError(f"--solver {args.solver}", f"the {mod.TITLE} runs on one process, not under mpirun "
                           f"({size} ranks)")
    if not args.out.strip():
        raise OutputError("--out: is empty (give an output folder)")
    scene = load_scene(args.scene)
    comm = mod.world() if hasattr(mod, "world") else None
    if args.petsc:  # each option checked by PETSc first (a bad one: one line naming --petsc); they
        # follow the scene's solver.fem.petsc (PETSc: the last one of a name wins)
        mod.petsc_options(args.petsc)
        over["petsc"] = f"{scene.fem.petsc} {args.petsc}".strip()
    try:  # run checks the settings (once, before the folder is touched); a flag's error names the flag
        res = run(scene, args.solver, args.out, overrides=over, stepping=stepping, resume=args.resume,
                  progress=not args.quiet, comm=comm, stop_after=args.stop_after)
    except SettingError as e:
        given = _flags_given(args)
        if e.key in given:
            raise SettingError(given[e.key], f"{e.problem} (scene key {e.key})") from None
        raise
    if res is not None and rank == 0 and res.get("already_complete"):
        _say(f"{args.solver}: {printable(args.out)}: the run is already complete; result.json left as it is")
    elif res is not None and rank == 0:
        rup = res.get("rupture")
        extra = f"; rupture at F = {rup['force']:.5g}" if rup else ""
        _say(f"{args.solver}: wrote {printable(args.out)}/result.json (wall {res.get('wall_time_s', 0.0):.2f} s"
             f"{extra})")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    # lazy: start-up time (each command loads only what it runs)
    from loopgel.core.lattice import build_lattice, check_protocol_states
    from loopgel.core.scene import load_scene

    for path in args.scenes:
        sc = load_scene(path)
        build_lattice(sc)  # the initial state of every material exists, loads balance, ...
        check_protocol_states(sc)  # ... and a free-swelling state at every protocol temperature
        _say(sc.summary())
    return 0


def _log(msg: str) -> None:
    print(printable(msg), flush=True)


class _ClosedPipeSafe:
    """stdout for the commands that write results (run, compare, study, gallery, design): a reader
    that leaves (``loopgel design ... | head -1``) silences the progress lines, it does not stop the
    work -- exit 0 would otherwise claim a result that was never written."""

    def __init__(self, stream) -> None:
        self._stream = stream

    def write(self, text: str) -> int:
        try:
            return self._stream.write(text)
        except BrokenPipeError:
            self._closed()
            return len(text)

    def flush(self) -> None:
        try:
            self._stream.flush()
        except BrokenPipeError:
            self._closed()

    def _closed(self) -> None:
        try:
            self._stream = open(os.devnull, "w")  # noqa: SIM115 - kept open until exit
        except OSError:
            pass

    def __getattr__(self, name: str):
        return getattr(self._stream, name)


def _joined_values(argv: list[str]) -> list[str]:
    """``--petsc -ksp_monitor`` as ``--petsc=-ksp_monitor``: the value of --petsc starts with a
    dash, which argparse would take for an option of its own."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--petsc" and i + 1 < len(argv):
            out.append(f"--petsc={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    ap.argv = _joined_values(sys.argv[1:] if argv is None else list(argv))
    args = ap.parse_args(ap.argv)
    if args.cmd in ("check", "curves") or isinstance(sys.stdout, _ClosedPipeSafe):
        return _main(args)
    saved = sys.stdout
    sys.stdout = safe = _ClosedPipeSafe(saved)
    try:
        return _main(args)
    finally:
        if sys.stdout is safe:  # a closed pipe: /dev/null, so that the flush at exit says nothing
            sys.stdout = safe._stream if safe._stream is not saved else saved


def _main(args: argparse.Namespace) -> int:
    _, rank = _mpi_size_rank()
    try:
        signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread
        pass
    try:
        if args.cmd == "curves":
            # lazy: start-up time (each command loads only what it runs)
            from loopgel.core.curves import make

            for p in make(args.which, args.out):
                _say(str(p))
            return 0
        if args.cmd == "check":
            return _cmd_check(args)
        if args.cmd == "run":
            return _cmd_run(args)
        if args.cmd == "compare":
            # lazy: start-up time (each command loads only what it runs)
            from loopgel.compare.report import compare_scene

            compare_scene(args.scene, args.out, full=args.full)
            return 0
        if args.cmd == "study":
            # lazy: start-up time (each command loads only what it runs)
            from loopgel.compare.study import accuracy_study

            accuracy_study(args.scene, args.out, plan_name=args.plan, resume=not args.fresh,
                           run=not args.tables_only)
            return 0
        if args.cmd == "design":
            # lazy: start-up time (each command loads only what it runs)
            from loopgel.design.run import run_design

            run_design(args.design, args.out, log=(lambda m: None) if args.quiet else _log,
                       check=not args.no_check, render=not args.no_render, solver=args.solver, resume=args.resume)
            return 0
        if args.cmd == "gallery":
            # lazy: start-up time (each command loads only what it runs)
            from loopgel.compare.gallery import gallery

            gallery(args.out, quick=args.quick, only=_gallery_only(args.only), resume=args.resume)
            return 0
    except LoopgelError as e:
        if rank == 0:
            _error(str(e))
        return e.exit_code
    except BrokenPipeError:  # loopgel check ... | head -1: the reader has all it wanted (check and curves only:
        _silence_stdout()    # the other commands' stdout survives a closed pipe)
        return 0
    except OSError as e:  # a file that cannot be written (a full disk, /dev/full, no permission)
        if rank == 0:
            why = e.strerror or str(e)
            _error(f"{e.filename}: {why}" if e.filename is not None else f"writing output: {why}")
        _silence_stdout()
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as e:
        what = "terminated (SIGTERM)" if isinstance(e, _Terminated) else "interrupted"
        kept = "; completed steps are kept (continue with --resume)" if args.cmd == "run" else ""
        if rank == 0:
            print(f"loopgel: {what}{kept}", file=sys.stderr)
        return 143 if isinstance(e, _Terminated) else 130
    except Exception as e:  # noqa: BLE001 - the last resort: one line and a traceback file, never a traceback
        where = _traceback_file(e, args)
        _error(f"internal error ({type(e).__name__}: {str(e)[:200]}); "
               + (f"the traceback is in {where}" if where else "no traceback file could be written")
               + " (please report it)")
        return 1
    return 1


def _traceback_file(e: BaseException, args: argparse.Namespace) -> str | None:
    """The traceback of ``e`` (and the command line) in a new file under the temporary folder."""

    try:
        fd, name = tempfile.mkstemp(prefix="loopgel-traceback-", suffix=".txt")
        with os.fdopen(fd, "w") as f:
            f.write(f"loopgel {' '.join(sys.argv[1:])}\n{vars(args)!r}\n\n")
            f.write("".join(traceback.format_exception(e)))
        return name
    except OSError:
        return None


def _gallery_only(only: str | None) -> list[str] | None:
    """--only of ``loopgel gallery``: known figure keys, or one clear message."""
    if only is None:
        return None
    # lazy: start-up time (each command loads only what it runs)
    from loopgel.compare.gallery import MAKERS

    keys = [k.strip() for k in only.split(",") if k.strip()]
    bad = [k for k in keys if k not in MAKERS]
    if bad or not keys:
        raise SettingError("--only", f"unknown figure {', '.join(bad) or repr(only)} (one of {', '.join(MAKERS)})")
    return keys


def _error(message: str) -> None:
    """One line on stderr: the message with control characters escaped."""
    try:
        print(f"loopgel: error: {printable(message)}", file=sys.stderr, flush=True)
    except OSError:
        pass


def _say(text: str) -> None:
    """A line on stdout; a stdout that cannot be written (not a closed pipe) is one OutputError."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        raise
    except OSError as e:
        _silence_stdout()
        raise OutputError(f"standard output: cannot be written ({e.strerror or e})") from None


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's flush at exit prints nothing more."""
    try:
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - kept open until exit
    except OSError:
        pass


def entry() -> None:
    """The process entry (console script ``loopgel``, ``python -m loopgel_cli``): exit with main's code.
    After an interrupt of a run that loaded the compiled gLSM kernels, at once (``os._exit``, streams
    flushed): the completed steps are on disk, and tearing numba's LLVM down at interpreter exit costs
    0.2-0.5 s of CPU, more than the signal's answer may take (tests/test_glsm_linear.py)."""
    code = main()
    if code in (130, 143) and "numba" in sys.modules:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
