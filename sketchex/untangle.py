"""Untangling inverted triangles or tets (Garanzha et al. 2021, "Foldover-free maps in 50 lines").

Minimises, over a set of free vertices, the regularised elliptic energy

    E_eps = sum_e |e| ((1 - theta) tr(J^T J) / chi(det J, eps)^(2/d) + theta (det J^2 + 1) / chi(det J, eps))

with ``J`` the map from the rest element to the current one and
``chi(D, eps) = (D + sqrt(eps^2 + D^2)) / 2`` a smooth positive stand-in for ``D``; ``eps``
shrinks between rounds, so the minimiser is pushed to ``det J > 0`` everywhere. Only
elements near the inverted ones take part, so the cost is local.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize


@dataclass(frozen=True)
class UntangleResult:
    X: np.ndarray
    before: int  # inverted elements before
    after: int  # inverted elements after
    rounds: int
    free: int  # vertices that were moved


def _edges(X: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Edge matrices ``(m, d, d)``: columns x_k - x_0."""
    return np.swapaxes(X[S[:, 1:]] - X[S[:, :1]], 1, 2)


def _det(M: np.ndarray) -> np.ndarray:
    return np.linalg.det(M) if M.shape[-1] == 3 else M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]


def _cof(J: np.ndarray) -> np.ndarray:
    """d det / d J, well defined for singular J."""
    if J.shape[-1] == 2:
        return np.stack([np.stack([J[:, 1, 1], -J[:, 1, 0]], -1), np.stack([-J[:, 0, 1], J[:, 0, 0]], -1)], 1)
    a, b, c = J[:, :, 0], J[:, :, 1], J[:, :, 2]
    return np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=2)


def inverted(X: np.ndarray, S: np.ndarray, rest_sign: np.ndarray) -> np.ndarray:
    """``(m,) bool``: elements whose signed measure is not of the rest sign."""
    return _det(_edges(X, S)) * rest_sign <= 0


def untangle(X: np.ndarray, S: np.ndarray, X_rest: np.ndarray, movable: np.ndarray, rings: int = 2, theta: float = 1 / 128, max_rounds: int = 30, ignore: np.ndarray | None = None) -> UntangleResult:
    """Move vertices near inverted elements of ``S`` until none is inverted.

    Parameters
    ----------
    X : (n, d) current positions; S : (m, d + 1) simplices; X_rest : (n, d) rest positions
    movable : (n,) bool, vertices allowed to move (handles and fixed vertices are False)
    rings : how many element rings around the inverted elements are freed
    ignore : (m,) bool, elements that take no part (e.g. edge-on at rest)
    """
    X = np.asarray(X, float).copy()
    d = X.shape[1]
    keep = np.ones(len(S), bool) if ignore is None else ~ignore
    keep &= movable[S].any(axis=1)  # an element nothing can move is not ours to fix
    S = S[keep]
    R = _edges(X_rest, S)
    detR = _det(R)
    rest_sign = np.sign(detR)
    bad = inverted(X, S, rest_sign)
    before = int(bad.sum())
    if before == 0:
        return UntangleResult(X, 0, 0, 0, 0)
    Rinv = np.linalg.inv(R)
    vol = np.abs(detR)
    vol = vol / vol.mean()
    n = len(X)
    inc = sp.csr_matrix((np.ones(S.size), (np.repeat(np.arange(len(S)), d + 1), S.ravel())), shape=(len(S), n))
    free = np.zeros(n, bool)
    elems = bad.copy()
    for _ in range(rings + 1):
        free |= (inc.T @ elems.astype(float)) > 0
        elems = (inc @ free.astype(float)) > 0
    free &= movable
    fidx = np.flatnonzero(free)
    if len(fidx) == 0:
        return UntangleResult(X, before, before, 0, 0)
    act = np.flatnonzero((inc @ free.astype(float)) > 0)
    Sa, Ria, va = S[act], Rinv[act], vol[act]
    pos = np.full(n, -1)
    pos[fidx] = np.arange(len(fidx))

    def energy(z, eps):
        Y = X.copy()
        Y[fidx] = z.reshape(-1, d)
        J = _edges(Y, Sa) @ Ria
        D = _det(J)
        root = np.sqrt(eps * eps + D * D)
        chi = 0.5 * (D + root)
        dchi = 0.5 * (1 + D / root)
        tr = np.einsum("mij,mij->m", J, J)
        f = tr / chi ** (2 / d)
        g = (D * D + 1) / chi
        E = np.sum(va * ((1 - theta) * f + theta * g))
        C = _cof(J)
        dE_dD = (1 - theta) * (-(2 / d) * tr * chi ** (-2 / d - 1) * dchi) + theta * (2 * D / chi - (D * D + 1) * dchi / chi**2)
        dE_dJ = va[:, None, None] * ((1 - theta) * 2 * J / chi[:, None, None] ** (2 / d) + dE_dD[:, None, None] * C)
        G = dE_dJ @ np.swapaxes(Ria, 1, 2)  # d E / d (edge matrix), columns = x_k - x_0
        grad = np.zeros((n, d))
        for k in range(d):
            np.add.at(grad, Sa[:, k + 1], G[:, :, k])
            np.add.at(grad, Sa[:, 0], -G[:, :, k])
        return E, grad[fidx].ravel()

    def min_det(z):
        Y = X.copy()
        Y[fidx] = z.reshape(-1, d)
        return float((_det(_edges(Y, Sa)) * rest_sign[act] / np.abs(detR[act])).min())

    z = X[fidx].ravel()
    Dm = min_det(z)
    eps = max(1e-3, 2 * abs(min(Dm, 0.0)))
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        res = minimize(energy, z, args=(eps,), jac=True, method="L-BFGS-B", options={"maxiter": 300, "gtol": 1e-10})
        if np.isfinite(res.x).all():
            z = res.x
        Dm = min_det(z)
        if Dm > 0 and rounds >= 2:
            break
        eps = max(1e-12, 0.5 * 0.5 * (Dm + np.sqrt(eps * eps + Dm * Dm))) if Dm < 0 else eps * 0.5
    X[fidx] = z.reshape(-1, d)
    after = int(inverted(X, S, rest_sign).sum())
    return UntangleResult(X, before, after, rounds, len(fidx))
