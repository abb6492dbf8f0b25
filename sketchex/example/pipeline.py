"""The example-generation pipeline: per-mesh and per-view preparation, then one example per
stroke, in this order:

    prepare_mesh   per mesh: the vertices some tet uses; the method's own work (paper: the
                   interior's mass-spring factorization)
    prepare_view   per view: project (camera.py), front/back sides and their contour loops and
                   normals (shared/contour.py); the method's own work (improved: the visible
                   outline, its region meshed and factored, the repair's element lists; paper:
                   each side's ARAP factorization)
    make_example   per stroke: validate and close the stroke (shared/stroke.py), the method's
                   stages (:class:`methods.Method`), the volume post-stage (post/volume.py),
                   then the checks (shared/metrics.py); an improved example that turns
                   elements over is made again on coarser picture meshes

Two methods (``options.method``, :data:`methods.METHODS`):

``"paper"`` (METHOD.md section 2, literally; :mod:`.paper.method`): every contour point of
each side moves along its normal line to the stroke; Igarashi's two-step ARAP runs on the
front and on the back triangles separately, merged through the shared contour vertices;
surface vertices are un-projected at their own depth; mass-springs relax the interior.

``"improved"`` (default; :mod:`.improved.method`), one mechanism for every mesh: the
visible outline (per view) is fitted to the stroke, its region is mapped onto the stroke's
without folding and carries every vertex at its own depth, what turns over is repaired
locally, and the example's own outline is fitted again while its silhouette misses.

Work that depends only on the mesh (:class:`MeshPrep`) or on the mesh and the view
(:class:`ViewPrep`) is done once and shared by every stroke.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..camera import Camera
from ..mesh import TetMesh
from .improved.method import planar_nodes, repair
from .improved.planar import PictureMap
from .improved.repair import COARSER_TRY, FIRST_TRY, FULL, Effort
from .methods import method_of
from .options import Options
from .post.volume import preserve_volume, volume_figures
from .prep import MeshPrep, Side, StrokeJob, Timer, ViewPrep
from .results import Example
from .shared.contour import contour_loops, contour_normals, front_facing
from .shared.metrics import example_figures, failures
from .shared.stroke import close_stroke
from .stop import Stop, Stopped

__all__ = ["MeshPrep", "Options", "Side", "Stop", "Stopped", "StrokeJob", "Timer", "ViewPrep", "make_example", "prepare_mesh", "prepare_view"]

# ----------------------------------------------------------------------------- per mesh


def prepare_mesh(mesh: TetMesh, options: Options = Options()) -> MeshPrep:
    t0 = time.perf_counter()
    active = np.zeros(mesh.n, bool)
    active[mesh.T.ravel()] = True
    interior = method_of(options).prepare_mesh(mesh, active)
    return MeshPrep(mesh, interior, time.perf_counter() - t0, active)


# ----------------------------------------------------------------------------- per view


def _side(name: str, P: np.ndarray, F: np.ndarray, straight_deg: float) -> Side:
    loops = contour_loops(P, F)
    normals = contour_normals(P, loops, straight_deg) if len(loops.vertices) else np.zeros((0, 2))
    return Side(name, F, loops, normals, None)


def prepare_view(mesh: TetMesh, camera: Camera, name: str = "view", options: Options = Options()) -> ViewPrep:
    """Project the surface, find its contours, and do the method's per-view work."""
    sec = {}
    tick = Timer(sec)
    active = np.zeros(mesh.n, bool)
    active[mesh.T.ravel()] = True
    P, depth = camera.project(mesh.V, check=active)  # vertices no tet uses may be anywhere
    F = mesh.F
    tick("project")
    front_mask = front_facing(P, F)
    front = _side("front", P, F[front_mask], options.straight_deg)
    back = _side("back", P, F[~front_mask], options.straight_deg)
    if len(front.loops) == 0:
        raise ValueError(f"view {name!r}: the mesh shows no contour from this camera")
    tick("contours")
    vp = ViewPrep(name, camera, P, depth, F, front, back, seconds=sec)
    return method_of(options).prepare_view(vp, mesh, active, options, tick)


# ----------------------------------------------------------------------------- per stroke


def make_example(mp: MeshPrep, vp: ViewPrep, points, stroke_name: str = "stroke", options: Options = Options(), evaluate: bool = True, coarser: bool = True,
                 stop: Stop | None = None) -> Example:
    """Turn one stroke drawn in view ``vp`` into an example shape of ``mp.mesh``.

    ``points (s, 2)``: the stroke in the view's pixels (closed automatically). With
    ``evaluate`` the example is measured (METHOD.md section 7) and checked (finite, no
    inverted tet, no folded triangle, IoU at least ``options.min_iou``): what fails is in
    ``Example.failures``. ``Example.seconds`` has each stage's time; ``total`` excludes the
    evaluation. An evaluated example of the improved method that turns tets or triangles over
    is made again on coarser picture meshes (``coarser``; :func:`_coarser`). ``stop``: the
    stroke's :class:`~sketchex.example.stop.Stop` (cancelled from another thread, or over
    its time limit), looked at between stages and between the repair's sweeps; once set,
    :class:`~sketchex.example.stop.Stopped` is raised within a stage's step.
    """
    retry = coarser and evaluate and bool(_coarser_nodes(vp, options))
    ex = _made(mp, vp, points, stroke_name, options, evaluate, stop, FIRST_TRY if retry else FULL)
    if retry and ex.failures and (ex.stats.inverted_tets or ex.stats.folds):
        ex = _coarser(mp, vp, points, stroke_name, options, ex, stop)
    return ex


def _made(mp: MeshPrep, vp: ViewPrep, points, stroke_name: str, options: Options, evaluate: bool, stop: Stop | None, effort: Effort = FULL) -> Example:
    """One try of :func:`make_example` on ``vp``'s picture mesh, its repair as hard as
    ``effort``, measured and checked with ``evaluate``."""
    tick = Timer({}, stop)
    S = close_stroke(points)
    tick("stroke")
    ex = method_of(options).make_example(mp, vp, StrokeJob(S, stroke_name, options, tick, evaluate, effort))
    sec = tick.sec
    if options.volume == "preserve":
        X, s = preserve_volume(ex.X, mp.mesh, vp.camera, mp.active)
        U = ex.U2d
        if vp.repair is not None and vp.camera.projection == "perspective":
            # straight tets across diverging rays: the few a large scale turns over are mended
            # at their new depths, as the improved method mends the map's (screen positions kept)
            U, X, _ = repair(mp.mesh, vp, vp.picture, U, X, S, options.outline_reach, stop=stop)
        tick("volume")
        sec["total"] = sum(v for k, v in sec.items() if k not in ("evaluate", "total"))
        figures, _ = example_figures(mp.mesh, vp, U, X, S if evaluate else None)
        ex = _with_stats(dataclasses.replace(ex, X=X, U2d=U), ex.stats.replace(**figures, volume="preserve", depth_scale=s))
    if evaluate:
        stats = ex.stats.replace(**volume_figures(ex.X, mp.mesh))
        ex = _with_stats(ex, stats.replace(failed=tuple(failures(ex.X, stats, options.min_iou))))
    return ex


COARSER = (7.5, 3)  # the picture mesh's node count divided by these, in turn, when an example turns elements over:
# the coarsest first, the one most likely to spare the tets (each try is a whole repair, up to seconds)


def _coarser_nodes(vp: ViewPrep, options: Options) -> list[int]:
    """The node counts of ``vp``'s coarser picture meshes, in the order they are tried (none
    without a picture mesh: the paper method)."""
    if vp.picture is None or vp.outline is None:
        return []
    counts = [max(50, int(options.planar_nodes / k)) for k in COARSER]
    return [c for c in counts if c < len(vp.picture.Q)]


def _coarse_view(vp: ViewPrep, nodes: int, options: Options) -> ViewPrep:
    """``vp`` with a picture mesh of about ``nodes`` nodes, made on first need and kept in ``vp``."""
    if nodes not in vp.coarser:
        pic = PictureMap(vp.outline.points, vp.P, vp.picture.active, nodes=planar_nodes(vp.outline, dataclasses.replace(options, planar_nodes=nodes)))
        vp.coarser[nodes] = dataclasses.replace(vp, picture=pic, coarser={})
    return vp.coarser[nodes]


def _coarser(mp: MeshPrep, vp: ViewPrep, points, stroke_name: str, options: Options, first: Example, stop: Stop | None = None) -> Example:
    """The first try ``first`` (its repair cut short: :data:`FIRST_TRY`) failed: the stroke
    made on coarser picture meshes in turn (:data:`COARSER_TRY`), the first that passes kept.
    The map is affine on each picture triangle and a tet inside one keeps its orientation,
    so larger triangles can spare the tets a strongly bent map turns over where the repair
    cannot (a mesh with no interior vertex, whose tets span it from front to back). When
    none passes, the tries are made again in full, in the same order: the view's own picture
    mesh, then, while it turns tets or triangles over, the coarser ones; the first that
    passes is kept, else the best of every try."""
    t0 = time.perf_counter()
    spent = first.seconds.get("total", 0.0)
    tries = [(vp, options)] + [(_coarse_view(vp, n, options), dataclasses.replace(options, planar_nodes=n)) for n in _coarser_nodes(vp, options)]
    tried = []

    def attempt(v, o, effort):
        ex = _made(mp, v, points, stroke_name, o, True, stop, effort)
        tried.append(f"{len(v.picture.Q)} nodes{'' if effort == FULL else ', quick'}: {ex.stats.inverted_tets} inverted tets, {ex.stats.folds} folds")
        return ex

    tried.append(f"{len(vp.picture.Q)} nodes, quick: {first.stats.inverted_tets} inverted tets, {first.stats.folds} folds")
    quick = [first]
    for v, o in tries[1:]:
        quick.append(attempt(v, o, COARSER_TRY))
        if not quick[-1].failures:
            break
    ex = quick[-1]
    if ex.failures:  # in full, as a stroke is made with no quick first try
        ex = attempt(vp, options, FULL)
        if ex.failures and (ex.stats.inverted_tets or ex.stats.folds):
            for v, o in tries[1:]:
                again = attempt(v, o, FULL)
                if _defects(again) < _defects(ex):
                    ex = again
                if not ex.failures:
                    break
        best_quick = min(quick, key=_defects)
        if _defects(best_quick) < _defects(ex):
            ex = best_quick
    note = f"the map turned elements over the repair could not mend; made again on coarser picture meshes ({'; '.join(tried)}), the first that passes kept, else the best"
    wall = time.perf_counter() - t0
    seconds = dict(ex.seconds, coarser=wall, total=spent + wall)  # the first try and every retry
    return dataclasses.replace(ex, seconds=seconds, stats=ex.stats.replace(notes=ex.stats.notes + (note,)))


def _defects(ex: Example) -> tuple:
    return (len(ex.failures), ex.stats.inverted_tets + ex.stats.folds, -(ex.stats.iou or 0.0))


def _with_stats(ex: Example, stats) -> Example:
    return dataclasses.replace(ex, stats=stats)
