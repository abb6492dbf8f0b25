"""Bounded repair of the few elements the picture-plane map turns over.

The map carrying the outline onto the stroke is a bijection of the plane, but the mesh's
triangles and tets are straight: one spanning a bend of the map can turn over (thin
triangles near the silhouette, tets seen edge-on). Those are a few dozen among thousands,
so they are repaired locally, vertex by vertex (Freitag and Plassmann 2000's max-min
untangling): each vertex of a bad element moves, within a box around where the map put
it, to the point that maximises the smallest relative measure of its elements

    max_{d, t}  t   s.t.  q_e(x + d) / w_e >= t  for its elements e,  |x + d - home| <= r,

a linear program in 3 or 4 unknowns because a tet's volume and a triangle's area are
affine in one vertex's position. Surface vertices move in the screen at their own depth
(the depth is kept) and never cross the stroke; interior vertices move in 3D.
Outline vertices do not move. A move is kept only if it leaves fewer bad elements around
the vertex, so repairs never spread.

``repair_sweeps_reference`` (numpy, SciPy's HiGHS for each program) is the reference of the
compiled sweeps in :mod:`sketchex.example.improved._repair_kernels`.

About 400 lines: the set-up object and the Python twin of every compiled routine (the
programs' rows, the LP, the sweeps, the cluster step), kept together so a change to a rule
is made and checked against its twin in one file.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import shapely
from scipy.optimize import linprog

from ...camera import Camera
from ...mesh import TetMesh, signed_volumes
from ...polygon import polygon_area
from ...tolerances import (
    EDGE_ON_REL_AREA,
    REPAIR_CLUSTER_ROUNDS,
    REPAIR_MARGIN,
    REPAIR_PATIENCE,
    REPAIR_RADIUS,
    REPAIR_STALL_SWEEPS,
    REPAIR_STROKE_GAP_KEPT,
    REPAIR_STROKE_ROWS,
    REPAIR_SWEEPS,
    REPAIR_TARGET,
)
from ..shared.contour import signed_areas_2d
from ..stop import NEVER, Stop, flag_of
from ._repair_kernels import Problem, repair_sweeps
from .untangle import MAX_ROUNDS as UNTANGLE_MAX_ROUNDS
from .untangle import Untangler, untangle_with_screen

UNTANGLE_RINGS = (1, 2, 4)  # tet rings around what is left, untangled in turn (the wider while some is turned over)


@dataclass(frozen=True)
class Effort:
    """How hard a repair tries: ``rings``, the untangling's neighbourhoods in turn (a prefix
    of :data:`UNTANGLE_RINGS`), each at most ``untangle_rounds`` rounds; ``give_up``: nothing
    after single-vertex sweeps that leave at least as many bad elements as they found (a try
    whose caller has another way out)."""

    rings: tuple[int, ...] = UNTANGLE_RINGS
    give_up: bool = False
    untangle_rounds: int = UNTANGLE_MAX_ROUNDS


FULL = Effort()
# a stroke's tries on picture meshes with coarser ones to fall back on: the view's own first
# (its widest untangling is left for when no coarser mesh passes), then the coarser ones.
# Their untangling stops after QUICK_UNTANGLE_ROUNDS: the runs that untangle the real meshes'
# neighbourhoods do so in two (the fewest the schedule makes), a stuck one runs up to nine.
QUICK_UNTANGLE_ROUNDS = 3
FIRST_TRY = Effort(UNTANGLE_RINGS[:2], give_up=True, untangle_rounds=QUICK_UNTANGLE_ROUNDS)
COARSER_TRY = Effort(UNTANGLE_RINGS[:1], give_up=True, untangle_rounds=QUICK_UNTANGLE_ROUNDS)


def grown(S: np.ndarray, by: float) -> np.ndarray:
    """The stroke polygon ``S`` grown by ``by`` pixels (every point within ``by`` of it; round
    joins), with positive shoelace area: the region surface vertices may not leave."""
    if by > 0:

        g = shapely.Polygon(S).buffer(by)
        g = max(getattr(g, "geoms", [g]), key=lambda q: q.area)
        S = np.asarray(g.exterior.coords, float)[:-1]
    if polygon_area(S) < 0:
        S = S[::-1]
    return np.ascontiguousarray(S, float)


@dataclass(frozen=True)
class RepairResult:
    """Xv : (n, 3) view positions; U : (n, 2) screen positions (surface rows meaningful);
    tets_before, triangles_before, tets_after, triangles_after : elements below the
    repair margin; sweeps, moves."""

    Xv: np.ndarray
    U: np.ndarray
    tets_before: int
    triangles_before: int
    tets_after: int
    triangles_after: int
    sweeps: int
    moves: int


def _compiled_sweeps(Xv, U, p, queue, give_up=False):
    return repair_sweeps(Xv, U, p, queue, give_up)


def _incidence(S: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    m, k = S.shape
    A = sp.csr_matrix((np.ones(S.size), (S.ravel(), np.repeat(np.arange(m), k))), shape=(n, m))
    A.sort_indices()
    return A.indptr.astype(np.int64), A.indices.astype(np.int64)


def triangles_problem(kind, F, wf, home, radius, S, max_sweeps: int = REPAIR_SWEEPS, margin: float = REPAIR_MARGIN, target: float = REPAIR_TARGET) -> Problem:
    """The sweeps' :class:`~sketchex.example.improved._repair_kernels.Problem` over screen triangles
    ``F (f, 3)`` alone (no tets; every vertex moves in the screen: ``off = 0``, ``scale = 1``),
    as the planar map's folds are mended."""
    n = len(kind)
    F = np.ascontiguousarray(F, np.int64)
    return Problem(np.asarray(kind, np.int64), np.zeros((n, 2)), np.ones((n, 2)), np.zeros((0, 4), np.int64), np.zeros(0), np.zeros(n + 1, np.int64), np.zeros(0, np.int64),
                   F, np.asarray(wf, float), *_incidence(F, n), np.asarray(home, float), np.asarray(radius, float), np.ascontiguousarray(S, float), int(max_sweeps), float(margin), float(target),
                   NEVER)


class Repair:
    """What the repair of one view needs, computed once per view.

    Parameters
    ----------
    mesh : the rest mesh; camera : the view; P : (n, 2) rest window positions;
    depth : (n,) view depths
    """

    def __init__(self, mesh: TetMesh, camera: Camera, P: np.ndarray, depth: np.ndarray):
        n = mesh.n
        self.camera = camera
        self.T = np.ascontiguousarray(mesh.T, np.int64)
        self.F = np.ascontiguousarray(mesh.F, np.int64)
        Xv = camera.to_view(mesh.V)
        self.wt = signed_volumes(Xv, self.T)  # a rotation keeps orientation: all positive
        ra = signed_areas_2d(P, self.F)
        diag = float(np.linalg.norm(P[mesh.surface_vertices].max(0) - P[mesh.surface_vertices].min(0))) or 1.0
        self.wf = np.where(np.abs(ra) > EDGE_ON_REL_AREA * diag**2, ra, 0.0)
        self.vt = _incidence(self.T, n)
        self.vf = _incidence(self.F, n)
        surface = np.zeros(n, bool)
        surface[mesh.surface_vertices] = True
        used = np.zeros(n, bool)
        used[self.T.ravel()] = True
        self.kind = np.where(surface, 1, 2).astype(np.int64)  # 1: slides at its depth, 2: moves in 3D
        self.kind[~used] = 0  # no tet uses it: carried unchanged
        # screen position at fixed depth is affine in view x, y: P = offset + scale * xy
        zero = np.column_stack([np.zeros((n, 2)), -depth])
        self.offset = camera.project(camera.from_view(zero), check=False)[0]
        self.scale = camera.project(camera.from_view(zero + [1.0, 1.0, 0.0]), check=False)[0] - self.offset
        E = mesh.edges
        count = np.maximum(np.bincount(E.ravel(), minlength=n), 1)
        screen = np.bincount(E.ravel(), np.repeat(np.linalg.norm(P[E[:, 0]] - P[E[:, 1]], axis=1), 2), minlength=n) / count
        view = np.bincount(E.ravel(), np.repeat(np.linalg.norm(Xv[E[:, 0]] - Xv[E[:, 1]], axis=1), 2), minlength=n) / count
        self.radius = REPAIR_RADIUS * np.where(surface, screen, view)
        self.radius = np.where(self.radius > 0, self.radius, 1.0)
        self.rest_view, self.rest_screen = Xv, np.asarray(P, float)
        self._untanglers = None  # Garanzha untangling data, built on first need

    def bad(self, Xv: np.ndarray, U: np.ndarray, margin: float = REPAIR_MARGIN) -> tuple[np.ndarray, np.ndarray]:
        """Masks of tets and oriented surface triangles whose relative measure is at most ``margin``."""
        tets = signed_volumes(Xv, self.T) / self.wt <= margin
        oriented = self.wf != 0
        with np.errstate(divide="ignore", invalid="ignore"):
            tris = oriented & (signed_areas_2d(U, self.F) / np.where(oriented, self.wf, 1.0) <= margin)
        return tets, tris

    def run(self, Xv: np.ndarray, U: np.ndarray, stroke: np.ndarray, outline: np.ndarray, outline_reach: float = 0.0,
            compiled: bool = True, margin: float = REPAIR_MARGIN, max_sweeps: int = REPAIR_SWEEPS, untangle: bool = True, stop: Stop | None = None,
            effort: Effort = FULL) -> RepairResult:
        """Repair the elements of ``Xv (n, 3)`` (view positions) and ``U (n, 2)`` (screen
        positions of the same shape) below ``margin``; the boxes are around these positions.

        ``outline (n,) bool``: vertices on the outline, on the stroke; they move at most
        ``outline_reach`` pixels (0: they do not move). No surface vertex inside the stroke
        leaves it by more than ``outline_reach`` (the stroke grown by that much bounds them).
        ``untangle``: what the sweeps leave goes to Garanzha's untangling (False: left, for a
        caller with a cheaper way out). ``stop``: looked at between sweeps and untangling
        rounds; once set, :class:`~sketchex.example.stop.Stopped` is raised. ``effort``: the
        untangling's neighbourhoods, and whether to give up after sweeps that mend nothing
        (:class:`Effort`).
        """
        Xv = np.ascontiguousarray(Xv, float).copy()
        U = np.ascontiguousarray(U, float).copy()
        S = grown(np.asarray(stroke, float), outline_reach)
        kind = self.kind.copy()
        on = np.asarray(outline, bool) & (kind != 0)
        kind[on] = 3 if outline_reach > 0 else 0
        radius = np.where(kind == 3, np.minimum(self.radius, max(outline_reach, 0.0)), self.radius)
        bt, bf = self.bad(Xv, U, margin)
        queue = np.unique(np.concatenate([self.T[bt].ravel(), self.F[bf].ravel()])).astype(np.int64)
        queue = queue[kind[queue] != 0]
        home = np.where((kind == 2)[:, None], Xv, np.column_stack([U, np.zeros(len(U))]))
        p = Problem(kind, self.offset, self.scale, self.T, self.wt, *self.vt, self.F, self.wf, *self.vf, home, radius, S, int(max_sweeps), float(margin), float(REPAIR_TARGET),
                    flag_of(stop))
        sweep = _compiled_sweeps if compiled else repair_sweeps_reference
        sweeps, moves = sweep(Xv, U, p, queue, effort.give_up)
        at, af = self.bad(Xv, U, margin)
        hopeless = effort.give_up and at.sum() + af.sum() >= bt.sum() + bf.sum()
        for rings in effort.rings:
            if stop is not None:
                stop.check()
            if hopeless or not (compiled and untangle) or not (at.any() or af.any()) or (rings > UNTANGLE_RINGS[0] and not self.inverted(Xv, U)):
                break  # wider neighbourhoods only for what is still turned over
            # what single and joint moves leave: Garanzha's untangling of its neighbourhood
            # (outline vertices held), then the sweeps again from there; a wider
            # neighbourhood while elements are left. Kept only if it leaves fewer elements
            # turned over (then fewer below the margin): a neighbourhood that cannot be
            # untangled with its outline held can end worse than it began.
            Xn, Un = self._untangle(Xv, U, kind, at, af, rings, flag_of(stop), effort.untangle_rounds)
            queue = np.unique(np.concatenate([self.T[at].ravel(), self.F[af].ravel()])).astype(np.int64)
            queue = queue[kind[queue] != 0]
            s2, m2 = sweep(Xn, Un, p, queue)
            sweeps, moves = sweeps + s2, moves + m2
            bn, fn = self.bad(Xn, Un, margin)
            if self._defects(Xn, Un, bn, fn) < self._defects(Xv, U, at, af):
                Xv, U, at, af = Xn, Un, bn, fn
        if stop is not None:
            stop.check()
        return RepairResult(Xv, U, int(bt.sum()), int(bf.sum()), int(at.sum()), int(af.sum()), int(sweeps), int(moves))

    def _defects(self, Xv, U, bad_tets, bad_tris) -> tuple[int, int]:
        """(elements turned over or flat, elements below the margin): smaller is better."""
        t0, f0 = self.bad(Xv, U, 0.0)
        return int(t0.sum() + f0.sum()), int(bad_tets.sum() + bad_tris.sum())

    def inverted(self, Xv: np.ndarray, U: np.ndarray) -> bool:
        """Whether a tet or an oriented surface triangle is turned over (or flat)."""
        tets, tris = self.bad(Xv, U, 0.0)
        return bool(tets.any() or tris.any())

    def _untangle(self, Xv, U, kind, bad_tets, bad_tris, rings: int = 1, stop: np.ndarray = NEVER, max_rounds: int = UNTANGLE_MAX_ROUNDS):
        """Garanzha et al.'s untangling of the bad elements' neighbourhood (``rings`` tet rings),
        at most ``max_rounds`` rounds."""
        if self._untanglers is None:
            self._untanglers = (Untangler(self.T, self.rest_view), Untangler(self.F, self.rest_screen, ignore=self.wf == 0))
        tets, tris = self._untanglers
        n = len(Xv)
        free = np.zeros(n, bool)
        free[self.T[bad_tets].ravel()] = True
        free[self.F[bad_tris].ravel()] = True
        for _ in range(rings):
            free |= (tets.incT @ ((tets.inc @ free.astype(float)) > 0).astype(float)) > 0
        dof = np.zeros((n, 3), bool)
        dof[free & (kind == 2)] = True
        dof[free & (kind == 1), :2] = True
        if not dof.any():
            return Xv, U
        r = untangle_with_screen(Xv, tets, tris, dof, self.scale, self.offset, max_rounds=max_rounds, stop=stop)
        Xv = np.ascontiguousarray(r.X)
        U = U.copy()
        screen = kind != 2
        U[screen] = self.offset[screen] + self.scale[screen] * Xv[screen, :2]
        return Xv, U


# ----------------------------------------------------------------------------- reference


def _moved(v, kind, U, Xv, d) -> np.ndarray:
    """Vertex ``v``'s position (screen for kinds 1 and 3, view for kind 2) moved by ``d``."""
    return (Xv[v] if kind == 2 else U[v]) + d


def _placed(v, kind, U, Xv, off, scale, x) -> tuple[np.ndarray, np.ndarray]:
    """Copies of ``U``, ``Xv`` with vertex ``v`` at ``x``."""
    U, Xv = U.copy(), Xv.copy()
    if kind == 2:
        Xv[v] = x
    else:
        U[v] = x
        Xv[v, :2] = (x - off[v]) / scale[v]
    return U, Xv


def stroke_rows_reference(x0: np.ndarray, kv: int, h: float, S: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """The rows ``(normal, rhs)`` keeping a screen vertex inside the stroke (see
    ``_repair_kernels.stroke_rows``)."""
    A_, D = S, np.roll(S, -1, axis=0) - S
    L = np.einsum("ij,ij->i", D, D)
    t = np.clip(np.einsum("ij,ij->i", x0 - A_, D) / np.maximum(L, 1e-300), 0, 1)
    near = A_ + t[:, None] * D
    dist2 = np.sum((near - x0) ** 2, axis=1)
    cand = np.flatnonzero((dist2 < 4 * h * h) & (L > 0))
    if len(cand) > REPAIR_STROKE_ROWS:
        cand = np.sort(cand[np.argsort(dist2[cand], kind="mergesort")[:REPAIR_STROKE_ROWS]])
    B = np.roll(S, -1, axis=0)
    span = (S[:, 1] > x0[1]) != (B[:, 1] > x0[1])  # crossing number, as the kernel counts
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = S[:, 0] + (x0[1] - S[:, 1]) * (B[:, 0] - S[:, 0]) / (B[:, 1] - S[:, 1])
    inside = bool(np.sum(span & (x0[0] < xc)) % 2)
    touch = 1e-9 * h
    out = []
    for j in cand:
        if not (kv == 3 or inside or dist2[j] <= touch * touch):
            continue
        n = np.array([D[j, 1], -D[j, 0]]) / np.sqrt(L[j])
        gap = -float(n @ (x0 - A_[j]))
        if dist2[j] <= touch * touch:
            out.append((n, max(gap, touch)))
        elif gap > 0:
            out.append((n, REPAIR_STROKE_GAP_KEPT * gap))
        else:
            dd = np.sqrt(dist2[j])
            out.append(((near[j] - x0) / dd, REPAIR_STROKE_GAP_KEPT * dd))
    return out


def vertex_rows_reference(v, Xv, U, p: Problem):
    """The program of vertex ``v`` (see ``_repair_kernels.vertex_rows``): ``A, b, soft, k, worst``."""
    kind, off, scale, T, wt, vt_ptr, vt_idx, F, wf, vf_ptr, vf_idx, home, radius, S = p[:14]
    kv = int(kind[v])
    k = 3 if kv == 2 else 2
    h = radius[v]
    one = np.array([[0, 1, 2, 3]])

    def measures(d):
        Uc, Xc = _placed(v, kv, U, Xv, off, scale, _moved(v, kv, U, Xv, d))
        tets = vt_idx[vt_ptr[v] : vt_ptr[v + 1]]
        out = [signed_volumes(Xc[T[e]], one)[0] / wt[e] for e in tets]
        if kv != 2:
            out += [signed_areas_2d(Uc[F[e]], np.array([[0, 1, 2]]))[0] / wf[e] for e in vf_idx[vf_ptr[v] : vf_ptr[v + 1]] if wf[e] != 0.0]
        return np.array(out)

    q0 = measures(np.zeros(k))
    G = np.column_stack([(measures(h * np.eye(k)[j]) - q0) / h for j in range(k)]) if len(q0) else np.zeros((0, k))
    rows = [np.concatenate([-g, [1.0]]) for g in G]
    rhs = list(q0)
    soft = [True] * len(q0)
    x0 = _moved(v, kv, U, Xv, np.zeros(k))
    if kv != 2 and len(S) >= 3:
        for nrm, r in stroke_rows_reference(x0, kv, h, S):
            rows.append(np.concatenate([nrm, [0.0]]))
            rhs.append(r)
            soft.append(False)
    worst = float(q0.min()) if len(q0) else np.inf
    for j in range(k):
        e = np.zeros(k + 1)
        e[j] = 1.0
        reach = h if kv == 3 else 4 * h
        up, down = min(h, home[v, j] + reach - x0[j]), min(h, x0[j] - home[v, j] + reach)
        rows += [e, -e]
        rhs += [max(up, 1e-12 * h), max(down, 1e-12 * h)]
        soft += [False, False]
    return np.array(rows), np.array(rhs), np.array(soft), k, worst


def solve_lp_reference(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``max y[-1] s.t. A y <= b`` by SciPy's HiGHS (the reference of ``interior_point_lp``)."""
    c = np.zeros(A.shape[1])
    c[-1] = -1.0
    res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * A.shape[1], method="highs")
    if not res.success:
        raise RuntimeError(f"reference LP failed: {res.message}")
    return res.x


def _count_bad(Xv, U, p: Problem) -> int:
    T, wt, F, wf, margin = p.T, p.wt, p.F, p.wf, p.margin
    o = wf != 0
    return int(np.sum(signed_volumes(Xv, T) / wt <= margin) + np.sum(signed_areas_2d(U[:, :2], F)[o] / wf[o] <= margin))


def _star(v, p: Problem) -> list[int]:
    """Movable vertices of ``v``'s elements, in the kernel's order (tets, then triangles)."""
    kind, T, vt_ptr, vt_idx, F, vf_ptr, vf_idx = p.kind, p.T, p.vt_ptr, p.vt_idx, p.F, p.vf_ptr, p.vf_idx
    out = T[vt_idx[vt_ptr[v] : vt_ptr[v + 1]]].ravel().tolist()
    if kind[v] != 2:
        out += F[vf_idx[vf_ptr[v] : vf_ptr[v + 1]]].ravel().tolist()
    return [u for u in out if kind[u] != 0]


def _sweeps_reference(q, Xv, U, p: Problem):
    """Python twin of ``_repair_kernels._sweeps``."""
    kind, off, scale, max_sweeps, margin, target = p.kind, p.off, p.scale, p.max_sweeps, p.margin, p.target
    sweeps = moves = stale = 0
    best = _count_bad(Xv, U, p)
    while q and sweeps < max_sweeps and stale < REPAIR_STALL_SWEEPS and not p.stop[0]:
        sweeps += 1
        nq: list[int] = []
        for v in q:
            A, b, soft, k, worst = vertex_rows_reference(v, Xv, U, p)
            if worst > margin:
                continue
            y = solve_lp_reference(A, b)
            tstar = y[k]
            goal = min(target, 0.5 * tstar) if tstar > margin else tstar
            r1 = b - A[:, :k] @ y[:k]
            need = soft & (b < goal) & (r1 > b)
            lam = float(min(1.0, np.max((goal - b[need]) / (r1[need] - b[need]), initial=0.0)))
            if tstar > worst and (tstar > margin or sweeps > REPAIR_PATIENCE):
                U[:], Xv[:] = _placed(v, kind[v], U, Xv, off, scale, _moved(v, kind[v], U, Xv, lam * y[:k]))
                moves += 1
            if tstar <= margin:
                nq += [u for u in _star(v, p) if u not in nq]
        q = nq
        c = _count_bad(Xv, U, p)
        best, stale = (c, 0) if c < best else (best, stale + 1)
    return sweeps, moves


def cluster_rows_reference(cl, Xv, U, p: Problem, frac):
    """The joint program of the vertices ``cl`` (see ``_repair_kernels.cluster_step``):
    ``A, b, soft, columns, elements`` (elements: ``(tets, triangles)`` index lists)."""
    kind, off, scale, T, wt, vt_ptr, vt_idx, F, wf, vf_ptr, vf_idx, home, radius, S = p[:14]
    cols = np.cumsum([0] + [3 if kind[v] == 2 else 2 for v in cl])
    nv = int(cols[-1])
    tets = list(dict.fromkeys(e for v in cl for e in vt_idx[vt_ptr[v] : vt_ptr[v + 1]].tolist()))
    tris = list(dict.fromkeys(e for v in cl if kind[v] != 2 for e in vf_idx[vf_ptr[v] : vf_ptr[v + 1]].tolist() if wf[e] != 0.0))
    one = np.array([[0, 1, 2, 3]])
    rows, rhs, soft = [], [], []

    def measure(e, tet, Uc, Xc):
        return signed_volumes(Xc[T[e]], one)[0] / wt[e] if tet else signed_areas_2d(Uc[F[e]], np.array([[0, 1, 2]]))[0] / wf[e]

    for tet, elems in ((True, tets), (False, tris)):
        for e in elems:
            q0 = measure(e, tet, U, Xv)
            row = np.zeros(nv + 1)
            for a, v in enumerate(cl):
                if v not in (T[e] if tet else F[e]):
                    continue
                h = radius[v]
                for j in range(cols[a + 1] - cols[a]):
                    d = np.zeros(cols[a + 1] - cols[a])
                    d[j] = h
                    Uc, Xc = _placed(v, kind[v], U, Xv, off, scale, _moved(v, kind[v], U, Xv, d))
                    row[cols[a] + j] = -(measure(e, tet, Uc, Xc) - q0) / h
            row[nv] = 1.0
            rows.append(row)
            rhs.append(q0)
            soft.append(True)
    for a, v in enumerate(cl):
        k = cols[a + 1] - cols[a]
        h = frac * radius[v]
        x0 = _moved(v, kind[v], U, Xv, np.zeros(k))
        reach = radius[v] if kind[v] == 3 else 4 * radius[v]
        for j in range(k):
            e = np.zeros(nv + 1)
            e[cols[a] + j] = 1.0
            rows += [e, -e]
            rhs += [max(min(h, home[v, j] + reach - x0[j]), 1e-12 * h), max(min(h, x0[j] - home[v, j] + reach), 1e-12 * h)]
            soft += [False, False]
        if kind[v] != 2 and len(S) >= 3:
            for nrm, r in stroke_rows_reference(x0, kind[v], radius[v], S):
                row = np.zeros(nv + 1)
                row[cols[a] : cols[a] + 2] = nrm
                rows.append(row)
                rhs.append(r)
                soft.append(False)
    return np.array(rows), np.array(rhs), np.array(soft), cols, (tets, tris)


def _cluster_step_reference(cl, Xv, U, p: Problem, frac) -> bool:
    """Python twin of ``_repair_kernels.cluster_step``."""
    kind, off, scale, T, wt, F, wf, margin = p.kind, p.off, p.scale, p.T, p.wt, p.F, p.wf, p.margin
    A, b, soft, cols, (tets, tris) = cluster_rows_reference(cl, Xv, U, p, frac)
    worst = b[soft].min()
    if worst > margin:
        return False
    y = solve_lp_reference(A, b)
    if y[-1] <= worst:
        return False
    U2, X2 = U.copy(), Xv.copy()
    for a, v in enumerate(cl):
        U2, X2 = _placed(v, kind[v], U2, X2, off, scale, _moved(v, kind[v], U2, X2, y[cols[a] : cols[a + 1]]))
    q = np.concatenate([signed_volumes(X2, T[tets]) / wt[tets] if tets else np.zeros(0), signed_areas_2d(U2, F[tris]) / wf[tris] if tris else np.zeros(0)])
    if q.min() > worst and np.sum(q <= margin) <= np.sum(b[soft] <= margin):
        U[:], Xv[:] = U2, X2
        return True
    return False


def repair_sweeps_reference(Xv, U, p: Problem, queue, give_up: bool = False):
    """Python twin of ``_repair_kernels.repair_sweeps`` (same rules, SciPy's LP): sweeps,
    then rounds of joint moves each followed by sweeps (none with ``give_up`` when the sweeps
    leave at least as many bad elements as they found); the state with fewest bad elements."""
    kind, T, wt, F, wf = p.kind, p.T, p.wt, p.F, p.wf
    q = [int(v) for v in dict.fromkeys(queue.tolist()) if kind[v] != 0]
    best = _count_bad(Xv, U, p)
    bestX, bestU = Xv.copy(), U.copy()
    sweeps, moves = _sweeps_reference(q, Xv, U, p)
    rounds = 0 if give_up and _count_bad(Xv, U, p) >= best else REPAIR_CLUSTER_ROUNDS
    for _ in range(rounds):
        if p.stop[0]:
            break
        c = _count_bad(Xv, U, p)
        if c < best:
            best, bestX, bestU = c, Xv.copy(), U.copy()
        if c == 0:
            break
        q, joint = [], 0
        for tet in (True, False):
            for e in range(len(T) if tet else len(F)):
                if tet:
                    r = signed_volumes(Xv[T[e]], np.array([[0, 1, 2, 3]]))[0] / wt[e]
                elif wf[e] == 0.0:
                    continue
                else:
                    r = signed_areas_2d(U[F[e]], np.array([[0, 1, 2]]))[0] / wf[e]
                if r > p.margin:
                    continue
                cl = [int(v) for v in (T[e] if tet else F[e]) if kind[v] != 0]
                if not cl:
                    continue
                for frac in (1.0, 0.3, 0.1):
                    if _cluster_step_reference(cl, Xv, U, p, frac):
                        joint += 1
                        q += [v for v in cl if v not in q]
                        break
        if joint == 0:
            break
        s2, m2 = _sweeps_reference(q, Xv, U, p)
        sweeps, moves = sweeps + s2, moves + joint + m2
    if _count_bad(Xv, U, p) > best:
        Xv[:], U[:] = bestX, bestU
    return sweeps, moves
