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

from ...mesh import triple_products
from . import _untangle_kernels as kernels
from ._untangle_kernels import Elements, Lbfgs, Screen, no_screen

LBFGS_MAX_ITER = 300  # per round
LBFGS_GTOL = 1e-10  # largest gradient entry
LBFGS_FTOL = 1e7 * np.finfo(float).eps  # relative decrease (L-BFGS-B's default factr)
STALL_ROUNDS = 3  # rounds without progress (or at the smallest eps) after which an untangling run is stuck
EPS_FLOOR = 1e-12  # the smallest eps of the schedule
MAX_ROUNDS = 30  # rounds of a run at most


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
    return triple_products(M[:, :, 1], M[:, :, 2], M[:, :, 0])


def _cof(J: np.ndarray) -> np.ndarray:
    """d det / d J, well defined for singular J."""
    if J.shape[-1] == 2:
        return np.stack([np.stack([J[:, 1, 1], -J[:, 1, 0]], -1), np.stack([-J[:, 0, 1], J[:, 0, 0]], -1)], 1)
    a, b, c = J[:, :, 0], J[:, :, 1], J[:, :, 2]
    return np.stack([np.cross(b, c), np.cross(c, a), np.cross(a, b)], axis=2)


def inverted(X: np.ndarray, S: np.ndarray, rest_sign: np.ndarray) -> np.ndarray:
    """``(m,) bool``: elements whose signed measure is not of the rest sign."""
    return _det(_edges(X, S)) * rest_sign <= 0


def _energy(Y, el: Elements, eps, theta, grad):
    """Numpy reference of ``_untangle_kernels.untangle_energy_{2d,3d}``: energy, gradient into ``grad``."""
    S, Rinv, vol = el
    d = Y.shape[1]
    J = _edges(Y, S) @ Rinv
    D = _det(J)
    root = np.sqrt(eps * eps + D * D)
    chi = np.where(D >= 0, 0.5 * (D + root), 0.5 * eps * eps / (root - np.minimum(D, 0)))  # no cancellation for D << 0
    dchi = 0.5 * (1 + D / root)
    tr = np.einsum("mij,mij->m", J, J)
    E = np.sum(vol * ((1 - theta) * tr / chi ** (2 / d) + theta * (D * D + 1) / chi))
    dE_dD = (1 - theta) * (-(2 / d) * tr * chi ** (-2 / d - 1) * dchi) + theta * (2 * D / chi - (D * D + 1) * dchi / chi**2)
    dE_dJ = vol[:, None, None] * ((1 - theta) * 2 * J / chi[:, None, None] ** (2 / d) + dE_dD[:, None, None] * _cof(J))
    G = dE_dJ @ np.swapaxes(Rinv, 1, 2)  # G[e, :, k]: gradient w.r.t. edge column k = x_{k+1} - x_0
    grad[:] = 0.0
    for k in range(d):
        np.add.at(grad, S[:, k + 1], G[:, :, k])
        np.add.at(grad, S[:, 0], -G[:, :, k])
    return float(E)


def _placer(Y0: np.ndarray, lf: np.ndarray, sub: np.ndarray):
    """``place(z)``: ``Y0`` with the free coordinates (rows ``lf``, mask ``sub``) set to ``z``."""

    def place(z):
        Y = Y0.copy()
        Yf = Y[lf]
        Yf[sub] = z
        Y[lf] = Yf
        return Y

    return place


def _scipy_round(energy):
    """One round by SciPy's L-BFGS-B on ``energy(z, eps) -> (E, grad)``."""

    def solve(z, eps):
        return minimize(energy, z, args=(eps,), jac=True, method="L-BFGS-B", options={"maxiter": LBFGS_MAX_ITER, "gtol": LBFGS_GTOL}).x

    return solve


def _compiled_round(place, rows: np.ndarray, cols: np.ndarray, el: Elements, theta: float, screen: Screen | None = None):
    """One round as one compiled L-BFGS call over the coordinates ``(rows, cols)`` of the
    placed positions; ``screen`` adds the screen triangles."""
    screen = no_screen() if screen is None else screen
    lbfgs = Lbfgs(LBFGS_MAX_ITER, LBFGS_FTOL, LBFGS_GTOL)

    def solve(z, eps):
        Y = place(z)
        kernels.untangle_lbfgs(Y, el, screen, rows, cols, eps, theta, lbfgs)
        return Y[rows, cols]

    return solve


def _minimise(solve, min_det, z: np.ndarray, max_rounds: int, min_rounds: int, stop: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """Rounds of ``solve(z, eps) -> z`` (a minimisation of the energy at ``eps``) with eps
    shrinking after each (Garanzha's schedule) until ``min_det(z) > 0`` (after at least
    ``min_rounds``); at most ``max_rounds``. A run that has never untangled and whose
    smallest determinant stops rising for ``STALL_ROUNDS`` rounds, or that has spent
    ``STALL_ROUNDS`` rounds at the smallest eps (each the same energy again, its minimiser
    only restarted), is stuck (elements held by vertices that may not move): it stops, so
    the caller can free more. ``stop (1,)``: nonzero, no more rounds (``stop.Stop.flag``)."""
    Dm = min_det(z)
    best = Dm
    stalled = floor = 0
    eps = max(1e-3, 2 * abs(min(Dm, 0.0)))
    rounds = 0
    for rounds in range(1, max_rounds + 1):
        if stop is not None and stop[0]:
            break
        x = solve(z, eps)
        if np.isfinite(x).all():
            z = x
        Dm = min_det(z)
        if Dm > 0 and rounds >= min_rounds:
            break
        if best <= 0:
            stalled = 0 if Dm > best + 1e-6 * abs(best) else stalled + 1
            best = max(best, Dm)
            floor = floor + 1 if eps <= EPS_FLOOR and best <= 0 else 0
            if stalled >= STALL_ROUNDS or floor >= STALL_ROUNDS:
                break
        eps = max(EPS_FLOOR, 0.25 * (Dm + np.sqrt(eps * eps + Dm * Dm))) if Dm < 0 else eps * 0.5
    return z, rounds


class Untangler:
    """Everything about the elements ``S`` over rest positions ``X_rest`` that a run needs,
    computed once (inverse rest edge matrices, weights, incidence); ``run`` untangles.

    ``ignore (m,) bool`` marks elements that take no part (e.g. edge-on at rest).
    """

    def __init__(self, S: np.ndarray, X_rest: np.ndarray, ignore: np.ndarray | None = None):
        S = np.asarray(S, np.int64)
        self.S = S if ignore is None else S[~ignore]
        self.n, self.d = len(X_rest), X_rest.shape[1]
        R = _edges(np.asarray(X_rest, float), self.S)
        detR = _det(R)
        self.rest_sign = np.sign(detR)
        self.rest_measure = np.abs(detR)
        ok = self.rest_measure > 0
        self.Rinv = np.zeros_like(R)
        self.Rinv[ok] = np.linalg.inv(R[ok])
        self.vol = self.rest_measure / max(self.rest_measure.mean(), 1e-300)
        m, d = len(self.S), self.d
        self.inc = sp.csr_matrix((np.ones(self.S.size), (np.repeat(np.arange(m), d + 1), self.S.ravel())), shape=(m, self.n))
        self.incT = self.inc.T.tocsr()

    @property
    def elements(self) -> Elements:
        """The elements as the energy reads them."""
        return Elements(self.S, self.Rinv, self.vol)

    def inverted(self, X: np.ndarray) -> np.ndarray:
        return inverted(X, self.S, self.rest_sign)

    def run(self, X: np.ndarray, movable: np.ndarray, rings: int = 2, theta: float = 1 / 128, max_rounds: int = MAX_ROUNDS, min_rounds: int = 1, compiled: bool = True) -> UntangleResult:
        """Move vertices near inverted elements until none is inverted.

        movable : (n,) bool, vertices allowed to move (handles and fixed vertices are False),
            or (n, d) bool, which coordinates of which vertices may move
        rings : how many element rings around the inverted elements are freed
        min_rounds : rounds (each a minimisation with a smaller eps) run even when untangled
            sooner; later rounds relax the result toward the rest shapes
        compiled : one compiled L-BFGS per round (``_untangle_kernels.untangle_lbfgs``); False: SciPy's
            L-BFGS-B on the numpy energy (the reference)
        """
        X = np.asarray(X, float).copy()
        d, n = self.d, self.n
        dof = np.asarray(movable, bool)
        if dof.ndim == 1:
            dof = np.repeat(dof[:, None], d, axis=1)
        movable = dof.any(axis=1)
        bad_all = self.inverted(X)
        can = movable[self.S].any(axis=1)  # an element nothing can move is not ours to fix
        bad = bad_all & can
        before, stuck = int(bad.sum()), int((bad_all & ~can).sum())
        if before == 0:
            return UntangleResult(X, stuck, stuck, 0, 0)
        free = np.zeros(n, bool)
        elems = bad.copy()
        for r in range(rings + 1):
            grown = free | ((self.incT @ elems.astype(float)) > 0)
            if r > 0 and grown.sum() == free.sum():
                break  # the whole connected piece is free already
            free = grown
            elems = (self.inc @ free.astype(float)) > 0
        free &= movable
        fidx = np.flatnonzero(free)
        if len(fidx) == 0:
            return UntangleResult(X, before + stuck, before + stuck, 0, 0)
        act = np.flatnonzero(((self.inc @ free.astype(float)) > 0) & can)
        S, rest_sign, rest_measure = self.S, self.rest_sign, self.rest_measure
        # work on the vertices of the active elements only, renumbered 0..w-1
        verts = np.unique(S[act])
        local = np.full(n, -1)
        local[verts] = np.arange(len(verts))
        Sa = np.ascontiguousarray(local[S[act]])
        Ria, va = np.ascontiguousarray(self.Rinv[act]), np.ascontiguousarray(self.vol[act])
        Y0 = X[verts].copy()
        lf = local[fidx]
        sub = dof[fidx]  # free coordinates of the free vertices
        place = _placer(Y0, lf, sub)

        if compiled:  # the whole round in one compiled call
            i, cols = np.nonzero(sub)  # free coordinates, in z's order
            solve = _compiled_round(place, lf[i], cols, Elements(Sa, Ria, va), theta)
        else:
            grad = np.zeros_like(Y0)

            def energy(z, eps):
                E = _energy(place(z), Elements(Sa, Ria, va), eps, theta, grad)
                return E, grad[lf][sub]

            solve = _scipy_round(energy)

        def min_det(z):
            return float((_det(_edges(place(z), Sa)) * rest_sign[act] / rest_measure[act]).min())

        z, rounds = _minimise(solve, min_det, X[fidx][sub], max_rounds, min_rounds)
        X[verts] = place(z)
        after = int(self.inverted(X).sum())
        return UntangleResult(X, before + stuck, after, rounds, len(fidx))


def untangle(X: np.ndarray, S: np.ndarray, X_rest: np.ndarray, movable: np.ndarray, ignore: np.ndarray | None = None, **kw) -> UntangleResult:
    """One-shot :class:`Untangler` (builds the per-element data, then runs)."""
    return Untangler(S, X_rest, ignore).run(X, movable, **kw)


def untangle_with_screen(Xv: np.ndarray, tets: Untangler, tris: Untangler, dof: np.ndarray, screen_scale: np.ndarray, screen_offset: np.ndarray, theta: float = 1 / 128, max_rounds: int = MAX_ROUNDS,
                         compiled: bool = True, stop: np.ndarray | None = None) -> UntangleResult:
    """Untangle tets in view coordinates while keeping the projected surface triangles unfolded.

    The energy is the tets' (over view positions ``Xv``) plus the surface triangles' (over
    screen positions ``P = screen_offset + screen_scale * Xv[:, :2]``, the projection at each
    vertex's fixed depth), so a surface vertex sliding in its depth plane can neither invert
    a tet nor cross the outline. ``dof (n, 3)``: free coordinates. ``compiled``: each round
    one compiled L-BFGS call; False: SciPy's L-BFGS-B on the same energy (the reference).
    ``stop (1,)``: nonzero, no more rounds.
    """
    X = np.asarray(Xv, float).copy()
    n = len(X)
    dof = np.asarray(dof, bool)
    movable = dof.any(axis=1)
    bad_t = tets.inverted(X)
    if not bad_t.any() and not tris.inverted(screen_offset + screen_scale * X[:, :2]).any():
        return UntangleResult(X, 0, 0, 0, 0)
    fidx = np.flatnonzero(movable)
    act_t = np.flatnonzero((tets.inc @ movable.astype(float)) > 0)
    act_f = np.flatnonzero((tris.inc @ movable.astype(float)) > 0)
    St, Sf = tets.S[act_t], tris.S[act_f]
    verts = np.unique(np.concatenate([St.ravel(), Sf.ravel()]))
    local = np.full(n, -1)
    local[verts] = np.arange(len(verts))
    St, Sf = np.ascontiguousarray(local[St]), np.ascontiguousarray(local[Sf])
    Rt, vt = np.ascontiguousarray(tets.Rinv[act_t]), np.ascontiguousarray(tets.vol[act_t])
    Rf, vf = np.ascontiguousarray(tris.Rinv[act_f]), np.ascontiguousarray(tris.vol[act_f])
    scale, offset = screen_scale[verts], screen_offset[verts]
    Y0 = X[verts].copy()
    lf = local[fidx]
    sub = dof[fidx]
    g3, g2 = np.zeros_like(Y0), np.zeros((len(verts), 2))

    place = _placer(Y0, lf, sub)

    el, screen = Elements(St, Rt, vt), Screen(Elements(Sf, Rf, vf), np.ascontiguousarray(scale), np.ascontiguousarray(offset))

    def energy(z, eps):
        Y = place(z)
        P = offset + scale * Y[:, :2]
        E = kernels.untangle_energy_3d(Y, el, eps, theta, g3) + kernels.untangle_energy_2d(P, screen.tris, eps, theta, g2)
        g = g3.copy()
        g[:, :2] += scale * g2
        return E, g[lf][sub]

    def min_det(z):
        Y = place(z)
        P = offset + scale * Y[:, :2]
        d3 = _det(_edges(Y, St)) * tets.rest_sign[act_t] / tets.rest_measure[act_t]
        d2 = _det(_edges(P, Sf)) * tris.rest_sign[act_f] / tris.rest_measure[act_f]
        return float(min(d3.min(), d2.min() if len(d2) else np.inf))

    if compiled:
        i, cols = np.nonzero(sub)
        solve = _compiled_round(place, lf[i], cols, el, theta, screen)
    else:
        solve = _scipy_round(energy)
    z, rounds = _minimise(solve, min_det, X[fidx][sub], max_rounds, 2, stop)
    X[verts] = place(z)
    return UntangleResult(X, int(bad_t.sum()), int(tets.inverted(X).sum()), rounds, len(fidx))
