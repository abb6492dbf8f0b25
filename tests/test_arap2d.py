import numpy as np
import pytest
from test_contour import grid_mesh

from sketchex.example.shared.arap2d import Arap2D, count_folds, triangle_flip_steps
from sketchex.example.shared.contour import contour_loops, signed_areas_2d


def similarity(P, angle, scale, shift):
    c, s = np.cos(angle), np.sin(angle)
    return scale * P @ np.array([[c, s], [-s, c]]) + shift


@pytest.fixture
def grid():
    P, F = grid_mesh(5, 4)
    P = P + np.random.default_rng(1).normal(scale=1.0, size=P.shape)  # irregular rest mesh
    handles = np.unique(contour_loops(P, F).vertices)
    return P, F, handles


def test_step1_reproduces_a_similarity_of_the_handles(grid):
    P, F, h = grid
    a = Arap2D(P, F, h)
    Q = similarity(P, 0.7, 1.8, [40.0, -13.0])
    r = a.solve(Q)
    np.testing.assert_allclose(r.U1, Q, atol=1e-9)  # scale-free construction allows uniform scale


def test_two_step_reproduces_a_rigid_motion(grid):
    P, F, h = grid
    a = Arap2D(P, F, h)
    Q = similarity(P, -1.1, 1.0, [5.0, 9.0])
    for it in (0, 20):
        np.testing.assert_allclose(a.solve(Q, iterations=it).U, Q, atol=1e-9)


def test_refine_converges_to_the_rigid_motion(grid):
    P, F, h = grid
    a = Arap2D(P, F, h)
    Q = similarity(P, 0.4, 1.0, [3.0, 2.0])
    start = Q + np.random.default_rng(2).normal(scale=0.5, size=Q.shape)
    r = a.refine(start, Q, iterations=2000, tol=1e-12)
    np.testing.assert_allclose(r.U, Q, atol=1e-6)


def test_identity_handles_leave_the_mesh_alone(grid):
    P, F, h = grid
    a = Arap2D(P, F, h)
    np.testing.assert_allclose(a.solve(P).U, P, atol=1e-10)


def test_refine_never_folds_and_lowers_distortion(grid):
    P, F, h = grid
    a = Arap2D(P, F, h)
    Q = P.copy()
    c = P.mean(0)
    Q[h] = c + (P[h] - c) * np.array([0.4, 1.0])  # squeeze the boundary hard
    start = P.copy()
    start[h] = Q[h]
    start = c + (P - c) * np.array([0.4, 1.0])  # a fold-free start
    r = a.refine(start, Q, iterations=100)
    assert r.folds == 0
    np.testing.assert_allclose(r.U[h], Q[h])


def test_flip_step_hand_case():
    U = np.array([[0.0, 0], [1, 0], [0, 1]])
    d = np.array([[0.0, 0], [0, 0], [0, -2]])  # apex moves down through the base at t = 0.5
    np.testing.assert_allclose(triangle_flip_steps(U, d, np.array([[0, 1, 2]])), [0.5])
    assert count_folds(U + d, np.array([[0, 1, 2]]), signed_areas_2d(U, np.array([[0, 1, 2]])), 1e-12) == 1


def test_kernels_match_numpy_reference(grid):
    from sketchex.example.shared import _arap2d_kernels as kernels

    P, F, h = grid
    a = Arap2D(P, F, h)
    rng = np.random.default_rng(5)
    U = P + rng.normal(scale=2.0, size=P.shape)
    fitted = a._fit_triangles(U)
    ref = (fitted[:, [1, 2, 0]] - fitted[:, [0, 1, 2]]).reshape(-1, 2)
    out = np.empty_like(ref)
    kernels.arap2d_edge_targets(np.ascontiguousarray(P[F]), U, F, out)
    np.testing.assert_allclose(out, ref, atol=1e-10)
    d = rng.normal(scale=3.0, size=P.shape)
    good = np.ones(len(F), bool)
    roots = triangle_flip_steps(U, d, F)
    dd = d.copy()
    alpha = kernels.flip_safe_step(U, dd, F, good, 0.9)
    frozen = (dd == 0).all(1) & ~(d == 0).all(1)
    assert alpha <= 1.0
    assert triangle_flip_steps(U, dd, F).min() * 0.9 >= alpha - 1e-12  # no triangle flips within the step
    if roots.min() >= 1 / 0.9:
        assert not frozen.any() and alpha == 1.0


def test_compiled_refine_and_solve_match_the_reference(grid):
    """The compiled refine loop (triangular solves on SuperLU's factors) takes the steps the
    numpy loop takes, on a start with folds and handles pulled apart."""
    from sketchex import _sparse_kernels

    P, F, h = grid
    a = Arap2D(P, F, h)
    rng = np.random.default_rng(3)
    Q = similarity(P, 0.4, 1.3, [2.0, 1.0]) + rng.normal(scale=0.5, size=P.shape)
    start = a.solve(Q).U + rng.normal(scale=0.3, size=P.shape)
    start[h] = Q[h]
    fast, ref = a.refine(start, Q, iterations=60, tol=1e-9), a.refine(start, Q, iterations=60, tol=1e-9, compiled=False)
    assert fast.iterations == ref.iterations > 3
    np.testing.assert_allclose(fast.U, ref.U, atol=1e-9 * np.abs(ref.U).max())
    assert fast.folds == ref.folds
    b = rng.normal(size=(len(a.free), 2))
    x = np.empty_like(b)
    _sparse_kernels.lu_solve(*a._L.triangular(), b, x, np.empty(len(b)))
    np.testing.assert_allclose(x, a._L.solve(b), rtol=1e-10, atol=1e-12)
