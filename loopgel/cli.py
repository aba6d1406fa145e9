"""The ``loopgel`` command line.

    loopgel curves {fig2,fig3,fig4,fig9,all} --out DIR
    loopgel check SCENE [SCENE ...]
    loopgel run SCENE --solver {glsm,fem} --out DIR [--refine K] [--degree P] [--resume]
    loopgel compare SCENE --out DIR
    loopgel study accuracy SCENE --out DIR
    loopgel gallery --out DIR [--quick]

Exit codes: 0 success, 2 bad input (one line naming file, key and problem),
3 a solve that failed after all step cutting, 130 SIGINT, 143 SIGTERM (both keep the
completed steps' output; ``run --resume`` continues).
"""

from __future__ import annotations

import argparse
import signal
import sys

from loopgel.errors import LoopgelError


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="loopgel", description="Polymer gels patterned with loops: gLSM and FEM.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("curves", help="the paper's homogeneous curves (CSV + PNG)")
    c.add_argument("which", choices=["fig2", "fig3", "fig4", "fig9", "all"])
    c.add_argument("--out", default="out/curves")
    k = sub.add_parser("check", help="validate scene files and print a summary")
    k.add_argument("scenes", nargs="+")
    r = sub.add_parser("run", help="run one scene with one solver")
    r.add_argument("scene")
    r.add_argument("--solver", choices=["glsm", "fem"], default="glsm")
    r.add_argument("--out", required=True)
    r.add_argument("--refine", type=int, default=None)
    r.add_argument("--degree", type=int, default=None)
    r.add_argument("--mode", choices=["average", "gauss"], default=None, help="gLSM element energy")
    r.add_argument("--resume", action="store_true", help="continue from the last completed step in --out")
    r.add_argument("--quiet", action="store_true")
    m = sub.add_parser("compare", help="cross-check FEM against gLSM on one scene")
    m.add_argument("scene", nargs="?", default=None)
    m.add_argument("--out", default="out/compare")
    s = sub.add_parser("study", help="accuracy against time studies")
    s.add_argument("what", choices=["accuracy"])
    s.add_argument("scene")
    s.add_argument("--out", default="out/study")
    g = sub.add_parser("gallery", help="every sample of the paper, both solvers")
    g.add_argument("--out", default="out/gallery")
    g.add_argument("--quick", action="store_true")
    return ap


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like SIGINT (completed steps are kept); exit code 128 + 15."""


def _on_sigterm(signum, frame):  # noqa: ARG001
    raise _Terminated()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        signal.signal(signal.SIGTERM, _on_sigterm)
    except ValueError:  # not the main thread (main() called from a worker thread)
        pass
    try:
        if args.cmd == "curves":
            from loopgel.curves import make

            for p in make(args.which, args.out):
                print(p)
            return 0
        if args.cmd == "check":
            from loopgel.scene import load_scene

            for path in args.scenes:
                print(load_scene(path).summary())
            return 0
        if args.cmd == "run":
            from loopgel.runner import run_scene

            res = run_scene(
                args.scene,
                args.solver,
                args.out,
                refine=args.refine,
                degree=args.degree,
                mode=args.mode,
                resume=args.resume,
                progress=not args.quiet,
            )
            print(f"{args.solver}: wrote {args.out}/result.json (wall {res['wall_time_s']:.2f} s)")
            return 0
        if args.cmd == "compare":
            from compare.report import compare_scene

            compare_scene(args.scene, args.out)
            return 0
        if args.cmd == "study":
            from compare.study import accuracy_study

            accuracy_study(args.scene, args.out)
            return 0
        if args.cmd == "gallery":
            from compare.gallery import gallery

            gallery(args.out, quick=args.quick)
            return 0
    except LoopgelError as e:
        print(f"loopgel: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt as e:
        what = "terminated (SIGTERM)" if isinstance(e, _Terminated) else "interrupted"
        print(f"loopgel: {what}; completed steps are kept (continue with --resume)", file=sys.stderr)
        return 143 if isinstance(e, _Terminated) else 130
    return 1


if __name__ == "__main__":
    sys.exit(main())
