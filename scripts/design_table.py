"""The results table of docs/design.md, generated from the design runs' design.json files.

    .venv/bin/python scripts/design_table.py [--results docs/design_results] [--write docs/design.md]

Reads RESULTS/NAME_SOLVER/design.json (written by ``loopgel design``; collected by
scripts/design_targets.py --keep) and RESULTS/curl_bilayer.json (the forward bilayer against the
curl target), prints the markdown table; ``--write FILE`` puts it between the markers
``<!-- design-results -->`` and ``<!-- /design-results -->`` of FILE (added in place of a line
``RESULTS`` the first time).  Nothing is typed by hand: every number is read from the files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- design-results -->", "<!-- /design-results -->"
ORDER = ("curl", "saddle", "s_strip", "dome")


def _pct(v) -> str:
    return "-" if v in ("", None) else f"{float(v):.2f} %"


def rows(results: Path) -> list[str]:
    runs = []
    for f in sorted(results.glob("*/design.json")):
        res = json.loads(f.read_text())
        runs.append((ORDER.index(res["design"]) if res["design"] in ORDER else len(ORDER), res["design"],
                     res["solver"] != "glsm", f.parent.name, res))
    out = ["| target | designed with | iterations (evaluations), last beta | start | continuous | "
           "binary, same solver | "
           "binary, check solver | loops | wall |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for _, name, _, folder, res in sorted(runs):
        t = res["table"]
        check = next((r for r in t[2:] if r["solver"] != res["solver"]), None)
        start = 100 * res["history"][0]["shape_error"]
        beta = res.get("final_beta") or res["history"][-1]["beta"]
        out.append(
            f"| {name} ([{folder}](design_results/{folder}/design_scene.toml)) | {res['solver']} | "
            f"{res['history'][-1]['iteration']} ({res['evaluations']}), {beta:g} | {_pct(start)} | "
            f"{_pct(t[0]['shape_error_%'])} | {_pct(t[1]['shape_error_%'])} | "
            f"{_pct(check['shape_error_%']) + ' (' + check['solver'] + ')' if check else '-'} | "
            f"{100 * res['loop_fraction_binary']:.0f} % | {res['wall_s'] / 60:.1f} min |")
    bil = results / "curl_bilayer.json"
    if bil.exists():
        checks = json.loads(bil.read_text())
        any_ = next(iter(checks.values()))
        errs = ", ".join(f"{s} {100 * e:.2f} %" for s, e in any_["bilayer_shape_error"].items())
        agree = ", ".join(f"designed with {s}: {100 * c['pattern_agreement']:.0f} %" for s, c in checks.items())
        out += ["", f"Curl, checked against the forward bilayer (scenes/fig5a_bilayer.toml, loops in the bottom "
                f"layer) on the same target: shape error {errs}; the binary designs' elements equal to the "
                f"bilayer's (either orientation): {agree}."]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", default=str(ROOT / "docs" / "design_results"))
    ap.add_argument("--write", default=None, help="markdown file to put the table into")
    args = ap.parse_args(argv)
    table = "\n".join(rows(Path(args.results)))
    if args.write is None:
        print(table)
        return 0
    doc = Path(args.write)
    text = doc.read_text()
    block = f"{BEGIN}\n{table}\n{END}"
    if BEGIN in text and END in text:
        text = text[:text.index(BEGIN)] + block + text[text.index(END) + len(END):]
    elif "\nRESULTS\n" in text:
        text = text.replace("\nRESULTS\n", f"\n{block}\n", 1)
    else:
        print(f"{doc}: neither the markers {BEGIN} ... {END} nor a line RESULTS", file=sys.stderr)
        return 2
    doc.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
