"""Acceptance figures of the core and improved-method issues, measured as METHOD.md section 7 defines them."""

import numpy as np
import pytest
from conftest import FRONT, FRONT_ORTHO, SQUARE, TRIANGLE, circle, ellipse, example

from sketchex import mesh
from sketchex.camera import Camera
from sketchex.example import pipeline
from sketchex.example.results import Stage
from sketchex.example.shared.stroke import StrokeError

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
    assert ex.stats.folds == 0
    assert ex.stats.inverted_tets == 0
    assert ex.stats.depth_error_rel <= 1e-9
    _, d = vp.camera.project(ex.X)
    sv = m.surface_vertices
    np.testing.assert_allclose(d[sv], vp.depth[sv], rtol=1e-9)


def test_paper_case(paper_sphere):
    ex, vp = example(paper_sphere, FRONT, TRIANGLE)
    assert ex.stats.iou >= 0.95
    check_structure(ex, paper_sphere, vp)
    # every corner of the triangle is reached by a contour vertex
    P, _ = FRONT.project(ex.X)
    d = np.linalg.norm(np.asarray(TRIANGLE)[:, None] - P[paper_sphere.surface_vertices][None], axis=2).min(1)
    assert d.max() < 1e-6


@pytest.mark.parametrize("cam", [FRONT, FRONT_ORTHO], ids=["perspective", "orthographic"])
@pytest.mark.parametrize("stroke", [TRIANGLE, SQUARE, ellipse()], ids=["triangle", "square", "ellipse"])
def test_convex_strokes_on_a_1k_sphere(sphere_1k, cam, stroke):
    ex, vp = example(sphere_1k, cam, stroke)
    assert ex.stats.iou >= 0.98
    assert ex.stats.hausdorff_rel <= 0.02
    check_structure(ex, sphere_1k, vp)


@pytest.mark.parametrize("stroke", [star(), heart(), L_STROKE, circle(100)], ids=["star", "heart", "L", "shrinking circle"])
def test_concave_and_shrinking_strokes(sphere_1k, stroke):
    ex, vp = example(sphere_1k, FRONT, stroke)
    assert ex.stats.iou >= 0.90
    assert ex.stats.hausdorff_rel <= 0.05
    check_structure(ex, sphere_1k, vp)
    assert ex.stats.fitted_contour_crossings == 0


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
    assert ex.stats.iou >= 0.90
    assert ex.stats.hausdorff_rel <= 0.05
    check_structure(ex, m, vp)


# ---- each failure of the literal method, failing there and passing on the default --------


def test_corner_reached_only_by_default(paper_sphere):
    lit, _ = example(paper_sphere, FRONT, TRIANGLE, method="paper")
    imp, _ = example(paper_sphere, FRONT, TRIANGLE)
    assert lit.stats.hausdorff_rel > 0.05 and imp.stats.hausdorff_rel < 0.01
    assert lit.stats.iou < 0.95 <= imp.stats.iou


def test_l_stroke_on_a_box_no_crossing_only_by_default():
    m = NON_CONVEX["box-L"][0]()
    lit, vp = example(m, FRONT, L_STROKE, method="paper")
    imp, _ = example(m, FRONT, L_STROKE)
    assert lit.stats.fitted_contour_crossings > 0 or lit.stats.normal_line_crossings > 0
    assert imp.stats.fitted_contour_crossings == 0
    assert lit.stats.iou < 0.9 <= imp.stats.iou


def test_shrinking_stroke_folds_and_inverted_tets_only_on_literal(sphere_1k):
    lit, _ = example(sphere_1k, FRONT, circle(100), method="paper")
    imp, _ = example(sphere_1k, FRONT, circle(100))
    assert lit.stats.folds > 0 and imp.stats.folds == 0
    assert lit.stats.inverted_tets > 0 and imp.stats.inverted_tets == 0


def test_torus_hole_loop_is_left_free():
    make, cam, stroke = NON_CONVEX["torus"]
    m = make()
    imp, vp = example(m, cam, stroke)
    lit, vpl = example(m, cam, stroke, method="paper")
    assert len(vp.front.loops) >= 2
    loops = [vp.front.loops.loop(i) for i in range(len(vp.front.loops))]
    outer = int(np.argmax([np.ptp(vp.P[lp], axis=0).prod() for lp in loops]))
    hole = np.concatenate([lp for i, lp in enumerate(loops) if i != outer])
    assert not np.isin(hole, imp.handles).any()  # default: only the visible outline is fitted
    assert np.isin(hole, lit.handles).all()  # literal: every contour point is pulled to the stroke
    assert lit.stats.folds > 0 and imp.stats.folds == 0


# ---- properties ---------------------------------------------------------------------------


@pytest.mark.parametrize("cam", [FRONT, FRONT_ORTHO], ids=["perspective", "orthographic"])
def test_own_silhouette_leaves_mesh_nearly_unchanged(sphere_1k, cam):
    opt = pipeline.Options()
    vp = pipeline.prepare_view(sphere_1k, cam, "v", opt)
    outline = vp.outline.points
    ex = pipeline.make_example(pipeline.prepare_mesh(sphere_1k, opt), vp, outline, "own", opt)
    assert np.abs(ex.X - sphere_1k.V).max() < 1e-3 * sphere_1k.diagonal
    assert ex.stats.iou > 0.995


def test_result_holds_every_intermediate(paper_sphere):
    n = paper_sphere.n
    lit, _ = example(paper_sphere, FRONT, TRIANGLE, method="paper")
    assert len(lit.contour_points) == len(lit.contour_normals) == len(lit.line_hits) == len(lit.line_hit)
    assert len(lit.handles) == len(lit.fitted)
    ex, vp = example(paper_sphere, FRONT, TRIANGLE)
    assert ex.U2d.shape == (n, 2) and ex.X_surface.shape == (n, 3) and ex.X_interior_init.shape == (n, 3)
    assert len(ex.contour_points) == len(ex.contour_normals)
    assert len(ex.fitted) == len(ex.outline) == vp.picture.nb and ex.planar.shape == ex.planar_rest.shape
    np.testing.assert_allclose(ex.planar[: vp.picture.nb], ex.fitted)  # the outline's nodes went where the fit put them
    assert set(ex.seconds) >= {"fit", "arap", "unproject", "repair", "total"} and set(lit.seconds) >= {"fit", "arap", "unproject", "interior", "total"}
    np.testing.assert_allclose(np.linalg.norm(ex.contour_normals, axis=1), 1)


def test_no_interior_vertex_skips_the_interior_solve_not_the_repair():
    m = mesh.box(cells=(1, 1, 1))  # six tets, every vertex on the surface
    assert len(m.interior_vertices) == 0
    cam = Camera(eye=(2.0, 1.5, 3.0), target=(0.0, 0.0, 0.0), fov_y_deg=30)
    ex, _ = example(m, cam, ellipse(rx=200, ry=150))
    assert ex.stats.interior_stage is Stage.SKIPPED
    assert "repair" in ex.seconds and ex.stats.inverted_tets == 0 and np.isfinite(ex.X).all()


def test_view_work_is_shared_by_strokes(paper_sphere):
    opt = pipeline.Options()
    vp = pipeline.prepare_view(paper_sphere, FRONT, "v", opt)
    mp = pipeline.prepare_mesh(paper_sphere, opt)
    a = pipeline.make_example(mp, vp, TRIANGLE, "a", opt)
    b = pipeline.make_example(mp, vp, SQUARE, "b", opt)
    assert a.stats.iou > 0.95 and b.stats.iou > 0.95
    assert vp.picture is not None  # one factorization served both strokes


# ---- meshes people bring: pieces, unused vertices; checks ---------------------------------


def test_two_pieces_one_in_front_of_the_other_follow_one_stroke():
    from meshes import two_overlapping_spheres

    m = two_overlapping_spheres()
    ex, vp = example(m, FRONT, ellipse(rx=200, ry=130))
    assert vp.outline.pieces == 1 and vp.outline.junctions >= 2
    assert ex.stats.iou >= 0.97 and ex.stats.hausdorff_rel <= 0.03
    check_structure(ex, m, vp)
    assert ex.failures == []


def test_two_pieces_apart_are_both_fitted():
    from meshes import two_apart_spheres

    m = two_apart_spheres()
    ex, vp = example(m, FRONT, ellipse(rx=220, ry=110))
    assert vp.outline.pieces == 2
    check_structure(ex, m, vp)
    P, _ = FRONT.project(ex.X)
    half = m.n // 2
    # both pieces reach the stroke (before the fix one stayed where it was: IoU 0.41)
    for piece in (slice(0, half), slice(half, m.n)):
        assert np.abs(P[piece] - vp.P[piece]).max() > 5.0
    assert ex.stats.iou >= 0.9


def test_an_unused_vertex_is_carried_through_unchanged(paper_sphere):
    from meshes import with_unused_vertex

    m, k = with_unused_vertex(paper_sphere)
    for method in ("improved", "paper"):
        ex, vp = example(m, FRONT, TRIANGLE, method=method)
        assert ex.X.shape == (paper_sphere.n + 1, 3)
        np.testing.assert_array_equal(ex.X[k], m.V[k])  # the output keeps the input's order and count
        ref, _ = example(paper_sphere, FRONT, TRIANGLE, method=method)
        # the rest is as without it, to the iterations' own scale (the improved method's repair
        # visits vertices in index order, which the inserted vertex shifts; the paper's
        # mass-springs stop at a tolerance, on a factorization ordered differently)
        tol = 1e-4 if method == "paper" else 1e-3
        np.testing.assert_allclose(np.delete(ex.X, k, axis=0), ref.X, atol=tol * paper_sphere.diagonal)
        assert ex.failures == ref.failures


def test_examples_check_themselves(paper_sphere):
    ex, _ = example(paper_sphere, FRONT, TRIANGLE)
    assert ex.failures == []
    strict, _ = example(paper_sphere, FRONT, TRIANGLE, min_iou=0.99999)
    assert any("below pipeline.min_iou" in f for f in strict.failures)
    lit, _ = example(paper_sphere, FRONT, TRIANGLE, method="paper")
    assert any("inverted tets" in f for f in lit.failures) and any("folded" in f for f in lit.failures)


def test_refit_rounds_are_recorded_and_bounded(sphere_1k):
    ex, _ = example(sphere_1k, FRONT, L_STROKE, max_rounds=2)
    rounds = ex.stats.rounds
    assert 1 <= len(rounds) <= 2 and 1 <= ex.stats.round_kept <= len(rounds)
    assert rounds[ex.stats.round_kept - 1].iou == ex.stats.iou


def test_degenerate_stroke_is_rejected(paper_sphere):
    with pytest.raises(StrokeError):
        example(paper_sphere, FRONT, [[1, 1], [2, 2], [3, 3]])


def test_a_stopped_stroke_raises_at_its_next_stage_and_an_unstopped_stop_changes_nothing():
    """``make_example(stop=...)``: a stop that is set raises ``Stopped`` with its reason;
    one never set gives the example made without it, to the bit."""
    from sketchex.example.stop import Stop, Stopped

    m = mesh.sphere(3)
    mp, vp = pipeline.prepare_mesh(m), pipeline.prepare_view(m, FRONT, "front")
    stop = Stop()
    stop.cancel("cancelled by the test")
    with pytest.raises(Stopped, match="cancelled by the test"):
        pipeline.make_example(mp, vp, TRIANGLE, "t", stop=stop)
    with pytest.raises(Stopped, match="over its time limit"):
        pipeline.make_example(mp, vp, TRIANGLE, "t", stop=Stop(0.0))
    with Stop(60.0) as never:
        a = pipeline.make_example(mp, vp, TRIANGLE, "t", stop=never)
    b = pipeline.make_example(mp, vp, TRIANGLE, "t")
    np.testing.assert_array_equal(a.X, b.X)
