"""The example-generation pipeline: per-mesh and per-view preparation, then one example per stroke.

Two methods, chosen once per stroke (:func:`make_example`):

``"paper"`` (METHOD.md section 2, literally; :mod:`.paper_method`): every contour point of
each side moves along its normal line to the stroke; Igarashi's two-step ARAP runs on the
front and on the back triangles separately, merged through the shared contour vertices;
surface vertices are un-projected at their own depth; mass-springs relax the interior.

``"improved"`` (default; :mod:`.improved_method`), one mechanism for every mesh: the
visible outline (per view) is fitted to the stroke, its region is mapped onto the stroke's
without folding and carries every vertex at its own depth, what turns over is repaired
locally, and the example's own outline is fitted again while its silhouette misses.

Work that depends only on the mesh (:class:`MeshPrep`) or on the mesh and the view
(:class:`ViewPrep`) is done once and shared by every stroke.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..mesh import TetMesh
from .arap2d import Arap2D
from .contour import Loops, contour_loops, contour_normals, front_facing
from .improved_method import make_improved_example, planar_nodes
from .interior import MassSpring
from .metrics import failures
from .options import METHODS, Options  # noqa: F401  (re-exported: the pipeline's parameters)
from .outline import Outline, visible_outline
from .paper_method import make_paper_example
from .planar import PictureMap
from .repair import Repair
from .results import Example
from .stop import Stop, Stopped  # noqa: F401  (Stopped re-exported: what a stopped stroke raises)
from .stroke import close_stroke

# ----------------------------------------------------------------------------- per mesh


@dataclass
class MeshPrep:
    """Work that depends only on the mesh (and the method): the paper's interior factorization."""

    mesh: TetMesh
    interior: MassSpring | None
    seconds: float
    active: np.ndarray  # (n,) bool, vertices some tet uses (the others are carried unchanged)


def prepare_mesh(mesh: TetMesh, options: Options = Options()) -> MeshPrep:
    t0 = time.perf_counter()
    active = np.zeros(mesh.n, bool)
    active[mesh.T.ravel()] = True
    interior = None
    if options.method == "paper" and len(mesh.interior_vertices):
        fixed = np.union1d(mesh.surface_vertices, np.flatnonzero(~active))  # unused vertices stay put
        interior = MassSpring(mesh.V, mesh.T, mesh.edges, fixed)
    return MeshPrep(mesh, interior, time.perf_counter() - t0, active)


# ----------------------------------------------------------------------------- per view


@dataclass(frozen=True)
class Side:
    """One side (front or back) of the projected surface."""

    name: str
    F: np.ndarray  # (f, 3) surface triangles of this side
    loops: Loops
    normals: np.ndarray  # (c, 2) paper contour normals, aligned with loops.vertices
    arap: Arap2D | None  # paper method: this side's own factorization


@dataclass
class ViewPrep:
    """Work that depends only on the mesh and the view, shared by all strokes drawn in it."""

    name: str
    camera: Camera
    P: np.ndarray  # (n, 2) window coordinates of every vertex
    depth: np.ndarray  # (n,) view-space depth
    F: np.ndarray  # (f, 3) surface
    front: Side
    back: Side
    outline: Outline | None = None  # improved: the visible outline
    picture: PictureMap | None = None  # improved: its region, meshed and factored
    repair: Repair | None = None  # improved: what the repair of this view needs
    notes: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)
    coarser: dict = field(default_factory=dict)  # improved: planar node count -> this view with a coarser picture mesh (on first need)

    @property
    def handles(self) -> np.ndarray:
        """Vertices fitted to the stroke: the outline's (improved) or every contour vertex (paper)."""
        if self.picture is not None:
            return np.flatnonzero(self.picture.pinned)
        return np.unique(np.concatenate([self.front.loops.vertices, self.back.loops.vertices]))


def _side(name: str, P: np.ndarray, F: np.ndarray, straight_deg: float, paper: bool) -> Side:
    loops = contour_loops(P, F)
    normals = contour_normals(P, loops, straight_deg) if len(loops.vertices) else np.zeros((0, 2))
    arap = Arap2D(P, F, np.unique(loops.vertices)) if paper and len(F) else None
    return Side(name, F, loops, normals, arap)


def prepare_view(mesh: TetMesh, camera: Camera, name: str = "view", options: Options = Options()) -> ViewPrep:
    """Project the surface, find its contours and outline, and factor what the strokes share."""
    sec = {}
    tick = Timer(sec)
    active = np.zeros(mesh.n, bool)
    active[mesh.T.ravel()] = True
    P, depth = camera.project(mesh.V, check=active)  # vertices no tet uses may be anywhere
    F = mesh.F
    tick("project")
    front_mask = front_facing(P, F)
    paper = options.method == "paper"
    front = _side("front", P, F[front_mask], options.straight_deg, paper)
    back = _side("back", P, F[~front_mask], options.straight_deg, paper)
    if len(front.loops) == 0:
        raise ValueError(f"view {name!r}: the mesh shows no contour from this camera")
    tick("contours")
    vp = ViewPrep(name, camera, P, depth, F, front, back, seconds=sec)
    if paper:
        return vp
    try:
        vp.outline = visible_outline(P, F)
    except ValueError as exc:
        raise ValueError(f"view {name!r}: {exc}") from None
    tick("outline")
    vp.picture = PictureMap(vp.outline.points, P, active, nodes=planar_nodes(vp.outline, options))
    tick("planar_factor")
    vp.repair = Repair(mesh, camera, P, depth)
    tick("repair_setup")
    if len(front.loops) > 1:
        vp.notes.append(f"{len(front.loops)} contour loops on the front side; the visible outline ({len(vp.outline.points)} points, {vp.outline.junctions} at T-junctions) is fitted")
    if vp.outline.pieces > 1:
        vp.notes.append(f"the projected surface is {vp.outline.pieces} pieces that do not touch on screen; they are bridged into one outline")
    return vp


# ----------------------------------------------------------------------------- per stroke


class Timer:
    """Seconds per stage: ``tick(stage)`` adds the time since the last tick to ``sec[stage]``;
    with a ``stop`` that is set, a tick raises :class:`~sketchex.example.stop.Stopped` (so
    a stroke stops between any two stages)."""

    def __init__(self, sec: dict, stop: Stop | None = None):
        self.sec, self.t, self.stop = sec, time.perf_counter(), stop

    def __call__(self, stage: str) -> None:
        now = time.perf_counter()
        self.sec[stage] = self.sec.get(stage, 0.0) + now - self.t
        self.t = now
        if self.stop is not None:
            self.stop.check()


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
    sec: dict = {}
    tick = Timer(sec, stop)
    S = close_stroke(points)
    tick("stroke")
    run = make_paper_example if options.method == "paper" else make_improved_example
    ex = run(mp, vp, S, stroke_name, options, sec, tick, evaluate)
    if options.volume == "preserve":
        from .metrics import example_figures
        from .volume import preserve_volume

        X, s = preserve_volume(ex.X, mp.mesh, vp.camera, mp.active)
        U = ex.U2d
        if vp.repair is not None and vp.camera.projection == "perspective":
            # straight tets across diverging rays: the few a large scale turns over are mended
            # at their new depths, as the improved method mends the map's (screen positions kept)
            from .improved_method import repair

            U, X, _ = repair(mp.mesh, vp, vp.picture, U, X, S, options.outline_reach, stop=stop)
        tick("volume")
        sec["total"] = sum(v for k, v in sec.items() if k not in ("evaluate", "total"))
        figures, _ = example_figures(mp.mesh, vp, U, X, S if evaluate else None)
        ex = _with_stats(dataclasses.replace(ex, X=X, U2d=U), ex.stats.replace(**figures, volume="preserve", depth_scale=s))
    if evaluate:
        from .volume import volume_figures

        stats = ex.stats.replace(**volume_figures(ex.X, mp.mesh))
        ex = _with_stats(ex, stats.replace(failed=tuple(failures(ex.X, stats, options.min_iou))))
        if coarser and ex.failures and vp.picture is not None and (ex.stats.inverted_tets or ex.stats.folds):
            ex = _coarser(mp, vp, points, stroke_name, options, ex, stop)
    return ex


COARSER = (7.5, 3)  # the picture mesh's node count divided by these, in turn, when an example turns elements over:
# the coarsest first, the one most likely to spare the tets (each try is a whole repair, up to seconds)


def _coarser(mp: MeshPrep, vp: ViewPrep, points, stroke_name: str, options: Options, ex: Example, stop: Stop | None = None) -> Example:
    """``ex`` made again on coarser picture meshes while it still turns tets or triangles over,
    the best kept. The map is affine on each picture triangle and a tet inside one keeps its
    orientation, so larger triangles can spare the tets a strongly bent map turns over where
    the repair cannot (a mesh with no interior vertex, whose tets span it from front to back)."""
    t0 = time.perf_counter()
    first = ex.seconds.get("total", 0.0)
    tried = []
    for k in COARSER:
        nodes = max(50, int(options.planar_nodes / k))
        if vp.outline is None or nodes >= len(vp.picture.Q):
            continue
        if nodes not in vp.coarser:
            pic = PictureMap(vp.outline.points, vp.P, vp.picture.active, nodes=planar_nodes(vp.outline, dataclasses.replace(options, planar_nodes=nodes)))
            vp.coarser[nodes] = dataclasses.replace(vp, picture=pic, coarser={})
        again = make_example(mp, vp.coarser[nodes], points, stroke_name, dataclasses.replace(options, planar_nodes=nodes), coarser=False, stop=stop)
        tried.append(f"{len(vp.coarser[nodes].picture.Q)} nodes: {again.stats.inverted_tets} inverted tets, {again.stats.folds} folds")
        if _defects(again) < _defects(ex):
            ex = again
        if not ex.failures:
            break
    note = f"the map turned elements over the repair could not mend; made again on coarser picture meshes ({'; '.join(tried)}), the best kept"
    wall = time.perf_counter() - t0
    seconds = dict(ex.seconds, coarser=wall, total=first + wall)  # the first attempt and every retry
    return dataclasses.replace(ex, seconds=seconds, stats=ex.stats.replace(notes=ex.stats.notes + (note,)))


def _defects(ex: Example) -> tuple:
    return (len(ex.failures), ex.stats.inverted_tets + ex.stats.folds, -(ex.stats.iou or 0.0))


def _with_stats(ex: Example, stats) -> Example:
    import dataclasses

    return dataclasses.replace(ex, stats=stats)
