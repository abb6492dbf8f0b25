"""One example from strokes in several views (the paper's first open problem, METHOD.md conclusion).

A single-view example keeps every vertex's depth: the stroke says where the vertex is on the
screen, the rest shape says how far. With several views each view's stroke fixes what the
others leave free, so depth is no longer kept: each view's own example (the single-view
method, with its outline fitting, repair and checks) puts every vertex on a *ray* of that
view's camera, through its position in the view's picture, and the example is, vertex by
vertex, the point nearest all of its rays (weighted least squares, one 3x3 solve per vertex):

    x_i = argmin_x  sum_v  w_vi |(I - d_vi d_vi^T)(x - p_vi)|^2

with ``p_vi`` the vertex in view ``v``'s example and ``d_vi`` the view's ray direction there
(a direction the rays hardly fix -- views less than ``WEAK_ANGLE_DEG`` apart -- keeps the
views' mean: their own examples agree on it, each keeping its rest depth).
Two views from different directions fix every coordinate: in an orthographic front and side
pair the front gives x, the side z, and both give y. Where views share a direction their
examples need not agree (a view's 2D map moves interior vertices along it as it pleases),
so a vertex near a view's outline listens to that view more: ``w_vi = 1 + W exp(-(r/sigma)^2)``,
``r`` its distance from the view's stroke over the stroke's diagonal. Each view's outline is
what makes its silhouette, the interior only has to stay inside.

The weights are smooth, so the combined map is too; where a strong weight still turns a tet
over, a weaker one (down to equal weights) is used, and what stays inverted is untangled
locally. Views share directions, and in a perspective view a vertex that another view moves
in depth slides along its ray, so the views' own examples (each made from the rest shape)
disagree somewhat; while a view's IoU is below ``ACCEPT_IOU`` (but not below ``ROUNDS_FROM``,
where the strokes disagree and remaking does not help) each view's example is made
again from the combination (so it keeps the depth the other views gave) and combined again,
at most ``MAX_ROUNDS`` combinations, the best kept. Strokes that contradict each other (different heights in front and side) give the
least-squares compromise: finite, between the strokes, each view's residual reported (and
checked against ``pipeline.min_iou`` like any example).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import shapely

from ...mesh import TetMesh, tet_orientation
from .. import pipeline
from ..improved.untangle import Untangler
from ..results import CombineRound, MultiViewExample, ViewFit
from ..shared.metrics import example_figures
from .volume import volume_figures

OUTLINE_WEIGHTS = (10.0, 3.0, 1.0, 0.0)  # W tried in turn: the first that inverts no tet is kept
OUTLINE_SIGMA = 0.03  # of the stroke's diagonal: how far from a view's outline its weight reaches
WEAK_ANGLE_DEG = 10.0  # views closer than this leave their shared depth to the views' own examples (their mean) ...
WEAK = 1 - np.cos(np.radians(WEAK_ANGLE_DEG))  # ... an eigenvalue of the rays' normal matrix below this times its largest
ACCEPT_IOU = 0.98  # below this in some view, another round (as the single-view refit rounds) ...
ROUNDS_FROM = 0.9  # ... if it is at least this and no tet is inverted (further off, the strokes disagree)
MAX_ROUNDS = 3  # combinations at most: the first, from the views' own examples, and remakes


def view_rays(camera, X: np.ndarray) -> np.ndarray:
    """``(n, 3)`` unit directions of ``camera``'s rays through the points ``X``."""
    if camera.projection == "orthographic":
        d = -camera.rotation[2]  # the camera looks down its -z axis
        return np.broadcast_to(d, X.shape).copy()
    d = X - np.asarray(camera.eye, float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def outline_distance(U: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``(n,)``: each point of ``U (n, 2)``'s distance to the stroke polygon ``S``'s boundary
    over the stroke's diagonal."""

    return shapely.distance(shapely.LinearRing(S), shapely.points(U)) / float(np.linalg.norm(S.max(0) - S.min(0)))


def outline_weights(r: np.ndarray, W: float, sigma: float = OUTLINE_SIGMA) -> np.ndarray:
    """``1 + W exp(-(r / sigma)^2)`` for distances ``r`` from a view's stroke (``outline_distance``)."""
    return 1.0 + W * np.exp(-((r / sigma) ** 2)) if W else np.ones(len(r))


def nearest_to_rays(points: list[np.ndarray], dirs: list[np.ndarray], weights: list[np.ndarray], reference: np.ndarray) -> np.ndarray:
    """Per vertex, the point nearest its rays (``points[v][i] + t dirs[v][i]``) in the
    ``weights``-weighted least-squares sense; along a direction the rays hardly fix (views
    less than ``WEAK_ANGLE_DEG`` apart, or one view: an eigenvalue of the normal matrix below
    ``1 - cos`` of that angle times its largest), the vertex keeps ``reference``'s coordinate
    (a truncated pseudo-inverse about ``reference``), so nearly parallel views that disagree
    cannot throw it along their shared depth."""
    n = len(reference)
    A = np.zeros((n, 3, 3))
    b = np.zeros((n, 3))
    eye = np.eye(3)
    for p, d, w in zip(points, dirs, weights):
        M = eye[None] - d[:, :, None] * d[:, None, :]  # projector off the ray
        A += w[:, None, None] * M
        b += w[:, None] * np.einsum("nij,nj->ni", M, p)
    lam, Q = np.linalg.eigh(A)  # ascending; A is symmetric positive semi-definite
    keep = lam > WEAK * lam[:, -1:]
    r = b - np.einsum("nij,nj->ni", A, reference)  # the residual at the reference, in the eigenbasis
    c = np.einsum("nji,nj->ni", Q, r)
    step = np.where(keep, c / np.where(keep, lam, 1.0), 0.0)
    return reference + np.einsum("nij,nj->ni", Q, step)


def _combine(mesh: TetMesh, targets: list, active: np.ndarray, untangler) -> tuple[np.ndarray, float, int, int]:
    """One combination: ``targets`` ``(camera, X_v, stroke)`` per view, ``X_v`` the view's
    example. The positions, the outline weight W used, tets still inverted, tets untangled."""
    pts = [X for _, X, _ in targets]
    dirs = [view_rays(cam, X) for cam, X, _ in targets]
    dist = [outline_distance(cam.project(X, check=False)[0], S) for cam, X, S in targets]  # once: the weights are functions of it
    reference = np.mean(pts, axis=0)

    def inverted(Y) -> int:
        return int(tet_orientation(Y, mesh.T, mesh.volumes)[0].sum())

    def flat(Y) -> int:
        return int(tet_orientation(Y, mesh.T, mesh.volumes)[1].sum())

    for W in OUTLINE_WEIGHTS:
        X = nearest_to_rays(pts, dirs, [outline_weights(r, W) for r in dist], reference)
        X[~active] = mesh.V[~active]
        inv = inverted(X)
        if inv == 0:
            return X, float(W), 0, 0
    # even equal weights turn some over: untangle them, bounded and local, kept only if it
    # mends some and flattens none (views that disagree wildly can defeat it, even squash the
    # body to a point, where no tet is inverted but every one is flat)
    Y = untangler().run(X, active, rings=2).X
    after = inverted(Y) if np.isfinite(Y).all() else inv
    if after >= inv or flat(Y) > flat(X):
        return X, float(W), inv, 0
    return Y, float(W), after, inv - after


def _fits(mesh: TetMesh, X: np.ndarray, parts: list) -> list[ViewFit]:
    out = []
    for vp, ex in parts:
        f, _ = example_figures(mesh, vp, vp.camera.project(X, check=False)[0], X, ex.stroke)
        out.append(ViewFit(vp.name, ex.stroke_name, f["iou"], f["hausdorff_rel"], f["hausdorff_px"], f["outside_stroke_rel"], f["folds"], float(ex.stats.iou)))
    return out


def _score(inv: int, fits: list) -> tuple:
    return (inv == 0, min(f.iou for f in fits))


def combine_views(name: str, mesh: TetMesh, parts: list, min_iou: float, active: np.ndarray | None = None, options=None, max_rounds: int = MAX_ROUNDS) -> MultiViewExample:
    """The example whose silhouette in each view of ``parts`` matches that view's stroke.

    ``parts``: ``(ViewPrep, Example)`` per view, each the single-view example of that view's
    stroke made from the rest mesh (``Example.stroke`` the closed stroke). ``active``:
    vertices some tet uses (the others are carried unchanged). While some view's IoU is
    below ``ACCEPT_IOU``, more rounds (at most ``max_rounds`` in all) remake each view's
    example from the last combination, so each view keeps the depth the others gave, and
    combine again; the best round is kept (``options``: the pipeline's, for those examples).
    """

    t0 = time.perf_counter()
    if active is None:
        active = np.zeros(mesh.n, bool)
        active[mesh.T.ravel()] = True
    for vp, ex in parts:
        if not np.isfinite(ex.X).all():
            raise ValueError(f"view {vp.name!r}: its own example (stroke {ex.stroke_name!r}) has non-finite positions")
    cache = []

    def untangler():  # built once, on first need
        if not cache:
            cache.append(Untangler(mesh.T, mesh.V))
        return cache[0]

    if len(parts) == 1:  # one view: its example, depth kept
        X, W, inv, untangled = parts[0][1].X.copy(), 0.0, int(parts[0][1].stats.inverted_tets), 0
    else:
        X, W, inv, untangled = _combine(mesh, [(vp.camera, ex.X, ex.stroke) for vp, ex in parts], active, untangler)
    fits = _fits(mesh, X, parts)
    best = (X, W, inv, untangled, fits)
    rounds = [CombineRound(min(f.iou for f in fits), inv, W)]
    opts = dataclasses.replace(options or pipeline.Options(), volume="keep_depth")

    def more(b) -> bool:  # near but not there: strokes that disagree more are not mended by remaking
        return b[2] == 0 and ROUNDS_FROM <= min(f.iou for f in b[4]) < ACCEPT_IOU

    while len(parts) > 1 and len(rounds) < max_rounds and more(best):
        start = TetMesh(best[0], mesh.T)  # each view's example again, from the best combination so far (no tet inverted)
        mp = pipeline.prepare_mesh(start, opts)
        targets = []
        try:
            for vp, ex in parts:
                again = pipeline.make_example(mp, pipeline.prepare_view(start, vp.camera, vp.name, opts), ex.stroke, ex.stroke_name, opts, evaluate=False)
                targets.append((vp.camera, again.X, ex.stroke))
        except ValueError as exc:  # the combination's own outline cannot be meshed: keep the best so far
            rounds.append(CombineRound(None, None, None, stopped=f"view {vp.name!r}: {exc}"))
            break
        Xr, Wr, invr, untr = _combine(mesh, targets, active, untangler)
        fr = _fits(mesh, Xr, parts)
        rounds.append(CombineRound(min(f.iou for f in fr), invr, Wr))
        if _score(invr, fr) <= _score(best[2], best[4]):
            break  # no better: the rounds have done what they can
        best = (Xr, Wr, invr, untr, fr)
    X, W, inv, untangled, fits = best
    sec = {"combine": time.perf_counter() - t0}
    notes, failed = [], []
    own = {vp.name: ex for vp, ex in parts}
    for fit in fits:
        notes.append(f"view {fit.view!r} (stroke {fit.stroke!r}): IoU {fit.iou:.4f} (its own example {fit.single_view_iou:.4f}), "
                     f"Hausdorff {100 * fit.hausdorff_rel:.2f}% of the stroke's diagonal")
        if own[fit.view].failures:  # the combination inherits it
            failed.append(f"view {fit.view!r}: its own example (stroke {fit.stroke!r}) fails its checks: {'; '.join(own[fit.view].failures)}")
        elif not fit.iou >= min_iou:
            failed.append(f"view {fit.view!r}: IoU {fit.iou:.3f} below pipeline.min_iou = {min_iou:g} (its own example's {fit.single_view_iou:.3f}: the views' strokes disagree)")
    if inv and len(parts) > 1:  # (one view: its own example's failures say it)
        failed.insert(0, f"{inv} inverted tets")

    volume = volume_figures(X, mesh)
    if options is not None and options.volume == "preserve" and len(parts) > 1:
        notes.append("pipeline.volume = 'preserve' scales depth along one view's rays; from two or more directions no direction is left free, "
                     f"so the combined example's volume is what its views make it ({volume['volume_ratio']:.3f} of rest)")

    return MultiViewExample(name, tuple(ex.stroke_name for _, ex in parts), tuple(vp.name for vp, _ in parts), X, tuple(fits), W, inv, untangled,
                            tuple(failed), tuple(notes), sec, volume, tuple(rounds))
