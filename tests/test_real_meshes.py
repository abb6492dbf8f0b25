"""The real-mesh acceptance: strokes made from a view's outline on meshes with self-occluding
parts, in a front perspective and a side orthographic view.

The project's own creature always runs; cow, fandisk and Spot (``../shared/data``) run when
the data is beside the checkout and are skipped with the reason otherwise.
"""

import numpy as np
import pytest
from conftest import SHARED, outline_cases

from sketchex import mesh
from sketchex.example import methods, pipeline
from sketchex.example.prep import Timer
from sketchex.example.results import Stage
from sketchex.example.shared.stroke import outline_strokes

STROKES = ["outline", "inflated", "squashed", "sheared", "ellipse", "square"]
PEER = {"cow": "real/cow.vtu", "fandisk": "real/fandisk.vtu", "spot": "spot/spot.vtu"}
_cache: dict = {}


def prepared(name, view):
    key = (name, view)
    if key not in _cache:
        if name == "creature":
            m = mesh.creature(24)
        else:
            path = SHARED / PEER[name]
            if not path.exists():
                pytest.skip(f"peer data not beside the checkout ({path} absent)")
            m = mesh.load_mesh(path)
        cam = dict(outline_cases())[view]
        opt = pipeline.Options()
        _cache[key] = (m, pipeline.prepare_mesh(m, opt), pipeline.prepare_view(m, cam, view, opt))
    return _cache[key]


def check(ex, m, vp):
    s = ex.stats
    assert np.isfinite(ex.X).all() and ex.X.shape == m.V.shape
    assert s.iou >= 0.97, s.iou
    assert s.hausdorff_rel <= 0.03, s.hausdorff_rel
    assert s.folds == 0 and s.inverted_tets == 0
    assert s.depth_error_rel <= 1e-9
    # no flap leaves the stroke: the repair keeps surface vertices within outline_reach of it;
    # flattened ears' chords and the last-resort untangling may add a little
    assert s.outside_stroke_rel <= 2 * pipeline.Options().outline_reach, s.outside_stroke_rel
    assert ex.failures == []


@pytest.mark.parametrize("start", [0.0, 0.5], ids=["start0", "start-half"])
@pytest.mark.parametrize("stroke", STROKES)
@pytest.mark.parametrize("view", ["front", "side"])
@pytest.mark.parametrize("name", ["creature", "cow", "fandisk", "spot"])
def test_strokes_from_the_outline(name, view, stroke, start):
    """Each stroke drawn from two starting points: where a stroke starts must not decide
    whether it works (before the repair kept every vertex inside the stroke, and before the
    creature's surface stopped crossing itself where its parts meet, its squashed side stroke
    failed from 3 of 5 starts, Hausdorff up to 7.5%)."""
    m, mp, vp = prepared(name, view)
    S = outline_strokes(vp.outline.points)[stroke]
    S = np.roll(S, -int(start * len(S)), axis=0)
    ex = pipeline.make_example(mp, vp, S, stroke)
    check(ex, m, vp)


def test_creature_is_self_occluding_from_the_front():
    m, mp, vp = prepared("creature", "front")
    assert len(vp.front.loops) > 3 and vp.outline.junctions >= 4  # head in front of body, legs
    assert vp.outline.pieces == 1


def test_spot_without_interior_vertex_still_repairs(shared):
    m = mesh.load_mesh(shared / "spot" / "spot_coarse.vtu")
    assert len(m.interior_vertices) == 0
    opt = pipeline.Options()
    mp, vp = pipeline.prepare_mesh(m, opt), pipeline.prepare_view(m, dict(outline_cases())["front"], "front", opt)
    ex = pipeline.make_example(mp, vp, outline_strokes(vp.outline.points)["outline"], "s", opt)
    assert ex.stats.interior_stage is Stage.SKIPPED
    assert ex.stats.repair.tets_before > 0  # the repair ran although there is no interior solve
    check(ex, m, vp)


@pytest.mark.parametrize("start", [0.0, 0.5], ids=["start0", "start-half"])
@pytest.mark.parametrize("stroke", ["sheared", "ellipse"])
def test_spot_without_interior_vertex_turns_nothing_over(shared, stroke, start):
    """The two front strokes whose maps turned tets over that the repair could not mend (24
    and 2 inverted, tets spanning the body front to back): made again on coarser picture
    meshes they pass every check."""
    m = mesh.load_mesh(shared / "spot" / "spot_coarse.vtu")
    opt = pipeline.Options()
    mp, vp = pipeline.prepare_mesh(m, opt), pipeline.prepare_view(m, dict(outline_cases())["front"], "front", opt)
    S = outline_strokes(vp.outline.points)[stroke]
    ex = pipeline.make_example(mp, vp, np.roll(S, -int(start * len(S)), axis=0), stroke, opt)
    check(ex, m, vp)


def test_an_example_that_turns_elements_over_is_made_again_on_coarser_picture_meshes(monkeypatch):
    """The retry's plumbing, on the project's creature: the map on the view's own picture mesh
    is made to report an inverted tet; the example is made again on a coarser picture mesh of
    this view (kept in the view for the next stroke), the better one kept, the retry said in a
    note and timed."""
    import dataclasses

    m, mp, vp = prepared("creature", "front")
    S = outline_strokes(vp.outline.points)["ellipse"]
    fine = len(vp.picture.Q)
    improved = methods.METHODS["improved"]
    real = improved.make_example

    def fine_map_turns_one_over(mp_, vp_, job):
        ex = real(mp_, vp_, job)
        if len(vp_.picture.Q) == fine:
            ex = dataclasses.replace(ex, stats=ex.stats.replace(inverted_tets=1))
        return ex

    monkeypatch.setattr(improved, "make_example", fine_map_turns_one_over)
    try:
        ex = pipeline.make_example(mp, vp, S, "e")
        assert ex.failures == [] and ex.stats.planar_nodes < fine
        assert any("coarser picture meshes" in n for n in ex.stats.notes) and ex.seconds["coarser"] > 0
        assert ex.seconds["total"] >= ex.seconds["coarser"]
        assert any(len(v.picture.Q) == ex.stats.planar_nodes for v in vp.coarser.values())
        check(ex, m, vp)
    finally:
        vp.coarser.clear()  # the view the other tests share, as it was


def test_a_stroke_no_quick_try_mends_is_made_again_in_full(monkeypatch):
    """The retry's last resort, on the project's creature: every quick try (the view's own
    picture mesh first, then the coarser ones) is made to report an inverted tet; the stroke
    is then made in full on the view's own picture mesh, as with no retry at all, and that
    example is kept, the tries in its note."""
    import dataclasses

    from sketchex.example.improved.repair import FULL

    m, mp, vp = prepared("creature", "front")
    S = outline_strokes(vp.outline.points)["ellipse"]
    improved = methods.METHODS["improved"]
    real = improved.make_example
    efforts = []

    def quick_tries_turn_one_over(mp_, vp_, job):
        efforts.append((len(vp_.picture.Q), job.effort == FULL))
        ex = real(mp_, vp_, job)
        if job.effort != FULL:
            ex = dataclasses.replace(ex, stats=ex.stats.replace(inverted_tets=1))
        return ex

    monkeypatch.setattr(improved, "make_example", quick_tries_turn_one_over)
    try:
        ex = pipeline.make_example(mp, vp, S, "e")
        fine = len(vp.picture.Q)
        assert efforts[0] == (fine, False) and efforts[-1] == (fine, True)
        assert [full for _, full in efforts].count(True) == 1 and len(efforts) == 4  # three quick tries, then one in full
        assert ex.failures == [] and ex.stats.planar_nodes == fine
        assert any("quick" in n and "coarser picture meshes" in n for n in ex.stats.notes)
        np.testing.assert_array_equal(ex.X, pipeline.make_example(mp, vp, S, "e", coarser=False).X)  # as made with no retry
        check(ex, m, vp)
    finally:
        vp.coarser.clear()


def test_a_nudge_pushes_the_nodes_on_no_vertex_out_and_closes_the_notches():
    """The creature's front square: the first fit leaves T-junction notches (Hausdorff 4.7%).
    A nudge moves only outline nodes on no mesh vertex, outward (off the stroke), and the same
    map solved again misses the stroke by less; the rounds are recorded with their kind."""
    import shapely

    from sketchex.example.improved import method as im

    m, mp, vp = prepared("creature", "front")
    S = outline_strokes(vp.outline.points)["square"]
    opt = pipeline.Options()
    first = im._round(m, vp, "fit", vp.outline, vp.picture, vp.P, vp.depth, S, opt, Timer({}), True)
    assert im._needs_refit(first)
    targets = im.nudge(first, S)
    moved = np.linalg.norm(targets - first.targets, axis=1) > 0
    on_vertex = np.zeros(len(targets), bool)
    on_vertex[vp.picture.node[vp.picture.node >= 0]] = True
    assert moved.any() and not (moved & on_vertex).any()
    assert not shapely.contains_xy(shapely.Polygon(S), targets[moved, 0], targets[moved, 1]).any()
    nudged = im._round(m, vp, "nudge", vp.outline, vp.picture, vp.P, vp.depth, S, opt, Timer({}), True, fit=first.fit, targets=targets)
    assert nudged.error < first.error
    ex = pipeline.make_example(mp, vp, S, "square", opt)
    kinds = [r.kind for r in ex.stats.rounds]
    assert kinds[:2] == ["fit", "nudge"] and len(kinds) <= opt.max_rounds
    check(ex, m, vp)


def test_outward_normals_point_out_whichever_way_the_polygon_runs():
    from sketchex.example.improved.method import outward_normals

    t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    C = np.column_stack([300 + 50 * np.cos(t), 200 + 50 * np.sin(t)])
    for poly in (C, C[::-1]):
        n = outward_normals(poly)
        np.testing.assert_allclose(np.einsum("ij,ij->i", n, (poly - [300, 200]) / 50), 1.0, atol=1e-2)
