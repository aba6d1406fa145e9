"""The three design targets of docs/design.md, each designed with both solvers and re-run by the other.

    PYTHONHASHSEED=0 .venv/bin/python scripts/design_targets.py [--out out/design] [--solvers glsm,fem]
        [--skip-existing] [--keep docs/design_results] [NAME ...]

For every design file (designs/curl.toml, saddle.toml, s_strip.toml; or the NAMEs given) and each
solver: ``loopgel design`` (designed with that solver, the binary design re-run by the other one),
into OUT/NAME_SOLVER/.  For the curl, the forward bilayer with loops in one layer
(scenes/fig5a_bilayer.toml) is evaluated against the same target with both solvers, and the designed
pattern is compared with it (OUT/curl_bilayer.json).  Prints the table of docs/design.md (markdown)
and writes OUT/summary.json.  ``--keep DIR`` copies each run's small files (design.json,
design_scene.toml, design_render.png) and curl_bilayer.json to DIR/ (the table of docs/design.md is
generated from them by scripts/design_table.py).  Takes about an hour on the project machine.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

NAMES = ("curl", "saddle", "s_strip")


def _bilayer_check(res: dict, out: Path) -> dict:
    """The forward bilayer (loops in the bottom layer) against the curl target, and the design's
    agreement with its pattern (either orientation: the alignment may turn the sheet over)."""
    from loopgel.core.lattice import build_lattice
    from loopgel.core.scene import load_scene
    from loopgel.design.run import build_targets
    from loopgel.design.spec import load_design
    from loopgel.runner.registry import solve

    spec = load_design(ROOT / "designs" / "curl.toml")
    sc = load_scene(ROOT / "scenes" / "fig5a_bilayer.toml")
    lat = build_lattice(sc)
    rows = {}
    for name in ("glsm", "fem"):
        sol = solve(name, sc, **spec.settings.get(name, {}))
        t = build_targets(spec, lat)[0]
        _, _, info = t.value_grad(sol.x)
        rows[name] = info["shape_error"]
    bil = (lat.cell_mat == 1).astype(float)
    z = np.load(out / "fraction.npz")
    fb = z["f_binary"]
    flipped = bil.reshape(sc.shape)[:, :, ::-1].ravel()  # loops on top instead
    agree = max(float(np.mean(fb == bil)), float(np.mean(fb == flipped)))
    return {"bilayer_shape_error": rows, "pattern_agreement": agree}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("names", nargs="*", default=list(NAMES))
    ap.add_argument("--out", default=str(ROOT / "out" / "design"))
    ap.add_argument("--solvers", default="glsm,fem")
    ap.add_argument("--skip-existing", action="store_true", help="keep runs whose design.json exists")
    ap.add_argument("--keep", default=None, help="copy the small files of every run to this folder")
    args = ap.parse_args(argv)
    from loopgel.design.run import run_design

    out = Path(args.out)
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    for name in args.names:
        for solver in args.solvers.split(","):
            d = out / f"{name}_{solver}"
            t0 = time.perf_counter()
            if args.skip_existing and (d / "design.json").exists():
                res = json.loads((d / "design.json").read_text())
                t0 -= res["wall_s"]
            else:
                res = run_design(ROOT / "designs" / f"{name}.toml", d, solver=solver)
            entry = {"solver": solver, "check": res["check"], "table": res["table"],
                     "iterations": res["history"][-1]["iteration"], "evaluations": res["evaluations"],
                     "optimise_s": res["optimise_s"], "wall_s": time.perf_counter() - t0,
                     "initial_shape_error": res["history"][0]["shape_error"],
                     "loop_fraction": res["loop_fraction_binary"]}
            if name == "curl":
                bil = out / "curl_bilayer.json"
                checks = json.loads(bil.read_text()) if bil.exists() else {}
                if solver not in checks:
                    checks[solver] = _bilayer_check(res, d)
                    bil.write_text(json.dumps(checks, indent=2))
                entry.update(checks[solver])
            summary[f"{name}_{solver}"] = entry
            (out / "summary.json").write_text(json.dumps(summary, indent=2))
            if args.keep:
                keep = Path(args.keep) / f"{name}_{solver}"
                keep.mkdir(parents=True, exist_ok=True)
                for f in ("design.json", "design_scene.toml", "design_render.png"):
                    if (d / f).exists():
                        shutil.copyfile(d / f, keep / f)
                if name == "curl":
                    shutil.copyfile(out / "curl_bilayer.json", Path(args.keep) / "curl_bilayer.json")
    print("| target | designed with | iterations | start | continuous | binary, same solver | binary, other solver |"
          " wall |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for key, e in summary.items():
        t = e["table"]
        other = t[2]["shape_error_%"] if len(t) > 2 else float("nan")
        print(f"| {key.rsplit('_', 1)[0]} | {e['solver']} (check: {e['check']}) | {e['iterations']} | "
              f"{100 * e['initial_shape_error']:.2f} % | {t[0]['shape_error_%']:.2f} % | "
              f"{t[1]['shape_error_%']:.2f} % | {other:.2f} % | {e['wall_s'] / 60:.1f} min |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
