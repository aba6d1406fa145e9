"""The README's figures come from committed results (scripts/readme_figures.py); the docs'
material legend matches the scenes (issue 15)."""

from __future__ import annotations

import importlib.util
import re

from conftest import ROOT

from loopgel.scene import load_scene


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
