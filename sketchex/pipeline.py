"""The example-generation pipeline: per-mesh and per-view preparation, then one example per stroke.

Two methods share every stage that they can:

``"paper"`` (METHOD.md section 2, literally): every contour point of each side moves along
its normal line to the stroke; Igarashi's two-step ARAP runs on the front and on the back
triangles separately, merged through the shared contour vertices; surface vertices are
un-projected at their own depth; mass-springs relax the interior with the surface fixed.

``"improved"`` (default): only the outer silhouette loop is fitted, by an order-preserving
correspondence that pins the stroke's corners; one ARAP system holds both sides (so shared
vertices agree by construction) and is iterated local/global until no triangle is folded;
the interior starts from the harmonic extension of the surface displacement and is
relaxed by volumetric ARAP.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .arap2d import Arap2D, count_folds
from .camera import Camera
from .contour import Loops, contour_loops, contour_normals, edge_on, front_facing, loop_areas, points_in_triangles, signed_areas_2d
from .fitting import correspondence_crossings, fit_contour_along_stroke, normal_line_hits
from .interior import InteriorResult, MassSpring, TetArap
from .mesh import TetMesh, signed_volumes
from .metrics import silhouette_fidelity
from .stroke import close_stroke, self_crossings
from .tolerances import CORNER_ANGLE_DEG, STRAIGHT_CONTOUR_DEG
from .untangle import untangle
from .warp2d import warp_points

METHODS = ("improved", "paper")


@dataclass(frozen=True)
class Options:
    """Pipeline parameters (plain values; the experiment schema maps onto these)."""

    method: str = "improved"
    straight_deg: float = STRAIGHT_CONTOUR_DEG
    corner_deg: float = CORNER_ANGLE_DEG
    arap_iterations: int = 200
    arap_tol: float = 1e-5
    interior_tol: float = 1e-5
    interior_max_iter: int = 500
    spring_tol: float = 1e-6
    spring_max_iter: int = 2000

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")


# ----------------------------------------------------------------------------- per mesh


@dataclass
class MeshPrep:
    """Work that depends only on the mesh (and the method): the interior solver's factorization."""

    mesh: TetMesh
    interior: MassSpring | TetArap | None
    seconds: float


def prepare_mesh(mesh: TetMesh, options: Options = Options()) -> MeshPrep:
    t0 = time.perf_counter()
    interior = None
    if len(mesh.interior_vertices):
        fixed = mesh.surface_vertices
        interior = MassSpring(mesh.V, mesh.T, mesh.edges, fixed) if options.method == "paper" else TetArap(mesh.V, mesh.T, fixed)
    return MeshPrep(mesh, interior, time.perf_counter() - t0)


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
    outer_loop: int  # index into front.loops of the fitted outer silhouette loop
    handles: np.ndarray  # (k,) vertices fitted to the stroke, in loop order (improved)
    hidden: int  # contour vertices of the outer loop hidden behind the surface (left free)
    arap: Arap2D | None  # improved method: both sides in one system
    notes: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)


def _side(name: str, P: np.ndarray, F: np.ndarray, straight_deg: float, paper: bool) -> Side:
    loops = contour_loops(P, F)
    normals = contour_normals(P, loops, straight_deg) if len(loops.vertices) else np.zeros((0, 2))
    arap = Arap2D(P, F, np.unique(loops.vertices)) if paper and len(F) else None
    return Side(name, F, loops, normals, arap)


def prepare_view(mesh: TetMesh, camera: Camera, name: str = "view", options: Options = Options()) -> ViewPrep:
    """Project the surface, split it into front and back, find contours and factor the 2D ARAP."""
    sec = {}
    t = time.perf_counter()
    P, depth = camera.project(mesh.V)
    F = mesh.F
    sec["project"] = time.perf_counter() - t
    t = time.perf_counter()
    front_mask = front_facing(P, F)
    paper = options.method == "paper"
    front = _side("front", P, F[front_mask], options.straight_deg, paper)
    back = _side("back", P, F[~front_mask], options.straight_deg, paper)
    notes = []
    if len(front.loops) == 0:
        raise ValueError(f"view {name!r}: the mesh shows no contour from this camera")
    # the outer silhouette loop: the front loop enclosing the largest area
    areas = np.abs(loop_areas(P, front.loops))
    outer = int(np.argmax(areas))
    loop = front.loops.loop(outer)
    sl = front.loops.slice(outer)
    diag2 = float(np.linalg.norm(P[mesh.surface_vertices].max(0) - P[mesh.surface_vertices].min(0)))
    # a contour vertex is on the silhouette when a point just outside it is not covered
    probe = P[loop] + 1e-4 * diag2 * front.loops.outward[sl]
    covered = points_in_triangles(probe, P, F)
    visible = ~covered
    if visible.sum() < 3:  # degenerate visibility: fit the whole loop
        visible[:] = True
    handles = loop[visible]
    if len(front.loops) > 1:
        notes.append(f"front region has {len(front.loops)} contour loops; only the outer one ({len(loop)} vertices) is fitted, the others follow the 2D deformation")
    if covered.any() and visible.sum() < len(loop):
        notes.append(f"{int((~visible).sum())} vertices of the outer loop are hidden behind the surface and left free")
    sec["contours"] = time.perf_counter() - t
    t = time.perf_counter()
    arap = None if paper else Arap2D(P, F, handles)
    sec["arap_factor"] = time.perf_counter() - t
    return ViewPrep(name, camera, P, depth, F, front, back, outer, handles, int((~visible).sum()), arap, notes, sec)


# ----------------------------------------------------------------------------- per stroke


@dataclass(frozen=True)
class Example:
    """Everything one stroke produced, intermediates included, so nothing is recomputed to log it."""

    stroke_name: str
    view: str
    method: str
    stroke: np.ndarray  # (s, 2) closed polygon, as validated
    contour_vertices: np.ndarray  # (c,) vertices whose normal lines are drawn (all contour points of both sides)
    contour_points: np.ndarray  # (c, 2)
    contour_normals: np.ndarray  # (c, 2)
    line_hits: np.ndarray  # (c, 2) the paper's normal-line positions (fallbacks included)
    line_hit: np.ndarray  # (c,) bool, False where the fallback was used
    handles: np.ndarray  # (k,) vertices fixed in the 2D deformation
    fitted: np.ndarray  # (k, 2) their fitted positions
    U2d: np.ndarray  # (n, 2) relaxed 2D positions (surface rows meaningful)
    U2d_step1: np.ndarray  # (n, 2) after Igarashi step 1
    X_surface: np.ndarray  # (n, 3) back-projected surface, interior at rest
    X_interior_init: np.ndarray  # (n, 3) start of the interior relaxation
    X: np.ndarray  # (n, 3) the example
    stats: dict
    seconds: dict


def _side_folds(U: np.ndarray, P: np.ndarray, side: Side, eps: float) -> int:
    return count_folds(U, side.F, signed_areas_2d(P, side.F), eps) if len(side.F) else 0


def make_example(mp: MeshPrep, vp: ViewPrep, points, stroke_name: str = "stroke", options: Options = Options(), evaluate: bool = True) -> Example:
    """Turn one stroke drawn in view ``vp`` into an example shape of ``mp.mesh``."""
    mesh = mp.mesh
    sec = {}
    t = time.perf_counter()
    S = close_stroke(points)
    sec["stroke"] = time.perf_counter() - t
    P = vp.P
    stats: dict = {"method": options.method, "notes": list(vp.notes)}

    # the paper's normal lines, for every contour point of both sides (used by "paper",
    # recorded as a diagnostic by "improved")
    t = time.perf_counter()
    cv = np.concatenate([vp.front.loops.vertices, vp.back.loops.vertices])
    cn = np.concatenate([vp.front.normals, vp.back.normals])
    lh = normal_line_hits(P[cv], cn, S)
    stats["contour_points"] = int(len(cv))
    stats["line_fallbacks"] = lh.fallbacks
    stats["normal_line_crossings"] = lh.crossings
    Q = P.copy()
    if options.method == "paper":
        # each side's contour vertices take their own hits; shared vertices get the mean
        acc = np.zeros_like(P)
        cnt = np.zeros(len(P))
        np.add.at(acc, cv, lh.hits)
        np.add.at(cnt, cv, 1)
        handles = np.unique(cv)
        Q[handles] = acc[handles] / cnt[handles, None]
        fitted = Q[handles]
        stats["corners"] = 0
    else:
        fit = fit_contour_along_stroke(P[vp.handles], S, options.corner_deg)
        handles = vp.handles
        fitted = fit.targets
        Q[handles] = fitted
        stats["corners"] = int(len(fit.corners))
        stats["corners_pinned"] = int(np.sum(fit.corner_vertices >= 0))
        stats["normal_lines_repaired"] = int(np.sum(np.linalg.norm(lh.hits[: len(vp.front.loops.vertices)] - Q[vp.front.loops.vertices], axis=1) > 1.0))
    stats["fitted_contour_crossings"] = self_crossings(fitted) if options.method == "improved" else self_crossings(Q[vp.front.loops.loop(vp.outer_loop)])
    sec["fit"] = time.perf_counter() - t

    # 2D deformation
    t = time.perf_counter()
    eps = vp.front.arap.eps_area if options.method == "paper" and vp.front.arap else (vp.arap.eps_area if vp.arap else 0.0)
    if options.method == "paper":
        U = P.copy()
        U1 = P.copy()
        folds1 = 0
        for side in (vp.back, vp.front):  # front last: its interior vertices are its own
            if side.arap is None:
                continue
            r = side.arap.solve(Q, iterations=0)
            own = np.unique(side.F)
            U[own] = r.U[own]
            U1[own] = r.U1[own]
            folds1 += r.folds_step1
        U[handles] = Q[handles]
        arap_iters = 0
    else:
        # a fold-free start: the picture-plane warp carrying the silhouette onto the fit
        sv = mesh.surface_vertices
        W = P.copy()
        W[sv] = warp_points(P[sv], P[handles], fitted)
        W[handles] = fitted
        r = vp.arap.refine(W, Q, iterations=options.arap_iterations, tol=options.arap_tol)
        U, U1, folds1, arap_iters = r.U, r.U1, r.folds_step1, r.iterations
        if r.folds:
            movable = np.zeros(len(P), bool)
            movable[vp.arap.free] = True
            ut = untangle(U, vp.F, P, movable, ignore=np.abs(vp.arap.rest_area) <= vp.arap.eps_area)
            r = vp.arap.refine(ut.X, Q, iterations=options.arap_iterations, tol=options.arap_tol)
            U = r.U
            stats["untangled_2d"] = {"folds_before": ut.before, "vertices_moved": ut.free, "rounds": ut.rounds}
    stats["folds_step1"] = int(folds1)
    stats["folds_front"] = _side_folds(U, P, vp.front, eps)
    stats["folds_back"] = _side_folds(U, P, vp.back, eps)
    stats["folds"] = stats["folds_front"] + stats["folds_back"]
    stats["arap_iterations"] = int(arap_iters)
    sec["arap"] = time.perf_counter() - t

    # back to 3D at the stored depth
    t = time.perf_counter()
    sv = mesh.surface_vertices
    Xs = mesh.V.copy()
    Xs[sv] = vp.camera.unproject(U[sv], vp.depth[sv])
    sec["unproject"] = time.perf_counter() - t

    t = time.perf_counter()
    if mp.interior is None:
        ir = InteriorResult(Xs, Xs, 0, 0.0, True, int(np.sum(signed_volumes(Xs, mesh.T) <= 0)))
        stats["interior"] = "skipped: no interior vertex"
    elif options.method == "paper":
        ir = mp.interior.solve(Xs, tol=options.spring_tol, max_iter=options.spring_max_iter)
        stats["interior"] = "mass-spring"
    else:
        ir = mp.interior.solve(Xs, tol=options.interior_tol, max_iter=options.interior_max_iter)
        stats["interior"] = "harmonic + volumetric ARAP"
        if ir.inverted:
            movable = np.zeros(mesh.n, bool)
            movable[mesh.interior_vertices] = True
            ut = untangle(ir.X, mesh.T, mesh.V, movable)
            stats["untangled_3d"] = {"inverted_before": ut.before, "vertices_moved": ut.free, "rounds": ut.rounds}
            ir = InteriorResult(ut.X, ir.X_init, ir.iterations, ir.residual, ir.converged, int(np.sum(signed_volumes(ut.X, mesh.T) <= 0)))
    X = ir.X
    stats.update(interior_iterations=ir.iterations, interior_residual=ir.residual, interior_converged=bool(ir.converged), inverted_tets=ir.inverted)
    sec["interior"] = time.perf_counter() - t
    sec["total"] = sum(sec.values())

    if not np.isfinite(X).all():
        raise FloatingPointError(f"stroke {stroke_name!r}: the example has non-finite positions")
    if evaluate:
        Pn, dn = vp.camera.project(X, check=False)
        fid = silhouette_fidelity(Pn, mesh.F, S)
        stats.update(iou=fid.iou, hausdorff_px=fid.hausdorff, hausdorff_rel=fid.hausdorff_rel)
        stats["depth_error_rel"] = float(np.max(np.abs(dn[sv] - vp.depth[sv]) / np.abs(vp.depth[sv])))
        stats["handle_error_px"] = float(np.abs(Pn[handles] - Q[handles]).max()) if len(handles) else 0.0
    return Example(
        stroke_name=stroke_name, view=vp.name, method=options.method, stroke=S,
        contour_vertices=cv, contour_points=P[cv], contour_normals=cn, line_hits=lh.hits, line_hit=lh.hit,
        handles=handles, fitted=fitted, U2d=U, U2d_step1=U1, X_surface=Xs, X_interior_init=ir.X_init, X=X,
        stats=stats, seconds=sec,
    )
