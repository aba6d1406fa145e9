"""The renders' legends (loopgel/compare/render.py, issue 15): materials as categories (one colour per
material id, its name under it), uniform fields in one colour with their value (no colour bar
of round-off), and the legend in its own strip under the picture (never over the sample)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from loopgel.compare.render import MATERIAL_COLOURS, render_many, uniform_value
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import parse_scene


def test_uniform_value_is_round_off_only():
    assert uniform_value(np.full(5, 0.0413) + 1e-12 * np.arange(5)) == pytest.approx(0.0413, rel=1e-9)
    assert uniform_value(np.zeros(3)) == 0.0
    assert uniform_value(np.array([0.0405, 0.0422])) is None  # a 4 % spread is a field, not noise
    assert uniform_value(np.array([1.0, np.nan])) is None


def _rgb(png: bytes) -> np.ndarray:
    import matplotlib.image as mpimg

    return (mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255).round().astype(int)


def _has_colour(img: np.ndarray, hexcol: str, rows=slice(None)) -> int:
    rgb = np.array([int(hexcol[i:i + 2], 16) for i in (1, 3, 5)])
    return int(np.sum(np.all(np.abs(img[rows] - rgb) <= 2, axis=-1)))


def test_material_legend_is_categorical_and_under_the_picture():
    pytest.importorskip("pyvista")
    lat = build_lattice(parse_scene({
        "grid": {"elements": [4, 2, 2]},
        "materials": {"plain": {"l": 0}, "loops": {"l": 5}},
        "layout": {"default": "plain", "region": [{"k": 0, "material": "loops"}]},
        "protocol": {"T_init": 30.0, "step": [{"T": 30.0}]},
    }))
    size = (380, 270)
    uniform = np.full(lat.n_cells, 0.0413) + 1e-13 * np.arange(lat.n_cells)
    cat, uni = render_many([
        (lat.X, lat.cells, {"cell_scalars": lat.cell_mat, "label": "material", "categories": ["plain", "loops"],
                            "size": size}),
        (lat.X, lat.cells, {"cell_scalars": uniform, "label": "phi", "size": size}),
    ])
    img = _rgb(cat)
    strip = slice(int(size[1] * (1 - 0.3 / 1.3)) + 1, None)  # the legend strip: the bottom 0.3 / 1.3
    for col in MATERIAL_COLOURS[:2]:  # the flat colour blocks of the legend (the mesh is shaded)
        assert _has_colour(img, col, strip) > 200, col
    assert _has_colour(img, MATERIAL_COLOURS[2], strip) == 0  # exactly two categories
    # the uniform field: one colour on the sample, and no colour bar in the strip (text only)
    u = _rgb(uni)[strip]
    coloured = np.ptp(u, axis=-1) > 40  # neither white, black nor the grey of anti-aliased text
    assert coloured.sum() < 20
