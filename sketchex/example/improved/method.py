"""The improved method (the default): fit the visible outline, map its region onto the
stroke's, carry every vertex at its depth, repair what turns over, refit while the
silhouette misses. One small function per stage:

    fit_outline    the outline's nodes onto the stroke (order kept, corners pinned, ears flattened)
    map_region     the outline region's planar mesh onto the stroke's region, without folds
    carry          every vertex by that map at its own depth (surface and interior alike)
    repair         the few elements the straight triangles and tets turn over, mended locally
    nudge          the outline nodes on no mesh vertex pushed out by the silhouette's shortfall
    make_improved_example   the stages in order, and the refit rounds
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...polygon import polygon_area, roll1, self_crossings
from ...tolerances import NUDGE_REACH_REL, NUDGE_STEP, REFIT_HAUSDORFF_REL, REFIT_IOU, SNAP_REL
from ..prep import MeshPrep, StrokeJob, ViewPrep
from ..results import Example, ExampleStats, RepairStats, RoundStats, Stage
from ..shared.metrics import example_figures
from .fitting import fit_contour_along_stroke, flatten_turned_ears
from .outline import Outline, visible_outline
from .planar import PictureMap, PlanarResult
from .repair import FULL, Effort, Repair

BRIDGE_ARC_WEIGHT = 0.02  # a bridge between pieces counts this much of its length along the stroke


def planar_nodes(outline: Outline, options) -> int:
    """Nodes of the outline region's mesh: eight per outline point, within [200, planar_nodes]."""
    return int(np.clip(8 * len(outline.points), min(200, options.planar_nodes), options.planar_nodes))


@dataclass(frozen=True)
class Fit:
    """The outline's nodes on the stroke: ``targets (nb, 2)`` and what the fit did."""

    targets: np.ndarray
    corners: int
    corners_pinned: int
    flattened: int
    crossings: int


def fit_outline(picture: PictureMap, outline: Outline, F: np.ndarray, S: np.ndarray, corner_deg: float, snap: float) -> Fit:
    """The outline's nodes onto the stroke, in order, corners pinned to the outline's own
    points (vertices, T-junctions: not nodes inserted on its straight edges, which the mesh
    could not follow into a corner); three outline vertices of one triangle ``F`` turned
    over by a concave stretch are put edge-on. ``snap``: see
    :func:`~sketchex.example.improved.fitting.fit_contour_along_stroke` (refit rounds snap)."""
    nb = picture.nb
    weights = np.where(outline.bridge[picture.outline_edge], BRIDGE_ARC_WEIGHT, 1.0)  # a bridge takes little of the stroke
    fit = fit_contour_along_stroke(picture.Q[:nb], S, corner_deg, snap=snap, pinnable=picture.source >= 0, weights=weights)
    pinned = fit.corner_vertices[fit.corner_vertices >= 0]
    on = picture.node[F]
    ears = on[(on >= 0).all(axis=1)]  # surface triangles with three outline vertices, in node indices
    targets, flattened = flatten_turned_ears(picture.Q[:nb], ears, np.arange(nb), fit.targets, pinned) if len(ears) else (fit.targets, 0)
    if flattened and self_crossings(targets) > self_crossings(fit.targets):
        targets, flattened = fit.targets, 0  # chords that cross each other: the repair mends those triangles instead
    return Fit(targets, int(len(fit.corners)), int(len(pinned)), int(flattened), self_crossings(targets))


def map_region(picture: PictureMap, targets: np.ndarray, options) -> PlanarResult:
    """The outline region's planar mesh with its outline at ``targets``, without folds."""
    return picture.solve(targets, options.arap_iterations, options.arap_tol)


def carry(mesh, vp, picture: PictureMap, planar: PlanarResult, U0: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every vertex carried by the map, ``(U (n, 2), X (n, 3))``: its screen position from
    ``U0 (n, 2)`` mapped, un-projected at its own ``depth (n,)``; unused vertices stay."""
    U = picture.carry(planar.U, U0)
    X = vp.camera.unproject(U, depth)
    X[~picture.active] = mesh.V[~picture.active]
    return U, X


def repair(mesh, vp, picture: PictureMap, U: np.ndarray, X: np.ndarray, S: np.ndarray, outline_reach: float, untangle: bool = True,
           stop=None, effort: Effort = FULL) -> tuple[np.ndarray, np.ndarray, RepairStats]:
    """The elements ``(U, X)`` turns over, mended (:class:`~sketchex.example.improved.repair.Repair`);
    the outline stays on the stroke or within ``outline_reach`` (of its diagonal) inside.
    ``untangle``: whether what the sweeps leave goes to the (slower) untangling; ``stop``:
    the stroke's :class:`~sketchex.example.stop.Stop`, looked at between sweeps; ``effort``:
    how hard it tries (:class:`~sketchex.example.improved.repair.Effort`)."""
    reach = outline_reach * float(np.linalg.norm(S.max(0) - S.min(0)))
    rr = vp.repair.run(vp.camera.to_view(X), U, S, picture.pinned, reach, untangle=untangle, stop=stop, effort=effort)
    Xr = vp.camera.from_view(rr.Xv)
    Xr[~picture.active] = mesh.V[~picture.active]
    Ur = np.where(picture.active[:, None], rr.U, vp.P)
    return Ur, Xr, RepairStats(rr.tets_before, rr.triangles_before, rr.tets_after, rr.triangles_after, rr.sweeps, rr.moves)


@dataclass(frozen=True)
class Round:
    """One fit round: the map it used and what it produced. ``kind``: "fit" (the view's
    outline), "nudge" (the last round's map, its junction nodes pushed out), "retrace" (the
    last example's own outline, fitted again)."""

    kind: str
    outline: Outline
    picture: PictureMap
    U0: np.ndarray
    depth: np.ndarray
    fit: Fit
    targets: np.ndarray
    planar: PlanarResult
    U_carried: np.ndarray
    X_carried: np.ndarray
    U: np.ndarray
    X: np.ndarray
    repair: RepairStats
    figures: dict
    silhouette: object

    @property
    def summary(self) -> RoundStats:
        f = self.figures
        return RoundStats(f.get("iou"), f.get("hausdorff_rel"), f["folds"], f["inverted_tets"], self.kind)

    @property
    def error(self) -> tuple[int, float]:
        """(defects, silhouette error): smaller is better, defects first."""
        f = self.figures
        return f["folds"] + f["inverted_tets"], (1 - f["iou"]) + f["hausdorff_rel"]


def _round(mesh, vp, kind, outline: Outline, picture: PictureMap, U0, depth, S, options, tick, evaluate: bool, snap: float = 0.0, fit: Fit | None = None,
           targets: np.ndarray | None = None, effort: Effort = FULL) -> Round:
    """Fit (unless ``fit`` is given), map (onto ``targets``, the fit's by default), carry,
    repair (as hard as ``effort``) on one picture map; measured."""
    if fit is None:
        fit = fit_outline(picture, outline, mesh.F, S, options.corner_deg, snap)
        tick("fit")
    targets = fit.targets if targets is None else targets
    planar = map_region(picture, targets, options)
    tick("arap")
    Uc, Xc = carry(mesh, vp, picture, planar, U0, depth)
    tick("unproject")
    U, X, rep = repair(mesh, vp, picture, Uc, Xc, S, options.outline_reach, untangle=kind != "nudge", stop=tick.stop, effort=effort)  # a nudge is optional: not worth an untangling
    tick("repair")
    figures, silhouette = example_figures(mesh, vp, U, X, S if evaluate else None)
    tick("evaluate")
    return Round(kind, outline, picture, U0, depth, fit, targets, planar, Uc, Xc, U, X, rep, figures, silhouette)


def outward_normals(C: np.ndarray) -> np.ndarray:
    """``(k, 2)`` unit outward normals at the points of the closed polygon ``C`` (either
    orientation), across each point's two neighbours."""
    t = roll1(C, -1) - roll1(C, 1)
    n = np.column_stack([t[:, 1], -t[:, 0]]) * np.sign(polygon_area(C))
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def nudge(r: Round, S: np.ndarray) -> np.ndarray | None:
    """Targets for another round on ``r``'s map: its outline nodes that are on no mesh vertex
    (T-junctions, nodes on long outline edges) pushed out along the stroke's normal by how far
    inside the stroke ``r``'s silhouette begins there (:data:`NUDGE_STEP` of it). Such a node is only a point of the map:
    the straight edges around it cut the corner, most where the map stretches most, and the
    push makes them reach the stroke. None when nowhere falls short by more than a sample."""
    base = r.fit.targets
    normals = outward_normals(base)
    gaps = r.silhouette.inward_gaps(base, normals, NUDGE_REACH_REL * float(np.linalg.norm(S.max(0) - S.min(0))))
    on_vertex = np.zeros(len(base), bool)
    on_vertex[r.picture.node[r.picture.node >= 0]] = True
    gaps[on_vertex] = 0.0  # a mesh vertex on the stroke is there already
    if gaps.max() <= r.silhouette.grid.h:
        return None
    targets = r.targets + NUDGE_STEP * gaps[:, None] * normals
    if self_crossings(targets) > self_crossings(r.targets):
        return None  # pushed across a neighbouring stretch: a re-trace instead
    return targets


def _needs_refit(r: Round) -> bool:
    f = r.figures
    return not (f["iou"] >= REFIT_IOU and f["hausdorff_rel"] <= REFIT_HAUSDORFF_REL)


def make_improved_example(mp: MeshPrep, vp: ViewPrep, job: StrokeJob) -> Example:
    """One stroke ``S`` (validated, closed) of view ``vp`` by the improved method. With
    ``evaluate``, while the silhouette misses the stroke (:data:`REFIT_IOU`,
    :data:`REFIT_HAUSDORFF_REL`) more rounds run, at most ``options.max_rounds`` in all: first
    a nudge of the last round's map (:func:`nudge`; cheap: no new outline, no new factorization,
    no untangling), then, if still needed, the example's own outline traced and fitted again,
    and so on. A round is kept only if it is better; a re-trace that is not ends the rounds."""
    S, stroke_name, options, sec, tick, evaluate = job.S, job.name, job.options, job.sec, job.tick, job.evaluate
    mesh = mp.mesh
    effort = job.effort
    best = _round(mesh, vp, "fit", vp.outline, vp.picture, vp.P, vp.depth, S, options, tick, evaluate, effort=effort)
    rounds, kept = [best.summary], 1
    repair_total = best.repair
    untangled, iterations = best.planar.untangled, best.planar.iterations
    last = best
    while evaluate and len(rounds) < options.max_rounds and _needs_refit(best):
        targets = nudge(best, S) if last.kind != "nudge" else None
        if targets is not None:  # the same map, pushed where it falls short: cheap
            trial = _round(mesh, vp, "nudge", best.outline, best.picture, best.U0, best.depth, S, options, tick, evaluate, fit=best.fit, targets=targets, effort=effort)
        else:  # the example's own outline, traced and fitted again
            Pk, dk = vp.camera.project(best.X, check=False)
            try:
                ol = visible_outline(Pk, mesh.F)
                pk = PictureMap(ol.points, Pk, vp.picture.active, nodes=planar_nodes(ol, options))
            except ValueError:
                break
            tick("outline")
            trial = _round(mesh, vp, "retrace", ol, pk, Pk, dk, S, options, tick, evaluate, snap=SNAP_REL, effort=effort)
        rounds.append(trial.summary)
        last = trial
        outside = trial.figures["outside_stroke_rel"] > max(best.figures["outside_stroke_rel"], options.outline_reach)
        if trial.error >= best.error or (trial.kind == "nudge" and outside):
            if trial.kind == "nudge":
                continue  # the nudge did not help, or pushed vertices out of the stroke: re-trace instead
            break  # no better: keep what we have
        best, kept = trial, len(rounds)
        # the work of the rounds that made the kept example
        repair_total = repair_total.plus(trial.repair)
        untangled, iterations = untangled + trial.planar.untangled, iterations + trial.planar.iterations
    sec["total"] = sum(v for k, v in sec.items() if k != "evaluate")
    has_interior = len(mesh.interior_vertices) > 0
    stats = ExampleStats(
        method="improved", notes=tuple(vp.notes), contour_points=int(len(vp.front.loops.vertices) + len(vp.back.loops.vertices)),
        corners=best.fit.corners, corners_pinned=best.fit.corners_pinned, flattened_contour_triangles=best.fit.flattened,
        fitted_contour_crossings=best.fit.crossings, arap_iterations=int(iterations), planar_folds=best.planar.folds, planar_untangled=int(untangled),
        outline_points=int(len(vp.outline.points)), outline_junctions=vp.outline.junctions, outline_pieces=vp.outline.pieces, planar_nodes=int(len(vp.picture.Q)),
        interior="carried by the map" if has_interior else "none: no interior vertex", interior_stage=Stage.RAN if has_interior else Stage.SKIPPED,
        repair=repair_total, rounds=tuple(rounds) if evaluate else (), round_kept=kept if evaluate else None, **best.figures)
    cv = vp.front.loops.vertices
    pic = best.picture
    return Example(stroke_name=stroke_name, view=vp.name, method="improved", stroke=S, contour_vertices=cv, contour_points=vp.P[cv], contour_normals=vp.front.normals,
                   line_hits=np.zeros((0, 2)), line_hit=np.zeros(0, bool), handles=np.flatnonzero(pic.pinned), fitted=best.fit.targets, U2d=best.U,
                   U2d_step1=best.U_carried, X_surface=best.X_carried, X_interior_init=best.X_carried, X=best.X, stats=stats, seconds=sec,
                   outline=pic.Q[: pic.nb], planar_T=pic.T, planar_rest=pic.Q, planar=best.planar.U)


class ImprovedMethod:
    """The default (:mod:`sketchex.example.methods`): per view, the visible outline, its
    region meshed and factored, the repair's element lists; per stroke,
    :func:`make_improved_example`."""

    name = "improved"

    def prepare_mesh(self, mesh, active):
        return None

    def prepare_view(self, vp: ViewPrep, mesh, active, options, tick) -> ViewPrep:
        try:
            vp.outline = visible_outline(vp.P, vp.F)
        except ValueError as exc:
            raise ValueError(f"view {vp.name!r}: {exc}") from None
        tick("outline")
        vp.picture = PictureMap(vp.outline.points, vp.P, active, nodes=planar_nodes(vp.outline, options))
        tick("planar_factor")
        vp.repair = Repair(mesh, vp.camera, vp.P, vp.depth)
        tick("repair_setup")
        if len(vp.front.loops) > 1:
            vp.notes.append(f"{len(vp.front.loops)} contour loops on the front side; the visible outline ({len(vp.outline.points)} points, {vp.outline.junctions} at T-junctions) is fitted")
        if vp.outline.pieces > 1:
            vp.notes.append(f"the projected surface is {vp.outline.pieces} pieces that do not touch on screen; they are bridged into one outline")
        return vp

    def make_example(self, mp, vp, job):
        return make_improved_example(mp, vp, job)
