"""Compiled twin of :mod:`sketchex.example.improved.untangle` (numba): the regularised untangling
energy of tets and triangles and one L-BFGS round over it.

``untangle_energy_3d`` / ``untangle_energy_2d`` are tested against ``untangle._energy``;
``untangle_lbfgs`` against SciPy's L-BFGS-B on the same energy.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class Elements(NamedTuple):
    """Tets or triangles as the energy reads them (``untangle.Untangler`` builds them)."""

    S: np.ndarray  # (m, d + 1) int64 vertices
    Rinv: np.ndarray  # (m, d, d) inverse rest edge matrices
    vol: np.ndarray  # (m,) weights (rest measure over the mean)


class Screen(NamedTuple):
    """Surface triangles measured on the screen, ``P = offset + scale * Y[:, :2]`` (each
    vertex's projection at its fixed depth): the second term of ``untangle_with_screen``."""

    tris: Elements
    scale: np.ndarray  # (n, 2)
    offset: np.ndarray  # (n, 2)


def no_screen() -> Screen:
    """A :class:`Screen` of no triangles: the elements' energy alone."""
    return Screen(Elements(np.zeros((0, 3), np.int64), np.zeros((0, 2, 2)), np.zeros(0)), np.zeros((0, 2)), np.zeros((0, 2)))


class Lbfgs(NamedTuple):
    """When one L-BFGS round stops (as SciPy's L-BFGS-B: ``maxiter``, ``ftol``, ``gtol``)."""

    max_iter: int
    ftol: float  # relative decrease
    gtol: float  # largest gradient entry


@njit(cache=True, fastmath=False)
def _chi(D, eps):
    root = np.sqrt(eps * eps + D * D)
    if D >= 0:
        chi = 0.5 * (D + root)
    else:
        chi = 0.5 * eps * eps / (root - D)
    return chi, 0.5 * (1.0 + D / root)


@njit(cache=True)
def untangle_energy_3d(Y, el, eps, theta, grad):
    """Garanzha's regularised energy and its gradient for tets (reference: ``untangle._energy``).

    Y (n, 3) positions; el: :class:`Elements` of tets (S (m, 4), Rinv (m, 3, 3), vol (m,));
    grad (n, 3) is overwritten with dE/dY.
    """
    S, Rinv, vol = el.S, el.Rinv, el.vol
    grad[:] = 0.0
    E = 0.0
    J = np.empty((3, 3))
    M = np.empty((3, 3))
    C = np.empty((3, 3))
    for e in range(S.shape[0]):
        a, b, c, d = S[e, 0], S[e, 1], S[e, 2], S[e, 3]
        for i in range(3):
            M[i, 0] = Y[b, i] - Y[a, i]
            M[i, 1] = Y[c, i] - Y[a, i]
            M[i, 2] = Y[d, i] - Y[a, i]
        for i in range(3):
            for j in range(3):
                J[i, j] = M[i, 0] * Rinv[e, 0, j] + M[i, 1] * Rinv[e, 1, j] + M[i, 2] * Rinv[e, 2, j]
        # cofactor columns: (J1 x J2, J2 x J0, J0 x J1)
        for k in range(3):
            p, q = (k + 1) % 3, (k + 2) % 3
            C[0, k] = J[1, p] * J[2, q] - J[2, p] * J[1, q]
            C[1, k] = J[2, p] * J[0, q] - J[0, p] * J[2, q]
            C[2, k] = J[0, p] * J[1, q] - J[1, p] * J[0, q]
        D = J[0, 0] * C[0, 0] + J[1, 0] * C[1, 0] + J[2, 0] * C[2, 0]
        chi, dchi = _chi(D, eps)
        tr = 0.0
        for i in range(3):
            for j in range(3):
                tr += J[i, j] * J[i, j]
        c23 = chi ** (2.0 / 3.0)
        f = tr / c23
        g = (D * D + 1.0) / chi
        w = vol[e]
        E += w * ((1 - theta) * f + theta * g)
        dD = (1 - theta) * (-(2.0 / 3.0) * tr / (c23 * chi) * dchi) + theta * (2 * D / chi - (D * D + 1) * dchi / (chi * chi))
        s = w * (1 - theta) * 2.0 / c23
        # dE/dM = dE/dJ Rinv^T, then scatter: column k of M is Y[k+1] - Y[0]
        for i in range(3):
            g0 = s * J[i, 0] + w * dD * C[i, 0]
            g1 = s * J[i, 1] + w * dD * C[i, 1]
            g2 = s * J[i, 2] + w * dD * C[i, 2]
            m0 = g0 * Rinv[e, 0, 0] + g1 * Rinv[e, 0, 1] + g2 * Rinv[e, 0, 2]
            m1 = g0 * Rinv[e, 1, 0] + g1 * Rinv[e, 1, 1] + g2 * Rinv[e, 1, 2]
            m2 = g0 * Rinv[e, 2, 0] + g1 * Rinv[e, 2, 1] + g2 * Rinv[e, 2, 2]
            grad[b, i] += m0
            grad[c, i] += m1
            grad[d, i] += m2
            grad[a, i] -= m0 + m1 + m2
    return E


@njit(cache=True)
def untangle_energy_2d(Y, el, eps, theta, grad):
    """Triangle version of :func:`untangle_energy_3d`."""
    S, Rinv, vol = el.S, el.Rinv, el.vol
    grad[:] = 0.0
    E = 0.0
    J = np.empty((2, 2))
    for e in range(S.shape[0]):
        a, b, c = S[e, 0], S[e, 1], S[e, 2]
        m00, m01 = Y[b, 0] - Y[a, 0], Y[c, 0] - Y[a, 0]
        m10, m11 = Y[b, 1] - Y[a, 1], Y[c, 1] - Y[a, 1]
        for i, (x0, x1) in enumerate(((m00, m01), (m10, m11))):
            J[i, 0] = x0 * Rinv[e, 0, 0] + x1 * Rinv[e, 1, 0]
            J[i, 1] = x0 * Rinv[e, 0, 1] + x1 * Rinv[e, 1, 1]
        D = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        chi, dchi = _chi(D, eps)
        tr = J[0, 0] ** 2 + J[0, 1] ** 2 + J[1, 0] ** 2 + J[1, 1] ** 2
        f = tr / chi
        g = (D * D + 1.0) / chi
        w = vol[e]
        E += w * ((1 - theta) * f + theta * g)
        dD = (1 - theta) * (-tr / (chi * chi) * dchi) + theta * (2 * D / chi - (D * D + 1) * dchi / (chi * chi))
        s = w * (1 - theta) * 2.0 / chi
        # cofactor of a 2x2: [[J11, -J10], [-J01, J00]]
        G00 = s * J[0, 0] + w * dD * J[1, 1]
        G01 = s * J[0, 1] - w * dD * J[1, 0]
        G10 = s * J[1, 0] - w * dD * J[0, 1]
        G11 = s * J[1, 1] + w * dD * J[0, 0]
        for i, (g0, g1) in enumerate(((G00, G01), (G10, G11))):
            m0 = g0 * Rinv[e, 0, 0] + g1 * Rinv[e, 0, 1]
            m1 = g0 * Rinv[e, 1, 0] + g1 * Rinv[e, 1, 1]
            grad[b, i] += m0
            grad[c, i] += m1
            grad[a, i] -= m0 + m1
    return E


@njit(cache=True)
def _untangle_energy(Y, el, screen, eps, theta, grad, P, g2):
    """The elements' energy over ``Y`` plus, when ``screen`` has triangles, theirs over
    ``P = offset + scale * Y[:, :2]`` (reference: ``untangle_with_screen``)."""
    if Y.shape[1] == 3:
        E = untangle_energy_3d(Y, el, eps, theta, grad)
    else:
        E = untangle_energy_2d(Y, el, eps, theta, grad)
    if screen.tris.S.shape[0] > 0:
        scale, offset = screen.scale, screen.offset
        for i in range(Y.shape[0]):
            P[i, 0] = offset[i, 0] + scale[i, 0] * Y[i, 0]
            P[i, 1] = offset[i, 1] + scale[i, 1] * Y[i, 1]
        E += untangle_energy_2d(P, screen.tris, eps, theta, g2)
        for i in range(Y.shape[0]):
            grad[i, 0] += scale[i, 0] * g2[i, 0]
            grad[i, 1] += scale[i, 1] * g2[i, 1]
    return E


@njit(cache=True, nogil=True)
def untangle_lbfgs(Y, el, screen, rows, cols, eps, theta, lbfgs):
    """Minimise the untangling energy of the :class:`Elements` ``el`` (with the
    :class:`Screen` term of ``_untangle_energy`` when ``screen`` has triangles) over the
    coordinates ``Y[rows[j], cols[j]]`` (in place) by L-BFGS (8 pairs) with a backtracking
    Armijo line search; a compiled stand-in for SciPy's L-BFGS-B on the small problems
    untangling poses, whose set-up costs more than the solve. Stops (:class:`Lbfgs`) like
    L-BFGS-B: relative decrease below ``ftol``, largest gradient entry below ``gtol``, or
    ``max_iter`` iterations. Returns (energy, iterations)."""
    max_iter, ftol, gtol = lbfgs.max_iter, lbfgs.ftol, lbfgs.gtol
    k = rows.shape[0]
    m = 8
    grad = np.zeros_like(Y)
    P = np.zeros((Y.shape[0], 2))
    g2 = np.zeros((Y.shape[0], 2))
    if k == 0:
        return _untangle_energy(Y, el, screen, eps, theta, grad, P, g2), 0
    f = _untangle_energy(Y, el, screen, eps, theta, grad, P, g2)
    g = np.empty(k)
    for j in range(k):
        g[j] = grad[rows[j], cols[j]]
    z = np.empty(k)
    for j in range(k):
        z[j] = Y[rows[j], cols[j]]
    Sh = np.zeros((m, k))
    Yh = np.zeros((m, k))
    rho = np.zeros(m)
    al = np.zeros(m)
    d = np.empty(k)
    zn = np.empty(k)
    gn = np.empty(k)
    stored = 0
    newest = -1
    it = 0
    last_t = 1.0  # the last accepted step
    short = False  # whether the last step was short of its iteration's t_max
    for it in range(1, max_iter + 1):
        if np.abs(g).max() <= gtol:
            it -= 1
            break
        # two-loop recursion: d = -H g
        for j in range(k):
            d[j] = -g[j]
        for c in range(stored):
            i = (newest - c) % m
            al[i] = rho[i] * np.dot(Sh[i], d)
            d -= al[i] * Yh[i]
        if stored > 0:
            d *= np.dot(Sh[newest], Yh[newest]) / np.dot(Yh[newest], Yh[newest])
        for c in range(stored - 1, -1, -1):
            i = (newest - c) % m
            b = rho[i] * np.dot(Yh[i], d)
            d += (al[i] - b) * Sh[i]
        gd = np.dot(g, d)
        if not gd < 0:  # not a descent direction: restart from steepest descent
            stored = 0
            d[:] = -g
            gd = -np.dot(g, g)
        t_max = 1.0 if stored > 0 else min(1.0, 1.0 / np.sqrt(np.dot(d, d)))
        # near the barrier (small eps) the unit step overshoots by orders of magnitude, every
        # iteration alike: after an iteration whose step was short of its t_max, the first
        # trial is twice that step (then halved), and a first trial accepted below t_max is
        # doubled while Armijo's condition still holds: the steps stay on the grid t_max 2^-k,
        # so where that condition holds on an interval of steps this is the step halving
        # from t_max finds, in 2-3 evaluations instead of about 20
        t = min(t_max, 2.0 * last_t) if short else t_max
        fn = f
        ok = False
        first = True
        for _ in range(60):
            zn[:] = z + t * d
            for j in range(k):
                Y[rows[j], cols[j]] = zn[j]
            fn = _untangle_energy(Y, el, screen, eps, theta, grad, P, g2)
            if np.isfinite(fn) and fn <= f + 1e-4 * t * gd:
                ok = True
                break
            t *= 0.5
            first = False
        if not ok:  # no decrease along d: keep z (Y is restored below)
            it -= 1
            break
        for j in range(k):
            gn[j] = grad[rows[j], cols[j]]
        while first and t < t_max:
            t2 = min(t_max, 2.0 * t)
            for j in range(k):
                Y[rows[j], cols[j]] = z[j] + t2 * d[j]
            f2 = _untangle_energy(Y, el, screen, eps, theta, grad, P, g2)
            if not (np.isfinite(f2) and f2 <= f + 1e-4 * t2 * gd):
                break
            t, fn = t2, f2
            for j in range(k):
                gn[j] = grad[rows[j], cols[j]]
        zn[:] = z + t * d
        last_t, short = t, t < t_max
        sy = 0.0
        yy = 0.0
        for j in range(k):
            sy += (zn[j] - z[j]) * (gn[j] - g[j])
            yy += (gn[j] - g[j]) ** 2
        if sy > 2.220446049250313e-16 * yy:  # curvature condition, as L-BFGS-B tests it (scale-free: the barrier makes |y| huge)
            newest = (newest + 1) % m
            for j in range(k):
                Sh[newest, j] = zn[j] - z[j]
                Yh[newest, j] = gn[j] - g[j]
            rho[newest] = 1.0 / sy
            stored = min(stored + 1, m)
        done = (f - fn) <= ftol * max(abs(f), abs(fn), 1.0)
        z[:] = zn
        g[:] = gn
        f = fn
        if done:
            break
    for j in range(k):
        Y[rows[j], cols[j]] = z[j]
    return f, it
