"""Acceptance figures of the core and improved-method issues, measured as METHOD.md section 7 defines them."""

import numpy as np
import pytest

from conftest import FRONT, FRONT_ORTHO, SQUARE, TRIANGLE, circle, ellipse, example
from sketchex import mesh, pipeline
from sketchex.camera import Camera
from sketchex.stroke import StrokeError

L_STROKE = [[170, 150], [430, 150], [430, 260], [290, 260], [290, 450], [170, 450]]


def star(n=5, r1=190, r2=85, cx=300, cy=300):
    t = np.pi * np.arange(2 * n) / n - np.pi / 2
    r = np.where(np.arange(2 * n) % 2 == 0, r1, r2)
    return np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)]).tolist()


def heart(k=60, s=11, cx=300, cy=290):
    t = 2 * np.pi * np.arange(k) / k
    x = 16 * np.sin(t) ** 3
    y = 13 * np.cos(t) - 5 * np.cos(2 * t) - 2 * np.cos(3 * t) - np.cos(4 * t)
    return np.column_stack([cx + s * x, cy - s * y]).tolist()


def check_structure(ex, m, vp):
    assert ex.X.shape == m.V.shape and np.isfinite(ex.X).all()
    assert ex.stats["folds"] == 0
    assert ex.stats["inverted_tets"] == 0
    assert ex.stats["depth_error_rel"] <= 1e-9
    _, d = vp.camera.project(ex.X)
    sv = m.surface_vertices
    np.testing.assert_allclose(d[sv], vp.depth[sv], rtol=1e-9)


def test_paper_case(paper_sphere):
    ex, vp = example(paper_sphere, FRONT, TRIANGLE)
    assert ex.stats["iou"] >= 0.95
    check_structure(ex, paper_sphere, vp)
    # every corner of the triangle is reached by a contour vertex
    P, _ = FRONT.project(ex.X)
    d = np.linalg.norm(np.asarray(TRIANGLE)[:, None] - P[paper_sphere.surface_vertices][None], axis=2).min(1)
    assert d.max() < 1e-6


@pytest.mark.parametrize("cam", [FRONT, FRONT_ORTHO], ids=["perspective", "orthographic"])
@pytest.mark.parametrize("stroke", [TRIANGLE, SQUARE, ellipse()], ids=["triangle", "square", "ellipse"])
def test_convex_strokes_on_a_1k_sphere(sphere_1k, cam, stroke):
    ex, vp = example(sphere_1k, cam, stroke)
    assert ex.stats["iou"] >= 0.98
    assert ex.stats["hausdorff_rel"] <= 0.02
    check_structure(ex, sphere_1k, vp)


@pytest.mark.parametrize("stroke", [star(), heart(), L_STROKE, circle(100)], ids=["star", "heart", "L", "shrinking circle"])
def test_concave_and_shrinking_strokes(sphere_1k, stroke):
    ex, vp = example(sphere_1k, FRONT, stroke)
    assert ex.stats["iou"] >= 0.90
    assert ex.stats["hausdorff_rel"] <= 0.05
    check_structure(ex, sphere_1k, vp)
    assert ex.stats["fitted_contour_crossings"] == 0


NON_CONVEX = {
    "torus": (lambda: mesh.torus(1.0, 0.4, 32, 4), Camera(eye=(0, 3.5, 3.5), target=(0, 0, 0), fov_y_deg=45), ellipse(rx=230, ry=140)),
    "peanut": (lambda: mesh.peanut(4), Camera(eye=(0, 0, 6), target=(0, 0, 0), fov_y_deg=45), ellipse(rx=250, ry=110)),
    "box-L": (lambda: mesh.box(size=(1.6, 1.6, 1.6), cells=(6, 6, 6)), FRONT, L_STROKE),
}


@pytest.mark.parametrize("case", list(NON_CONVEX))
def test_non_convex_meshes(case):
    make, cam, stroke = NON_CONVEX[case]
    m = make()
    ex, vp = example(m, cam, stroke)
    assert ex.stats["iou"] >= 0.90
    assert ex.stats["hausdorff_rel"] <= 0.05
    check_structure(ex, m, vp)


# ---- each failure of the literal method, failing there and passing on the default --------


def test_corner_reached_only_by_default(paper_sphere):
    lit, _ = example(paper_sphere, FRONT, TRIANGLE, method="paper")
    imp, _ = example(paper_sphere, FRONT, TRIANGLE)
    assert lit.stats["hausdorff_rel"] > 0.05 and imp.stats["hausdorff_rel"] < 0.01
    assert lit.stats["iou"] < 0.95 <= imp.stats["iou"]


def test_l_stroke_on_a_box_no_crossing_only_by_default():
    m = NON_CONVEX["box-L"][0]()
    lit, vp = example(m, FRONT, L_STROKE, method="paper")
    imp, _ = example(m, FRONT, L_STROKE)
    assert lit.stats["fitted_contour_crossings"] > 0 or lit.stats["normal_line_crossings"] > 0
    assert imp.stats["fitted_contour_crossings"] == 0
    assert lit.stats["iou"] < 0.9 <= imp.stats["iou"]


def test_shrinking_stroke_folds_and_inverted_tets_only_on_literal(sphere_1k):
    lit, _ = example(sphere_1k, FRONT, circle(100), method="paper")
    imp, _ = example(sphere_1k, FRONT, circle(100))
    assert lit.stats["folds"] > 0 and imp.stats["folds"] == 0
    assert lit.stats["inverted_tets"] > 0 and imp.stats["inverted_tets"] == 0


def test_torus_hole_loop_is_left_free():
    make, cam, stroke = NON_CONVEX["torus"]
    m = make()
    imp, vp = example(m, cam, stroke)
    lit, vpl = example(m, cam, stroke, method="paper")
    assert len(vp.front.loops) >= 2
    hole = np.concatenate([vp.front.loops.loop(i) for i in range(len(vp.front.loops)) if i != vp.outer_loop])
    assert not np.isin(hole, imp.handles).any()  # default: only the outer loop is fitted
    assert np.isin(hole, lit.handles).all()  # literal: every contour point is pulled to the stroke
    assert lit.stats["folds"] > 0 and imp.stats["folds"] == 0


# ---- properties ---------------------------------------------------------------------------


@pytest.mark.parametrize("cam", [FRONT, FRONT_ORTHO], ids=["perspective", "orthographic"])
def test_own_silhouette_leaves_mesh_nearly_unchanged(sphere_1k, cam):
    opt = pipeline.Options()
    vp = pipeline.prepare_view(sphere_1k, cam, "v", opt)
    outline = vp.P[vp.handles]
    ex = pipeline.make_example(pipeline.prepare_mesh(sphere_1k, opt), vp, outline, "own", opt)
    assert np.abs(ex.X - sphere_1k.V).max() < 1e-3 * sphere_1k.diagonal
    assert ex.stats["iou"] > 0.995


def test_result_holds_every_intermediate(paper_sphere):
    ex, vp = example(paper_sphere, FRONT, TRIANGLE)
    n = paper_sphere.n
    assert ex.U2d.shape == (n, 2) and ex.X_surface.shape == (n, 3) and ex.X_interior_init.shape == (n, 3)
    assert len(ex.contour_points) == len(ex.contour_normals) == len(ex.line_hits) == len(ex.line_hit)
    assert len(ex.handles) == len(ex.fitted)
    assert set(ex.seconds) >= {"fit", "arap", "unproject", "interior", "total"}
    np.testing.assert_allclose(np.linalg.norm(ex.contour_normals, axis=1), 1)


def test_no_interior_vertex_skips_the_interior_solve(shared):
    m = mesh.load_mesh(shared / "spot" / "spot_coarse.vtu")
    cam = Camera(eye=(4.0, 0.3, 0.0), target=(0.0, 0.0, 0.0), fov_y_deg=35)
    ex, _ = example(m, cam, ellipse(rx=200, ry=150))
    assert ex.stats["interior"].startswith("skipped")
    assert np.isfinite(ex.X).all()


def test_view_work_is_shared_by_strokes(paper_sphere):
    opt = pipeline.Options()
    vp = pipeline.prepare_view(paper_sphere, FRONT, "v", opt)
    mp = pipeline.prepare_mesh(paper_sphere, opt)
    a = pipeline.make_example(mp, vp, TRIANGLE, "a", opt)
    b = pipeline.make_example(mp, vp, SQUARE, "b", opt)
    assert a.stats["iou"] > 0.95 and b.stats["iou"] > 0.95
    assert vp.arap is not None  # one factorization served both strokes


def test_degenerate_stroke_is_rejected(paper_sphere):
    with pytest.raises(StrokeError):
        example(paper_sphere, FRONT, [[1, 1], [2, 2], [3, 3]])
