"""Compiled twin of :mod:`sketchex.example.shared.arap2d` (numba): the local step, the flip-safe
step length and the whole flip-safe refine loop. ``arap2d_edge_targets`` is tested against
``Arap2D._fit_triangles``, ``flip_safe_step`` against ``arap2d.triangle_flip_steps`` and
``arap2d_refine`` step for step against the numpy loop of ``Arap2D.refine``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ..._sparse_kernels import lu_solve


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


@njit(cache=True)
def arap2d_refine(R, U, F, free, Dp, Di, Dx, fixed_rhs, perm_r, perm_c, Lp, Li, Lx, Up, Ui, Ux, Ud, oriented, sign, iterations, stop, shrink):
    """The loop of ``Arap2D.refine`` in one call (reference: ``refine(compiled=False)``):
    local step, global solve ``L u = D^T t - L_uq q`` on the free rows (``Dp, Di, Dx``: CSR
    of D^T's free rows), a step along the update as far as keeps every ``good`` triangle
    oriented, until the step moves no vertex more than ``stop``. ``U`` is updated in place;
    returns the iterations run."""
    nf = free.shape[0]
    edge_t = np.empty((3 * F.shape[0], 2))
    rhs = np.empty((nf, 2))
    sol = np.empty((nf, 2))
    work = np.empty(nf)
    d = np.zeros_like(U)
    good = np.empty(F.shape[0], np.bool_)
    it = 0
    for it in range(1, iterations + 1):
        arap2d_edge_targets(R, U, F, edge_t)
        for r in range(nf):
            ax = 0.0
            ay = 0.0
            for p in range(Dp[r], Dp[r + 1]):
                ax += Dx[p] * edge_t[Di[p], 0]
                ay += Dx[p] * edge_t[Di[p], 1]
            rhs[r, 0] = ax - fixed_rhs[r, 0]
            rhs[r, 1] = ay - fixed_rhs[r, 1]
        lu_solve(perm_r, perm_c, Lp, Li, Lx, Up, Ui, Ux, Ud, rhs, sol, work)
        for r in range(nf):
            d[free[r], 0] = sol[r, 0] - U[free[r], 0]
            d[free[r], 1] = sol[r, 1] - U[free[r], 1]
        for t in range(F.shape[0]):
            a, b, c = F[t, 0], F[t, 1], F[t, 2]
            area = (U[b, 0] - U[a, 0]) * (U[c, 1] - U[a, 1]) - (U[b, 1] - U[a, 1]) * (U[c, 0] - U[a, 0])
            good[t] = oriented[t] and ((area > 0 and sign[t] > 0) or (area < 0 and sign[t] < 0))
        alpha = flip_safe_step(U, d, F, good, shrink)
        dmax = 0.0
        for r in range(nf):
            i = free[r]
            dmax = max(dmax, abs(d[i, 0]), abs(d[i, 1]))
            U[i, 0] += alpha * d[i, 0]
            U[i, 1] += alpha * d[i, 1]
        if alpha * dmax < stop:
            break
    return it
