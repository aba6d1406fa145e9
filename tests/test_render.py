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


def _sample_width(png: bytes, size) -> int:
    """Columns of the picture row (between title and legend strip) holding the sample's colours
    (not the white background, not the black scale bar and its grey label)."""
    img = _rgb(png)
    rows = slice(int(size[1] * 0.12 / 1.42) + 2, int(size[1] * 1.12 / 1.42) - 2)
    cols = np.where(np.sum(np.ptp(img[rows], axis=-1) > 25, axis=0) > 2)[0]
    return int(cols.max() - cols.min() + 1)


def test_a_common_frame_shows_the_swelling_and_a_scale_bar():
    """Fig. 4's pictures (issue 25): a cube swollen 1.37x in every direction (2.6x in volume) is
    drawn 1.37x as wide as the collapsed one when both share the figure's frame, the same size
    when each has its own camera; the frame's scale bar is a round length."""
    pytest.importorskip("pyvista")
    from loopgel.compare.render import common_frame

    lat = build_lattice(parse_scene({"grid": {"elements": [4, 4, 4]}, "materials": {"gel": {"l": 5}},
                                     "protocol": {"T_init": 30.0, "step": [{"T": 30.0}]}}))
    c = lat.X.mean(axis=0)
    small, big = lat.X, c + 1.37 * (lat.X - c)
    frame, bar = common_frame([small, big])
    assert bar / 10 ** np.floor(np.log10(bar)) in (1.0, 2.0, 5.0) and bar <= 0.25 * (frame[1] - frame[0])
    size = (380, 270)
    kw = {"cell_scalars": np.full(lat.n_cells, 0.2) + 0.1 * np.arange(lat.n_cells) / lat.n_cells, "label": "phi",
          "size": size, "title": "t"}
    a, b, a0, b0 = render_many([(small, lat.cells, {**kw, "frame": frame, "scale_bar": bar}),
                                (big, lat.cells, {**kw, "frame": frame, "scale_bar": bar}),
                                (small, lat.cells, kw), (big, lat.cells, kw)])
    ratio = _sample_width(b, size) / _sample_width(a, size)
    assert abs(ratio - 1.37) < 0.05, ratio  # parallel projection: the stretch itself
    assert abs(_sample_width(b0, size) / _sample_width(a0, size) - 1.0) < 0.05  # own cameras hide it
