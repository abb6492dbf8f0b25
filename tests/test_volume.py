"""``pipeline.volume``: the example's volume measured for either setting, and kept by
"preserve" (depths scaled along the view rays, screen positions kept)."""

import dataclasses

import numpy as np
import pytest
from conftest import FRONT, FRONT_ORTHO

from sketchex import mesh
from sketchex.example import pipeline
from sketchex.example.shared.stroke import outline_strokes

CASES = [("sphere", lambda: mesh.sphere(3)), ("box", lambda: mesh.box(cells=(5, 5, 5))), ("creature", lambda: mesh.creature(16))]


@pytest.mark.parametrize("cam", [FRONT, FRONT_ORTHO], ids=["perspective", "orthographic"])
@pytest.mark.parametrize("name, make", CASES, ids=[c[0] for c in CASES])
def test_preserve_keeps_the_rest_volume_and_the_silhouette(name, make, cam):
    m = make()
    vp = pipeline.prepare_view(m, cam, "v")
    mp = pipeline.prepare_mesh(m)
    for stroke in ("squashed", "inflated"):
        S = outline_strokes(vp.outline.points)[stroke]
        keep = pipeline.make_example(mp, vp, S, "s")
        kept = pipeline.make_example(mp, vp, S, "s", dataclasses.replace(pipeline.Options(), volume="preserve"))
        k, p = keep.stats, kept.stats
        assert k.volume == "keep_depth" and p.volume == "preserve"
        assert k.rest_volume == pytest.approx(m.volumes.sum()) and k.example_volume == pytest.approx(k.volume_ratio * k.rest_volume)
        assert (k.volume_ratio < 0.8) if stroke == "squashed" else (k.volume_ratio > 1.1)  # keeping depths loses (or gains) volume
        assert abs(p.volume_ratio - 1) <= 0.005 and abs(p.example_volume - p.rest_volume) <= 0.005 * p.rest_volume
        assert abs(p.iou - k.iou) <= 0.005
        assert p.inverted_tets == 0 and p.folds == 0 and kept.failures == []
        assert (p.depth_scale > 1) == (stroke == "squashed")
        if cam.projection == "orthographic":  # screen positions exactly kept: the same silhouette
            P0, _ = cam.project(keep.X)
            P1, _ = cam.project(kept.X)
            np.testing.assert_allclose(P1, P0, atol=1e-9)
            # and every tet's volume times the one factor: nothing squeezed that the stroke did not
            from sketchex.mesh import signed_volumes

            np.testing.assert_allclose(signed_volumes(kept.X, m.T), p.depth_scale * signed_volumes(keep.X, m.T), rtol=1e-9, atol=1e-12 * m.volumes.max())


def test_the_recording_and_metrics_carry_the_volume(tmp_path):
    import json

    from conftest import ROOT

    from sketchex.experiment.runner import run
    from sketchex.experiment.schema import load_experiment

    exp = load_experiment(ROOT / "experiments" / "squash_volume.toml").model_copy(update={"simulation": None})  # the example's figures: no drop
    run(exp, tmp_path / "r", record=False)
    s = json.loads((tmp_path / "r" / "metrics.json").read_text())["strokes"]["squashed"]
    assert s["volume"] == "keep_depth" and 0.5 < s["volume_ratio"] < 0.7 and s["tet_volume_ratio_min"] > 0
