"""The picture-plane map: a conforming mesh of the outline's region, mapped without folds."""

import numpy as np
import pytest

from sketchex.example.improved.planar import PictureMap, triangulate_polygon
from sketchex.example.shared.arap2d import count_folds
from sketchex.example.shared.contour import signed_areas_2d
from sketchex.polygon import arc_lengths, point_at, polygon_area

L_SHAPE = np.array([[0, 0], [10, 0], [10, 4], [4, 4], [4, 10], [0, 10]], float)


def comb(teeth=5, gap=0.05):
    """A comb whose teeth are ``gap`` apart: narrow gaps a Delaunay mesh must not bridge."""
    pts = [[0.0, 0.0]]
    x = 0.0
    for i in range(teeth):
        pts += [[x, 5.0], [x + 1.0, 5.0], [x + 1.0, 1.0]]
        x += 1.0 + gap
        pts += [[x, 1.0]] if i < teeth - 1 else []
    pts += [[x - gap, 0.0]]
    P = np.array(pts)
    return P if polygon_area(P) > 0 else P[::-1].copy()


def check_mesh(B, Q, T, nb, source):
    np.testing.assert_array_equal(Q[:nb][source >= 0], B[source[source >= 0]])  # every polygon point, in order
    assert np.all(np.diff(source[source >= 0]) > 0)
    area = signed_areas_2d(Q, T)
    assert (area > 0).all()
    np.testing.assert_allclose(area.sum(), polygon_area(B), rtol=1e-12)
    E = np.sort(np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]]), axis=1)
    e, count = np.unique(E, axis=0, return_counts=True)
    outline = np.sort(np.column_stack([np.arange(nb), (np.arange(nb) + 1) % nb]), axis=1)
    on = (e[:, None] == outline[None]).all(-1).any(1)
    assert on.sum() == nb and (count[on] == 1).all() and (count[~on] == 2).all()  # conforming, manifold
    assert not ((e[~on] < nb).all(axis=1)).any()  # no chord joins two outline nodes


@pytest.mark.parametrize("B", [L_SHAPE, comb()], ids=["L", "comb"])
def test_triangulation_conforms_to_the_polygon(B):
    Q, T, nb, source = triangulate_polygon(B, h=0.5)
    check_mesh(B, Q, T, nb, source)
    assert len(Q) > nb  # a lattice inside


def points_inside(B, k, seed=0):
    import shapely

    rng = np.random.default_rng(seed)
    lo, hi = B.min(0), B.max(0)
    X = rng.uniform(lo, hi, size=(4 * k, 2))
    return X[shapely.contains_xy(shapely.Polygon(B), X[:, 0], X[:, 1])][:k]


def test_identity_targets_carry_every_point_to_itself():
    X = np.concatenate([L_SHAPE, points_inside(L_SHAPE, 200)])
    pm = PictureMap(L_SHAPE, X, np.ones(len(X), bool), nodes=300)
    r = pm.solve(pm.Q[: pm.nb])
    assert r.folds == 0
    np.testing.assert_allclose(pm.carry(r.U, X), X, atol=1e-9)
    assert pm.pinned[: len(L_SHAPE)].all() and not pm.pinned[len(L_SHAPE):].any()


def test_a_rigid_motion_of_the_outline_moves_everything_by_it():
    X = points_inside(L_SHAPE, 300, seed=1)
    pm = PictureMap(L_SHAPE, X, np.ones(len(X), bool), nodes=300)
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s], [s, c]])
    move = lambda Y: Y @ R.T + [3.0, -2.0]  # noqa: E731
    r = pm.solve(move(pm.Q[: pm.nb]))
    np.testing.assert_allclose(pm.carry(r.U, X), move(X), atol=1e-7)


def star_targets(pm, k=5):
    """The outline's nodes spread along a star (concave, far from the L) by arc length."""
    t = np.pi * np.arange(2 * k) / k
    S = np.column_stack([np.where(np.arange(2 * k) % 2 == 0, 9.0, 4.0) * np.cos(t), np.where(np.arange(2 * k) % 2 == 0, 9.0, 4.0) * np.sin(t)])
    cum = arc_lengths(pm.Q[: pm.nb])
    return point_at(S, arc_lengths(S), cum[:-1] / cum[-1]), S


def test_map_onto_a_concave_stroke_does_not_fold():
    X = points_inside(L_SHAPE, 400, seed=2)
    pm = PictureMap(L_SHAPE, X, np.ones(len(X), bool), nodes=600)
    targets, S = star_targets(pm)
    r = pm.solve(targets)
    assert r.folds == 0 and pm.folds(r.U) == 0  # a bijection onto the targets' polygon
    import shapely

    region = shapely.Polygon(targets).buffer(1e-9)  # the stroke, up to its chords between nodes
    Y = pm.carry(r.U, X)
    assert shapely.contains_xy(region, Y[:, 0], Y[:, 1]).all()  # everything inside ends inside


def test_tutte_is_a_bijection_onto_a_convex_stroke():
    pm = PictureMap(L_SHAPE, L_SHAPE, np.ones(len(L_SHAPE), bool), nodes=400)
    cum = arc_lengths(pm.Q[: pm.nb])
    t = 2 * np.pi * cum[:-1] / cum[-1]
    U = pm.tutte(np.column_stack([5 * np.cos(t), 2 * np.sin(t)]))
    assert count_folds(U, pm.T, pm.arap.rest_area, 0.0) == 0
