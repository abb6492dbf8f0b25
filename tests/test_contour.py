import numpy as np
import pytest
from conftest import FRONT

from sketchex import mesh
from sketchex.example.shared.contour import contour_loops, contour_normals, front_facing, loop_areas, points_in_triangles


def grid_mesh(nx, ny):
    """A (nx x ny)-cell square grid of triangles in pixel coordinates, clockwise like front faces."""
    x, y = np.meshgrid(np.arange(nx + 1), np.arange(ny + 1), indexing="ij")
    P = np.column_stack([x.ravel(), y.ravel()]).astype(float) * 10
    idx = np.arange(P.shape[0]).reshape(nx + 1, ny + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return P, F


def test_square_grid_contour_is_one_ordered_loop():
    P, F = grid_mesh(3, 2)
    L = contour_loops(P, F)
    assert len(L) == 1 and len(L.vertices) == 2 * (3 + 2)
    loop = P[L.vertices]
    steps = np.linalg.norm(np.roll(loop, -1, 0) - loop, axis=1)
    np.testing.assert_allclose(steps, 10)  # consecutive loop vertices are mesh neighbours
    assert abs(loop_areas(P, L)[0]) == pytest.approx(30 * 20)


def test_paper_normals_square_corners_and_sides():
    P, F = grid_mesh(2, 2)
    L = contour_loops(P, F)
    N = contour_normals(P, L)
    c = P.mean(0)
    A = P[L.vertices]
    assert (np.einsum("ij,ij->i", N, A - c) > 0).all()  # outward
    corner = np.isclose(np.abs(A - c), 10).all(1)
    np.testing.assert_allclose(np.abs(N[corner]), np.sqrt(0.5))  # bisector at corners
    side = ~corner
    np.testing.assert_allclose(np.sort(np.abs(N[side]), axis=1), [[0, 1]] * side.sum(), atol=1e-12)  # perpendicular on straight parts


def test_concave_point_normal_is_flipped_outward():
    # an L-shaped region: 3 cells of a 2x2 grid
    P, F = grid_mesh(2, 2)
    F = F[[0, 1, 2, 4, 5, 6]]  # drop the two triangles of cell (1, 1)
    L = contour_loops(P, F)
    N = contour_normals(P, L)
    k = int(np.flatnonzero(np.all(P[L.vertices] == [10, 10], axis=1))[0])
    np.testing.assert_allclose(N[k], [np.sqrt(0.5), np.sqrt(0.5)])  # points into the missing cell: outward


def test_sphere_front_and_back_share_one_loop():
    m = mesh.sphere(3)
    P, _ = FRONT.project(m.V)
    fr = front_facing(P, m.F)
    Lf, Lb = contour_loops(P, m.F[fr]), contour_loops(P, m.F[~fr])
    assert len(Lf) == 1 and len(Lb) == 1
    assert set(Lf.vertices) == set(Lb.vertices)
    # front faces are the ones whose normals point at the eye
    n = np.cross(m.V[m.F[:, 1]] - m.V[m.F[:, 0]], m.V[m.F[:, 2]] - m.V[m.F[:, 0]])
    to_eye = np.asarray(FRONT.eye) - m.V[m.F].mean(1)
    np.testing.assert_array_equal(fr, np.einsum("ij,ij->i", n, to_eye) > 0)


def test_points_in_triangles():
    P = np.array([[0, 0], [10, 0], [0, 10]], float)
    F = np.array([[0, 1, 2]])
    inside = points_in_triangles(np.array([[1, 1], [6, 6], [-1, 1]], float), P, F)
    np.testing.assert_array_equal(inside, [True, False, False])
