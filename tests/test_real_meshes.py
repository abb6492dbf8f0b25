"""The real-mesh acceptance: strokes made from a view's outline on meshes with self-occluding
parts, in a front perspective and a side orthographic view.

The project's own creature always runs; cow, fandisk and Spot (``../shared/data``) run when
the data is beside the checkout and are skipped with the reason otherwise.
"""

import numpy as np
import pytest
from conftest import SHARED, outline_cases

from sketchex import mesh
from sketchex.example import pipeline
from sketchex.example.results import Stage
from sketchex.example.stroke import outline_strokes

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
