"""The picture-plane map: a bijection of the outline's region onto the stroke's region.

The projected surface of a real mesh overlaps itself many times (front and back, folds,
parts in front of parts), so it is no 2D mesh to deform. The region inside its visible
outline is: ``PictureMap`` meshes it once per view (a conforming Delaunay triangulation
with a lattice inside, :func:`triangulate_polygon`), factors Igarashi's two-step ARAP on
it with the outline as handles (:class:`~sketchex.example.shared.arap2d.Arap2D`), and records where every
mesh vertex lies in it (triangle and barycentric coordinates). Per stroke the outline's
nodes move onto the stroke, the planar mesh follows without folding (two-step ARAP,
untangling where it folds, flip-safe local/global ARAP), and every vertex -- front,
back, hidden, interior -- is carried by the same piecewise-linear map. Points that
coincide on screen move together, what is inside the outline stays inside the stroke, and
the outline itself lands on the stroke: one mechanism whatever the number of contour loops.
"""

from __future__ import annotations

from dataclasses import dataclass

import matplotlib.tri as mtri
import numpy as np
import scipy.sparse as sp
import shapely
from scipy.spatial import Delaunay, cKDTree

from ...polygon import polygon_area, roll1
from ...sparse import Factor
from ...tolerances import EDGE_ON_REL_AREA, REPAIR_MARGIN, REPAIR_RADIUS
from ..shared.arap2d import Arap2D, count_folds
from ..shared.contour import signed_areas_2d
from ._repair_kernels import repair_sweeps
from .repair import triangles_problem
from .untangle import Untangler

LATTICE_CLEARANCE = 0.6  # lattice points closer than this many spacings to the outline are dropped
CONFORM_ROUNDS = 60  # rounds of splitting outline edges missing from the Delaunay triangulation


def _resample(B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Points along the closed polygon ``B`` at most ``h`` apart; ``source[i]`` is the index in
    ``B`` of an input point, -1 for inserted ones."""
    A, C = B, roll1(B, -1)
    k = np.maximum(1, np.ceil(np.linalg.norm(C - A, axis=1) / h).astype(np.int64))
    e = np.repeat(np.arange(len(B)), k)
    t = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)) / k[e]
    return A[e] + t[:, None] * (C[e] - A[e]), np.where(t == 0, e, -1)


def _edge_keys(S: np.ndarray, n: int) -> np.ndarray:
    E = np.sort(np.concatenate([S[:, [0, 1]], S[:, [1, 2]], S[:, [2, 0]]]), axis=1)
    return E[:, 0] * n + E[:, 1]


def _split_chords(Q: np.ndarray, T: np.ndarray, nb: int) -> tuple[np.ndarray, np.ndarray]:
    """Split every interior edge joining two outline nodes at its midpoint.

    Such an edge (a chord) or a triangle with three outline nodes cannot follow a stroke
    that is concave between its ends; after the split every triangle has an inside node.
    Chords are split a batch at a time, no two in one triangle.
    """
    Q = np.asarray(Q, float)
    for _ in range(8):
        n = len(Q)
        E = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
        tri = np.tile(np.arange(len(T)), 3)
        key = np.sort(E, axis=1) @ np.array([n, 1])
        inverse = np.unique(key, return_inverse=True)[1].ravel()
        shared = np.bincount(inverse)[inverse] == 2
        chord = np.flatnonzero(shared & (E < nb).all(axis=1))
        if len(chord) == 0:
            break
        taken = np.zeros(len(T), bool)
        new_T, new_Q, dead = [], [], []
        order = np.argsort(key)
        for h in chord:
            if taken[tri[h]]:
                continue
            # the other half-edge of this chord
            k = key[h]
            lo, hi = np.searchsorted(key[order], [k, k + 1])
            pair = [int(x) for x in order[lo:hi] if x != h]
            if not pair or taken[tri[pair[0]]]:
                continue
            a, b = E[h]
            m = n + len(new_Q)
            new_Q.append(0.5 * (Q[a] + Q[b]))
            for t in (tri[h], tri[pair[0]]):
                taken[t] = True
                dead.append(t)
                x, y, z = T[t]
                # keep the orientation: rotate so the chord is (x, y), then (x, m, z), (m, y, z)
                while {x, y} != {a, b}:
                    x, y, z = y, z, x
                new_T += [[x, m, z], [m, y, z]]
        keep = np.ones(len(T), bool)
        keep[dead] = False
        T = np.concatenate([T[keep], np.array(new_T, np.int64).reshape(-1, 3)])
        Q = np.concatenate([Q, np.array(new_Q).reshape(-1, 2)])
    return Q, T


def triangulate_polygon(B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """A triangulation of the simple polygon ``B (b, 2)`` with elements about ``h`` across.

    Returns ``Q (p, 2)`` nodes, the first ``nb`` on the polygon in its order; ``T (t, 3)``
    triangles, positively oriented; ``nb``; ``source (nb,)``: index in ``B`` of each
    outline node (-1 for nodes inserted on an edge). Every point of ``B`` is a node; the
    outline is resampled to spacing ``h``, a triangular lattice fills the inside, outline
    edges missing from the Delaunay triangulation are split until it conforms (Delaunay
    refinement's segment recovery), and chords are split (:func:`_split_chords`).
    """

    B = np.asarray(B, float)
    if polygon_area(B) < 0:
        raise ValueError("triangulate_polygon: the polygon must have positive area")
    Bs, source = _resample(B, h)
    poly = shapely.Polygon(B)
    lo, hi = B.min(0), B.max(0)
    xs = np.arange(lo[0], hi[0] + h, h)
    ys = np.arange(lo[1], hi[1] + h, h * np.sqrt(3) / 2)
    X, Y = np.meshgrid(xs, ys)
    X = X + (np.arange(len(ys))[:, None] % 2) * (h / 2)
    L = np.column_stack([X.ravel(), Y.ravel()])
    L = L[shapely.contains_xy(poly, L[:, 0], L[:, 1])]
    if len(L):
        L = L[shapely.distance(poly.exterior, shapely.points(L)) > LATTICE_CLEARANCE * h]
    span = float(max(hi - lo)) or 1.0
    far = np.array([[lo[0] - 10 * span, lo[1] - 10 * span], [hi[0] + 10 * span, lo[1] - 10 * span],
                    [hi[0] + 10 * span, hi[1] + 10 * span], [lo[0] - 10 * span, hi[1] + 10 * span]])
    for _ in range(CONFORM_ROUNDS):
        nb = len(Bs)
        if nb > 20 * len(B) + 2000:
            break  # splitting does not converge: two outline points closer than round-off
        pts = np.concatenate([Bs, L, far])  # far corners keep the outline off the convex hull
        S = Delaunay(pts).simplices
        present = np.isin(np.sort(np.column_stack([np.arange(nb), (np.arange(nb) + 1) % nb]), axis=1) @ np.array([len(pts), 1]), _edge_keys(S, len(pts)))
        if present.all():
            break
        miss = np.flatnonzero(~present)
        a, b = Bs[miss], Bs[(miss + 1) % nb]
        if len(L):  # lattice points in a missing edge's diametral circle are in its way
            tree = cKDTree(L)
            drop = np.zeros(len(L), bool)
            for c, r in zip(0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1)):
                drop[tree.query_ball_point(c, r * (1 + 1e-9))] = True
            L = L[~drop]
        ins = np.zeros(nb, np.int64)
        ins[miss] = 1
        pos = np.arange(nb) + np.concatenate([[0], np.cumsum(ins)[:-1]])
        Bn = np.empty((nb + len(miss), 2))
        Bn[pos] = Bs
        Bn[pos[miss] + 1] = 0.5 * (a + b)
        sn = np.full(nb + len(miss), -1)
        sn[pos] = source
        Bs, source = Bn, sn
    else:
        raise ValueError(f"triangulate_polygon: the outline did not conform after {CONFORM_ROUNDS} rounds (a gap narrower than round-off?)")
    S = S[(S < len(Bs) + len(L)).all(axis=1)]
    c = pts[S].mean(axis=1)
    S = S[shapely.contains_xy(poly, c[:, 0], c[:, 1])]
    Q = pts[: len(Bs) + len(L)]
    area = signed_areas_2d(Q, S)
    S[area < 0] = S[area < 0][:, [0, 2, 1]]
    S = S[np.abs(area) > 0]
    Q, S = _split_chords(Q, S, nb)
    used = np.zeros(len(Q), bool)
    used[S.ravel()] = True
    if not used[:nb].all():
        raise ValueError("triangulate_polygon: an outline node lost its triangles")
    keep = np.flatnonzero(used)  # lattice points in no kept triangle (outside, on round-off)
    remap = np.full(len(Q), -1)
    remap[keep] = np.arange(len(keep))
    return Q[keep], remap[S], nb, source


@dataclass(frozen=True)
class PlanarResult:
    """U : (p, 2) node positions; folds : folded planar triangles (0: the map is a bijection);
    iterations : flip-safe ARAP iterations; untangled : folds removed by untangling."""

    U: np.ndarray
    folds: int
    iterations: int
    untangled: int


class PictureMap:
    """The outline's region, meshed and factored once per view; see module docstring.

    Parameters
    ----------
    outline : (b, 2) float, the visible outline's points (positive area; the first node is its first point)
    points : (n, 2) float, the points to carry (every mesh vertex's window position)
    active : (n,) bool, points to carry (vertices no tet uses keep their position)
    nodes : about how many nodes the planar mesh has
    """

    def __init__(self, outline: np.ndarray, points: np.ndarray, active: np.ndarray, nodes: int = 1500):
        outline = np.asarray(outline, float)
        self.outline = outline
        points = np.asarray(points, float)
        h = float(np.sqrt(abs(polygon_area(outline)) / max(nodes, 1)))
        self.Q, self.T, self.nb, self.source = triangulate_polygon(outline, h)
        self.arap = Arap2D(self.Q, self.T, np.arange(self.nb))
        self._tutte = None
        self._sweep_data = None  # radii for the max-min untangling, on first need
        self._untangler = None
        self.active = np.asarray(active, bool)
        self.tri, self.bary = self._locate(points)
        # points on an outline node are that node exactly (pinned to the stroke)
        at = np.full(len(points), -1)
        sel = np.flatnonzero(self.active)
        d, j = cKDTree(self.Q[: self.nb]).query(points[sel])
        diag = float(np.linalg.norm(outline.max(0) - outline.min(0))) or 1.0
        on = d <= 1e-9 * diag
        at[sel[on]] = j[on]
        self.node = at  # (n,) outline node a point sits on, -1 for none

    @property
    def outline_edge(self) -> np.ndarray:
        """``(nb,)``: the outline edge (index of its first point) each outline node's edge to the
        next node lies on."""
        return np.maximum.accumulate(np.where(self.source >= 0, self.source, -1))

    @property
    def pinned(self) -> np.ndarray:
        """``(n,) bool``: points on the outline (they go where the fit puts their node)."""
        return self.node >= 0

    def _locate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tri = np.zeros(len(X), np.int64)
        bary = np.zeros((len(X), 3))
        sel = np.flatnonzero(self.active)
        if len(sel) == 0:
            return tri, bary
        finder = mtri.Triangulation(self.Q[:, 0], self.Q[:, 1], self.T).get_trifinder()
        t = np.asarray(finder(X[sel, 0], X[sel, 1]), np.int64)
        miss = t < 0
        if miss.any():  # on the outline to round-off, or just outside it: the nearest triangle
            cen = self.Q[self.T].mean(axis=1)
            near = cKDTree(cen).query(X[sel[miss]], k=min(8, len(cen)))[1].reshape(int(miss.sum()), -1)
            t[miss] = near[:, 0]
        a, b, c = (self.Q[self.T[t, i]] for i in range(3))
        v0, v1, v2 = b - a, c - a, X[sel] - a
        den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        l1 = (v2[:, 0] * v1[:, 1] - v2[:, 1] * v1[:, 0]) / den
        l2 = (v0[:, 0] * v2[:, 1] - v0[:, 1] * v2[:, 0]) / den
        lam = np.column_stack([1 - l1 - l2, l1, l2])
        if miss.any():  # clamp to the triangle (the point is outside by round-off)
            lam[miss] = np.clip(lam[miss], 0, None)
            lam[miss] /= lam[miss].sum(axis=1, keepdims=True)
        tri[sel], bary[sel] = t, lam
        return tri, bary

    @property
    def untangler(self):
        if self._untangler is None:
            self._untangler = Untangler(self.T, self.Q)
        return self._untangler

    def tutte(self, targets: np.ndarray) -> np.ndarray:
        """Tutte's embedding: every inside node at the mean of its neighbours, the outline at
        ``targets``. A bijection when the targets are in convex position (Floater 2003: the
        mesh has no chord), the start where two-step ARAP folds."""
        nb, n = self.nb, len(self.Q)
        if self._tutte is None:
            E = np.concatenate([self.T[:, [0, 1]], self.T[:, [1, 2]], self.T[:, [2, 0]]])
            W = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
            W = ((W + W.T) > 0).astype(float)
            L = (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()
            self._tutte = (Factor(L[nb:][:, nb:]), L[nb:][:, :nb].tocsr())
        factor, Lib = self._tutte
        U = self.Q.copy()
        U[:nb] = targets
        if n > nb:
            U[nb:] = factor.solve(-(Lib @ U[:nb]))
        return U

    def solve(self, targets: np.ndarray, iterations: int = 200, tol: float = 1e-5) -> PlanarResult:
        """Planar node positions with the outline nodes at ``targets (nb, 2)``.

        Igarashi's two-step result, or Tutte's embedding where that folds less (none for a
        convex stroke), untangled where it still folds (inside nodes only), then local/global
        ARAP iterations that never fold a triangle: a fold-free result is a bijection of the
        outline's region onto the polygon of the targets.
        """
        Qt = self.Q.copy()
        Qt[: self.nb] = targets
        r = self.arap.solve(Qt)
        U, untangled, folds = r.U, 0, r.folds
        if folds:
            Ut = self.tutte(targets)
            ft = self.folds(Ut)
            if ft < folds:
                U, folds = Ut, ft
        if folds:
            U = self._untangle(U, targets)
            after = self.folds(U)
            if after:  # what the max-min sweeps leave: Garanzha's untangling
                movable = np.zeros(len(self.Q), bool)
                movable[self.nb :] = True
                ut = self.untangler.run(U, movable, rings=2)
                if ut.after:
                    ut = self.untangler.run(ut.X, movable, rings=10**6)
                U, after = ut.X, self.folds(ut.X)
            untangled = folds - after
        r = self.arap.refine(U, Qt, iterations=iterations, tol=tol)
        return PlanarResult(r.U, r.folds, r.iterations, untangled)

    def _untangle(self, U: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Inside nodes of folded planar triangles moved by the repair's max-min sweeps
        (:func:`sketchex.example.improved._repair_kernels.repair_sweeps` on triangles alone), in the targets' polygon."""
        n = len(self.Q)
        if self._sweep_data is None:
            E = np.concatenate([self.T[:, [0, 1]], self.T[:, [1, 2]], self.T[:, [2, 0]]])
            L = np.linalg.norm(self.Q[E[:, 0]] - self.Q[E[:, 1]], axis=1)
            count = np.maximum(np.bincount(E.ravel(), minlength=n), 1)
            self._sweep_data = REPAIR_RADIUS * np.bincount(E.ravel(), np.repeat(L, 2), minlength=n) / count
        radius = self._sweep_data
        kind = np.ones(n, np.int64)
        kind[: self.nb] = 0  # the outline stays where the fit put it
        U = np.ascontiguousarray(U, float).copy()
        Xv = np.column_stack([U, np.zeros(n)])  # no tets: view positions are the screen's
        wf = self.arap.rest_area.copy()
        wf[np.abs(wf) <= self.arap.eps_area] = 0.0
        S = np.ascontiguousarray(targets if polygon_area(targets) > 0 else targets[::-1])
        rel = signed_areas_2d(U, self.T) / np.where(wf != 0, wf, 1.0)
        queue = np.unique(self.T[(wf != 0) & (rel <= REPAIR_MARGIN)])
        queue = queue[kind[queue] != 0].astype(np.int64)
        home = np.column_stack([U, np.zeros(n)])
        repair_sweeps(Xv, U, triangles_problem(kind, self.T, wf, home, np.maximum(radius, 1e-12), S), queue, False)
        return U

    def carry(self, U: np.ndarray, rest: np.ndarray) -> np.ndarray:
        """Every point carried by the map with node positions ``U (p, 2)``; inactive points
        keep their ``rest (n, 2)`` position, points on outline nodes take the node's."""
        out = np.asarray(rest, float).copy()
        sel = np.flatnonzero(self.active)
        out[sel] = np.einsum("ki,kij->kj", self.bary[sel], U[self.T[self.tri[sel]]])
        on = self.node >= 0
        out[on] = U[self.node[on]]
        return out

    def folds(self, U: np.ndarray) -> int:
        return count_folds(U, self.T, self.arap.rest_area, EDGE_ON_REL_AREA * float(np.ptp(self.Q, axis=0).max()) ** 2)
