import numpy as np
import pytest

from sketchex.example.metrics import make_grid, polygon_mask, silhouette_fidelity


def square(x0, y0, s):
    return np.array([[x0, y0], [x0 + s, y0], [x0 + s, y0 + s], [x0, y0 + s]], float)


def test_identical_shapes():
    S = square(100, 100, 200)
    P = S.copy()
    F = np.array([[0, 1, 2], [0, 2, 3]])
    f = silhouette_fidelity(P, F, S)
    assert f.iou == pytest.approx(1.0, abs=1e-9)
    assert f.hausdorff_rel < 2e-3


def test_shifted_square_analytic():
    S = square(100, 100, 200)
    P = square(150, 100, 200)  # overlap 150 x 200, union 250 x 200
    F = np.array([[0, 1, 2], [0, 2, 3]])
    f = silhouette_fidelity(P, F, S)
    assert f.iou == pytest.approx(150 / 250, abs=3e-3)
    assert f.hausdorff == pytest.approx(50, abs=1.0)


def test_union_of_overlapping_triangles_of_any_orientation():
    S = square(0, 0, 10)
    P = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    F = np.array([[0, 1, 2], [0, 2, 1], [0, 2, 3], [1, 3, 2]])  # duplicates, both orientations
    assert silhouette_fidelity(P, F, S).iou == pytest.approx(1.0, abs=1e-9)


def test_polygon_mask_area():
    S = np.array([[0, 0], [100, 0], [0, 100]], float)
    g = make_grid(S, samples=1000)
    assert polygon_mask(S, g).sum() * g.h**2 == pytest.approx(5000, rel=5e-3)
