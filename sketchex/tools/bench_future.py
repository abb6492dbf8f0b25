"""The paper's open problems, built and measured (``sketchex bench``'s ``volume`` and
``multiview`` sections): ``pipeline.volume = "preserve"`` against ``"keep_depth"``, and one
example from strokes in several views against the single-view examples it is made from."""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from .. import mesh as mesh_mod
from ..camera import Camera
from ..example import pipeline
from ..example.post.multiview import combine_views
from ..example.shared.stroke import outline_strokes
from .rows import Row, best_of


def looking_at_origin(projection: str, direction, up=(0.0, 1.0, 0.0)) -> Camera:
    """A 600 x 600 camera 5 units from the origin along ``direction``, looking at it (perspective:
    40 degrees; orthographic: 3 units high)."""
    eye = tuple(5.0 * np.asarray(direction, float) / np.linalg.norm(direction))
    if projection == "perspective":
        return Camera(eye=eye, target=(0.0, 0.0, 0.0), up=up, fov_y_deg=40.0)
    return Camera(eye=eye, target=(0.0, 0.0, 0.0), up=up, projection="orthographic", ortho_height=3.0)


VIEW_SETS = {
    "front perspective + side orthographic": {"front": looking_at_origin("perspective", (0, 0, 1)), "side": looking_at_origin("orthographic", (1, 0, 0))},
    "front orthographic + side perspective": {"front": looking_at_origin("orthographic", (0, 0, 1)), "side": looking_at_origin("perspective", (1, 0, 0))},
    "oblique pair (45 degrees), perspective": {"front": looking_at_origin("perspective", (0, 0, 1)), "side": looking_at_origin("perspective", (1, 0, 1))},
    "front, side, top, orthographic": {"front": looking_at_origin("orthographic", (0, 0, 1)), "side": looking_at_origin("orthographic", (1, 0, 0)), "top": looking_at_origin("orthographic", (0, 1, 0), up=(0, 0, -1))},
    "front, side, top, perspective": {"front": looking_at_origin("perspective", (0, 0, 1)), "side": looking_at_origin("perspective", (1, 0, 0)), "top": looking_at_origin("perspective", (0, 1, 0), up=(0, 0, -1))},
}
# (horizontal, vertical) scale of each view's outline about its centroid
STROKE_SETS = {"narrower in front, longer from the side": {"front": (0.75, 1.0), "side": (1.25, 1.0), "top": (0.75, 1.25)},
               "contradicting: the side 20% lower": {"front": (1.0, 1.0), "side": (1.0, 0.8), "top": (1.0, 1.0)}}


MULTIVIEW_MIN_IOU = 0.97  # the acceptance, the checks of the benchmark's multi-view examples


def _meshes(quick: bool) -> dict:
    if quick:
        return {"sphere": mesh_mod.sphere(3), "creature": mesh_mod.creature(16)}
    return {"sphere": mesh_mod.sphere(5), "box": mesh_mod.box(cells=(8, 8, 8)), "creature": mesh_mod.creature(24)}


def bench_volume(quick: bool, log: Callable) -> list[Row]:
    """``preserve`` against ``keep_depth``: time per example, IoU, volume, smallest tet ratio."""
    rows = []
    keep, preserve = pipeline.Options(), dataclasses.replace(pipeline.Options(), volume="preserve")
    for name, m in _meshes(quick).items():
        mp = pipeline.prepare_mesh(m)
        for projection in ("perspective", "orthographic"):
            vp = pipeline.prepare_view(m, looking_at_origin(projection, (0, 0, 1)), "front")
            for stroke in ("squashed", "inflated"):
                S = outline_strokes(vp.outline.points)[stroke]
                for opt in (keep, preserve):
                    ex = pipeline.make_example(mp, vp, S, stroke, opt)
                    sec, _ = best_of(lambda: pipeline.make_example(mp, vp, S, stroke, opt, evaluate=False), 3)
                    s = ex.stats
                    rows.append(Row("volume", "volume", f"{name}, {projection}, {stroke} ({opt.volume})", mesh=name, view=projection, stroke=stroke, variant=opt.volume,
                                    vertices=m.n, tets=m.m, seconds=sec, iou=s.iou, hausdorff_rel=s.hausdorff_rel, folds=s.folds, inverted_tets=s.inverted_tets,
                                    volume_ratio=s.volume_ratio, tet_volume_ratio_min=s.tet_volume_ratio_min, failed="; ".join(ex.failures)))
                a, b = rows[-2], rows[-1]
                log(f"volume {name:8s} {projection:12s} {stroke:8s} keep_depth {a.volume_ratio:.3f} IoU {a.iou:.4f} {1000 * a.seconds:.0f} ms | "
                    f"preserve {b.volume_ratio:.4f} IoU {b.iou:.4f} min tet {b.tet_volume_ratio_min:.2f} inverted {b.inverted_tets} {1000 * b.seconds:.0f} ms ({b.seconds / a.seconds:.1f}x)")
    return rows


def bench_multiview(quick: bool, log: Callable) -> list[Row]:
    """One example from two or three views: IoU in every view, inverted tets, the time of the
    single-view examples it is made from and of combining them."""
    rows = []
    view_sets = {k: v for i, (k, v) in enumerate(VIEW_SETS.items()) if not quick or i in (0, 3)}
    for name, m in _meshes(quick).items():
        mp = pipeline.prepare_mesh(m)
        for vs, cams in view_sets.items():
            vps = {v: pipeline.prepare_view(m, c, v) for v, c in cams.items()}
            for ss, scales in STROKE_SETS.items():
                if quick and ss.startswith("contradicting") and len(cams) > 2:
                    continue
                parts, single = [], 0.0
                for v, vp in vps.items():
                    O = vp.outline.points
                    S = O.mean(0) + (O - O.mean(0)) * np.asarray(scales[v])
                    ex = pipeline.make_example(mp, vp, S, v)
                    single += ex.seconds["total"]
                    parts.append((vp, ex))
                mv = combine_views("e", m, parts, min_iou=MULTIVIEW_MIN_IOU)
                combine = mv.seconds["combine"]  # the rounds and their silhouettes included
                rows.append(Row("multiview", "views", f"{name}, {vs}, {ss}", mesh=name, view=vs, stroke=ss, vertices=m.n, tets=m.m, examples=len(cams), rounds=mv.combinations,
                                iou=mv.min_iou, hausdorff_rel=max(f.hausdorff_rel for f in mv.fits), inverted_tets=mv.inverted_tets, seconds=single + combine,
                                stages={"single_view_examples": single, "combine": combine}, failed="; ".join(mv.failures),
                                series={"iou": {f.view: f.iou for f in mv.fits}, "single_view_iou": {f.view: f.single_view_iou for f in mv.fits}}))
                log(f"multiview {name:8s} {vs:40s} {ss[:13]:13s} IoU per view " + " ".join(f"{f.view} {f.iou:.4f}" for f in mv.fits)
                    + f", inverted {mv.inverted_tets}, rounds {mv.combinations}, single-view examples {1000 * single:.0f} ms + combine {1000 * combine:.1f} ms")
    return rows
