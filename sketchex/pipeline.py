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

from .arap2d import Arap2D, count_folds, folded
from .camera import Camera
from .contour import Loops, contour_loops, contour_normals, front_facing, loop_areas, points_in_triangles, signed_areas_2d
from .fitting import fit_contour_along_stroke, normal_line_hits
from .interior import InteriorResult, MassSpring, TetArap
from .mesh import TetMesh, tet_orientation
from .metrics import silhouette_fidelity
from .stroke import close_stroke, self_crossings
from .tolerances import CORNER_ANGLE_DEG, EDGE_ON_REL_AREA, STRAIGHT_CONTOUR_DEG
from .untangle import Untangler, untangle_with_screen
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
    interior: str = "harmonic"  # improved method: "harmonic" or "arap" (volumetric ARAP after it)
    interior_tol: float = 1e-5
    interior_max_iter: int = 500
    spring_tol: float = 1e-6
    spring_max_iter: int = 2000

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.interior not in ("harmonic", "arap"):
            raise ValueError(f"interior must be 'harmonic' or 'arap', got {self.interior!r}")


# ----------------------------------------------------------------------------- per mesh


@dataclass
class MeshPrep:
    """Work that depends only on the mesh (and the method): the interior solver's factorization."""

    mesh: TetMesh
    interior: MassSpring | TetArap | None
    seconds: float
    _untangler: Untangler | None = None

    @property
    def untangler(self) -> Untangler:
        """Tet untangling data, built on first need."""
        if self._untangler is None:
            self._untangler = Untangler(self.mesh.T, self.mesh.V)
        return self._untangler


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
    _lazy: dict = field(default_factory=dict, repr=False)

    def untangler_2d(self) -> Untangler:
        """Triangle untangling data for the joint 2D system, built on first need."""
        if "2d" not in self._lazy:
            self._lazy["2d"] = Untangler(self.F, self.P, ignore=np.abs(self.arap.rest_area) <= self.arap.eps_area)
        return self._lazy["2d"]

    def untangler_view(self, mesh: TetMesh) -> Untangler:
        """Tet untangling data in this camera's view coordinates, built on first need."""
        if "view" not in self._lazy:
            self._lazy["view"] = Untangler(mesh.T, self.camera.to_view(mesh.V))
        return self._lazy["view"]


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


def _flatten_turned_ears(P: np.ndarray, F: np.ndarray, handles: np.ndarray, fitted: np.ndarray, protected: np.ndarray, rounds: int = 10) -> tuple[np.ndarray, int]:
    """Fitted handle positions in which no all-handle triangle is turned over.

    A triangle spanning three silhouette points straddles the contour; where the stroke is
    concave, points placed in order on it turn such triangles over. Each run of handles
    spanned by turned triangles is put on the chord between the run's ends (split at pinned
    corners): the triangles are then seen edge-on, as triangles on the contour generator
    should be, and the outline moves by at most the chord's sagitta.
    """
    n, k = len(P), len(handles)
    pos = np.full(n, -1)
    pos[handles] = np.arange(k)
    Fb = F[(pos[F] >= 0).all(axis=1)]
    fitted = fitted.copy()
    moved = np.zeros(k, bool)
    if len(Fb) == 0:
        return fitted, 0
    rest = signed_areas_2d(P, Fb)
    diag = float(np.linalg.norm(P[handles].max(0) - P[handles].min(0)))
    eps = EDGE_ON_REL_AREA * diag**2
    corner = np.zeros(k, bool)
    corner[pos[protected]] = True
    for _ in range(rounds):  # a flattened run can turn a neighbour over: merge and repeat
        Q = np.zeros((n, 2))
        Q[handles] = fitted
        turned = folded(Q, Fb, rest, eps)
        if not turned.any():
            break
        mark = np.zeros(k, bool)  # loop positions inside some turned triangle's span
        for p in np.sort(pos[Fb[turned]], axis=1):  # a handful of triangles
            gaps = np.diff(np.concatenate([p, [p[0] + k]]))
            g = int(np.argmax(gaps))
            start = p[(g + 1) % 3]  # the span is the complement of the largest gap
            mid = p[(g + 2) % 3]
            if corner[mid]:
                # a pinned corner in the middle (a concave corner): the nearer neighbour joins it
                ends = [p[(g + 1) % 3], p[g]]
                near = min(ends, key=lambda q: float(np.linalg.norm(fitted[q] - fitted[mid])))
                fitted[near] = fitted[mid]
                moved[near] = True
                continue
            span = k - int(gaps.max())
            mark[(start + np.arange(span + 1)) % k] = True
        # runs of marked positions, cut at corners, flattened onto their end-to-end chord
        idx = np.flatnonzero(mark)
        if len(idx) == k:
            break  # everything turned: nothing sensible to flatten onto
        first = int(np.flatnonzero(~mark)[0])
        order = (first + np.arange(k)) % k
        run = []
        for q in list(order) + [first]:  # one pass around the loop
            if mark[q] and not (corner[q] and len(run) > 1):
                run.append(q)
                continue
            if corner[q] and mark[q]:
                run.append(q)
            if len(run) >= 3:
                A, B = fitted[run[0]], fitted[run[-1]]
                inner = np.array(run[1:-1])
                t = np.clip((fitted[inner] - A) @ (B - A) / max(float((B - A) @ (B - A)), 1e-300), 0, 1)
                fitted[inner] = A + t[:, None] * (B - A)
                moved[inner] = True
            run = [q] if (corner[q] and mark[q]) else []
    return fitted, int(moved.sum())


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
        handles, fitted = vp.handles, fit.targets
        fitted, flattened = _flatten_turned_ears(P, mesh.F, handles, fitted, handles[fit.corner_vertices[fit.corner_vertices >= 0]])
        stats["flattened_contour_triangles"] = flattened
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
        arap = vp.arap
        r = arap.refine(W, Q, iterations=options.arap_iterations, tol=options.arap_tol)
        U, U1, folds1, arap_iters = r.U, r.U1, r.folds_step1, r.iterations
        if r.folds:
            movable = np.zeros(len(P), bool)
            movable[arap.free] = True
            ut = vp.untangler_2d().run(U, movable, min_rounds=2)
            if ut.after:  # the neighbourhood was not enough: free every vertex
                ut = vp.untangler_2d().run(ut.X, movable, rings=10**6, min_rounds=2)
            r = arap.refine(ut.X, Q, iterations=options.arap_iterations, tol=options.arap_tol)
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
        ir = InteriorResult.of(Xs, Xs, mesh.T, mesh.volumes)
        stats["interior"] = "skipped: no interior vertex"
    elif options.method == "paper":
        ir = mp.interior.solve(Xs, tol=options.spring_tol, max_iter=options.spring_max_iter)
        stats["interior"] = "mass-spring"
    else:
        arap = options.interior == "arap"
        ir = mp.interior.solve(Xs, tol=options.interior_tol, max_iter=options.interior_max_iter if arap else 0)
        stats["interior"] = "harmonic + volumetric ARAP" if arap else "harmonic"
        if ir.inverted:
            movable = np.zeros(mesh.n, bool)
            movable[mesh.interior_vertices] = True
            ut = mp.untangler.run(ir.X, movable, rings=0)
            if ut.after:  # the inverted tets' own vertices were not enough: two rings more
                ut = mp.untangler.run(ir.X, movable, rings=2)
            stats["untangled_3d"] = {"inverted_before": ut.before, "vertices_moved": ut.free, "rounds": ut.rounds}
            if tet_orientation(ut.X, mesh.T, mesh.volumes)[0].any():
                # tets the interior cannot mend (all four vertices on the surface, say): let
                # the nearby free surface vertices slide in their depth plane (view x, y)
                cam = vp.camera
                Xv = cam.to_view(ut.X)
                dof = np.zeros((mesh.n, 3), bool)
                dof[mesh.interior_vertices] = True
                bad_v = np.unique(mesh.T[tet_orientation(ut.X, mesh.T, mesh.volumes)[0]])
                near = np.unique(mesh.F[np.isin(mesh.F, bad_v).any(axis=1)])  # their surface 1-ring
                slide = np.setdiff1d(np.union1d(bad_v, near), handles)
                slide = slide[np.isin(slide, mesh.surface_vertices)]
                dof[slide, :2] = True
                # screen position at fixed depth is affine in view x, y: P = offset + scale * xy
                ones = np.ones((mesh.n, 2))
                offset = cam.project(cam.from_view(np.column_stack([np.zeros((mesh.n, 2)), -vp.depth])), check=False)[0]
                scale = cam.project(cam.from_view(np.column_stack([ones, -vp.depth])), check=False)[0] - offset
                ut2 = untangle_with_screen(Xv, vp.untangler_view(mesh), vp.untangler_2d(), dof, scale, offset)
                ut = type(ut)(cam.from_view(ut2.X), ut.before, ut2.after, ut.rounds + ut2.rounds, ut.free + ut2.free)
                stats["untangled_3d"]["surface_vertices_slid"] = int(len(slide))
            ir = InteriorResult.of(ut.X, ir.X_init, mesh.T, mesh.volumes, ir.iterations, ir.residual, ir.converged)
            stats["interior"] += " + untangling"
    X = ir.X
    stats.update(interior_iterations=ir.iterations, interior_residual=ir.residual, interior_converged=bool(ir.converged), inverted_tets=ir.inverted, flat_tets=ir.flat)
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


