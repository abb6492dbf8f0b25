"""Interior tet vertices with the surface fixed (paper 2.6), for the paper's method.

``MassSpring``: the paper's springs on every tet edge, rest length = input edge length,
``E = sum_e (|x_i - x_j| - l_e)^2``; local step projects each spring to its rest length,
global step solves the edge-graph Laplacian (Liu et al. 2013's fast mass-spring scheme),
factored once and reused for every stroke. (The improved method carries interior vertices
with the picture-plane map instead, see :mod:`sketchex.example.improved.planar`.)

Convergence: the largest vertex move of one iteration, relative to the mesh diagonal, is
the residual; iterations stop when it falls below ``tol``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ...mesh import signed_volumes, tet_orientation
from ...sparse import Factor


@dataclass(frozen=True)
class InteriorResult:
    """X : (n, 3) positions; iterations; residual (last relative move); converged;
    inverted, flat : tets turned over and tets flattened (see ``tet_orientation``);
    X_init : (n, 3) start of the iterations."""

    X: np.ndarray
    X_init: np.ndarray
    iterations: int
    residual: float
    converged: bool
    inverted: int
    flat: int = 0

    @staticmethod
    def of(X, X_init, T, rest_volumes, iterations=0, residual=0.0, converged=True) -> "InteriorResult":
        inv, flat = tet_orientation(X, T, rest_volumes)
        return InteriorResult(X, X_init, iterations, residual, converged, int(inv.sum()), int(flat.sum()))


def _incidence(E: np.ndarray, n: int) -> sp.csr_matrix:
    ne = len(E)
    return sp.csr_matrix((np.concatenate([np.ones(ne), -np.ones(ne)]), (np.tile(np.arange(ne), 2), np.concatenate([E[:, 0], E[:, 1]]))), shape=(ne, n))


class _LaplacianSolve:
    """``D^T D`` restricted to free vertices, factored once; ``solve(rhs_edges, X)``."""

    def __init__(self, D: sp.csr_matrix, fixed: np.ndarray, n: int):
        mask = np.zeros(n, bool)
        mask[fixed] = True
        self.free = np.flatnonzero(~mask)
        self.fixed = np.flatnonzero(mask)
        L = (D.T @ D).tocsr()
        self.L_fc = L[self.free][:, self.fixed].tocsr()
        self.factor = Factor(L[self.free][:, self.free])
        self.Dt_free = D.T.tocsr()[self.free]

    def solve(self, edge_targets: np.ndarray | None, X: np.ndarray) -> np.ndarray:
        """Minimise ``|D x - targets|^2`` over free rows of ``x`` (fixed rows from ``X``)."""
        rhs = -(self.L_fc @ X[self.fixed])
        if edge_targets is not None:
            rhs = rhs + self.Dt_free @ edge_targets
        out = X.copy()
        if len(self.free):
            out[self.free] = self.factor.solve(rhs)
        return out


class MassSpring:
    """The paper's mass-spring relaxation; see module docstring."""

    def __init__(self, V: np.ndarray, T: np.ndarray, E: np.ndarray, fixed: np.ndarray):
        self.V, self.T, self.E = np.asarray(V, float), T, E
        self.rest_volumes = signed_volumes(self.V, T)
        self.D = _incidence(E, len(V))
        self.rest = np.linalg.norm(self.D @ self.V, axis=1)
        self.lap = _LaplacianSolve(self.D, fixed, len(V))

    def solve(self, X_surface: np.ndarray, tol: float = 1e-6, max_iter: int = 2000) -> InteriorResult:
        """``X_surface (n, 3)``: positions whose fixed rows are used; free rows start at rest."""
        X = self.V.copy()
        X[self.lap.fixed] = X_surface[self.lap.fixed]
        X0 = X.copy()
        diag = max(float(np.linalg.norm(self.V.max(0) - self.V.min(0))), 1e-300)
        it, res = 0, np.inf
        if len(self.lap.free):
            for it in range(1, max_iter + 1):
                d = self.D @ X
                ln = np.linalg.norm(d, axis=1, keepdims=True)
                d = d / np.maximum(ln, 1e-300) * self.rest[:, None]
                Xn = self.lap.solve(d, X)
                res = float(np.abs(Xn - X).max()) / diag
                X = Xn
                if res < tol:
                    break
        else:
            res = 0.0
        return InteriorResult.of(X, X0, self.T, self.rest_volumes, it, res, res < tol)
