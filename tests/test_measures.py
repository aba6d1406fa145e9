"""The gallery's measurements (loopgel/compare/measures.py) on constructed states with known answers:
a flat sheet, a uniform swelling, rigid motions, a cylinder, a sphere, a paraboloid, a bump, a shear."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import scene_of

from loopgel.compare import measures as ms
from loopgel.compare.metrics import element_fields_from_positions, mean_curvature
from loopgel.core.lattice import build_lattice


def _lattice(shape, *, layout=None, holes=False):
    raw = {
        "name": "measure",
        "grid": {"elements": list(shape)},
        "materials": {"plain": {"l": 0}} | ({"loops": {"l": 5}} if layout else {}),
        "layout": {"default": "plain", "region": list(layout or [])
                   + ([{"checker": 1, "material": "void"}] if holes else [])},
        "protocol": {"T_init": 30.0, "step": [{"T": 15.0}]},
        "boundary": {"fix": [{"nodes": {"i": 0, "j": 0, "k": 0}}]},
    }
    return build_lattice(scene_of(raw))


def _rotation(a=0.3, b=-0.2, c=0.5):
    def rot(axis, t):
        C, S = np.cos(t), np.sin(t)
        R = np.eye(3)
        i, j = [q for q in range(3) if q != axis]
        R[i, i], R[i, j], R[j, i], R[j, j] = C, -S, S, C
        return R

    return rot(0, a) @ rot(1, b) @ rot(2, c)


def _cylinder(X, R, zmid):
    """Roll a sheet about an axis parallel to y above it (concave up, the top layer inside):
    the plane z = zmid goes onto the circle of radius R, arc length preserved."""
    xm = 0.5 * (X[:, 0].min() + X[:, 0].max())
    th = (X[:, 0] - xm) / R
    r = R - (X[:, 2] - zmid)
    return np.stack([xm + r * np.sin(th), X[:, 1], zmid + R - r * np.cos(th)], axis=1)


# --- stretch and volume ---------------------------------------------------------------------
def test_stretch_and_volume_of_a_uniform_swelling():
    lat = _lattice((3, 3, 3))
    a = 1.23
    x = _rotation() @ (a * lat.X).T
    x = x.T + [5.0, -2.0, 1.0]
    assert ms.mean_stretch(lat, a * lat.X) == pytest.approx(a * lat.pre[0], rel=1e-14)
    f = element_fields_from_positions(lat, x, np.zeros(lat.n_cells))
    assert ms.volume_ratio(lat, f["phi"]) == pytest.approx((a * lat.pre[0]) ** 3, rel=1e-12)
    sel = lat.cell_ijk[:, 2] == 0
    assert ms.volume_ratio(lat, f["phi"], sel) == pytest.approx((a * lat.pre[0]) ** 3, rel=1e-12)


# --- bending of a sheet -----------------------------------------------------------------------
def test_circle_curvature_of_circles_and_lines():
    t = np.linspace(-1.0, 1.2, 9)
    R = 7.0
    assert ms.circle_curvature(R * np.sin(t), 3.0 + R - R * np.cos(t)) == pytest.approx(1 / R, rel=1e-10)
    assert ms.circle_curvature(R * np.sin(t), R * np.cos(t)) == pytest.approx(-1 / R, rel=1e-10)
    assert ms.circle_curvature(t, 0.3 * t + 2.0) == pytest.approx(0.0, abs=1e-12)
    assert ms.circle_curvature(t, np.zeros_like(t)) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("R", [4.0, 12.0, 60.0])
def test_bending_angle_of_a_cylinder(R):
    lat = _lattice((12, 4, 2))
    x = _cylinder(lat.X, R, zmid=1.0)
    # the mid-line is on the circle of radius R; L is the sum of its chords
    n = lat.scene.shape[0]
    L = n * 2 * R * np.sin(0.5 / R)
    assert ms.bending_angle(lat, x) == pytest.approx(L / R, rel=1e-9)
    flip = x * [1, 1, -1]  # the same cylinder upside down: concave down
    assert ms.bending_angle(lat, flip) == pytest.approx(-L / R, rel=1e-9)


def test_flat_sheet_has_no_bending_at_any_thickness_or_orientation():
    lat = _lattice((8, 4, 2))
    for x in (lat.X, 1.4 * lat.X, lat.X * [1.0, 1.0, 3.0]):
        assert ms.bending_angle(lat, x) == pytest.approx(0.0, abs=1e-10)
        assert ms.mid_surface_range(lat, x) == pytest.approx(0.0, abs=1e-12)
    # Delta z (max - min of every node) is the thickness; the mid-surface range is not
    assert np.ptp(lat.X[:, 2]) == pytest.approx(2.0)


def test_mid_surface_range_of_a_cylinder():
    lat = _lattice((12, 4, 2))
    R = 10.0
    x = _cylinder(lat.X, R, zmid=1.0)
    assert ms.mid_surface_range(lat, x) == pytest.approx(R - R * np.cos(6.0 / R), rel=1e-12)


# --- mean curvature ---------------------------------------------------------------------------
def _bowl(X, R, sign=1.0):
    """Every node column lifted so that the top surface is a sphere of radius R (sign +1: a
    cup, centre above; -1: a dome)."""
    c = 0.5 * (X.max(axis=0) + X.min(axis=0))
    r2 = (X[:, 0] - c[0]) ** 2 + (X[:, 1] - c[1]) ** 2
    return X + np.stack([0 * r2, 0 * r2, sign * (R - np.sqrt(R * R - r2))], axis=1)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_mean_curvature_of_a_sphere(sign):
    lat = _lattice((8, 8, 2))
    R = 20.0
    _, H = mean_curvature(lat, _bowl(lat.X, R, sign))
    # a local quadratic fit over 3x3 nodes: truncation error of order (h / R)^2 = 2.5e-3
    assert np.all(np.abs(H - sign / R) < 5e-3 / R)
    assert ms.region_mean_curvature(lat, _bowl(lat.X, R, sign), lambda i, j: i < 4) == pytest.approx(
        sign / R, rel=5e-3)


def test_mean_curvature_of_a_cylinder_and_a_plane():
    lat = _lattice((12, 6, 2))
    R = 15.0
    # the top surface (z = 2) lies on the circle of radius R - 1: H = 1 / (2 (R - 1))
    _, H = mean_curvature(lat, _cylinder(lat.X, R, zmid=1.0))
    assert np.all(np.abs(H - 1 / (2 * (R - 1))) < 5e-3 / R)
    for x in (1.2 * lat.X, (_rotation(0.1, 0.2, 0.3) @ lat.X.T).T):
        _, H0 = mean_curvature(lat, x)
        assert np.all(np.abs(H0) < 1e-12)


# --- edge heights -----------------------------------------------------------------------------
def test_edge_heights_of_a_paraboloid_and_of_a_square_bowl():
    lat = _lattice((6, 6, 2))
    X = lat.X
    c = 3.0
    r2 = (X[:, 0] - c) ** 2 + (X[:, 1] - c) ** 2
    e = ms.edge_heights(lat, X + np.stack([0 * r2, 0 * r2, 0.05 * r2], axis=1))
    top = 2.0  # the top surface is 2 above the lowest point where the lift is 0 (the centre)
    assert e["corner"] == pytest.approx(top + 0.05 * 18, rel=1e-12)
    assert e["mid_edge"] == pytest.approx(top + 0.05 * 9, rel=1e-12)
    assert e["centre"] == pytest.approx(top, rel=1e-12)
    assert e["edge_max"] > e["interior_max"]
    # spread: (corner - mid-edge) / (mean edge lift): the edge nodes' lifts are 0.05 (9 + d^2)
    d = np.array([-3, -2, -1, 0, 1, 2, 3.0])
    mean_edge = 0.05 * np.mean(np.r_[9 + d**2, 9 + d[1:-1] ** 2])
    assert e["spread"] == pytest.approx(0.05 * 9 / mean_edge, rel=1e-12)
    # a square bowl lifts every edge site by the same amount: spread 0
    sq = np.maximum(np.abs(X[:, 0] - c), np.abs(X[:, 1] - c)) ** 2
    e2 = ms.edge_heights(lat, X + np.stack([0 * sq, 0 * sq, 0.1 * sq], axis=1))
    assert e2["spread"] == pytest.approx(0.0, abs=1e-12)
    assert e2["rise"] == pytest.approx(0.9, rel=1e-12)
    assert np.isnan(ms.edge_heights(lat, X)["spread"])  # flat: no rise, spread undefined


def test_corner_rise():
    lat = _lattice((6, 6, 2))
    X = lat.X
    lift = 0.1 * X[:, 0] - 0.05 * X[:, 1]  # a tilted plane
    x = X + np.stack([0 * lift, 0 * lift, lift], axis=1)
    got = ms.corner_rise(lat, x, [(6, 6)], [(3, 3)])
    assert got == pytest.approx(0.1 * 3 - 0.05 * 3, rel=1e-12)
    assert ms.corner_rise(lat, 1.3 * X, [(0, 0), (6, 6)], [(3, 3)]) == pytest.approx(0.0, abs=1e-12)


# --- relief of the faces of a block -----------------------------------------------------------
def _banded():
    """A 4x4x8 block with loop elements in the bands k = 0-1 and 4-5."""
    return _lattice((4, 4, 8), layout=[{"k": [0, 1], "material": "loops"}, {"k": [4, 5], "material": "loops"}])


def test_surface_relief_zero_without_relief():
    lat = _banded()
    marked = lat.cell_mat == lat.scene.material_names.index("loops")
    for x in (lat.X, 1.3 * lat.X, (_rotation() @ lat.X.T).T + 2.0):
        r = ms.surface_relief(lat, x, marked)
        assert r["faces"] == 4  # the four sides; the top layer (k = 7) is plain only: no marked node
        assert r["relief"] == pytest.approx(0.0, abs=1e-12)


def test_surface_relief_of_a_bump():
    lat = _banded()
    marked = lat.cell_mat == lat.scene.material_names.index("loops")
    ijk = lat.scene.node_ijk(lat.lattice_node)
    d = 0.07
    x = 1.2 * lat.X.copy()
    # nodes on a side face touched only by marked faces (the rows k = 0, 1 and 5) move outward by d
    rows = np.isin(ijk[:, 2], [0, 1, 5])
    for ax, hi in ((0, 4), (1, 4)):
        x[rows & (ijk[:, ax] == hi), ax] += d
        x[rows & (ijk[:, ax] == 0), ax] -= d
    r = ms.surface_relief(lat, x, marked)
    assert r["relief"] == pytest.approx(d, rel=1e-12)
    # the same bump on the plain rows is a negative relief of the marked ones
    y = 1.2 * lat.X.copy()
    rows = np.isin(ijk[:, 2], [3, 7, 8])
    for ax in (0, 1):
        y[rows & (ijk[:, ax] == 4), ax] += d
        y[rows & (ijk[:, ax] == 0), ax] -= d
    assert ms.surface_relief(lat, y, marked)["relief"] < -0.5 * d


# --- holes ------------------------------------------------------------------------------------
def test_hole_distortion_zero_for_squares_and_exact_for_a_shear():
    lat = _lattice((5, 5, 2), layout=[{"k": 0, "material": "loops"}], holes=True)
    h0 = ms.hole_distortion(lat, lat.X)
    assert h0["holes"] > 0 and h0["max"] == pytest.approx(0.0, abs=1e-12)
    assert ms.hole_distortion(lat, (_rotation() @ (1.7 * lat.X).T).T)["max"] == pytest.approx(0.0, abs=1e-12)
    s = 0.2
    x = lat.X.copy()
    x[:, 0] += s * lat.X[:, 1]  # simple shear: a unit square becomes a rhombus-like parallelogram
    # diagonals sqrt((1 + s)^2 + 1) and sqrt((1 - s)^2 + 1); sides 1 and sqrt(1 + s^2)
    d = np.sqrt((1 + s) ** 2 + 1) / np.sqrt((1 - s) ** 2 + 1) - 1
    side = np.sqrt(1 + s * s) - 1
    h = ms.hole_distortion(lat, x)
    assert h["mean"] == pytest.approx(max(d, side), rel=1e-12)
