"""The README's figures come from committed results (scripts/readme_figures.py); the docs'
material legend matches the scenes (issue 15)."""

from __future__ import annotations

import importlib.util
import re

from helpers import ROOT

from loopgel.core.scene import load_scene


def _script():
    spec = importlib.util.spec_from_file_location("readme_figures", ROOT / "scripts" / "readme_figures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_readme_figures_are_generated_from_the_committed_gallery():
    mod = _script()
    text = (ROOT / "README.md").read_text()
    assert "<!-- generated: gallery -->" in text
    assert mod.render(text) == text, "README.md is stale: run python scripts/readme_figures.py"
    assert mod._tidy("F = 15.950999999996599 at 30 C, 86.90900000005092") == "F = 15.95 at 30 C, 86.91"


def test_no_pointer_outside_the_repository():
    for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        assert "../shared" not in p.read_text(), p


def test_material_legend_of_docs_matches_the_scenes():
    text = (ROOT / "docs" / "output.md").read_text()
    rows = re.findall(r"^\| (fig4_homogeneous, fig9_uniaxial|every other scene in `scenes/`) \| (\w+)", text, re.M)
    legend = {k: v for k, v in rows}
    assert len(legend) == 2
    for path in sorted((ROOT / "scenes").glob("*.toml")):
        names = load_scene(path).material_names
        if path.stem in ("fig4_homogeneous", "fig9_uniaxial"):
            assert names == [legend["fig4_homogeneous, fig9_uniaxial"]], path
        else:
            assert names[0] == legend["every other scene in `scenes/`"] and names[1] == "loops", path


def test_no_hand_typed_figures_in_the_readme():
    """Speed-ups (2.9x), rates (/s), times (2.85 s) and measured decimals in the sections that
    report results are generated (scripts/readme_figures.py), not typed: hand-typed figures go
    stale (issue 15: 87.4 vs 86.9, 2.9x vs 2.85x)."""
    mod = _script()
    typed = mod.strip_generated((ROOT / "README.md").read_text())
    sections = re.split(r"^## ", typed, flags=re.M)
    checked = [q for q in sections if q.startswith(("Two solvers", "Cross-check", "Performance"))]
    assert len(checked) == 3
    figure = re.compile(r"\b\d+(?:\.\d+)?x(?!\w)|\d(?:\.\d+)?(?:e\d+)?/s\b|\b\d+\.\d+ s\b|\b\d+\.\d+\b")
    for sec in checked:
        # the accuracy study's paragraph is docs/study's (its own generator); versions are not figures
        paras = [q for q in sec.split("\n\n") if "loopgel study" not in q]
        text = re.sub(r"dolfinx \d[\d.]*( and \d[\d.]*)?", "", "\n\n".join(paras))
        assert not figure.findall(text), (sec.splitlines()[0], figure.findall(text))
