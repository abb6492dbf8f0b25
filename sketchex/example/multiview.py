"""One example from strokes in several views (the paper's first open problem, METHOD.md conclusion).

A single-view example keeps every vertex's depth: the stroke says where the vertex is on the
screen, the rest shape says how far. With several views each view's stroke fixes what the
others leave free, so depth is no longer kept: each view's own example (the single-view
method, with its outline fitting, repair and checks) puts every vertex on a *ray* of that
view's camera, through its position in the view's picture, and the example is, vertex by
vertex, the point nearest all of its rays (weighted least squares, one 3x3 solve per vertex):

    x_i = argmin_x  sum_v  w_vi |(I - d_vi d_vi^T)(x - p_vi)|^2

with ``p_vi`` the vertex in view ``v``'s example and ``d_vi`` the view's ray direction there.
Two views from different directions fix every coordinate: in an orthographic front and side
pair the front gives x, the side z, and both give y. Where views share a direction their
examples need not agree (a view's 2D map moves interior vertices along it as it pleases),
so a vertex near a view's outline listens to that view more: ``w_vi = 1 + W exp(-(r/sigma)^2)``,
``r`` its distance from the view's stroke over the stroke's diagonal. Each view's outline is
what makes its silhouette, the interior only has to stay inside.

The weights are smooth, so the combined map is too; where a strong weight still turns a tet
over, a weaker one (down to equal weights) is used, and what stays inverted is untangled
locally. Strokes that contradict each other (different heights in front and side) give the
least-squares compromise: finite, between the strokes, each view's residual reported (and
checked against ``pipeline.min_iou`` like any example).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from ..mesh import TetMesh, tet_orientation
from .metrics import example_figures

OUTLINE_WEIGHTS = (10.0, 3.0, 1.0, 0.0)  # W tried in turn: the first that inverts no tet is kept
OUTLINE_SIGMA = 0.03  # of the stroke's diagonal: how far from a view's outline its weight reaches
REFERENCE_WEIGHT = 1e-6  # pull toward the views' mean, for directions no view fixes (parallel views)


@dataclass(frozen=True)
class ViewFit:
    """How the example looks in one of its views, against that view's stroke."""

    view: str
    stroke: str
    iou: float
    hausdorff_rel: float
    hausdorff_px: float
    outside_stroke_rel: float
    folds: int  # surface triangles turned over in this view's picture (reported, not a failure: depth changes turn some)
    single_view_iou: float  # the view's own example, before combining


@dataclass(frozen=True)
class MultiViewExample:
    """An example made from strokes in several views."""

    name: str
    strokes: tuple[str, ...]
    views: tuple[str, ...]
    X: np.ndarray  # (n, 3)
    fits: tuple[ViewFit, ...]
    outline_weight: float  # the W used
    inverted_tets: int
    untangled: int  # tets untangled after combining (0 when a weight kept every tet)
    failed: tuple[str, ...]
    notes: tuple[str, ...]
    seconds: dict
    volume: dict  # volume.volume_figures

    @property
    def failures(self) -> list[str]:
        return list(self.failed)

    @property
    def min_iou(self) -> float:
        return min(f.iou for f in self.fits)

    def as_dict(self) -> dict:
        return {"strokes": list(self.strokes), "views": list(self.views), "outline_weight": self.outline_weight, "inverted_tets": self.inverted_tets,
                "untangled": self.untangled, "failed": list(self.failed), "notes": list(self.notes), "seconds": self.seconds,
                "fits": {f.view: dataclasses.asdict(f) for f in self.fits}, **self.volume}


def view_rays(camera, X: np.ndarray) -> np.ndarray:
    """``(n, 3)`` unit directions of ``camera``'s rays through the points ``X``."""
    if camera.projection == "orthographic":
        d = -camera.rotation[2]  # the camera looks down its -z axis
        return np.broadcast_to(d, X.shape).copy()
    d = X - np.asarray(camera.eye, float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def outline_weights(U: np.ndarray, S: np.ndarray, W: float, sigma: float = OUTLINE_SIGMA) -> np.ndarray:
    """``(n,)``: ``1 + W exp(-(r / sigma)^2)``, ``r`` each point of ``U (n, 2)``'s distance to the
    stroke polygon ``S``'s boundary over its diagonal."""
    if W == 0:
        return np.ones(len(U))
    import shapely

    r = shapely.distance(shapely.LinearRing(S), shapely.points(U)) / float(np.linalg.norm(S.max(0) - S.min(0)))
    return 1.0 + W * np.exp(-((r / sigma) ** 2))


def nearest_to_rays(points: list[np.ndarray], dirs: list[np.ndarray], weights: list[np.ndarray], reference: np.ndarray) -> np.ndarray:
    """Per vertex, the point nearest its rays (``points[v][i] + t dirs[v][i]``) in the
    ``weights``-weighted least-squares sense, with a faint pull toward ``reference`` for a
    direction no ray fixes."""
    n = len(reference)
    A = np.zeros((n, 3, 3))
    b = np.zeros((n, 3))
    eye = np.eye(3)
    for p, d, w in zip(points, dirs, weights):
        M = eye[None] - d[:, :, None] * d[:, None, :]  # projector off the ray
        A += w[:, None, None] * M
        b += w[:, None] * np.einsum("nij,nj->ni", M, p)
    mu = REFERENCE_WEIGHT * float(sum(w.mean() for w in weights))
    return np.linalg.solve(A + mu * eye, (b + mu * reference)[..., None])[..., 0]


def combine_views(name: str, mesh: TetMesh, parts: list, min_iou: float, active: np.ndarray | None = None) -> MultiViewExample:
    """The example whose silhouette in each view of ``parts`` matches that view's stroke.

    ``parts``: ``(ViewPrep, Example)`` per view, each the single-view example of that view's
    stroke (``Example.stroke`` the closed stroke). ``active``: vertices some tet uses (the
    others are carried unchanged).
    """
    t0 = time.perf_counter()
    active = np.ones(mesh.n, bool) if active is None else active
    pts, dirs, strokes_px = [], [], []
    for vp, ex in parts:
        pts.append(ex.X)
        dirs.append(view_rays(vp.camera, ex.X))
        strokes_px.append(vp.camera.project(ex.X, check=False)[0])
    reference = np.mean([ex.X for _, ex in parts], axis=0)
    X = inv = None
    for W in OUTLINE_WEIGHTS:
        weights = [outline_weights(U, ex.stroke, W) for U, (_, ex) in zip(strokes_px, parts)]
        X = nearest_to_rays(pts, dirs, weights, reference)
        X[~active] = mesh.V[~active]
        inv = int(tet_orientation(X, mesh.T, mesh.volumes)[0].sum())
        if inv == 0:
            break
    untangled = 0
    if inv:  # even equal weights turn some over: untangle them, bounded and local
        from .untangle import Untangler

        r = Untangler(mesh.T, mesh.V).run(X, active, rings=2)
        X, untangled, inv = r.X, r.before - r.after, r.after
    sec = {"combine": time.perf_counter() - t0}
    fits, notes, failed = [], [], []
    for (vp, ex) in parts:
        U = vp.camera.project(X, check=False)[0]
        f, _ = example_figures(mesh, vp, U, X, ex.stroke)
        fit = ViewFit(vp.name, ex.stroke_name, f["iou"], f["hausdorff_rel"], f["hausdorff_px"], f["outside_stroke_rel"], f["folds"], float(ex.stats.iou))
        fits.append(fit)
        notes.append(f"view {vp.name!r} (stroke {ex.stroke_name!r}): IoU {fit.iou:.4f} (its own example {fit.single_view_iou:.4f}), "
                     f"Hausdorff {100 * fit.hausdorff_rel:.2f}% of the stroke's diagonal")
        if not fit.iou >= min_iou:
            why = "the views' strokes disagree" if fit.single_view_iou >= min_iou else "the view's own example is below it too"
            failed.append(f"view {vp.name!r}: IoU {fit.iou:.3f} below pipeline.min_iou = {min_iou:g} (its own example's {fit.single_view_iou:.3f}: {why})")
    if not np.isfinite(X).all():
        failed.insert(0, "non-finite positions")
    if inv:
        failed.insert(0, f"{inv} inverted tets")
    from .volume import volume_figures

    sec["evaluate"] = time.perf_counter() - t0 - sec["combine"]
    return MultiViewExample(name, tuple(ex.stroke_name for _, ex in parts), tuple(vp.name for vp, _ in parts), X, tuple(fits), float(W), inv, untangled,
                            tuple(failed), tuple(notes), sec, volume_figures(X, mesh))
