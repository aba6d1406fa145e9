"""The comparison metrics themselves: curvature estimator, position metrics, Pareto front."""

import numpy as np
import pytest

from loopgel.compare.metrics import compare_positions, mean_curvature, pareto
from loopgel.core.lattice import build_lattice
from loopgel.core.scene import load_scene

SCENE = "scenes/fig5a_bilayer.toml"


def _bent(lat, R):
    """Bend the lattice into a cylinder (axis y) of radius R about the plane z = R: concave up."""
    X = lat.X.copy()
    X[:, 0] -= X[:, 0].mean()
    r = R - X[:, 2]
    th = X[:, 0] / R
    return np.stack([r * np.sin(th), X[:, 1], R - r * np.cos(th)], axis=1)


@pytest.mark.parametrize("R", [6.0, 10.0, 40.0])
def test_mean_curvature_of_a_cylinder(R):
    lat = build_lattice(load_scene(SCENE))
    _, H = mean_curvature(lat, _bent(lat, R))
    top = R - lat.X[:, 2].max()  # radius of the top surface
    # the quadratic fit of a circle sampled at spacing h errs by O((h/R)^2); edges are one-sided
    tol = 0.25 * (lat.size / top) ** 2
    assert np.nanmedian(H) == pytest.approx(1 / (2 * top), rel=tol)
    # one-sided windows at the edges: first order there
    assert np.nanmax(np.abs(H - 1 / (2 * top))) < 0.15 * (lat.size / top) / (2 * top)
    # and the error falls like (h/R)^2: it is small for a gentle bend
    if R > 20:
        assert np.nanmedian(H) == pytest.approx(1 / (2 * top), rel=1e-3)


def test_mean_curvature_flat_and_sign():
    lat = build_lattice(load_scene(SCENE))
    _, H = mean_curvature(lat, lat.X)
    assert np.nanmax(np.abs(H)) < 1e-12
    x = _bent(lat, 10.0)
    x[:, 2] *= -1  # mirror: now concave down
    _, Hm = mean_curvature(lat, x)
    assert np.nanmedian(Hm) < 0


def test_position_metrics_invariance():
    lat = build_lattice(load_scene(SCENE))
    x = _bent(lat, 10.0)
    assert compare_positions(lat, x, x)["max_rel"] == 0.0
    d = compare_positions(lat, x, x + np.array([0.0, 0.0, 0.01]))
    assert d["rms_rel"] == pytest.approx(d["max_rel"]) and d["rms_rel"] == pytest.approx(0.01 / d["size"])


def test_pareto_front():
    t = np.array([1.0, 2.0, 3.0, 0.5, 5.0])
    e = np.array([0.1, 0.2, 0.01, 0.5, 0.001])
    assert pareto(t, e).tolist() == [3, 0, 2, 4]
