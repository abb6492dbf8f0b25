import numpy as np
import pytest

from sketchex.example.shared.metrics import make_grid, polygon_mask, silhouette_fidelity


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


def test_compiled_rasteriser_matches_its_reference():
    """The compiled non-zero winding equals numpy's exactly (random triangles of both
    orientations, some off the grid), and the compiled hole filling equals SciPy's."""
    from scipy.ndimage import binary_fill_holes

    from sketchex.example.shared.metrics import fill_holes, nonzero_winding, triangles_mask

    rng = np.random.default_rng(3)
    P = rng.uniform(-50, 650, size=(300, 2))
    F = rng.integers(0, 300, size=(400, 3))
    g = make_grid(P[:200], samples=300)
    A, B = P[F[:, 0]], P[F[:, 1]]
    w = rng.choice([-1.0, 1.0], len(F))
    W = nonzero_winding(A, B, w, g)
    np.testing.assert_array_equal(W, nonzero_winding(A, B, w, g, compiled=False))
    assert W.any() and not W.all()
    M = triangles_mask(P, F[:40], g)
    np.testing.assert_array_equal(M, triangles_mask(P, F[:40], g, compiled=False))
    assert M.any() and not M.all()
    holes = rng.uniform(size=(120, 90)) < 0.55  # many small enclosed regions, some at the border
    filled = fill_holes(holes)
    np.testing.assert_array_equal(filled, binary_fill_holes(holes))
    assert filled.sum() > holes.sum()


def test_silhouette_fidelity_compiled_and_reference_agree():
    from conftest import FRONT

    from sketchex import mesh

    m = mesh.sphere(3)
    P, _ = FRONT.project(m.V)
    S = square(*P.min(0), float((P.max(0) - P.min(0)).max()))
    a = silhouette_fidelity(P, m.F, S)
    b = silhouette_fidelity(P, m.F, S, compiled=False)
    assert a == b
    assert 0.5 < a.iou < 0.9  # a disc in its bounding square: pi / 4


def test_inward_gaps_measure_how_far_inside_the_silhouette_begins():
    """A silhouette 100 x 100 px at x in [150, 250]; a stroke 20 px wider on the left: points on
    the stroke's left edge find the silhouette 20 px inward, points on covered edges 0, a point
    whose inward ray meets nothing within reach gets the reach."""
    S = square(130, 100, 120)
    P = square(150, 100, 100)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    sil = silhouette_fidelity(P, F, S)
    left = np.array([[130.0, 150.0], [130.0, 120.0]])
    gaps = sil.inward_gaps(left, np.array([[-1.0, 0.0], [-1.0, 0.0]]), reach=60.0)
    np.testing.assert_allclose(gaps, 20.0, atol=sil.grid.h)
    assert 20.0 - sil.grid.h <= gaps.min()  # never beyond the silhouette by more than a step: short by at most half a sample
    on = sil.inward_gaps(np.array([[200.0, 150.0]]), np.array([[0.0, 1.0]]), reach=60.0)
    assert on[0] == 0.0
    far = sil.inward_gaps(np.array([[130.0, 150.0]]), np.array([[-1.0, 0.0]]), reach=10.0)
    assert far[0] == 10.0


def test_overlap_and_boundary_matches_its_reference():
    """The compiled overlap counts and boundary samples equal numpy's exactly: random masks,
    samples on the grid's border included; a single sample is its own boundary, the inside
    of a filled block is not."""
    from sketchex.example.shared.metrics import overlap_and_boundary

    rng = np.random.default_rng(5)
    for shape in [(1, 1), (3, 7), (60, 45)]:
        Ms, Mk = rng.uniform(size=shape) < 0.6, rng.uniform(size=shape) < 0.4
        a, b = overlap_and_boundary(Ms, Mk), overlap_and_boundary(Ms, Mk, compiled=False)
        assert a[:2] == b[:2] == (int((Ms & Mk).sum()), int((Ms | Mk).sum()))
        np.testing.assert_array_equal(a[2], b[2])
        np.testing.assert_array_equal(a[3], b[3])
    block = np.zeros((6, 6), bool)
    block[1:5, 1:5] = True
    _, _, r, c = overlap_and_boundary(block, block)
    assert len(r) == 12 and not ((r == 2) & (c == 2)).any()


@pytest.mark.parametrize("density", [0.3, 0.45, 0.6, 0.8])
def test_hole_filling_matches_scipy_on_masks_of_any_density(density):
    """The compiled scanline fill equals SciPy's ``binary_fill_holes`` (4-connected
    background) on random masks sparse to dense, and on a spiral whose corridor winds in."""
    from scipy.ndimage import binary_fill_holes

    from sketchex.example.shared.metrics import fill_holes

    M = np.random.default_rng(int(100 * density)).uniform(size=(97, 131)) < density
    np.testing.assert_array_equal(fill_holes(M), binary_fill_holes(M))
    spiral = np.zeros((41, 41), bool)
    lo, hi = 1, 39
    while lo < hi:
        spiral[lo, lo:hi + 1] = spiral[lo:hi + 1, hi] = spiral[hi, lo:hi + 1] = spiral[lo + 2:hi + 1, lo] = True
        lo, hi = lo + 2, hi - 2
    np.testing.assert_array_equal(fill_holes(spiral), binary_fill_holes(spiral))
    np.testing.assert_array_equal(fill_holes(~spiral), binary_fill_holes(~spiral))
