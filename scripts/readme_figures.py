"""Regenerate the README's figures from committed results (never typed by hand).

    python scripts/readme_figures.py          # rewrite README.md's generated blocks
    python scripts/readme_figures.py --check  # exit 1 when README.md is stale

Blocks: ``<!-- generated: gallery -->`` ... ``<!-- /generated -->``, the table of the paper's
statements from docs/gallery_quick/gallery.json: figure, statement, the test with its margin, the
verdict and effect per solver, and the page's "holds" column (``compare.gallery.page.overall``);
``<!-- generated: demo -->``: `make demo`'s wall time on a cold FFCx cache from docs/demo_time.json
(written by bench/demo_time.py).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: this checkout's compare/, not an installed one
    sys.path.insert(0, str(ROOT))

from compare.gallery.page import overall  # noqa: E402

README = ROOT / "README.md"
GALLERY = ROOT / "docs" / "gallery_quick" / "gallery.json"
DEMO = ROOT / "docs" / "demo_time.json"
_LONG_FLOAT = re.compile(r"-?\d+\.\d{5,}")


def _tidy(text: str) -> str:
    """Round floats printed with round-off tails (15.950999999996599 -> 15.95)."""
    return _LONG_FLOAT.sub(lambda m: f"{float(m.group()):.4g}", text)


def _cell(text: str) -> str:
    return _tidy(str(text)).replace("|", "\\|").replace("\n", " ")


def _outcome(o: dict | None) -> str:
    """One solver's cell: its verdict and, where measured, the effect tested."""
    if o is None:
        return "-"
    if o["effect"] is None:
        return o["verdict"]
    return f"{o['verdict']} ({o['effect']:.3g})"


def gallery_block(gallery: dict) -> str:
    solvers = gallery["solvers"]
    labels = gallery.get("labels", {})
    rows = ["| figure | the paper | test (margin) | " + " | ".join(labels.get(v, v) for v in solvers) + " | holds |",
            "|---|---|---|" + "---|" * len(solvers) + "---|"]
    for st in gallery["statements"]:
        outs = st["outcomes"]
        cells = " | ".join(_outcome(outs.get(v)) for v in solvers)
        holds = overall([outs[v]["verdict"] for v in solvers if v in outs])
        rows.append(f"| {_cell(st['figure'])} | {_cell(st['paper'])} | {_cell(st['criterion'])} | {cells} | "
                    f"{holds} |")
    return "\n".join(rows)


def demo_block(d: dict) -> str:
    """One sentence: the two commands' wall time, the rungs, the load, from bench/demo_time.py."""
    rungs = ", ".join(f"Q{r['degree']} k = {r['refine']} {r['wall_s']:.0f} s" for r in d["rungs"])
    load = f"{d['load_before'][0]:.1f} before, {d['load_after'][0]:.1f} after"
    return (f"Measured (`{d['command']}`, {d['date']}, {d['cpus']} cores, an empty FFCx cache, load average "
            f"{load}): `make demo`'s two commands take **{d['total_s']:.0f} s** ({d['total_s'] / 60:.1f} min): "
            f"`curves all` {d['curves_s']:.0f} s, `compare` {d['compare_s']:.0f} s (FEM rungs {rungs}, "
            "compiles included); set-up (`scripts/setup.sh`: apt, venv, pip) comes on top on a fresh machine.")


BLOCKS = {"gallery": lambda: gallery_block(json.loads(GALLERY.read_text())),
          "demo": lambda: demo_block(json.loads(DEMO.read_text()))}
_BLOCK = re.compile(r"(<!-- generated: (\w+) -->\n)(.*?)(<!-- /generated -->)", re.S)


def render(text: str) -> str:
    def sub(m: re.Match) -> str:
        return m.group(1) + BLOCKS[m.group(2)]() + "\n" + m.group(4)

    return _BLOCK.sub(sub, text)


def main(argv: list[str]) -> int:
    text = README.read_text()
    new = render(text)
    if "--check" in argv:
        if new != text:
            print("README.md is stale: run python scripts/readme_figures.py", file=sys.stderr)
            return 1
        return 0
    README.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
