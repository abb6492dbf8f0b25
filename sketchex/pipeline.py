"""The example-generation pipeline: per-mesh and per-view preparation, then one example per stroke.

Two methods, chosen once:

``"paper"`` (METHOD.md section 2, literally): every contour point of each side moves along
its normal line to the stroke; Igarashi's two-step ARAP runs on the front and on the back
triangles separately, merged through the shared contour vertices; surface vertices are
un-projected at their own depth; mass-springs relax the interior with the surface fixed.

``"improved"`` (default), one mechanism for every mesh:

1. **Outline** (per view): the visible outline, the boundary of the union of the projected
   surface with holes filled, through any number of contour loops and pieces
   (:mod:`sketchex.outline`); its region is meshed and factored (:mod:`sketchex.planar`).
2. **Fit**: the outline's nodes go onto the stroke by an order-preserving correspondence
   that pins the stroke's corners (:func:`sketchex.fitting.fit_contour_along_stroke`).
3. **Map**: the outline's region follows onto the stroke's without folding (two-step ARAP,
   untangling, flip-safe ARAP), and carries every vertex -- front, back, hidden, interior --
   at its own depth: what is inside the outline ends inside the stroke.
4. **Repair**: the few triangles and tets the straight elements turn over are mended
   locally (:mod:`sketchex.repair`): surface vertices slide at their depth, interior ones
   move freely, the outline stays on (or a hair inside) the stroke.
5. **Refit**: if the re-projected silhouette still misses the stroke (parts that moved onto
   the outline, T-junctions), the example's own outline is traced and fitted again, for a
   bounded number of rounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .arap2d import Arap2D, count_folds, folded
from .camera import Camera
from .contour import Loops, contour_loops, contour_normals, front_facing, loop_areas, signed_areas_2d
from .fitting import fit_contour_along_stroke, normal_line_hits
from .interior import InteriorResult, MassSpring
from .mesh import TetMesh, tet_orientation
from .metrics import silhouette_fidelity
from .outline import Outline, visible_outline
from .planar import PictureMap
from .repair import Repair
from .stroke import close_stroke, self_crossings
from .tolerances import CORNER_ANGLE_DEG, EDGE_ON_REL_AREA, OUTLINE_REACH_REL, REFIT_HAUSDORFF_REL, REFIT_IOU, SNAP_REL, STRAIGHT_CONTOUR_DEG

BRIDGE_ARC_WEIGHT = 0.02  # a bridge between pieces counts this much of its length along the stroke

METHODS = ("improved", "paper")


@dataclass(frozen=True)
class Options:
    """Pipeline parameters (plain values; the experiment schema maps onto these)."""

    method: str = "improved"
    straight_deg: float = STRAIGHT_CONTOUR_DEG
    corner_deg: float = CORNER_ANGLE_DEG
    arap_iterations: int = 200
    arap_tol: float = 1e-5
    spring_tol: float = 1e-6
    spring_max_iter: int = 2000
    planar_nodes: int = 1500  # improved: nodes of the outline region's mesh, at most
    outline_reach: float = OUTLINE_REACH_REL  # improved: how far (of the stroke's diagonal) the repair may move the outline inward
    max_rounds: int = 3  # improved: fit rounds, re-tracing the example's own outline
    min_iou: float = 0.95  # an example below this IoU fails its checks

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")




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
    interior = None
    if options.method == "paper" and len(mesh.interior_vertices):
        used = np.zeros(mesh.n, bool)
        used[mesh.T.ravel()] = True
        fixed = np.union1d(mesh.surface_vertices, np.flatnonzero(~used))  # unused vertices stay put
        interior = MassSpring(mesh.V, mesh.T, mesh.edges, fixed)
    active = np.zeros(mesh.n, bool)
    active[mesh.T.ravel()] = True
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


def planar_nodes(outline: Outline, options: Options) -> int:
    """Nodes of the outline region's mesh: eight per outline point, within [200, planar_nodes]."""
    return int(np.clip(8 * len(outline.points), min(200, options.planar_nodes), options.planar_nodes))


def prepare_view(mesh: TetMesh, camera: Camera, name: str = "view", options: Options = Options()) -> ViewPrep:
    """Project the surface, find its contours and outline, and factor what the strokes share."""
    sec = {}
    t = time.perf_counter()
    active = np.zeros(mesh.n, bool)
    active[mesh.T.ravel()] = True
    P, depth = camera.project(mesh.V, check=active)  # vertices no tet uses may be anywhere
    F = mesh.F
    sec["project"] = time.perf_counter() - t
    t = time.perf_counter()
    front_mask = front_facing(P, F)
    paper = options.method == "paper"
    front = _side("front", P, F[front_mask], options.straight_deg, paper)
    back = _side("back", P, F[~front_mask], options.straight_deg, paper)
    if len(front.loops) == 0:
        raise ValueError(f"view {name!r}: the mesh shows no contour from this camera")
    sec["contours"] = time.perf_counter() - t
    vp = ViewPrep(name, camera, P, depth, F, front, back, seconds=sec)
    if paper:
        return vp
    t = time.perf_counter()
    try:
        vp.outline = visible_outline(P, F)
    except ValueError as exc:
        raise ValueError(f"view {name!r}: {exc}") from None
    sec["outline"] = time.perf_counter() - t
    t = time.perf_counter()
    vp.picture = PictureMap(vp.outline.points, P, active, nodes=planar_nodes(vp.outline, options))
    sec["planar_factor"] = time.perf_counter() - t
    t = time.perf_counter()
    vp.repair = Repair(mesh, camera, P, depth)
    sec["repair_setup"] = time.perf_counter() - t
    if len(front.loops) > 1:
        vp.notes.append(f"{len(front.loops)} contour loops on the front side; the visible outline ({len(vp.outline.points)} points, {vp.outline.junctions} at T-junctions) is fitted")
    if vp.outline.pieces > 1:
        vp.notes.append(f"the projected surface is {vp.outline.pieces} pieces that do not touch on screen; they are bridged into one outline")
    return vp


# ----------------------------------------------------------------------------- per stroke


@dataclass(frozen=True)
class Example:
    """Everything one stroke produced, intermediates included, so nothing is recomputed to log it."""

    stroke_name: str
    view: str
    method: str
    stroke: np.ndarray  # (s, 2) closed polygon, as validated
    contour_vertices: np.ndarray  # (c,) contour vertices (paper: of both sides, whose normal lines are used; improved: the front's)
    contour_points: np.ndarray  # (c, 2)
    contour_normals: np.ndarray  # (c, 2) the paper's contour normals
    line_hits: np.ndarray  # (c, 2) paper: the normal-line positions (fallbacks included); improved: none
    line_hit: np.ndarray  # (c,) bool, False where the fallback was used
    handles: np.ndarray  # (k,) vertices fixed in the 2D deformation (improved: on the outline)
    fitted: np.ndarray  # (b, 2) the fitted contour (improved: the outline's nodes on the stroke, in order)
    U2d: np.ndarray  # (n, 2) final 2D positions (surface rows meaningful)
    U2d_step1: np.ndarray  # (n, 2) paper: after Igarashi step 1; improved: as the map carried them, before repair
    X_surface: np.ndarray  # (n, 3) back-projected surface (improved: every vertex as the map carried it)
    X_interior_init: np.ndarray  # (n, 3) start of the interior relaxation
    X: np.ndarray  # (n, 3) the example
    stats: dict
    seconds: dict
    outline: np.ndarray | None = None  # improved: (b, 2) the rest outline's nodes, in order
    planar_T: np.ndarray | None = None  # improved: (t, 3) the outline region's triangles
    planar_rest: np.ndarray | None = None  # improved: (p, 2) their rest nodes
    planar: np.ndarray | None = None  # improved: (p, 2) the nodes on the stroke's region

    @property
    def failures(self) -> list[str]:
        """What the example's own checks found wrong (empty: it passed)."""
        return list(self.stats.get("failed", []))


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


def _normal_lines(vp: ViewPrep, S: np.ndarray):
    """The paper's normal lines for every contour point of both sides."""
    cv = np.concatenate([vp.front.loops.vertices, vp.back.loops.vertices])
    cn = np.concatenate([vp.front.normals, vp.back.normals])
    return cv, cn, normal_line_hits(vp.P[cv], cn, S)


class _Timer:
    """Seconds per stage, in ``sec``."""

    def __init__(self, sec: dict):
        self.sec, self.t = sec, time.perf_counter()

    def __call__(self, stage: str) -> None:
        now = time.perf_counter()
        self.sec[stage] = self.sec.get(stage, 0.0) + now - self.t
        self.t = now


def make_example(mp: MeshPrep, vp: ViewPrep, points, stroke_name: str = "stroke", options: Options = Options(), evaluate: bool = True) -> Example:
    """Turn one stroke drawn in view ``vp`` into an example shape of ``mp.mesh``.

    The example is checked (finite, no inverted tet, no folded triangle, IoU at least
    ``options.min_iou``); what fails is listed in ``stats["failed"]`` (``Example.failures``).
    """
    sec: dict = {}
    tick = _Timer(sec)
    S = close_stroke(points)
    tick("stroke")
    run = _paper if options.method == "paper" else _improved
    ex = run(mp, vp, S, stroke_name, options, sec, tick, evaluate)
    if evaluate:
        ex.stats["failed"] = _checks(ex, options)
    return ex


def _checks(ex: Example, options: Options) -> list[str]:
    s = ex.stats
    out = []
    if not np.isfinite(ex.X).all():
        out.append("non-finite positions")
    if s["inverted_tets"]:
        out.append(f"{s['inverted_tets']} inverted tets")
    if s["folds"]:
        out.append(f"{s['folds']} folded triangles")
    if not s["iou"] >= options.min_iou:
        out.append(f"IoU {s['iou']:.3f} below pipeline.min_iou = {options.min_iou:g}")
    return out


def _evaluate(mesh: TetMesh, vp: ViewPrep, X: np.ndarray, S: np.ndarray, stats: dict) -> None:
    """Silhouette fidelity, depth kept, and where the vertices are against the stroke."""
    Pn, dn = vp.camera.project(X, check=False)
    fid = silhouette_fidelity(Pn, mesh.F, S)
    stats.update(iou=fid.iou, hausdorff_px=fid.hausdorff, hausdorff_rel=fid.hausdorff_rel)
    sv = mesh.surface_vertices
    stats["depth_error_rel"] = float(np.max(np.abs(dn[sv] - vp.depth[sv]) / np.abs(vp.depth[sv])))
    diag = float(np.linalg.norm(S.max(0) - S.min(0)))
    stats["outside_stroke_rel"] = _outside(Pn[np.unique(mesh.T)], S) / diag


def _outside(Q: np.ndarray, S: np.ndarray) -> float:
    """How far (pixels) the farthest of the points ``Q`` lies outside the polygon ``S``."""
    import shapely

    poly = shapely.Polygon(S)
    out = ~shapely.contains_xy(poly, Q[:, 0], Q[:, 1])
    if not out.any():
        return 0.0
    return float(shapely.distance(poly, shapely.points(Q[out])).max())


def _structure(mesh: TetMesh, vp: ViewPrep, U: np.ndarray, X: np.ndarray, stats: dict) -> None:
    sv = vp.P[mesh.surface_vertices]
    eps = EDGE_ON_REL_AREA * float(np.linalg.norm(sv.max(0) - sv.min(0))) ** 2
    stats["folds_front"] = _side_folds(U, vp.P, vp.front, eps)
    stats["folds_back"] = _side_folds(U, vp.P, vp.back, eps)
    stats["folds"] = stats["folds_front"] + stats["folds_back"]
    inv, flat = tet_orientation(X, mesh.T, mesh.volumes)
    stats["inverted_tets"], stats["flat_tets"] = int(inv.sum()), int(flat.sum())


# ----------------------------------------------------------------------------- the paper's method


def _paper(mp: MeshPrep, vp: ViewPrep, S, stroke_name, options, sec, tick, evaluate) -> Example:
    mesh, P = mp.mesh, vp.P
    stats: dict = {"method": "paper", "notes": list(vp.notes)}
    cv, cn, lh = _normal_lines(vp, S)
    stats.update(contour_points=int(len(cv)), line_fallbacks=lh.fallbacks, normal_line_crossings=lh.crossings, corners=0)
    # each side's contour vertices take their own hits; shared vertices get the mean
    acc = np.zeros_like(P)
    cnt = np.zeros(len(P))
    np.add.at(acc, cv, lh.hits)
    np.add.at(cnt, cv, 1)
    handles = np.unique(cv)
    Q = P.copy()
    Q[handles] = acc[handles] / cnt[handles, None]
    stats["fitted_contour_crossings"] = self_crossings(Q[vp.front.loops.loop(int(np.argmax(np.abs(loop_areas(P, vp.front.loops)))))])
    tick("fit")
    U, U1, folds1 = P.copy(), P.copy(), 0
    for side in (vp.back, vp.front):  # front last: its interior vertices are its own
        if side.arap is None:
            continue
        r = side.arap.solve(Q, iterations=0)
        own = np.unique(side.F)
        U[own], U1[own] = r.U[own], r.U1[own]
        folds1 += r.folds_step1
    U[handles] = Q[handles]
    stats.update(folds_step1=int(folds1), arap_iterations=0)
    tick("arap")
    sv = mesh.surface_vertices
    Xs = mesh.V.copy()
    Xs[sv] = vp.camera.unproject(U[sv], vp.depth[sv])
    tick("unproject")
    if mp.interior is None:
        ir = InteriorResult.of(Xs, Xs, mesh.T, mesh.volumes)
        stats["interior"] = "skipped: no interior vertex"
    else:
        ir = mp.interior.solve(Xs, tol=options.spring_tol, max_iter=options.spring_max_iter)
        stats["interior"] = "mass-spring"
    stats.update(interior_iterations=ir.iterations, interior_residual=ir.residual, interior_converged=bool(ir.converged))
    tick("interior")
    sec["total"] = sum(sec.values())
    X = ir.X
    _structure(mesh, vp, U, X, stats)
    if evaluate:
        _evaluate(mesh, vp, X, S, stats)
    return Example(stroke_name=stroke_name, view=vp.name, method="paper", stroke=S, contour_vertices=cv, contour_points=P[cv], contour_normals=cn,
                   line_hits=lh.hits, line_hit=lh.hit, handles=handles, fitted=Q[handles], U2d=U, U2d_step1=U1, X_surface=Xs, X_interior_init=ir.X_init,
                   X=X, stats=stats, seconds=sec)


# ----------------------------------------------------------------------------- the improved method


def _fit(picture: PictureMap, outline: Outline, ears: np.ndarray, S: np.ndarray, options: Options, stats: dict, snap: float) -> np.ndarray:
    """Stage 2: the outline's nodes onto the stroke, in order, corners pinned; three outline
    vertices of one triangle turned over by a concave stretch are put edge-on. ``snap``: see
    :func:`~sketchex.fitting.fit_contour_along_stroke` (refit rounds, whose outline is near the
    stroke already, snap; the first round follows arc length)."""
    nb = picture.nb
    edge = picture.outline_edge
    # corners go to the outline's own points (vertices, T-junctions), not to nodes inserted on
    # its straight edges, which the mesh could not follow into a corner
    weights = np.where(outline.bridge[edge], BRIDGE_ARC_WEIGHT, 1.0)  # a bridge takes little of the stroke
    fit = fit_contour_along_stroke(picture.Q[:nb], S, options.corner_deg, snap=snap, pinnable=picture.source >= 0, weights=weights)
    pinned = fit.corner_vertices[fit.corner_vertices >= 0]
    targets, flattened = _flatten_turned_ears(picture.Q[:nb], ears, np.arange(nb), fit.targets, pinned) if len(ears) else (fit.targets, 0)
    if flattened and self_crossings(targets) > self_crossings(fit.targets):
        targets, flattened = fit.targets, 0  # chords that cross each other: the repair mends those triangles instead
    stats["corners"] = int(len(fit.corners))
    stats["corners_pinned"] = int(len(pinned))
    stats["flattened_contour_triangles"] = stats.get("flattened_contour_triangles", 0) + int(flattened)
    stats["fitted_contour_crossings"] = self_crossings(targets)
    return targets


def _ears(picture: PictureMap, F: np.ndarray) -> np.ndarray:
    """Surface triangles whose three vertices are on the outline, in outline-node indices."""
    on = picture.node[F]
    return on[(on >= 0).all(axis=1)]


def _round(mesh: TetMesh, vp: ViewPrep, outline: Outline, picture: PictureMap, U0: np.ndarray, depth: np.ndarray, S: np.ndarray, options: Options, stats: dict, tick,
           snap: float = 0.0) -> tuple:
    """Stages 2-4 on one picture map: fit, map, unproject, repair. ``U0 (n, 2)``, ``depth (n,)``:
    where the vertices are on screen and their depths. Returns (planar result, targets,
    U and X as carried, U and X repaired)."""
    targets = _fit(picture, outline, _ears(picture, mesh.F), S, options, stats, snap)
    tick("fit")
    r = picture.solve(targets, options.arap_iterations, options.arap_tol)
    stats["planar_folds"] = r.folds
    stats["arap_iterations"] = stats.get("arap_iterations", 0) + r.iterations
    stats["planar_untangled"] = stats.get("planar_untangled", 0) + r.untangled
    Uc = picture.carry(r.U, U0)
    tick("arap")
    Xc = vp.camera.unproject(Uc, depth)
    Xc[~picture.active] = mesh.V[~picture.active]
    tick("unproject")
    reach = options.outline_reach * float(np.linalg.norm(S.max(0) - S.min(0)))
    rr = vp.repair.run(vp.camera.to_view(Xc), Uc, S, picture.pinned, reach)
    rep = stats.setdefault("repair", {"tets_before": 0, "triangles_before": 0, "sweeps": 0, "moves": 0})
    rep["tets_before"] += rr.tets_before
    rep["triangles_before"] += rr.triangles_before
    rep["sweeps"] += rr.sweeps
    rep["moves"] += rr.moves
    rep.update(tets_after=rr.tets_after, triangles_after=rr.triangles_after)
    X = vp.camera.from_view(rr.Xv)
    X[~picture.active] = mesh.V[~picture.active]
    U = np.where(picture.active[:, None], rr.U, vp.P)
    tick("repair")
    return r, targets, Uc, Xc, U, X


def _improved(mp: MeshPrep, vp: ViewPrep, S, stroke_name, options, sec, tick, evaluate) -> Example:
    mesh = mp.mesh
    stats: dict = {"method": "improved", "notes": list(vp.notes)}
    stats.update(contour_points=int(len(vp.front.loops.vertices) + len(vp.back.loops.vertices)))
    stats.update(outline_points=int(len(vp.outline.points)), outline_junctions=vp.outline.junctions, outline_pieces=vp.outline.pieces,
                 planar_nodes=int(len(vp.picture.Q)))
    tick("fit")
    picture = vp.picture
    r, targets, Uc, Xc, U, X = _round(mesh, vp, vp.outline, picture, vp.P, vp.depth, S, options, stats, tick)
    stats["interior"] = "carried by the map" if len(mesh.interior_vertices) else "skipped: no interior vertex"
    rounds = [1]
    if evaluate:
        _structure(mesh, vp, U, X, stats)
        _evaluate(mesh, vp, X, S, stats)
        history = [{"iou": stats["iou"], "hausdorff_rel": stats["hausdorff_rel"], "folds": stats["folds"], "inverted_tets": stats["inverted_tets"]}]
        while len(history) < options.max_rounds and not (stats["iou"] >= REFIT_IOU and stats["hausdorff_rel"] <= REFIT_HAUSDORFF_REL):
            # re-trace: the example's own outline, fitted to the stroke again
            tick("evaluate")
            Pk, dk = vp.camera.project(X, check=False)
            try:
                ol = visible_outline(Pk, mesh.F)
                pk = PictureMap(ol.points, Pk, picture.active, nodes=planar_nodes(ol, options))
            except ValueError:
                break
            tick("outline")
            trial = dict(stats)
            trial["repair"] = dict(stats["repair"])
            rk, tk, Uck, Xck, Uk, Xk = _round(mesh, vp, ol, pk, Pk, dk, S, options, trial, tick, snap=SNAP_REL)
            _structure(mesh, vp, Uk, Xk, trial)
            _evaluate(mesh, vp, Xk, S, trial)
            history.append({"iou": trial["iou"], "hausdorff_rel": trial["hausdorff_rel"], "folds": trial["folds"], "inverted_tets": trial["inverted_tets"]})
            defects, defects_k = stats["folds"] + stats["inverted_tets"], trial["folds"] + trial["inverted_tets"]
            error, error_k = 1 - stats["iou"] + stats["hausdorff_rel"], 1 - trial["iou"] + trial["hausdorff_rel"]
            if defects_k > defects or (defects_k == defects and error_k >= error):
                break  # no better: keep what we have
            stats, U, X = trial, Uk, Xk
            picture, r, targets, Uc, Xc = pk, rk, tk, Uck, Xck
            rounds.append(len(history))
        stats["rounds"] = history
        stats["round_kept"] = rounds[-1]
        tick("evaluate")
    else:
        _structure(mesh, vp, U, X, stats)
    sec["total"] = sum(v for k, v in sec.items() if k != "evaluate")
    stats.update(interior_iterations=0, interior_residual=0.0, interior_converged=True)
    cv = vp.front.loops.vertices
    return Example(stroke_name=stroke_name, view=vp.name, method="improved", stroke=S, contour_vertices=cv, contour_points=vp.P[cv], contour_normals=vp.front.normals,
                   line_hits=np.zeros((0, 2)), line_hit=np.zeros(0, bool), handles=np.flatnonzero(picture.pinned), fitted=targets, U2d=U, U2d_step1=Uc, X_surface=Xc,
                   X_interior_init=Xc, X=X, stats=stats, seconds=sec, outline=picture.Q[: picture.nb], planar_T=picture.T, planar_rest=picture.Q, planar=r.U)
