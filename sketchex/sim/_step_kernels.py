"""Compiled twin of :mod:`sketchex.sim.shape_matching` (numba): the fused example-based
shape-matching step and its parts (the clusters' rotations: ``_rotation_kernels``).

``sm_step`` is tested against ``shape_matching.step_reference`` (positions after 1,000
steps), ``sm_part`` to make up the step exactly, the two builds to agree bit for bit.

About 480 lines: the fused step and the parts it is made of. ``sm_part`` runs those same
functions one at a time (the benchmark's per-part costs), so splitting them over modules
would split one step.
"""

from __future__ import annotations

import dataclasses
import types
from collections import namedtuple
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .params import Params

from ._rotation_kernels import _rotation_robust, rotations_newton

# Both are here, in the file whose functions read them, not imported: numba bakes a global
# into the build it caches, and reloads a cached build while its own file is unchanged.
FAST = {"contract"}  # LLVM may fuse a * b + c into one FMA (rounded once); no reassociation, NaN checks kept
ROTATION_BLOCK = 32  # clusters a block of the rotations' arrays holds (the last one padded with F = I)
POINT_BLOCK = 128  # points the per-point parts take at a time (the threaded build's unit of work)


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _handle_offset(k, t, key_ptr, key_t, key_off, out):
    """Handle ``k``'s offset at time ``t``: linear between its keyframes, held outside them
    (reference: ``scene.handle_offsets``)."""
    a, b = key_ptr[k], key_ptr[k + 1]
    if t <= key_t[a]:
        for j in range(3):
            out[j] = key_off[a, j]
        return
    for r in range(a, b - 1):
        if t <= key_t[r + 1]:
            f = (t - key_t[r]) / (key_t[r + 1] - key_t[r])
            for j in range(3):
                out[j] = key_off[r, j] + f * (key_off[r + 1, j] - key_off[r, j])
            return
    for j in range(3):
        out[j] = key_off[b - 1, j]


@njit(cache=True, error_model="numpy", inline="always")
def _block_moments(b, X, Vel, mass, out):
    """Points block b's mass and first moments of position and velocity (``out[b]``: M,
    sum m x, sum m v)."""
    lo = b * POINT_BLOCK
    hi = min(X.shape[0], lo + POINT_BLOCK)
    M = mx = my = mz = vx = vy = vz = 0.0
    for i in range(lo, hi):
        m = mass[i]
        M += m
        mx += m * X[i, 0]
        my += m * X[i, 1]
        mz += m * X[i, 2]
        vx += m * Vel[i, 0]
        vy += m * Vel[i, 1]
        vz += m * Vel[i, 2]
    out[b, 0], out[b, 1], out[b, 2], out[b, 3], out[b, 4], out[b, 5], out[b, 6] = M, mx, my, mz, vx, vy, vz


@njit(cache=True, error_model="numpy", inline="always")
def _block_angular(b, X, Vel, mass, xc, vc, out):
    """Points block b's angular momentum about the centre of mass ``xc`` (velocities relative
    to ``vc``) and inertia tensor (``out[b]``: L, then I00, I11, I22, I01, I02, I12)."""
    lo = b * POINT_BLOCK
    hi = min(X.shape[0], lo + POINT_BLOCK)
    L0 = L1 = L2 = i00 = i11 = i22 = i01 = i02 = i12 = 0.0
    for i in range(lo, hi):
        rx, ry, rz = X[i, 0] - xc[0], X[i, 1] - xc[1], X[i, 2] - xc[2]
        vx, vy, vz = Vel[i, 0] - vc[0], Vel[i, 1] - vc[1], Vel[i, 2] - vc[2]
        m = mass[i]
        L0 += m * (ry * vz - rz * vy)
        L1 += m * (rz * vx - rx * vz)
        L2 += m * (rx * vy - ry * vx)
        rr = rx * rx + ry * ry + rz * rz
        i00 += m * (rr - rx * rx)
        i11 += m * (rr - ry * ry)
        i22 += m * (rr - rz * rz)
        i01 -= m * rx * ry
        i02 -= m * rx * rz
        i12 -= m * ry * rz
    out[b, 0], out[b, 1], out[b, 2], out[b, 3], out[b, 4], out[b, 5], out[b, 6], out[b, 7], out[b, 8] = L0, L1, L2, i00, i11, i22, i01, i02, i12


@njit(cache=True, error_model="numpy")
def _angular_velocity(ang):
    """The body's angular velocity ``I^-1 L`` from the blocks' sums (:func:`_block_angular`),
    added in block order (the same in both builds), by Cramer's rule; a degenerate inertia
    (a collinear body) gives 0."""
    t = np.zeros(9)
    for b in range(ang.shape[0]):
        for a in range(9):
            t[a] += ang[b, a]
    L0, L1, L2 = t[0], t[1], t[2]
    I00, I11, I22, I01, I02, I12 = t[3], t[4], t[5], t[6], t[7], t[8]
    c00 = I11 * I22 - I12 * I12
    c01 = I12 * I02 - I01 * I22
    c02 = I01 * I12 - I11 * I02
    det = I00 * c00 + I01 * c01 + I02 * c02
    tr = I00 + I11 + I22
    om = np.zeros(3)
    if abs(det) > 1e-12 * tr * tr * tr:
        c11 = I00 * I22 - I02 * I02
        c12 = I02 * I01 - I00 * I12
        c22 = I00 * I11 - I01 * I01
        om[0] = (c00 * L0 + c01 * L1 + c02 * L2) / det
        om[1] = (c01 * L0 + c11 * L1 + c12 * L2) / det
        om[2] = (c02 * L0 + c12 * L1 + c22 * L2) / det
    return om


@njit(cache=True, error_model="numpy", inline="always")
def _block_points(b, X, Vel, vel0, k_damp, xc, vc, om, h, pn, pc, pf, pr, resting, vcap, handle, offs, base, out):
    """Points block b: the damping's pull toward the rigid motion ``(vc, om)`` about ``xc``,
    the speed cap, the handles, the collision planes and the position update (``out[b]``:
    contacts, capped points, the largest squared speed)."""
    lo = b * POINT_BLOCK
    hi = min(X.shape[0], lo + POINT_BLOCK)
    P = pc.shape[0]
    contacts = 0
    capped = 0
    vmax = 0.0
    for i in range(lo, hi):
        if k_damp > 0:
            rx, ry, rz = X[i, 0] - xc[0], X[i, 1] - xc[1], X[i, 2] - xc[2]
            Vel[i, 0] += k_damp * (vc[0] + om[1] * rz - om[2] * ry - Vel[i, 0])
            Vel[i, 1] += k_damp * (vc[1] + om[2] * rx - om[0] * rz - Vel[i, 1])
            Vel[i, 2] += k_damp * (vc[2] + om[0] * ry - om[1] * rx - Vel[i, 2])
        sp2 = Vel[i, 0] ** 2 + Vel[i, 1] ** 2 + Vel[i, 2] ** 2
        if sp2 > vcap * vcap:  # stability guard: no point moves more than the cap in one step
            f = vcap / np.sqrt(sp2)
            Vel[i, 0] *= f
            Vel[i, 1] *= f
            Vel[i, 2] *= f
            capped += 1
        k = handle[i]
        if k >= 0:  # moved by its handle: exactly where it puts it, with the velocity that takes it there
            for a in range(3):
                target = base[i, a] + offs[k, a]
                Vel[i, a] = (target - X[i, a]) / h
                X[i, a] = target
        else:
            for q in range(P):
                nx, ny, nz = pn[q, 0], pn[q, 1], pn[q, 2]
                if nx * (X[i, 0] + h * Vel[i, 0]) + ny * (X[i, 1] + h * Vel[i, 1]) + nz * (X[i, 2] + h * Vel[i, 2]) < pc[q]:
                    # contact (velocity level): an impact (already moving into the plane fast before
                    # this step's goal pull) bounces, a resting contact lands on the plane
                    contacts += 1
                    vn = nx * Vel[i, 0] + ny * Vel[i, 1] + nz * Vel[i, 2]
                    if nx * vel0[i, 0] + ny * vel0[i, 1] + nz * vel0[i, 2] < -resting:
                        vn_new = -pr[q] * vn
                    else:
                        vn_new = (pc[q] - (nx * X[i, 0] + ny * X[i, 1] + nz * X[i, 2])) / h
                    keep = 1.0 - pf[q]
                    Vel[i, 0] = (Vel[i, 0] - vn * nx) * keep + vn_new * nx
                    Vel[i, 1] = (Vel[i, 1] - vn * ny) * keep + vn_new * ny
                    Vel[i, 2] = (Vel[i, 2] - vn * nz) * keep + vn_new * nz
            for a in range(3):
                X[i, a] += h * Vel[i, a]
            for q in range(P):
                d = pc[q] - (pn[q, 0] * X[i, 0] + pn[q, 1] * X[i, 1] + pn[q, 2] * X[i, 2])
                if d > 0:
                    for a in range(3):
                        X[i, a] += d * pn[q, a]
        sp2 = Vel[i, 0] ** 2 + Vel[i, 1] ** 2 + Vel[i, 2] ** 2
        if sp2 > vmax:
            vmax = sp2
    out[b, 0], out[b, 1], out[b, 2] = contacts, capped, vmax


@njit(cache=True, error_model="numpy", inline="always")
def _finish_scratch(n, handles):
    """:func:`_finish`'s scratch for ``n`` points and ``handles`` handles, made once a call."""
    nb = (n + POINT_BLOCK - 1) // POINT_BLOCK
    return np.empty((nb, 7)), np.empty((nb, 9)), np.empty((nb, 3)), np.zeros((max(handles, 1), 3))


@njit(cache=True, error_model="numpy", inline="always")
def _finish(X, Vel, vel0, mass, k_damp, h, pn, pc, pf, pr, resting, vcap, handle, key_ptr, key_t, key_off, base, t, scratch):
    """Rigid-motion-preserving damping (Mueller 2007), the handles, the collision planes and
    the position update, over blocks of points (in parallel in the threaded build; the sums
    are made per block and added in block order, so both builds give the same numbers).
    ``vel0`` is each point's velocity at the start of the step (before the goal pull), which
    tells an impact from a resting contact. A handled point goes where its handle puts it at
    ``t + h`` (from ``base``, its start position); planes ``pn . x >= pc`` (friction ``pf``,
    restitution ``pr``). Reference: ``shape_matching.rigid_damping``, ``collide_planes``,
    ``move_handles``. Speeds above ``vcap`` are scaled down to it first. ``scratch``:
    :func:`_finish_scratch`. Returns (contacts, capped points, max speed)."""
    mom, ang, fin, offs = scratch
    nb = mom.shape[0]
    xc = np.zeros(3)
    vc = np.zeros(3)
    om = np.zeros(3)
    if k_damp > 0:
        for b in prange(nb):
            _block_moments(b, X, Vel, mass, mom)
        M = 0.0
        for b in range(nb):
            M += mom[b, 0]
            for a in range(3):
                xc[a] += mom[b, 1 + a]
                vc[a] += mom[b, 4 + a]
        xc /= M
        vc /= M
        for b in prange(nb):
            _block_angular(b, X, Vel, mass, xc, vc, ang)
        om = _angular_velocity(ang)
    for k in range(key_ptr.shape[0] - 1):
        _handle_offset(k, t + h, key_ptr, key_t, key_off, offs[k])
    for b in prange(nb):
        _block_points(b, X, Vel, vel0, k_damp, xc, vc, om, h, pn, pc, pf, pr, resting, vcap, handle, offs, base, fin)
    contacts = 0
    capped = 0
    vmax = 0.0
    for b in range(nb):
        contacts += int(fin[b, 0])
        capped += int(fin[b, 1])
        vmax = max(vmax, fin[b, 2])
    return contacts, capped, np.sqrt(vmax)


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _deformation(c, X, ptr, members, wn, mwqb, rin, centre):
    """Cluster c's centre and best-fit map ``F = A_pq A_qq`` (row-major into its block of ``rin``, rows 0-8), in one
    pass over its members: since sum_i m_i q_i = 0, ``A_pq = sum m_i x_i q_i^T``, and
    ``mwqb`` = ``A_qq^T m_i q_i`` folds the moment in, so ``F = sum_i x_i mwqb_i^T``; taken
    relative to the first member for precision far from the origin."""
    i0 = members[ptr[c]]
    ox, oy, oz = X[i0, 0], X[i0, 1], X[i0, 2]
    cx = cy = cz = 0.0
    a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0
    for r in range(ptr[c], ptr[c + 1]):
        i = members[r]
        px, py, pz = X[i, 0] - ox, X[i, 1] - oy, X[i, 2] - oz
        cx += wn[r] * px
        cy += wn[r] * py
        cz += wn[r] * pz
        q0, q1, q2 = mwqb[r, 0], mwqb[r, 1], mwqb[r, 2]
        a00 += px * q0
        a01 += px * q1
        a02 += px * q2
        a10 += py * q0
        a11 += py * q1
        a12 += py * q2
        a20 += pz * q0
        a21 += pz * q1
        a22 += pz * q2
    f = rin[c // ROTATION_BLOCK]
    l = c % ROTATION_BLOCK
    f[0, l], f[1, l], f[2, l], f[3, l], f[4, l], f[5, l], f[6, l], f[7, l], f[8, l] = a00, a01, a02, a10, a11, a12, a20, a21, a22
    centre[c, 0], centre[c, 1], centre[c, 2] = cx + ox, cy + oy, cz + oz


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _store_rotation(c, rin, rot, w, x, y, z):
    """Cluster c's rotation ``(w, x, y, z)`` as this step's (``rin`` rows 9-12, last step's
    moved to 13-16) and as a matrix (``rot[c]``, row-major)."""
    R, l = rin[c // ROTATION_BLOCK], c % ROTATION_BLOCK
    R[13, l], R[14, l], R[15, l], R[16, l] = R[9, l], R[10, l], R[11, l], R[12, l]
    R[9, l], R[10, l], R[11, l], R[12, l] = w, x, y, z
    r = rot[c]
    r[0], r[1], r[2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
    r[3], r[4], r[5] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
    r[6], r[7], r[8] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _take_rotation(c, rin, qout, rot):
    """Cluster c's rotation from :func:`rotations_newton` stored (:func:`_store_rotation`);
    whether it was taken (if not, :func:`_robust_rotation` replaces it)."""
    Q, l = qout[c // ROTATION_BLOCK], c % ROTATION_BLOCK
    _store_rotation(c, rin, rot, Q[1, l], Q[2, l], Q[3, l], Q[4, l])
    return Q[0, l] != 0.0


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _robust_rotation(c, rin, rot, max_iter, tol):
    """Cluster c's rotation where Newton's three steps did not take it, from last step's
    (:func:`_rotation_robust`), stored over :func:`_take_rotation`'s."""
    R, l = rin[c // ROTATION_BLOCK], c % ROTATION_BLOCK
    qw, qx, qy, qz = R[13, l], R[14, l], R[15, l], R[16, l]
    R[9, l], R[10, l], R[11, l], R[12, l] = qw, qx, qy, qz  # _store_rotation moves these back to 13-16
    w, x, y, z = _rotation_robust(R[0:9, l], qw, qx, qy, qz, max_iter, tol)
    _store_rotation(c, rin, rot, w, x, y, z)


@njit(cache=True, error_model="numpy", inline="always")
def _stretch(c, rin, rot, K, D, rhs_out):
    """Cluster c's row of the weight solve's right-hand side, ``D_c^T vec(U - I)``, from its
    stretch ``U = R^T F`` (symmetrised; not kept)."""
    f, l = rin[c // ROTATION_BLOCK], c % ROTATION_BLOCK
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = f[0, l], f[1, l], f[2, l], f[3, l], f[4, l], f[5, l], f[6, l], f[7, l], f[8, l]
    R = rot[c]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R[0], R[1], R[2], R[3], R[4], R[5], R[6], R[7], R[8]
    u00 = r00 * f00 + r10 * f10 + r20 * f20
    u11 = r01 * f01 + r11 * f11 + r21 * f21
    u22 = r02 * f02 + r12 * f12 + r22 * f22
    u01 = 0.5 * ((r00 * f01 + r10 * f11 + r20 * f21) + (r01 * f00 + r11 * f10 + r21 * f20))
    u02 = 0.5 * ((r00 * f02 + r10 * f12 + r20 * f22) + (r02 * f00 + r12 * f10 + r22 * f20))
    u12 = 0.5 * ((r01 * f02 + r11 * f12 + r21 * f22) + (r02 * f01 + r12 * f11 + r22 * f21))
    e00, e11, e22 = u00 - 1.0, u11 - 1.0, u22 - 1.0
    Dc = D[c]
    for k in range(K - 1):
        rhs_out[c, k] = (Dc[0, k] * e00 + Dc[1, k] * u01 + Dc[2, k] * u02 + Dc[3, k] * u01 + Dc[4, k] * e11 + Dc[5, k] * u12
                         + Dc[6, k] * u02 + Dc[7, k] * u12 + Dc[8, k] * e22)


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _weights(rhs, normal_inv, K, clamp, beta, w):
    """Global example weights: least squares with sum 1, clamped (one pass, bounded), blended
    toward the rest shape by beta. Reference: ``shape_matching.estimate_weights``. Returns
    how many weights were clamped."""
    C = rhs.shape[0]
    tot = np.zeros(K - 1)
    for c in range(C):  # fixed order: bit-reproducible
        for k in range(K - 1):
            tot[k] += rhs[c, k]
    s = 0.0
    for k in range(K - 1):
        acc = 0.0
        for l in range(K - 1):
            acc += normal_inv[k, l] * tot[l]
        w[k + 1] = acc
        s += acc
    w[0] = 1.0 - s
    clamped = 0
    if clamp:
        pos = 0.0
        for k in range(K):
            if w[k] < 0:
                w[k] = 0.0
                clamped += 1
            pos += w[k]
        if pos < 1e-12:
            for k in range(K):
                w[k] = 0.0
            w[0] = 1.0
        else:
            for k in range(K):
                w[k] /= pos
    for k in range(K):
        w[k] *= beta
    w[0] += 1.0 - beta
    return clamped


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _blend(o, wk, l, first):
    """``l (+)= wk o``, flat: in vector code."""
    if first:
        for t in range(l.shape[0]):
            l[t] = wk * o[t]
    else:
        for t in range(l.shape[0]):
            l[t] += wk * o[t]


@njit(cache=True, error_model="numpy", inline="always")
def _goals_velocities(b, X, Vel, vel0, vptr, vcid, offsets, rot, centre, w, active, alpha, h, g, lin_damp):
    """Points ``b * POINT_BLOCK`` on (as many): each one's goal, the mean over its clusters c
    of ``R_c sum_k w_k o_ik + c_c`` (``o_ik`` its offset in cluster c's example k,
    ``Model.offsets``, made once: the same as blending the stretches first,
    ``R (sum_k w_k U_ck q + sum_k w_k s_ik) + c``), and its velocity pulled toward it, with
    gravity and air drag. The block's memberships are contiguous (point-major), so their
    offsets are blended first, example by example in vector code into a buffer the size of
    the block, reading only the examples in ``active`` (weight not 0: the clamp zeroes some
    most steps); no per-member goal is stored."""
    n = X.shape[0]
    lo = b * POINT_BLOCK
    hi = min(n, lo + POINT_BLOCK)
    j0, j1 = vptr[lo], vptr[hi]
    l = np.empty(3 * (j1 - j0))
    first = True
    for k in active:
        _blend(offsets[k, 3 * j0 : 3 * j1], w[k], l, first)
        first = False
    for i in range(lo, hi):
        vel0[i, 0] = Vel[i, 0]
        vel0[i, 1] = Vel[i, 1]
        vel0[i, 2] = Vel[i, 2]
        gx = gy = gz = 0.0
        for j in range(vptr[i], vptr[i + 1]):
            t = 3 * (j - j0)
            lx, ly, lz = l[t], l[t + 1], l[t + 2]
            c = vcid[j]
            R = rot[c]
            gx += R[0] * lx + R[1] * ly + R[2] * lz + centre[c, 0]
            gy += R[3] * lx + R[4] * ly + R[5] * lz + centre[c, 1]
            gz += R[6] * lx + R[7] * ly + R[8] * lz + centre[c, 2]
        cnt = vptr[i + 1] - vptr[i]
        Vel[i, 0] = (Vel[i, 0] + alpha * (gx / cnt - X[i, 0]) / h + h * g[0]) * lin_damp
        Vel[i, 1] = (Vel[i, 1] + alpha * (gy / cnt - X[i, 1]) / h + h * g[1]) * lin_damp
        Vel[i, 2] = (Vel[i, 2] + alpha * (gz / cnt - X[i, 2]) / h + h * g[2]) * lin_damp


class Model(NamedTuple):
    """What the step reads and never writes, built once per simulator (``Simulator.model``):
    the clusters, the examples and the parameters (``p``: :class:`sim.params.Params` by name,
    ``floor_height`` None as NaN), with the values derived from them."""

    p: tuple  # the parameters, by name (a numba-typed copy of sim.params.Params)
    mass: np.ndarray  # (n,)
    ptr: np.ndarray  # (C + 1,) cluster -> membership rows
    members: np.ndarray  # (M,)
    wn: np.ndarray  # (M,) member mass over its cluster's
    mwqb: np.ndarray  # (M, 3) A_qq^T (member mass times rest offset): F = sum_i x_i mwqb_i^T
    vptr: np.ndarray  # (n + 1,) point -> its memberships, point-major
    vcid: np.ndarray  # (M,) the cluster of each point-major membership
    offsets: np.ndarray  # (K, 3M) each example's offsets of the memberships, point-major, flat: U_ck q_i (+ the residual from the cluster's linear fit)
    K: int  # examples, rest included
    D: np.ndarray  # (C, 9, K - 1) weight solve's projection
    normal_inv: np.ndarray  # (K - 1, K - 1)
    lin_damp: float  # per-step velocity factor of the air drag
    k_damp: float  # per-step factor of the rigid-motion damping
    gravity: np.ndarray  # (3,) the scene's (sim.scene.Scene)
    pn: np.ndarray  # (P, 3) planes' unit normals
    pc: np.ndarray  # (P,) and offsets: the allowed side is pn . x >= pc
    pf: np.ndarray  # (P,) friction
    pr: np.ndarray  # (P,) restitution
    handle: np.ndarray  # (n,) handle moving each vertex, -1 for none
    key_ptr: np.ndarray  # (H + 1,) handle -> keyframe rows
    key_t: np.ndarray  # (keys,) seconds
    key_off: np.ndarray  # (keys, 3) offsets from the start positions
    resting: float  # normal speed below which a contact is resting
    vcap: float  # speed cap (stability guard)
    max_iter: int  # rotation iterations at most
    tol: float


class State(NamedTuple):
    """What the step moves on (``Simulator.kstate``): positions, velocities, weights, the warm
    rotations, and scratch arrays (maps, rotations, centres, weight rhs)."""

    X: np.ndarray
    Vel: np.ndarray
    vel0: np.ndarray  # (n, 3) velocity at the start of the step
    base: np.ndarray  # (n, 3) start positions (the handles' offsets are from them)
    t: np.ndarray  # (1,) time
    w: np.ndarray
    rin: np.ndarray  # (blocks, 17, ROTATION_BLOCK) the clusters' maps F (rows 0-8) and rotations, last step's and the one's before (9-12, 13-16)
    qout: np.ndarray  # (blocks, 5, ROTATION_BLOCK) Newton's rotations: taken (row 0), quaternion (1-4); see rotations_newton
    taken: np.ndarray  # (C,) bool: Newton's rotation taken
    rot: np.ndarray  # (C, 9) the rotations, row-major
    centre: np.ndarray
    rhs: np.ndarray


def _sm_step(n_steps, m, s):
    """``n_steps`` fused shape-matching steps on the bundles ``m`` (:class:`Model`) and ``s``
    (:class:`State`) (reference: ``shape_matching.step_reference``): the clusters' maps, their
    rotations (in vector code, over blocks of clusters) and stretches in parallel (in loops
    apart: one loop doing all per cluster compiles to slower code, measured), the few
    rotations Newton leaves the robust way, the weight solve,
    the goals and velocity update, the rigid damping, planes and positions in parallel over blocks of
    points.
    Several steps per call spare the call's cost. Returns (clamped, contacts, capped, max
    speed) summed / maxed."""
    p = m.p
    X, Vel, vel0, base, t, w, rin, qout, taken, rot, centre, rhs = s
    # plain locals: the threaded loops cannot take the bundles themselves
    ptr, members, wn, mwqb, K, D, vptr, vcid, offsets = m.ptr, m.members, m.wn, m.mwqb, m.K, m.D, m.vptr, m.vcid, m.offsets
    max_iter, tol, lin_damp = m.max_iter, m.tol, m.lin_damp
    alpha, h, g = p.alpha, p.dt, m.gravity
    C = ptr.shape[0] - 1
    n = X.shape[0]
    clamped = 0
    contacts = 0
    capped = 0
    vmax = 0.0
    scratch = _finish_scratch(n, m.key_ptr.shape[0] - 1)
    for _ in range(n_steps):
        for c in prange(C):
            _deformation(c, X, ptr, members, wn, mwqb, rin, centre)
        for b in prange(rin.shape[0]):
            rotations_newton(rin[b], qout[b], tol)
        for c in prange(C):
            taken[c] = _take_rotation(c, rin, qout, rot)
        for c in range(C):
            if not taken[c]:
                _robust_rotation(c, rin, rot, max_iter, tol)
        if K > 1:
            for c in prange(C):
                _stretch(c, rin, rot, K, D, rhs)
            clamped += _weights(rhs, m.normal_inv, K, p.clamp_weights, p.beta, w)
        active = np.flatnonzero(w).astype(np.uint32)
        for b in prange((n + POINT_BLOCK - 1) // POINT_BLOCK):
            _goals_velocities(b, X, Vel, vel0, vptr, vcid, offsets, rot, centre, w, active, alpha, h, g, lin_damp)
        cn, cp, vm = _finish(X, Vel, vel0, m.mass, m.k_damp, h, m.pn, m.pc, m.pf, m.pr, m.resting, m.vcap, m.handle, m.key_ptr, m.key_t, m.key_off, base, t[0], scratch)
        t[0] += h
        contacts += cn
        capped += cp
        vmax = max(vmax, vm)
    return clamped, contacts, capped, vmax


PARTS = ("cluster maps (centres, A_pq A_qq)", "rotations (Newton polar in vector code, robust fallback)", "stretches (U = R^T F, weight rhs)", "weights (least squares, clamp)",
         "goals and velocity (blend in vector code, rotate, average)", "damping, planes, positions")


@njit(cache=True, error_model="numpy")
def sm_part(part, reps, m, s):
    """One part of the fused step (``PARTS[part]``; ``len(PARTS)``: none), serially, ``reps``
    times: the benchmark's per-part costs of the compiled step. The state moves on as the
    parts run."""
    p = m.p
    X, Vel, vel0, base, t, w, rin, qout, taken, rot, centre, rhs = s
    C = m.ptr.shape[0] - 1
    n = X.shape[0]
    scratch = _finish_scratch(n, m.key_ptr.shape[0] - 1)
    for _ in range(reps):
        if part == 0:
            for c in range(C):
                _deformation(c, X, m.ptr, m.members, m.wn, m.mwqb, rin, centre)
        elif part == 1:
            for b in range(rin.shape[0]):
                rotations_newton(rin[b], qout[b], m.tol)
            for c in range(C):
                taken[c] = _take_rotation(c, rin, qout, rot)
            for c in range(C):
                if not taken[c]:
                    _robust_rotation(c, rin, rot, m.max_iter, m.tol)
        elif part == 2:
            if m.K > 1:
                for c in range(C):
                    _stretch(c, rin, rot, m.K, m.D, rhs)
        elif part == 3:
            if m.K > 1:
                _weights(rhs, m.normal_inv, m.K, p.clamp_weights, p.beta, w)
        elif part == 4:
            active = np.flatnonzero(w).astype(np.uint32)
            for b in range((n + POINT_BLOCK - 1) // POINT_BLOCK):
                _goals_velocities(b, X, Vel, vel0, m.vptr, m.vcid, m.offsets, rot, centre, w, active, p.alpha, p.dt, m.gravity, m.lin_damp)
        elif part == 5:
            _finish(X, Vel, vel0, m.mass, m.k_damp, p.dt, m.pn, m.pc, m.pf, m.pr, m.resting, m.vcap, m.handle, m.key_ptr, m.key_t, m.key_off, base, t[0], scratch)
            t[0] += p.dt


# The step reads the parameters by name. The class is defined here, at import, from
# Params' fields: numba's disk cache keys a build by its argument types and can only reload
# one whose classes it can import again (a class made per call recompiled every run).
ParamsTuple = namedtuple("ParamsTuple", [f.name for f in dataclasses.fields(Params)])


def typed_params(params: Params) -> ParamsTuple:
    """``params`` as the named tuple the compiled step reads; an omitted value (None) becomes
    NaN, and so does a vector (gravity: the step reads the scene's, ``Model.gravity``)."""
    return ParamsTuple(*[float("nan") if getattr(params, k) is None or isinstance(getattr(params, k), tuple) else getattr(params, k) for k in ParamsTuple._fields])


# two builds: threaded (prange over both cores) for large meshes, serial for small ones,
# where starting threads costs more than the work
def _clone(fn, name):
    """A copy of ``fn`` under another name: numba's disk cache is keyed by the function's
    name, so two builds of one function would otherwise overwrite each other's cache."""
    g = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    g.__qualname__ = name
    return g


sm_step = njit(cache=True, parallel=True, error_model="numpy")(_clone(_sm_step, "sm_step"))
sm_step_serial = njit(cache=True, error_model="numpy")(_clone(_sm_step, "sm_step_serial"))
