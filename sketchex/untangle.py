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
    if M.shape[-1] == 2:
        return M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
    return np.einsum("mi,mi->m", M[:, :, 0], np.cross(M[:, :, 1], M[:, :, 2]))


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
    movable : (n,) bool, vertices allowed to move (handles and fixed vertices are False),
        or (n, d) bool, which coordinates of which vertices may move
    rings : how many element rings around the inverted elements are freed
    ignore : (m,) bool, elements that take no part (e.g. edge-on at rest)
    """
    X = np.asarray(X, float).copy()
    d = X.shape[1]
    dof = np.asarray(movable, bool)
    if dof.ndim == 1:
        dof = np.repeat(dof[:, None], d, axis=1)
    movable = dof.any(axis=1)
    keep = np.ones(len(S), bool) if ignore is None else ~ignore
    S_all = S[keep]
    keep &= movable[S].any(axis=1)  # an element nothing can move is not ours to fix
    S = S[keep]
    R = _edges(X_rest, S)
    detR = _det(R)
    rest_sign = np.sign(detR)
    bad = inverted(X, S, rest_sign)
    before = int(bad.sum())
    stuck = int(inverted(X, S_all, np.sign(_det(_edges(X_rest, S_all)))).sum()) - before  # nothing can move them
    if before == 0:
        return UntangleResult(X, stuck, stuck, 0, 0)
    Rinv = np.linalg.inv(R)
    vol = np.abs(detR)
    vol = vol / vol.mean()
    n = len(X)
    inc = sp.csr_matrix((np.ones(S.size), (np.repeat(np.arange(len(S)), d + 1), S.ravel())), shape=(len(S), n))
    free = np.zeros(n, bool)
    elems = bad.copy()
    incT = inc.T.tocsr()
    for _ in range(rings + 1):
        grown = free | ((incT @ elems.astype(float)) > 0)
        if grown.sum() == free.sum() and _ > 0:
            break  # the whole connected piece is free already
        free = grown
        elems = (inc @ free.astype(float)) > 0
    free &= movable
    fidx = np.flatnonzero(free)
    if len(fidx) == 0:
        return UntangleResult(X, before + stuck, before + stuck, 0, 0)
    act = np.flatnonzero((inc @ free.astype(float)) > 0)
    Sa, Ria, va = S[act], Rinv[act], vol[act]
    # d E / d x_free = Gt @ (d E / d edge columns): column k of element e is x_{S[e,k+1]} - x_{S[e,0]}
    pos = np.full(n, -1)
    pos[fidx] = np.arange(len(fidx))
    ma = len(act)
    rows = np.concatenate([pos[Sa[:, k + 1]] for k in range(d)] + [pos[Sa[:, 0]]] * d)
    cols = np.concatenate([np.arange(ma) * d + k for k in range(d)] * 2)
    vals = np.concatenate([np.ones(d * ma), -np.ones(d * ma)])
    ok = rows >= 0
    Gt = sp.csr_matrix((vals[ok], (rows[ok], cols[ok])), shape=(len(fidx), ma * d))

    sub = dof[fidx]  # free coordinates of the free vertices

    def place(z):
        Y = X.copy()
        Yf = Y[fidx]
        Yf[sub] = z
        Y[fidx] = Yf
        return Y

    def energy(z, eps):
        Y = place(z)
        J = _edges(Y, Sa) @ Ria
        D = _det(J)
        root = np.sqrt(eps * eps + D * D)
        # (D + root) / 2 without cancellation for D << 0
        chi = np.where(D >= 0, 0.5 * (D + root), 0.5 * eps * eps / (root - np.minimum(D, 0)))
        dchi = 0.5 * (1 + D / root)
        tr = np.einsum("mij,mij->m", J, J)
        f = tr / chi ** (2 / d)
        g = (D * D + 1) / chi
        E = np.sum(va * ((1 - theta) * f + theta * g))
        C = _cof(J)
        dE_dD = (1 - theta) * (-(2 / d) * tr * chi ** (-2 / d - 1) * dchi) + theta * (2 * D / chi - (D * D + 1) * dchi / chi**2)
        dE_dJ = va[:, None, None] * ((1 - theta) * 2 * J / chi[:, None, None] ** (2 / d) + dE_dD[:, None, None] * C)
        G = dE_dJ @ np.swapaxes(Ria, 1, 2)  # d E / d (edge matrix), columns = x_k - x_0
        # G[e, :, k] is the gradient w.r.t. edge column k of element e
        return E, (Gt @ np.swapaxes(G, 1, 2).reshape(ma * d, d))[sub]

    def min_det(z):
        Y = place(z)
        return float((_det(_edges(Y, Sa)) * rest_sign[act] / np.abs(detR[act])).min())

    z = X[fidx][sub]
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
    X = place(z)
    after = int(inverted(X, S_all, np.sign(_det(_edges(X_rest, S_all)))).sum())
    return UntangleResult(X, before + stuck, after, rounds, len(fidx))
