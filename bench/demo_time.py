"""`make demo`'s two commands on a cold FFCx cache, timed (issue 14: <= 5 minutes).

    .venv/bin/python bench/demo_time.py                 # print, and write docs/demo_time.json
    .venv/bin/python bench/demo_time.py --no-write      # print only

Runs, each in a fresh process, with ``XDG_CACHE_HOME`` a new empty folder (so every FFCx kernel
is compiled, as on a fresh machine) and ``PYTHONHASHSEED=0`` (as the Makefile):

    loopgel curves all --out OUT/curves
    loopgel compare --out OUT/compare        # the default ladder (loopgel/compare/report.py LADDER_Q1/Q2)

with this checkout's ``loopgel`` package (``python -m loopgel``).  ``scripts/setup.sh`` is not
timed (on a set-up machine it is a no-op; on a fresh one it is apt + pip, network-bound).  The
machine load (os.getloadavg) is printed before and after: on the shared 2-core machine the same
run takes longer under load.  ``scripts/readme_figures.py`` puts the figure into README.md from
docs/demo_time.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT_JSON = ROOT / "docs" / "demo_time.json"


def _run(args: list[str], env: dict) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "loopgel", *args], check=True, env=env, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--no-write", action="store_true", help="print only (default: also write docs/demo_time.json)")
    a = ap.parse_args(argv)
    from loopgel.compare.report import LADDER_Q1, LADDER_Q2

    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as out:
        env = dict(os.environ, XDG_CACHE_HOME=cache, PYTHONHASHSEED="0",
                   PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
        load0 = os.getloadavg()
        t_curves = _run(["curves", "all", "--out", f"{out}/curves"], env)
        t_compare = _run(["compare", "--out", f"{out}/compare"], env)
        load1 = os.getloadavg()
        m = json.loads(Path(out, "compare", "metrics.json").read_text())
    res = {
        "command": "python bench/demo_time.py",
        "curves_s": round(t_curves, 1), "compare_s": round(t_compare, 1), "total_s": round(t_curves + t_compare, 1),
        "ladder_q1": list(LADDER_Q1), "ladder_q2": list(LADDER_Q2),
        "rungs": [{"degree": g["degree"], "refine": g["refine"], "dofs": g["dofs"], "wall_s": round(g["wall_s"], 1)}
                  for g in m["step3_average_vs_fem_refined"]],
        "verdicts": {k: v["verdict"] for k, v in m["verdicts"].items()},
        "load_before": [round(x, 2) for x in load0], "load_after": [round(x, 2) for x in load1],
        "cpus": os.cpu_count(), "machine": platform.machine(),
        "date": time.strftime("%Y-%m-%d"),
    }
    print(f"make demo (cold FFCx cache): curves {t_curves:.1f} s + compare {t_compare:.1f} s "
          f"= {t_curves + t_compare:.1f} s ({(t_curves + t_compare) / 60:.2f} min)")
    print(f"  ladder Q1 k={list(LADDER_Q1)} Q2 k={list(LADDER_Q2)}; rungs: "
          + ", ".join(f"Q{r['degree']} k={r['refine']} {r['dofs']} dofs {r['wall_s']} s" for r in res["rungs"]))
    print(f"  verdicts {res['verdicts']}")
    print(f"  load (1/5/15 min) before {res['load_before']}, after {res['load_after']}; {res['cpus']} cpus")
    if not a.no_write:
        OUT_JSON.write_text(json.dumps(res, indent=1) + "\n")
        print(f"wrote {OUT_JSON.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
