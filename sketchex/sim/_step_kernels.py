"""Compiled twin of :mod:`sketchex.sim.shape_matching` (numba): the fused example-based
shape-matching step and its parts; polar decompositions of 3x3 maps.

``sm_step`` is tested against ``shape_matching.step_reference`` (positions after 1,000
steps), the polar routines against ``rotations.polar_rotations``, ``sm_part`` to make up the
step exactly.

About 660 lines: the fused step and the parts it is made of. ``sm_part`` runs those same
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

FAST = {"contract"}  # LLVM may fuse a * b + c into one FMA (rounded once); no reassociation, NaN checks kept


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _quat_to_mat(q, R):
    w, x, y, z = q[0], q[1], q[2], q[3]
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)


@njit(cache=True, error_model="numpy", fastmath=FAST)
def extract_rotation(A, q, R, max_iter, tol):
    """Rotation part of ``A (3, 3)`` by Mueller et al. 2016's iteration, warm-started from the
    unit quaternion ``q (4,)`` (updated in place; ``R`` receives the matrix). Always a proper
    rotation; at most ``max_iter`` iterations. Reference: ``rotations.polar_rotations``."""
    for _ in range(max_iter):
        _quat_to_mat(q, R)
        ox = oy = oz = 0.0
        dot = 0.0
        for k in range(3):
            rx, ry, rz = R[0, k], R[1, k], R[2, k]
            ax, ay, az = A[0, k], A[1, k], A[2, k]
            ox += ry * az - rz * ay
            oy += rz * ax - rx * az
            oz += rx * ay - ry * ax
            dot += rx * ax + ry * ay + rz * az
        inv = 1.0 / (abs(dot) + 1e-300)
        ox *= inv
        oy *= inv
        oz *= inv
        ang = np.sqrt(ox * ox + oy * oy + oz * oz)
        if ang < tol:
            break
        s = np.sin(0.5 * ang) / ang
        dw, dx, dy, dz = np.cos(0.5 * ang), ox * s, oy * s, oz * s
        w, x, y, z = q[0], q[1], q[2], q[3]
        q[0] = dw * w - dx * x - dy * y - dz * z
        q[1] = dw * x + dx * w + dy * z - dz * y
        q[2] = dw * y - dx * z + dy * w + dz * x
        q[3] = dw * z + dx * y - dy * x + dz * w
        nq = np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
        for k in range(4):
            q[k] /= nq
    _quat_to_mat(q, R)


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


@njit(cache=True, error_model="numpy")
def sm_finish(X, Vel, vel0, mass, k_damp, h, pn, pc, pf, pr, resting, vcap, handle, key_ptr, key_t, key_off, base, t):
    """Rigid-motion-preserving damping (Mueller 2007), the handles, the collision planes and
    the position update, serial (fixed summation order: runs are bit-reproducible). ``vel0`` is
    each point's velocity at the start of the step (before the goal pull), which tells an
    impact from a resting contact. A handled point goes where its handle puts it at ``t + h``
    (from ``base``, its start position); planes ``pn . x >= pc`` (friction ``pf``, restitution
    ``pr``). Reference: ``shape_matching.rigid_damping``, ``collide_planes``, ``move_handles``.
    Speeds above ``vcap`` are scaled down to it first. Returns (contacts, capped points, max
    speed)."""
    n = X.shape[0]
    if k_damp > 0:
        M = 0.0
        xc = np.zeros(3)
        vc = np.zeros(3)
        for i in range(n):
            M += mass[i]
            for a in range(3):
                xc[a] += mass[i] * X[i, a]
                vc[a] += mass[i] * Vel[i, a]
        xc /= M
        vc /= M
        L = np.zeros(3)
        I = np.zeros((3, 3))
        for i in range(n):
            rx, ry, rz = X[i, 0] - xc[0], X[i, 1] - xc[1], X[i, 2] - xc[2]
            vx, vy, vz = Vel[i, 0] - vc[0], Vel[i, 1] - vc[1], Vel[i, 2] - vc[2]
            m = mass[i]
            L[0] += m * (ry * vz - rz * vy)
            L[1] += m * (rz * vx - rx * vz)
            L[2] += m * (rx * vy - ry * vx)
            rr = rx * rx + ry * ry + rz * rz
            I[0, 0] += m * (rr - rx * rx)
            I[1, 1] += m * (rr - ry * ry)
            I[2, 2] += m * (rr - rz * rz)
            I[0, 1] -= m * rx * ry
            I[0, 2] -= m * rx * rz
            I[1, 2] -= m * ry * rz
        I[1, 0], I[2, 0], I[2, 1] = I[0, 1], I[0, 2], I[1, 2]
        # omega = I^-1 L by Cramer's rule; a degenerate inertia (a collinear body) keeps omega 0
        c00 = I[1, 1] * I[2, 2] - I[1, 2] * I[2, 1]
        c01 = I[1, 2] * I[2, 0] - I[1, 0] * I[2, 2]
        c02 = I[1, 0] * I[2, 1] - I[1, 1] * I[2, 0]
        det = I[0, 0] * c00 + I[0, 1] * c01 + I[0, 2] * c02
        tr = I[0, 0] + I[1, 1] + I[2, 2]
        om = np.zeros(3)
        if abs(det) > 1e-12 * tr * tr * tr:
            inv = np.empty((3, 3))
            inv[0, 0], inv[1, 0], inv[2, 0] = c00 / det, c01 / det, c02 / det
            inv[0, 1] = (I[0, 2] * I[2, 1] - I[0, 1] * I[2, 2]) / det
            inv[1, 1] = (I[0, 0] * I[2, 2] - I[0, 2] * I[2, 0]) / det
            inv[2, 1] = (I[0, 1] * I[2, 0] - I[0, 0] * I[2, 1]) / det
            inv[0, 2] = (I[0, 1] * I[1, 2] - I[0, 2] * I[1, 1]) / det
            inv[1, 2] = (I[0, 2] * I[1, 0] - I[0, 0] * I[1, 2]) / det
            inv[2, 2] = (I[0, 0] * I[1, 1] - I[0, 1] * I[1, 0]) / det
            for a in range(3):
                om[a] = inv[a, 0] * L[0] + inv[a, 1] * L[1] + inv[a, 2] * L[2]
        for i in range(n):
            rx, ry, rz = X[i, 0] - xc[0], X[i, 1] - xc[1], X[i, 2] - xc[2]
            tx = vc[0] + om[1] * rz - om[2] * ry
            ty = vc[1] + om[2] * rx - om[0] * rz
            tz = vc[2] + om[0] * ry - om[1] * rx
            Vel[i, 0] += k_damp * (tx - Vel[i, 0])
            Vel[i, 1] += k_damp * (ty - Vel[i, 1])
            Vel[i, 2] += k_damp * (tz - Vel[i, 2])
    contacts = 0
    capped = 0
    vmax = 0.0
    P = pc.shape[0]
    H = key_ptr.shape[0] - 1
    offs = np.zeros((max(H, 1), 3))
    for k in range(H):
        _handle_offset(k, t + h, key_ptr, key_t, key_off, offs[k])
    for i in range(n):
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
    return contacts, capped, np.sqrt(vmax)


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _polar_scalar(f00, f01, f02, f10, f11, f12, f20, f21, f22, qw, qx, qy, qz, max_iter, tol):
    """Rotation factor of F (row-major scalars): returns its quaternion and the rotation,
    row-major. Scalars in and out: the caller passes no array view per cluster.

    det F > 0 (the usual case): Higham's scaled Newton iteration
    ``X <- (zeta X + (zeta X)^-T) / 2``, quadratically convergent to the polar factor, at most
    ``max_iter`` steps. Otherwise (flat, collapsed or inverted) Mueller et al. 2016's
    iteration warm-started from the quaternion ``(qw, qx, qy, qz)``, which always yields a
    proper rotation.
    Reference: ``rotations.polar_rotations``.
    """
    det = f00 * (f11 * f22 - f12 * f21) - f01 * (f10 * f22 - f12 * f20) + f02 * (f10 * f21 - f11 * f20)
    nf = f00 * f00 + f01 * f01 + f02 * f02 + f10 * f10 + f11 * f11 + f12 * f12 + f20 * f20 + f21 * f21 + f22 * f22
    if not (det > 1e-9 * nf * np.sqrt(nf)):
        F = np.array([[f00, f01, f02], [f10, f11, f12], [f20, f21, f22]])
        R = np.empty((3, 3))
        quat = np.array([qw, qx, qy, qz])
        extract_rotation(F, quat, R, max_iter, 1e-12)
        return quat[0], quat[1], quat[2], quat[3], R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = f00, f01, f02, f10, f11, f12, f20, f21, f22
    for _ in range(max_iter):
        c00 = r11 * r22 - r12 * r21
        c01 = r12 * r20 - r10 * r22
        c02 = r10 * r21 - r11 * r20
        c10 = r02 * r21 - r01 * r22
        c11 = r00 * r22 - r02 * r20
        c12 = r01 * r20 - r00 * r21
        c20 = r01 * r12 - r02 * r11
        c21 = r02 * r10 - r00 * r12
        c22 = r00 * r11 - r01 * r10
        d = r00 * c00 + r01 * c01 + r02 * c02
        nx = r00 * r00 + r01 * r01 + r02 * r02 + r10 * r10 + r11 * r11 + r12 * r12 + r20 * r20 + r21 * r21 + r22 * r22
        nc = c00 * c00 + c01 * c01 + c02 * c02 + c10 * c10 + c11 * c11 + c12 * c12 + c20 * c20 + c21 * c21 + c22 * c22
        # zeta = (|X^-T| / |X|)^(1/2) with X^-T = C / d
        zeta = np.sqrt(np.sqrt(nc / (d * d * nx)))
        a = 0.5 * zeta
        b = 0.5 / (zeta * d)
        n00, n01, n02 = a * r00 + b * c00, a * r01 + b * c01, a * r02 + b * c02
        n10, n11, n12 = a * r10 + b * c10, a * r11 + b * c11, a * r12 + b * c12
        n20, n21, n22 = a * r20 + b * c20, a * r21 + b * c21, a * r22 + b * c22
        ch = (n00 - r00) ** 2 + (n01 - r01) ** 2 + (n02 - r02) ** 2 + (n10 - r10) ** 2 + (n11 - r11) ** 2 + (n12 - r12) ** 2 + (n20 - r20) ** 2 + (n21 - r21) ** 2 + (n22 - r22) ** 2
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = n00, n01, n02, n10, n11, n12, n20, n21, n22
        if ch < tol * tol:
            break
    # keep the quaternion in step for a warm fallback (Shepperd's method)
    tr = r00 + r11 + r22
    if tr > 0:
        s = 0.5 / np.sqrt(tr + 1.0)
        qw, qx, qy, qz = 0.25 / s, (r21 - r12) * s, (r02 - r20) * s, (r10 - r01) * s
    elif r00 > r11 and r00 > r22:
        s = 2.0 * np.sqrt(1.0 + r00 - r11 - r22)
        qw, qx, qy, qz = (r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s
    elif r11 > r22:
        s = 2.0 * np.sqrt(1.0 + r11 - r00 - r22)
        qw, qx, qy, qz = (r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s
    else:
        s = 2.0 * np.sqrt(1.0 + r22 - r00 - r11)
        qw, qx, qy, qz = (r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s
    return qw, qx, qy, qz, r00, r01, r02, r10, r11, r12, r20, r21, r22


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _polar_newton(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z, max_iter, tol):
    """Rotation of F (row-major scalars) by Newton's method on SO(3), warm-started from the
    unit quaternion ``(w, x, y, z)`` (last step's rotation).

    Maximises tr(R^T F): with M = R^T F, gradient g = (M32 - M23, M13 - M31, M21 - M12) and
    Hessian H = tr(M) I - sym(M), the step w = H^-1 g converges quadratically (two or three
    steps from a warm start). Where H is not positive definite (far from the optimum, or an
    inverted cluster) it returns the flag False so the caller can fall back. Returns (ok,
    quaternion, rotation row-major).
    """
    for _ in range(max_iter):
        r00 = 1 - 2 * (y * y + z * z)
        r01 = 2 * (x * y - w * z)
        r02 = 2 * (x * z + w * y)
        r10 = 2 * (x * y + w * z)
        r11 = 1 - 2 * (x * x + z * z)
        r12 = 2 * (y * z - w * x)
        r20 = 2 * (x * z - w * y)
        r21 = 2 * (y * z + w * x)
        r22 = 1 - 2 * (x * x + y * y)
        m00 = r00 * f00 + r10 * f10 + r20 * f20
        m01 = r00 * f01 + r10 * f11 + r20 * f21
        m02 = r00 * f02 + r10 * f12 + r20 * f22
        m10 = r01 * f00 + r11 * f10 + r21 * f20
        m11 = r01 * f01 + r11 * f11 + r21 * f21
        m12 = r01 * f02 + r11 * f12 + r21 * f22
        m20 = r02 * f00 + r12 * f10 + r22 * f20
        m21 = r02 * f01 + r12 * f11 + r22 * f21
        m22 = r02 * f02 + r12 * f12 + r22 * f22
        g0, g1, g2 = m21 - m12, m02 - m20, m10 - m01
        t = m00 + m11 + m22
        h00, h11, h22 = t - m00, t - m11, t - m22
        h01, h02, h12 = -0.5 * (m01 + m10), -0.5 * (m02 + m20), -0.5 * (m12 + m21)
        c00 = h11 * h22 - h12 * h12
        c01 = h02 * h12 - h01 * h22
        c02 = h01 * h12 - h02 * h11
        det = h00 * c00 + h01 * c01 + h02 * c02
        if not (h00 > 0 and c00 > 0 and det > 1e-12 * t * t * t):
            return False, w, x, y, z, r00, r01, r02, r10, r11, r12, r20, r21, r22
        c11 = h00 * h22 - h02 * h02
        c12 = h01 * h02 - h00 * h12
        c22 = h00 * h11 - h01 * h01
        idet = 1.0 / det
        o0 = (c00 * g0 + c01 * g1 + c02 * g2) * idet
        o1 = (c01 * g0 + c11 * g1 + c12 * g2) * idet
        o2 = (c02 * g0 + c12 * g1 + c22 * g2) * idet
        # q <- q * (1, o / 2), normalised: an exact rotation whatever the step
        hw, hx, hy, hz = 1.0, 0.5 * o0, 0.5 * o1, 0.5 * o2
        nw = w * hw - x * hx - y * hy - z * hz
        nx = w * hx + x * hw + y * hz - z * hy
        ny = w * hy - x * hz + y * hw + z * hx
        nz = w * hz + x * hy - y * hx + z * hw
        inq = 1.0 / np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        w, x, y, z = nw * inq, nx * inq, ny * inq, nz * inq
        # quadratic convergence: after a step of size d the error is of order d^2
        if o0 * o0 + o1 * o1 + o2 * o2 < tol:
            break
    return True, w, x, y, z, 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y), 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x), 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _deformation(c, X, ptr, members, wn, mwqb, F, centre):
    """Cluster c's centre and best-fit map ``F = A_pq A_qq`` (row-major into ``F[c]``), in one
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
    f = F[c]
    f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8] = a00, a01, a02, a10, a11, a12, a20, a21, a22
    centre[c, 0], centre[c, 1], centre[c, 2] = cx + ox, cy + oy, cz + oz


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _store_rotation(c, quat, rot, qw, qx, qy, qz, r00, r01, r02, r10, r11, r12, r20, r21, r22):
    quat[c, 0], quat[c, 1], quat[c, 2], quat[c, 3] = qw, qx, qy, qz
    R = rot[c]
    R[0, 0], R[0, 1], R[0, 2] = r00, r01, r02
    R[1, 0], R[1, 1], R[1, 2] = r10, r11, r12
    R[2, 0], R[2, 1], R[2, 2] = r20, r21, r22


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _scale(f):
    """1 / the largest |entry| of ``f (9,)``: the rotation of F is that of F / |F|max, so a
    collapsed cluster (F of 1e-200) does not underflow in the iterations; 0 when F is 0 or
    subnormal (whose inverse overflows): it says nothing, last step's rotation is kept."""
    sc = max(abs(f[0]), abs(f[1]), abs(f[2]), abs(f[3]), abs(f[4]), abs(f[5]), abs(f[6]), abs(f[7]), abs(f[8]))
    return 1.0 / sc if sc > 1e-290 else 0.0


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _rotation(c, F, quat, quat0, rot, max_iter, tol):
    """Cluster c's rotation by Newton's method on SO(3) (the hot loop: no robust route in it),
    started from last step's rotation turned on by last step's turn, ``q1 q0^-1 q1``: a body
    turning steadily starts one step nearer (1.8 Newton steps a cluster on Koyama's drop, 2.1
    from last step's). Returns False, storing nothing, where Newton cannot go on (far from
    that start, or an inverted cluster): :func:`_rotation_robust` does those, from last step's."""
    f = F[c]
    si = _scale(f)
    qw, qx, qy, qz = quat[c, 0], quat[c, 1], quat[c, 2], quat[c, 3]
    pw, px, py, pz = quat0[c, 0], -quat0[c, 1], -quat0[c, 2], -quat0[c, 3]
    quat0[c, 0], quat0[c, 1], quat0[c, 2], quat0[c, 3] = qw, qx, qy, qz
    if si == 0.0:
        _store_rotation(c, quat, rot, qw, qx, qy, qz, 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy), 2 * (qx * qy + qw * qz),
                        1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx), 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy))
        return True
    # the turn d = q1 q0^-1, then the start d q1
    dw = qw * pw - qx * px - qy * py - qz * pz
    dx = qw * px + qx * pw + qy * pz - qz * py
    dy = qw * py - qx * pz + qy * pw + qz * px
    dz = qw * pz + qx * py - qy * px + qz * pw
    sw = dw * qw - dx * qx - dy * qy - dz * qz
    sx = dw * qx + dx * qw + dy * qz - dz * qy
    sy = dw * qy - dx * qz + dy * qw + dz * qx
    sz = dw * qz + dx * qy - dy * qx + dz * qw
    ok, qw, qx, qy, qz, r00, r01, r02, r10, r11, r12, r20, r21, r22 = _polar_newton(f[0] * si, f[1] * si, f[2] * si, f[3] * si, f[4] * si, f[5] * si, f[6] * si, f[7] * si,
                                                                                 f[8] * si, sw, sx, sy, sz, max_iter, tol)
    if ok:
        _store_rotation(c, quat, rot, qw, qx, qy, qz, r00, r01, r02, r10, r11, r12, r20, r21, r22)
    return ok


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _rotation_robust(c, F, quat, rot, max_iter, tol):
    """Cluster c's rotation the robust way (:func:`_polar_scalar`), for the clusters
    :func:`_rotation` gave back."""
    f = F[c]
    si = _scale(f)
    qw, qx, qy, qz, r00, r01, r02, r10, r11, r12, r20, r21, r22 = _polar_scalar(f[0] * si, f[1] * si, f[2] * si, f[3] * si, f[4] * si, f[5] * si, f[6] * si, f[7] * si,
                                                                             f[8] * si, quat[c, 0], quat[c, 1], quat[c, 2], quat[c, 3], max_iter, tol)
    _store_rotation(c, quat, rot, qw, qx, qy, qz, r00, r01, r02, r10, r11, r12, r20, r21, r22)


@njit(cache=True, error_model="numpy", inline="always")
def _stretch(c, F, rot, K, D, rhs_out):
    """Cluster c's row of the weight solve's right-hand side, ``D_c^T vec(U - I)``, from its
    stretch ``U = R^T F`` (symmetrised; not kept)."""
    f = F[c]
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = f[0], f[1], f[2], f[3], f[4], f[5], f[6], f[7], f[8]
    R = rot[c]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2]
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


@njit(cache=True, error_model="numpy", inline="always")
def _goal_velocity(i, X, Vel, vel0, vptr, vcid, voffsets, rot, centre, w, active, alpha, h, g, lin_damp):
    """Point i's goal, the mean over its clusters c of ``R_c sum_k w_k o_ik + c_c`` (``o_ik``
    its offset in cluster c's example k, ``Model.voffsets``, made once: the same as blending
    the stretches first, ``R (sum_k w_k U_ck q + sum_k w_k s_ik) + c``), and its velocity
    pulled toward it, with gravity and air drag. The memberships are read point by point, so
    no per-member goal is stored; only the examples in ``active`` (those of weight not 0: the
    clamp zeroes some most steps) are read, which adds nothing else."""
    vel0[i, 0] = Vel[i, 0]
    vel0[i, 1] = Vel[i, 1]
    vel0[i, 2] = Vel[i, 2]
    gx = gy = gz = 0.0
    for j in range(vptr[i], vptr[i + 1]):
        lx = ly = lz = 0.0
        for k in active:
            wk = w[k]
            lx += wk * voffsets[j, k, 0]
            ly += wk * voffsets[j, k, 1]
            lz += wk * voffsets[j, k, 2]
        c = vcid[j]
        R = rot[c]
        gx += R[0, 0] * lx + R[0, 1] * ly + R[0, 2] * lz + centre[c, 0]
        gy += R[1, 0] * lx + R[1, 1] * ly + R[1, 2] * lz + centre[c, 1]
        gz += R[2, 0] * lx + R[2, 1] * ly + R[2, 2] * lz + centre[c, 2]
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
    voffsets: np.ndarray  # (M, K, 3) point-major: its offset in each example, U_ck q_i (+ the residual from the cluster's linear fit)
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
    rotations, and scratch arrays (maps, rotations, centres, weight rhs, which
    clusters Newton gave back)."""

    X: np.ndarray
    Vel: np.ndarray
    vel0: np.ndarray  # (n, 3) velocity at the start of the step
    base: np.ndarray  # (n, 3) start positions (the handles' offsets are from them)
    t: np.ndarray  # (1,) time
    quat: np.ndarray  # (C, 4) each cluster's rotation, last step's
    quat0: np.ndarray  # (C, 4) and the step's before
    w: np.ndarray
    F: np.ndarray  # (C, 9) best-fit maps, row-major
    rot: np.ndarray
    centre: np.ndarray
    rhs: np.ndarray
    ok: np.ndarray  # (C,) bool: Newton's rotation taken


def _sm_step(n_steps, m, s):
    """``n_steps`` fused shape-matching steps on the bundles ``m`` (:class:`Model`) and ``s``
    (:class:`State`) (reference: ``shape_matching.step_reference``): the clusters' maps, their
    rotations and stretches in parallel over clusters (loops apart: one big loop body
    compiles to slower code), the few rotations Newton gives back serially, the weight solve,
    the goals and velocity update in parallel over points, the rigid damping / planes serially.
    Several steps per call spare the call's cost. Returns (clamped, contacts, capped, max
    speed) summed / maxed."""
    p = m.p
    X, Vel, vel0, base, t, quat, quat0, w, F, rot, centre, rhs, ok = s
    # plain locals: the threaded loops cannot take the bundles themselves
    ptr, members, wn, mwqb, K, D, vptr, vcid, voffsets = m.ptr, m.members, m.wn, m.mwqb, m.K, m.D, m.vptr, m.vcid, m.voffsets
    max_iter, tol, lin_damp = m.max_iter, m.tol, m.lin_damp
    alpha, h, g = p.alpha, p.dt, m.gravity
    C = ptr.shape[0] - 1
    n = X.shape[0]
    clamped = 0
    contacts = 0
    capped = 0
    vmax = 0.0
    for _ in range(n_steps):
        for c in prange(C):
            _deformation(c, X, ptr, members, wn, mwqb, F, centre)
        for c in prange(C):
            ok[c] = _rotation(c, F, quat, quat0, rot, max_iter, tol)
        for c in range(C):
            if not ok[c]:
                _rotation_robust(c, F, quat, rot, max_iter, tol)
        if K > 1:
            for c in prange(C):
                _stretch(c, F, rot, K, D, rhs)
            clamped += _weights(rhs, m.normal_inv, K, p.clamp_weights, p.beta, w)
        active = np.flatnonzero(w).astype(np.uint32)
        for i in prange(n):
            _goal_velocity(i, X, Vel, vel0, vptr, vcid, voffsets, rot, centre, w, active, alpha, h, g, lin_damp)
        cn, cp, vm = sm_finish(X, Vel, vel0, m.mass, m.k_damp, h, m.pn, m.pc, m.pf, m.pr, m.resting, m.vcap, m.handle, m.key_ptr, m.key_t, m.key_off, base, t[0])
        t[0] += h
        contacts += cn
        capped += cp
        vmax = max(vmax, vm)
    return clamped, contacts, capped, vmax


PARTS = ("cluster maps (centres, A_pq A_qq)", "rotations (Newton polar, robust fallback)", "stretches (U = R^T F, weight rhs)", "weights (least squares, clamp)",
         "goals and velocity (blend, rotate, average)", "damping, planes, positions")


@njit(cache=True, error_model="numpy")
def sm_part(part, reps, m, s):
    """One part of the fused step (``PARTS[part]``; ``len(PARTS)``: none), serially, ``reps``
    times: the benchmark's per-part costs of the compiled step. The state moves on as the
    parts run."""
    p = m.p
    X, Vel, vel0, base, t, quat, quat0, w, F, rot, centre, rhs, ok = s
    C = m.ptr.shape[0] - 1
    n = X.shape[0]
    for _ in range(reps):
        if part == 0:
            for c in range(C):
                _deformation(c, X, m.ptr, m.members, m.wn, m.mwqb, F, centre)
        elif part == 1:
            for c in range(C):
                ok[c] = _rotation(c, F, quat, quat0, rot, m.max_iter, m.tol)
            for c in range(C):
                if not ok[c]:
                    _rotation_robust(c, F, quat, rot, m.max_iter, m.tol)
        elif part == 2:
            if m.K > 1:
                for c in range(C):
                    _stretch(c, F, rot, m.K, m.D, rhs)
        elif part == 3:
            if m.K > 1:
                _weights(rhs, m.normal_inv, m.K, p.clamp_weights, p.beta, w)
        elif part == 4:
            active = np.flatnonzero(w).astype(np.uint32)
            for i in range(n):
                _goal_velocity(i, X, Vel, vel0, m.vptr, m.vcid, m.voffsets, rot, centre, w, active, p.alpha, p.dt, m.gravity, m.lin_damp)
        elif part == 5:
            sm_finish(X, Vel, vel0, m.mass, m.k_damp, p.dt, m.pn, m.pc, m.pf, m.pr, m.resting, m.vcap, m.handle, m.key_ptr, m.key_t, m.key_off, base, t[0])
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
