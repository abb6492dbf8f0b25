"""Igarashi, Moscovich, Hughes 2005 two-step as-rigid-as-possible 2D deformation (paper 2.5).

``Arap2D(P, F, handles)`` factors both quadratic systems once; ``solve(q)`` maps handle
positions to the deformed mesh. ``iterations > 0`` continues from Igarashi's result with
local/global ARAP iterations (step 2a + 2b repeated, same factorization), which removes
the folds the two-step method leaves under large handle moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ...sparse import Factor
from ...tolerances import EDGE_ON_REL_AREA
from . import _arap2d_kernels as kernels
from .contour import count_folds, folded, signed_areas_2d  # noqa: F401  (folds are the contour module's)

FLIP_SHRINK = 0.9  # a refine step goes this fraction of the way to the first triangle flip


@dataclass(frozen=True)
class Arap2DResult:
    """U : (n, 2) deformed positions; U1 : (n, 2) after step 1 (scale-free construction);
    folds_step1, folds : folded triangles after step 1 and at the end;
    iterations : local/global iterations run after step 2."""

    U: np.ndarray
    U1: np.ndarray
    folds_step1: int
    folds: int
    iterations: int


def _triangle_frames(P: np.ndarray, F: np.ndarray):
    """Local coordinates (x, y) of each triangle's third vertex in the frame of the opposite edge.

    Orderings (i, j, k) = (0, 1, 2), (1, 2, 0), (2, 0, 1): v_k = v_i + x d + y R90 d with
    d = v_j - v_i and R90 (a, b) = (b, -a).
    """
    out = []
    for o in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        i, j, k = F[:, o[0]], F[:, o[1]], F[:, o[2]]
        d = P[j] - P[i]
        w = P[k] - P[i]
        dd = np.einsum("ij,ij->i", d, d)
        ok = dd > 0
        dd = np.where(ok, dd, 1.0)
        x = np.einsum("ij,ij->i", w, d) / dd
        r = np.column_stack([d[:, 1], -d[:, 0]])
        y = np.einsum("ij,ij->i", w, r) / dd
        out.append((i, j, k, x, y, ok))
    return out


class Arap2D:
    """Two-step ARAP on the 2D mesh ``(P, F)`` with ``handles`` fixed.

    Parameters
    ----------
    P : (n, 2) float, rest positions (vertices not used by F are carried along unchanged)
    F : (f, 3) int
    handles : (k,) int, constrained vertices; at least two per connected piece is expected,
        pieces without handles stay at rest.
    """

    def __init__(self, P: np.ndarray, F: np.ndarray, handles: np.ndarray):
        P = np.asarray(P, float)
        F = np.asarray(F, np.int64)
        n = len(P)
        self.P, self.F, self.n = P, F, n
        used = np.zeros(n, bool)
        used[F.ravel()] = True
        fixed = np.zeros(n, bool)
        fixed[np.asarray(handles, np.int64)] = True
        # vertices of pieces that contain no handle keep their rest position

        adj = sp.coo_matrix((np.ones(3 * len(F)), (F.ravel(), F[:, [1, 2, 0]].ravel())), shape=(n, n))
        ncomp, comp = connected_components(adj, directed=False)
        has_handle = np.bincount(comp[fixed], minlength=ncomp) > 0
        self.pinned_rest = ~fixed & (~used | ~has_handle[comp])
        fixed |= self.pinned_rest
        self.handles = np.asarray(handles, np.int64)
        self.fixed = fixed
        self.free = np.flatnonzero(~fixed)
        self.fixed_idx = np.flatnonzero(fixed)
        Pu = P[used] if used.any() else P
        diag = float(np.linalg.norm(Pu.max(0) - Pu.min(0))) if n else 1.0  # of the mesh's own points
        self.eps_area = EDGE_ON_REL_AREA * diag**2
        self.rest_area = signed_areas_2d(P, F)

        # Step 1: E1 = |A1 v|^2 over stacked coordinates v = [x_0..x_{n-1}, y_0..y_{n-1}].
        rows, cols, vals = [], [], []
        r = 0
        for i, j, k, x, y, ok in _triangle_frames(P, F):
            m = len(i)
            ridx = r + np.arange(m)
            w = ok.astype(float)
            # e_x = (1-x) vi_x + x vj_x + y (vj_y - vi_y) - vk_x
            for c_, v_ in ((i, (1 - x) * w), (j, x * w), (j + n, y * w), (i + n, -y * w), (k, -w)):
                rows.append(ridx), cols.append(c_), vals.append(v_)
            # e_y = (1-x) vi_y + x vj_y - y (vj_x - vi_x) - vk_y
            ridy = ridx + m
            for c_, v_ in ((i + n, (1 - x) * w), (j + n, x * w), (j, -y * w), (i, y * w), (k + n, -w)):
                rows.append(ridy), cols.append(c_), vals.append(v_)
            r += 2 * m
        A1 = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r, 2 * n))
        G = (A1.T @ A1).tocsr()
        free2 = np.concatenate([self.free, self.free + n])
        fix2 = np.concatenate([self.fixed_idx, self.fixed_idx + n])
        self._free2, self._fix2 = free2, fix2
        self._G1_uq = G[free2][:, fix2].tocsr()
        self._G1 = Factor(G[free2][:, free2])

        # Step 2b: E2 = sum over triangle edges |(v_j - v_i) - (f_j - f_i)|^2, x and y decouple.
        ei = F[:, [0, 1, 2]].ravel()
        ej = F[:, [1, 2, 0]].ravel()
        ne = len(ei)
        D = sp.csr_matrix((np.concatenate([-np.ones(ne), np.ones(ne)]), (np.tile(np.arange(ne), 2), np.concatenate([ei, ej]))), shape=(ne, n))
        self._D = D
        L = (D.T @ D).tocsr()
        self._L_uq = L[self.free][:, self.fixed_idx].tocsr()
        self._L = Factor(L[self.free][:, self.free])
        self._L.triangular()  # the compiled refine's solves read these: per-view work, done here
        self._Dt_free = D.T.tocsr()[self.free]
        self._Dt_free.sort_indices()
        Dt = self._Dt_free
        self._Dt_arrays = (Dt.indptr.astype(np.int64), Dt.indices.astype(np.int64), Dt.data)  # for _arap2d_kernels.arap2d_refine
        self._R = np.ascontiguousarray(P[F])  # rest triangles (f, 3, 2)
        self._oriented = np.abs(self.rest_area) > self.eps_area  # triangles refine keeps oriented

    # ------------------------------------------------------------------ steps
    def _step1(self, Q: np.ndarray) -> np.ndarray:
        n = self.n
        q2 = np.concatenate([Q[self.fixed_idx, 0], Q[self.fixed_idx, 1]])
        u = self._G1.solve(-(self._G1_uq @ q2)) if len(self.free) else np.zeros(0)
        V = np.zeros(2 * n)
        V[self._fix2] = q2
        V[self._free2] = u
        return np.column_stack([V[:n], V[n:]])

    def _fit_triangles(self, U: np.ndarray) -> np.ndarray:
        """Step 2a: rest triangles fitted to ``U`` by rotation + translation; ``(f, 3, 2)``."""
        R = self.P[self.F]
        X = U[self.F]
        rc, xc = R.mean(1, keepdims=True), X.mean(1, keepdims=True)
        r, x = R - rc, X - xc
        # best rotation angle: atan2(sum r x x_cross, sum r . x)
        s = np.sum(r[..., 0] * x[..., 1] - r[..., 1] * x[..., 0], axis=1)
        c = np.sum(r[..., 0] * x[..., 0] + r[..., 1] * x[..., 1], axis=1)
        nrm = np.hypot(s, c)
        cos = np.where(nrm > 0, c / np.where(nrm > 0, nrm, 1), 1.0)
        sin = np.where(nrm > 0, s / np.where(nrm > 0, nrm, 1), 0.0)
        fx = cos[:, None] * r[..., 0] - sin[:, None] * r[..., 1]
        fy = sin[:, None] * r[..., 0] + cos[:, None] * r[..., 1]
        return np.stack([fx, fy], -1) + xc

    def _step2(self, Ffit: np.ndarray, Q: np.ndarray) -> np.ndarray:
        # edge targets (f_j - f_i), ordered as the rows of D
        fi = Ffit[:, [0, 1, 2]].reshape(-1, 2)
        fj = Ffit[:, [1, 2, 0]].reshape(-1, 2)
        return self._solve_edges(fj - fi, Q)

    def _solve_edges(self, target: np.ndarray, Q: np.ndarray, fixed_rhs: np.ndarray | None = None) -> np.ndarray:
        """Step 2b: positions whose triangle edges best match ``target (3 f, 2)``.

        ``fixed_rhs`` is ``L_uq @ Q[fixed]``, passed in when it is reused over iterations."""
        U = Q.copy()
        if len(self.free):
            rhs = self._Dt_free @ target - (self._L_uq @ Q[self.fixed_idx] if fixed_rhs is None else fixed_rhs)
            U[self.free] = self._L.solve(rhs)
        return U

    def solve(self, Q: np.ndarray, iterations: int = 0, tol: float = 1e-6) -> Arap2DResult:
        """Deform with handle positions taken from ``Q (n, 2)`` (only rows of handles are read;
        other fixed rows stay at rest).

        ``iterations`` extra local/global steps run after the two-step result while any
        triangle is folded or the largest vertex move exceeds ``tol`` times the mesh size.
        """
        Qf = self.P.copy()
        Qf[self.handles] = np.asarray(Q, float)[self.handles]
        U1 = self._step1(Qf)
        folds1 = count_folds(U1, self.F, self.rest_area, self.eps_area)
        U = self._step2(self._fit_triangles(U1), Qf)
        size = max(float(np.linalg.norm(self.P.max(0) - self.P.min(0))), 1e-300)
        it = 0
        while it < iterations:
            folds = count_folds(U, self.F, self.rest_area, self.eps_area)
            Unew = self._step2(self._fit_triangles(U), Qf)
            it += 1
            move = float(np.abs(Unew - U).max())
            U = Unew
            if folds == 0 and move < tol * size:
                break
        return Arap2DResult(U=U, U1=U1, folds_step1=folds1, folds=count_folds(U, self.F, self.rest_area, self.eps_area), iterations=it)

    def refine(self, U0: np.ndarray, Q: np.ndarray, iterations: int = 200, tol: float = 1e-5, compiled: bool = True) -> Arap2DResult:
        """Local/global ARAP iterations from ``U0`` that never fold a triangle that is not folded.

        Each global step is taken only as far as keeps every correctly oriented triangle
        correctly oriented (the largest safe step along the update, from the quadratic
        signed area in the step length, Smith and Schaefer 2015), so a fold-free start stays
        fold-free while the ARAP energy decreases. ``compiled``: the whole loop in one
        compiled call (``_arap2d_kernels.arap2d_refine``); False: the numpy reference loop.
        """
        Qf = self.P.copy()
        Qf[self.handles] = np.asarray(Q, float)[self.handles]
        U = np.asarray(U0, float).copy()
        U[self.fixed_idx] = Qf[self.fixed_idx]
        size = max(float(np.linalg.norm(self.P.max(0) - self.P.min(0))), 1e-300)
        oriented, sign = self._oriented, np.sign(self.rest_area)
        fixed_rhs = self._L_uq @ Qf[self.fixed_idx]
        R = self._R
        if compiled:
            it = kernels.arap2d_refine(R, U, self.F, self.free, *self._Dt_arrays, np.ascontiguousarray(fixed_rhs), *self._L.triangular(), oriented, sign, iterations, tol * size, FLIP_SHRINK)
        else:
            it = 0
            edge_t = np.empty((3 * len(self.F), 2))
            for it in range(1, iterations + 1):
                kernels.arap2d_edge_targets(R, U, self.F, edge_t)
                target = self._solve_edges(edge_t, Qf, fixed_rhs)
                d = target - U
                good = oriented & (np.sign(signed_areas_2d(U, self.F)) == sign)
                alpha = kernels.flip_safe_step(U, d, self.F, good, FLIP_SHRINK)
                U = U + alpha * d
                if alpha * float(np.abs(d).max()) < tol * size:
                    break
        U0 = np.asarray(U0, float)
        return Arap2DResult(U=U, U1=U0, folds_step1=count_folds(U0, self.F, self.rest_area, self.eps_area), folds=count_folds(U, self.F, self.rest_area, self.eps_area), iterations=it)


def triangle_flip_steps(U: np.ndarray, d: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per triangle of ``F``, the smallest ``t > 0`` where ``U + t d`` makes it edge-on (inf if never)."""
    if len(F) == 0:
        return np.zeros(0)
    e1, e2 = U[F[:, 1]] - U[F[:, 0]], U[F[:, 2]] - U[F[:, 0]]
    f1, f2 = d[F[:, 1]] - d[F[:, 0]], d[F[:, 2]] - d[F[:, 0]]

    def cr(a, b):
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

    a = cr(f1, f2)
    b = cr(e1, f2) + cr(f1, e2)
    c = cr(e1, e2)
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4 * a * c
        sq = np.sqrt(np.maximum(disc, 0))
        # numerically stable roots of a t^2 + b t + c
        qq = -0.5 * (b + np.copysign(sq, b))
        r1 = np.where(qq != 0, c / qq, np.inf)
        r2 = np.where(a != 0, qq / a, np.inf)
        lin = np.where((np.abs(a) <= 1e-300) & (b != 0), -c / b, np.inf)
    roots = np.stack([np.where(disc >= 0, r1, np.inf), np.where(disc >= 0, r2, np.inf), lin])
    return np.where(roots > 0, roots, np.inf).min(axis=0)
