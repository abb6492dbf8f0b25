"""Compiled kernels (numba), all in one place.

Each kernel has a plain numpy reference elsewhere in the package (named in its docstring)
and a test that the two agree. Compilation is cached on disk (``cache=True``), so only the
first run on a machine pays it; ``warm_up()`` compiles everything up front and returns the
seconds it took.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit, prange


# ----------------------------------------------------------------------------- untangling


@njit(cache=True, fastmath=False)
def _chi(D, eps):
    root = np.sqrt(eps * eps + D * D)
    if D >= 0:
        chi = 0.5 * (D + root)
    else:
        chi = 0.5 * eps * eps / (root - D)
    return chi, 0.5 * (1.0 + D / root)


@njit(cache=True)
def untangle_energy_3d(Y, S, Rinv, vol, eps, theta, grad):
    """Garanzha's regularised energy and its gradient for tets (reference: ``untangle._energy``).

    Y (n, 3) positions; S (m, 4) tets; Rinv (m, 3, 3) inverse rest edge matrices; vol (m,)
    weights; grad (n, 3) is overwritten with dE/dY.
    """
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
def untangle_energy_2d(Y, S, Rinv, vol, eps, theta, grad):
    """Triangle version of :func:`untangle_energy_3d`."""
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


# ----------------------------------------------------------------------------- 2D ARAP


@njit(cache=True)
def arap2d_edge_targets(R, U, F, out):
    """Local step of 2D ARAP (reference: ``Arap2D._fit_triangles``): for every triangle, the
    rotation best fitting its rest shape to ``U``, applied to the rest edges.

    R (f, 3, 2) rest triangle vertices; U (n, 2); F (f, 3); out (3 f, 2): row 3 t + k is the
    target of edge F[t, k] -> F[t, k + 1].
    """
    for t in range(F.shape[0]):
        rcx = (R[t, 0, 0] + R[t, 1, 0] + R[t, 2, 0]) / 3
        rcy = (R[t, 0, 1] + R[t, 1, 1] + R[t, 2, 1]) / 3
        xcx = (U[F[t, 0], 0] + U[F[t, 1], 0] + U[F[t, 2], 0]) / 3
        xcy = (U[F[t, 0], 1] + U[F[t, 1], 1] + U[F[t, 2], 1]) / 3
        s = 0.0
        c = 0.0
        for k in range(3):
            rx, ry = R[t, k, 0] - rcx, R[t, k, 1] - rcy
            x, y = U[F[t, k], 0] - xcx, U[F[t, k], 1] - xcy
            s += rx * y - ry * x
            c += rx * x + ry * y
        nrm = np.hypot(s, c)
        if nrm > 0:
            cs, sn = c / nrm, s / nrm
        else:
            cs, sn = 1.0, 0.0
        for k in range(3):
            k1 = (k + 1) % 3
            ex, ey = R[t, k1, 0] - R[t, k, 0], R[t, k1, 1] - R[t, k, 1]
            out[3 * t + k, 0] = cs * ex - sn * ey
            out[3 * t + k, 1] = sn * ex + cs * ey


@njit(cache=True)
def _flip_root(U, d, a, b, c):
    e1x, e1y = U[b, 0] - U[a, 0], U[b, 1] - U[a, 1]
    e2x, e2y = U[c, 0] - U[a, 0], U[c, 1] - U[a, 1]
    f1x, f1y = d[b, 0] - d[a, 0], d[b, 1] - d[a, 1]
    f2x, f2y = d[c, 0] - d[a, 0], d[c, 1] - d[a, 1]
    qa = f1x * f2y - f1y * f2x
    qb = e1x * f2y - e1y * f2x + f1x * e2y - f1y * e2x
    qc = e1x * e2y - e1y * e2x
    best = np.inf
    if abs(qa) <= 1e-300:
        if qb != 0:
            r = -qc / qb
            if r > 0:
                best = r
        return best
    disc = qb * qb - 4 * qa * qc
    if disc < 0:
        return best
    sq = np.sqrt(disc)
    q = -0.5 * (qb + (sq if qb >= 0 else -sq))
    if q != 0:
        r = qc / q
        if r > 0 and r < best:
            best = r
    r = q / qa
    if r > 0 and r < best:
        best = r
    return best


@njit(cache=True)
def flip_safe_step(U, d, F, good, shrink):
    """Step length along ``d`` keeping every ``good`` triangle's orientation (reference:
    ``arap2d.triangle_flip_steps`` and the loop in ``Arap2D.refine``): vertices of triangles
    that would flip before ``1 / shrink`` are frozen (``d`` zeroed in place), up to 8 rounds,
    then the step is ``min(1, shrink * first flip)``."""
    for _ in range(8):
        blocked = False
        for t in range(F.shape[0]):
            if good[t] and _flip_root(U, d, F[t, 0], F[t, 1], F[t, 2]) < 1.0 / shrink:
                blocked = True
                for k in range(3):
                    d[F[t, k], 0] = 0.0
                    d[F[t, k], 1] = 0.0
        if not blocked:
            break
    first = np.inf
    for t in range(F.shape[0]):
        if good[t]:
            r = _flip_root(U, d, F[t, 0], F[t, 1], F[t, 2])
            if r < first:
                first = r
    return min(1.0, shrink * first)


def warm_up() -> float:
    """Compile (or load from cache) every kernel; returns the seconds spent."""
    t = time.perf_counter()
    Y = np.random.default_rng(0).normal(size=(4, 3))
    untangle_energy_3d(Y, np.array([[0, 1, 2, 3]]), np.eye(3)[None].copy(), np.ones(1), 1e-3, 0.01, np.zeros_like(Y))
    untangle_energy_2d(Y[:3, :2].copy(), np.array([[0, 1, 2]]), np.eye(2)[None].copy(), np.ones(1), 1e-3, 0.01, np.zeros((3, 2)))
    F = np.array([[0, 1, 2]])
    U = Y[:3, :2].copy()
    arap2d_edge_targets(U[None].copy(), U, F, np.zeros((3, 2)))
    flip_safe_step(U, np.zeros_like(U), F, np.ones(1, np.bool_), 0.9)
    return time.perf_counter() - t


__all__ = ["untangle_energy_3d", "untangle_energy_2d", "arap2d_edge_targets", "flip_safe_step", "warm_up", "prange"]
