"""The visible outline: the boundary of the union of the projected surface, holes filled."""

import numpy as np
import pytest
from conftest import FRONT
from meshes import two_apart_spheres, two_overlapping_spheres
from scipy.spatial import ConvexHull

from sketchex import mesh
from sketchex.camera import Camera
from sketchex.example.improved.outline import visible_outline
from sketchex.example.shared.contour import front_facing
from sketchex.polygon import polygon_area, self_crossings


def front_union(P, F):
    """The union of every front-facing triangle (the definition the outline is checked against)."""
    import shapely

    tri = P[F[front_facing(P, F)]]
    return shapely.union_all(shapely.polygons(np.concatenate([tri, tri[:, :1]], 1)))


def union_area(P, F):
    return front_union(P, F).area


def on_projected_edges(Q, P, F, tol=1e-7):
    """Distance of each point of Q to the nearest projected surface edge."""
    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), 1), axis=0)
    A, B = P[E[:, 0]], P[E[:, 1]]
    d = B - A
    t = np.clip(np.einsum("kej,ej->ke", Q[:, None] - A[None], d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0, 1)  # edges seen end-on are points
    return np.linalg.norm(A[None] + t[..., None] * d[None] - Q[:, None], axis=2).min(1)


def test_convex_mesh_outline_is_the_hull_of_its_vertices(sphere_1k):
    P, _ = FRONT.project(sphere_1k.V)
    ol = visible_outline(P, sphere_1k.F)
    assert ol.pieces == 1 and ol.junctions == 0  # one loop, every point a mesh vertex
    assert polygon_area(ol.points) > 0 and self_crossings(ol.points) == 0
    np.testing.assert_allclose(P[ol.vertex], ol.points, atol=1e-9)
    np.testing.assert_allclose(polygon_area(ol.points), ConvexHull(P).volume, rtol=1e-9)


def test_self_occluding_outline_passes_through_t_junctions():
    m = two_overlapping_spheres()
    P, _ = FRONT.project(m.V)
    ol = visible_outline(P, m.F)
    assert ol.pieces == 1
    # where one ball passes in front of the other the outline turns at points on no vertex
    assert ol.junctions >= 2
    assert np.isin(ol.vertex[ol.vertex >= 0], np.arange(m.n // 2)).any() and np.isin(ol.vertex[ol.vertex >= 0], np.arange(m.n // 2, m.n)).any()
    # it is the boundary of the union: the same area, every point on a projected edge
    np.testing.assert_allclose(polygon_area(ol.points), union_area(P, m.F), rtol=1e-9)
    assert on_projected_edges(ol.points, P, m.F).max() < 1e-7


def test_holes_are_filled():
    m = mesh.torus(1.0, 0.4, 32, 4)
    top = Camera(eye=(0.0, 4.0, 0.001), target=(0.0, 0.0, 0.0), projection="orthographic", ortho_height=3.0)
    P, _ = top.project(m.V)
    ol = visible_outline(P, m.F)
    # from above the torus is a ring (inner radius 0.6, outer 1.4); the outline is its outer circle only
    assert polygon_area(ol.points) > 1.15 * union_area(P, m.F)
    np.testing.assert_allclose(polygon_area(ol.points), ConvexHull(P).volume, rtol=1e-3)


def test_pieces_apart_on_screen_are_bridged_into_one_outline():
    m = two_apart_spheres()
    P, _ = FRONT.project(m.V)
    ol = visible_outline(P, m.F)
    assert ol.pieces == 2
    assert self_crossings(ol.points) == 0 and polygon_area(ol.points) > union_area(P, m.F)
    import shapely

    poly = shapely.Polygon(ol.points).buffer(1e-6)
    assert shapely.contains_xy(poly, P[:, 0], P[:, 1]).all()  # every vertex is inside it


def test_no_area_on_screen_is_refused():
    m = mesh.sphere(1)
    with pytest.raises(ValueError, match="no area"):
        visible_outline(np.zeros((m.n, 2)), m.F)


def filled_union(P, F):
    """The union of every front-facing triangle, each piece's holes filled."""
    import shapely

    u = front_union(P, F)
    return shapely.union_all([shapely.Polygon(g.exterior) for g in getattr(u, "geoms", [u])])


def self_occluding_views():
    from conftest import SHARED

    from sketchex.tools.bench import REAL_MESHES, REAL_VIEWS

    meshes = [("creature", lambda: mesh.creature(16))]
    meshes += [(name, lambda rel=rel: mesh.load_mesh(SHARED / rel)) for name, rel in REAL_MESHES.items() if (SHARED / rel).exists()]
    return [pytest.param(load, cam, id=f"{name}-{view}") for name, load in meshes for view, cam in REAL_VIEWS.items()]


@pytest.mark.parametrize("load, cam", self_occluding_views())
def test_the_rim_gives_the_outline_of_the_whole_union(load, cam):
    """Only the rim of the front-facing triangles is united; the outline is still the
    outline of the union of all of them: the same pieces and, for one piece, the same area."""
    import shapely

    m = load()
    P, _ = cam.project(m.V)
    ol = visible_outline(P, m.F)
    ref = filled_union(P, m.F)
    assert ol.pieces == len(getattr(ref, "geoms", [ref]))
    if ol.pieces == 1:
        np.testing.assert_allclose(polygon_area(ol.points), ref.area, rtol=1e-9)
        assert shapely.symmetric_difference(shapely.Polygon(ol.points), ref).area <= 1e-9 * ref.area
    sample = ol.points[:: max(1, len(ol.points) // 100)]
    assert on_projected_edges(sample, P, m.F).max() < 1e-6 * np.linalg.norm(P.max(0) - P.min(0))
