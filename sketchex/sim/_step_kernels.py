"""Compiled twin of :mod:`sketchex.sim.shape_matching` (numba): the fused example-based
shape-matching step and its parts, and the clusters' rotations (polar decompositions of 3x3
maps; reference ``rotations.polar_rotations``, SVD):

- :func:`rotations_newton`: the step's own, a block of clusters at a time in vector code,
  two Newton steps on SO(3) each (three in a block one lane of which needs it) from a start predicted by last step's turn;
- :func:`_rotation_robust`: what Newton leaves (a start too far off, an inverted or a
  collapsed cluster): Newton until it converges (:func:`_polar_newton`), else Higham's scaled
  Newton iteration or Mueller et al. 2016's (:func:`_polar_scalar`, :func:`extract_rotation`).

``sm_step`` is tested against ``shape_matching.step_reference`` (positions after 1,000
steps), ``sm_part`` to make up the step exactly, the two builds to agree bit for bit, the
rotations against the SVD.

About 1,000 lines in one file, on purpose (see the note above ``FAST``). ``sm_part`` runs those same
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

# One file for the step and every kernel it calls: numba bakes a global, and a called kernel's
# code, into the build it caches, and reloads that build while this file is unchanged (a
# constant or a kernel in another file could change under it).
FAST = {"contract"}  # LLVM may fuse a * b + c into one FMA (rounded once); no reassociation, NaN checks kept. An inline="always" kernel takes its caller's flags
ROTATION_BLOCK = 32  # clusters a block of the rotations' arrays holds (the last one padded with F = I)
POINT_BLOCK = 128  # points the per-point parts take at a time (the threaded build's unit of work)


# ------------------------------------------------------------------ rotations (polar decompositions of 3x3 maps)


@njit(cache=True, error_model="numpy", inline="always")
def _quat_matrix(w, x, y, z):
    """The rotation matrix of the unit quaternion ``(w, x, y, z)``, row-major scalars."""
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _quat_to_mat(q, R):
    R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2] = _quat_matrix(q[0], q[1], q[2], q[3])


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


@njit(cache=True, error_model="numpy", inline="always")
def _newton_step(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z):
    """One Newton step on SO(3) toward the rotation of F (row-major scalars) from the unit
    quaternion ``(w, x, y, z)``: it maximises tr(R^T F); with M = R^T F, gradient
    g = (M32 - M23, M13 - M31, M21 - M12) and Hessian H = tr(M) I - sym(M), the step is
    H^-1 g, quadratically convergent. No branch (where H is not positive definite it is no
    step, and flagged), so that a loop over clusters of a few of these compiles to vector
    code. Returns (H positive definite, the step's squared size, quaternion)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _quat_matrix(w, x, y, z)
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
    c22 = h00 * h11 - h01 * h01
    det = h00 * c00 + h01 * c01 + h02 * c02
    pd = (h00 > 0) & (c22 > 0) & (det > 1e-12 * t * t * t)  # Sylvester: the leading minors
    c11 = h00 * h22 - h02 * h02
    c12 = h01 * h02 - h00 * h12
    idet = 1.0 / det if pd else 0.0
    o0 = (c00 * g0 + c01 * g1 + c02 * g2) * idet
    o1 = (c01 * g0 + c11 * g1 + c12 * g2) * idet
    o2 = (c02 * g0 + c12 * g1 + c22 * g2) * idet
    # q <- q * (1, o / 2), normalised
    hx, hy, hz = 0.5 * o0, 0.5 * o1, 0.5 * o2
    nw = w - x * hx - y * hy - z * hz
    nx = w * hx + x + y * hz - z * hy
    ny = w * hy - x * hz + y + z * hx
    nz = w * hz + x * hy - y * hx + z
    inq = 1.0 / np.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    return pd, o0 * o0 + o1 * o1 + o2 * o2, nw * inq, nx * inq, ny * inq, nz * inq


@njit(cache=True, error_model="numpy", inline="always")
def _polar_newton(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z, max_iter, tol):
    """Rotation of F (row-major scalars) by Newton's method on SO(3) (:func:`_newton_step`)
    from the unit quaternion ``(w, x, y, z)``, until a step is shorter than ``sqrt(tol)``
    (quadratic convergence: the error after it is of its size squared), at most ``max_iter``
    steps. Where the Hessian is not positive definite (far from the optimum, or an inverted
    cluster) it returns the flag False so the caller can fall back. Returns (ok, quaternion)."""
    for _ in range(max_iter):
        pd, size, nw, nx, ny, nz = _newton_step(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z)
        if not pd:
            return False, w, x, y, z
        w, x, y, z = nw, nx, ny, nz
        if size < tol:
            break
    return True, w, x, y, z


@njit(cache=True, error_model="numpy", fastmath=FAST)
def rotations_newton(rin, qout, tol):
    """One block's rotations (``rin (17, B)``, ``qout (6, B)``: ``State.rin[b]``,
    ``State.qout[b]``) by two or three Newton steps on SO(3) each, in vector code: the loops
    have no branch and run over a whole block of contiguous rows, so LLVM runs them four
    clusters at a time.
    ``rin``: rows 0-8 the maps F, 9-12 last step's quaternions, 13-16 the step's before;
    ``qout``: row 0 1 where the rotation is taken (every Hessian positive definite, the last
    step shorter than ``sqrt(tol)``, F not 0), rows 1-4 its quaternion, row 5 1 where F is
    inverted or flat and every Hessian positive definite (its turn may be held:
    :func:`_take_rotation`).

    The start is last step's rotation turned on by last step's turn, ``q1 q0^-1 q1``: a body
    turning steadily starts one step nearer. Newton's convergence is quadratic: two steps from
    there converge most blocks; a block with a lane that has not takes a third step in all its
    lanes (a second vector loop), which leaves :func:`_rotation_robust` a few clusters in a
    thousand. The rotation of F is that of F / |F|max, so a collapsed cluster does not
    underflow."""
    again = 0
    for c in range(rin.shape[1]):
        big, f00, f01, f02, f10, f11, f12, f20, f21, f22 = _scaled_map(rin, c)
        qw, qx, qy, qz = rin[9, c], rin[10, c], rin[11, c], rin[12, c]
        pw, px, py, pz = rin[13, c], -rin[14, c], -rin[15, c], -rin[16, c]
        dw = qw * pw - qx * px - qy * py - qz * pz  # the turn d = q1 q0^-1, then the start d q1
        dx = qw * px + qx * pw + qy * pz - qz * py
        dy = qw * py - qx * pz + qy * pw + qz * px
        dz = qw * pz + qx * py - qy * px + qz * pw
        w = dw * qw - dx * qx - dy * qy - dz * qz
        x = dw * qx + dx * qw + dy * qz - dz * qy
        y = dw * qy - dx * qz + dy * qw + dz * qx
        z = dw * qz + dx * qy - dy * qx + dz * qw
        ok1, _, w, x, y, z = _newton_step(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z)
        ok2, size, w, x, y, z = _newton_step(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z)
        newton = big & ok1 & ok2
        det = f00 * (f11 * f22 - f12 * f21) - f01 * (f10 * f22 - f12 * f20) + f02 * (f10 * f21 - f11 * f20)
        qout[0, c] = (1.0 if size < tol else 0.5) if newton else 0.0  # 0.5: a third step may converge it
        qout[1, c], qout[2, c], qout[3, c], qout[4, c] = w, x, y, z
        qout[5, c] = 1.0 if newton & (det <= 0.0) else 0.0  # inverted or flat: its turn may be held (_take_rotation)
        again += np.int64(newton & (size >= tol))
    if again == 0:
        return
    for c in range(rin.shape[1]):
        _, f00, f01, f02, f10, f11, f12, f20, f21, f22 = _scaled_map(rin, c)
        ok3, size, w, x, y, z = _newton_step(f00, f01, f02, f10, f11, f12, f20, f21, f22, qout[1, c], qout[2, c], qout[3, c], qout[4, c])
        newton = (qout[0, c] != 0.0) & ok3
        qout[0, c] = 1.0 if newton & (size < tol) else 0.0
        qout[1, c], qout[2, c], qout[3, c], qout[4, c] = w, x, y, z
        qout[5, c] = qout[5, c] if newton else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _scaled_map(rin, c):
    """Whether lane c's map F (``rin`` rows 0-8) is not 0 or subnormal (whose inverse
    overflows), and F / |F|max."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = rin[0, c], rin[1, c], rin[2, c], rin[3, c], rin[4, c], rin[5, c], rin[6, c], rin[7, c], rin[8, c]
    sc = max(abs(f00), abs(f01), abs(f02), abs(f10), abs(f11), abs(f12), abs(f20), abs(f21), abs(f22))
    big = sc > 1e-290
    si = 1.0 / sc if big else 0.0
    return big, f00 * si, f01 * si, f02 * si, f10 * si, f11 * si, f12 * si, f20 * si, f21 * si, f22 * si


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _rotation_robust(f, qw, qx, qy, qz, max_iter, tol):
    """The rotation of ``f (9,)`` where :func:`rotations_newton` did not take it: Newton's
    iteration from last step's rotation ``q`` until it converges, where it cannot go on (far
    from it, or an inverted cluster) the robust way (:func:`_polar_scalar`); F of 0 keeps
    ``q``. Returns the quaternion."""
    sc = 0.0
    for a in range(9):
        if not abs(f[a]) <= sc:  # NaN too: then sc is NaN and nothing is taken
            sc = abs(f[a])
    if not (1e-290 < sc < np.inf):  # 0, subnormal or not finite: says nothing
        return qw, qx, qy, qz
    si = 1.0 / sc
    g00, g01, g02, g10, g11, g12, g20, g21, g22 = f[0] * si, f[1] * si, f[2] * si, f[3] * si, f[4] * si, f[5] * si, f[6] * si, f[7] * si, f[8] * si
    ok, w, x, y, z = _polar_newton(g00, g01, g02, g10, g11, g12, g20, g21, g22, qw, qx, qy, qz, max_iter, tol)
    if not ok:
        w, x, y, z, _, _, _, _, _, _, _, _, _ = _polar_scalar(g00, g01, g02, g10, g11, g12, g20, g21, g22, qw, qx, qy, qz, max_iter, tol)
    return w, x, y, z


# ------------------------------------------------------------------ the step's parts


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


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _deformation(c, X, ptr, members, wn, mwqb, rin, centre):
    """Cluster c's centre and best-fit map ``F = A_pq A_qq`` (row-major into its block of ``rin``, rows 0-8), in one
    pass over its members: since sum_i m_i q_i = 0, ``A_pq = sum m_i x_i q_i^T``, and
    ``mwqb`` = ``A_qq^T m_i q_i`` folds the moment in, so ``F = sum_i x_i mwqb_i^T``; taken
    relative to the first member for precision far from the origin. Inlined: as a call per
    cluster it cost half as much again on Koyama's box (14.6 against 9.7 us a step)."""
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


@njit(cache=True, error_model="numpy", inline="always")
def _store_rotation(c, rin, rot, w, x, y, z):
    """Cluster c's rotation ``(w, x, y, z)`` as this step's (``rin`` rows 9-12, last step's
    moved to 13-16) and as a matrix (``rot[c]``, row-major)."""
    R, l = rin[c // ROTATION_BLOCK], c % ROTATION_BLOCK
    R[13, l], R[14, l], R[15, l], R[16, l] = R[9, l], R[10, l], R[11, l], R[12, l]
    R[9, l], R[10, l], R[11, l], R[12, l] = w, x, y, z
    r = rot[c]
    r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8] = _quat_matrix(w, x, y, z)


@njit(cache=True, error_model="numpy", inline="always")
def _take_rotation(c, rin, qout, rot, cos_turn, sin_turn):
    """Cluster c's rotation from :func:`rotations_newton` stored (:func:`_store_rotation`);
    whether it was taken (if not, :func:`_robust_rotation` replaces it). An inverted or flat
    cluster turning more than ``max_turn`` from last step's is held to it, toward Newton's
    rotation (a slerp by the half-angle phi, ``cos phi q1 + sin phi e / |e|`` with e the part of
    q square to q1; ``cos_turn``, ``sin_turn``: of phi), and taken; ``qout`` row 5 then says
    whether it was held (:func:`_held`)."""
    Q, l = qout[c // ROTATION_BLOCK], c % ROTATION_BLOCK
    w, x, y, z = Q[1, l], Q[2, l], Q[3, l], Q[4, l]
    taken = Q[0, l] != 0.0
    held = False
    if Q[5, l] != 0.0:
        R = rin[c // ROTATION_BLOCK]
        qw, qx, qy, qz = R[9, l], R[10, l], R[11, l], R[12, l]
        d = w * qw + x * qx + y * qy + z * qz
        if d < 0.0:  # the same rotation, the near sign
            w, x, y, z, d = -w, -x, -y, -z, -d
        ew, ex, ey, ez = w - d * qw, x - d * qx, y - d * qy, z - d * qz
        e2 = ew * ew + ex * ex + ey * ey + ez * ez
        if d < cos_turn and e2 > 0.0:
            ie = sin_turn / np.sqrt(e2)
            w, x, y, z = cos_turn * qw + ie * ew, cos_turn * qx + ie * ex, cos_turn * qy + ie * ey, cos_turn * qz + ie * ez
            held = taken = True
    Q[5, l] = 1.0 if held else 0.0
    _store_rotation(c, rin, rot, w, x, y, z)
    return taken


@njit(cache=True, error_model="numpy", inline="always")
def _held(qout):
    """How many clusters :func:`_take_rotation` held to ``max_turn`` (``qout`` row 5; 0 in the
    padding, whose F = I)."""
    n = 0
    for b in range(qout.shape[0]):
        Q = qout[b]
        for l in range(Q.shape[1]):
            n += np.int64(Q[5, l])
    return n


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _robust_rotation(c, rin, rot, max_iter, tol, max_turn):
    """Cluster c's rotation where Newton's two or three steps did not take it, from last step's
    (:func:`_rotation_robust`), stored over :func:`_take_rotation`'s; where F is inverted or
    flat (det <= 0) it turns at most ``max_turn`` from last step's, toward it (slerp;
    reference ``rotations.limit_turns``). Returns whether it was limited."""
    R, l = rin[c // ROTATION_BLOCK], c % ROTATION_BLOCK
    qw, qx, qy, qz = R[13, l], R[14, l], R[15, l], R[16, l]
    R[9, l], R[10, l], R[11, l], R[12, l] = qw, qx, qy, qz  # _store_rotation moves these back to 13-16
    w, x, y, z = _rotation_robust(R[0:9, l], qw, qx, qy, qz, max_iter, tol)
    f = R[0:9, l]
    d = qw * w + qx * x + qy * y + qz * z
    if d < 0.0:  # the same rotation, the near sign
        w, x, y, z, d = -w, -x, -y, -z, -d
    limited = d < np.cos(0.5 * max_turn) and f[0] * (f[4] * f[8] - f[5] * f[7]) - f[1] * (f[3] * f[8] - f[5] * f[6]) + f[2] * (f[3] * f[7] - f[4] * f[6]) <= 0.0
    if limited:
        th = np.arccos(d)  # half the turn
        a, b = np.sin(th - 0.5 * max_turn), np.sin(0.5 * max_turn)
        w, x, y, z = a * qw + b * w, a * qx + b * x, a * qy + b * y, a * qz + b * z
        n = 1.0 / np.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * n, x * n, y * n, z * n
    _store_rotation(c, rin, rot, w, x, y, z)
    return limited


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _stretch(rin, D, u, rhs):
    """One block's rows of the weight solve's right-hand side, ``D_c^T vec(U - I)`` per
    cluster (``rhs (K - 1, B)``), from the clusters' stretches ``U = R^T F`` (symmetrised;
    ``u (6, B)``: the six entries of ``U - I``, scratch) and ``D (K - 1, 6, B)`` (the
    projection over those six, ``Model.D``). Two loops over the block's clusters, with no
    branch and no inner loop: vector code."""
    for c in range(rin.shape[1]):
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = rin[0, c], rin[1, c], rin[2, c], rin[3, c], rin[4, c], rin[5, c], rin[6, c], rin[7, c], rin[8, c]
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _quat_matrix(rin[9, c], rin[10, c], rin[11, c], rin[12, c])
        u[0, c] = r00 * f00 + r10 * f10 + r20 * f20 - 1.0
        u[1, c] = 0.5 * ((r00 * f01 + r10 * f11 + r20 * f21) + (r01 * f00 + r11 * f10 + r21 * f20))
        u[2, c] = 0.5 * ((r00 * f02 + r10 * f12 + r20 * f22) + (r02 * f00 + r12 * f10 + r22 * f20))
        u[3, c] = r01 * f01 + r11 * f11 + r21 * f21 - 1.0
        u[4, c] = 0.5 * ((r01 * f02 + r11 * f12 + r21 * f22) + (r02 * f01 + r12 * f11 + r22 * f21))
        u[5, c] = r02 * f02 + r12 * f12 + r22 * f22 - 1.0
    for k in range(D.shape[0]):
        d, out = D[k], rhs[k]
        for c in range(rin.shape[1]):
            out[c] = d[0, c] * u[0, c] + d[1, c] * u[1, c] + d[2, c] * u[2, c] + d[3, c] * u[3, c] + d[4, c] * u[4, c] + d[5, c] * u[5, c]


def stretch_projection(D: np.ndarray, C: int) -> np.ndarray:
    """``Model.D``: the weight solve's projection ``D (C, 9, K - 1)`` over the six entries of a
    symmetric ``U - I`` (00, 01, 02, 11, 12, 22: the off-diagonal pairs summed), in blocks of
    ``ROTATION_BLOCK`` clusters, ``(blocks, K - 1, 6, B)``, the padding 0."""
    blocks = -(-C // ROTATION_BLOCK)
    six = np.stack([D[:, 0], D[:, 1] + D[:, 3], D[:, 2] + D[:, 6], D[:, 4], D[:, 5] + D[:, 7], D[:, 8]], axis=1)  # (C, 6, K - 1)
    out = np.zeros((blocks * ROTATION_BLOCK, D.shape[2], 6))
    out[:C] = np.swapaxes(six, 1, 2)
    return np.ascontiguousarray(out.reshape(blocks, ROTATION_BLOCK, D.shape[2], 6).transpose(0, 2, 3, 1))


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _weights(rhs, normal_inv, K, clamp, beta, w):
    """Global example weights: least squares with sum 1, clamped (one pass, bounded), blended
    toward the rest shape by beta. Reference: ``shape_matching.estimate_weights``. Returns
    how many weights were clamped."""
    tot = np.zeros(K - 1)
    for b in range(rhs.shape[0]):  # fixed order: bit-reproducible (the padding's rows are 0)
        for k in range(K - 1):
            for c in range(rhs.shape[2]):
                tot[k] += rhs[b, k, c]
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


BLEND = 4  # examples blended in one pass over the offsets (each pass reads and writes the buffer once)


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _blend(l, first, a, wa, b, wb, c, wc, d, wd):
    """``l (+)= wa a + wb b + wc c + wd d``, flat, in one pass: in vector code. A pass over
    fewer examples repeats one with weight 0 (``fma(0, a, y) = y``: the same numbers)."""
    if first:
        for t in range(l.shape[0]):
            l[t] = wa * a[t] + wb * b[t] + wc * c[t] + wd * d[t]
    else:
        for t in range(l.shape[0]):
            l[t] = l[t] + wa * a[t] + wb * b[t] + wc * c[t] + wd * d[t]


@njit(cache=True, error_model="numpy", inline="always")
def _blend_examples(offsets, j0, j1, w, active, l):
    """``l = sum_k w_k offsets[k]`` over the memberships ``j0:j1`` and the examples ``active``,
    ``BLEND`` examples a pass (one alone, as without examples: a pass of its own)."""
    na = active.shape[0]
    if na == 1:
        a = offsets[active[0], 3 * j0 : 3 * j1]
        wa = w[active[0]]
        for t in range(l.shape[0]):
            l[t] = wa * a[t]
        return
    for g in range(0, na, BLEND):
        k0 = active[g]
        k1 = active[min(g + 1, na - 1)]
        k2 = active[min(g + 2, na - 1)]
        k3 = active[min(g + 3, na - 1)]
        _blend(l, g == 0, offsets[k0, 3 * j0 : 3 * j1], w[k0], offsets[k1, 3 * j0 : 3 * j1], w[k1] if g + 1 < na else 0.0,
               offsets[k2, 3 * j0 : 3 * j1], w[k2] if g + 2 < na else 0.0, offsets[k3, 3 * j0 : 3 * j1], w[k3] if g + 3 < na else 0.0)


@njit(cache=True, error_model="numpy", inline="always")
def _goal_scratch(vptr, n):
    """:func:`_goals_velocities`' buffers, one per block of points, made once a call."""
    nb = (n + POINT_BLOCK - 1) // POINT_BLOCK
    rows = 0
    for b in range(nb):
        rows = max(rows, np.int64(vptr[min(n, (b + 1) * POINT_BLOCK)]) - np.int64(vptr[b * POINT_BLOCK]))  # as int64: with the unsigned indices max() would go float
    return np.empty((nb, 3 * rows))


@njit(cache=True, error_model="numpy", inline="always")
def _goal_buffers(m, n):
    """The goals' buffers, made once a call: :func:`_goal_scratch`'s, or with ``m.scatter``
    the blended offsets of all memberships and the goal sums."""
    if m.scatter:
        return np.empty((0, 0)), np.empty(3 * np.int64(m.vptr[n])), np.empty((n, 3))
    return _goal_scratch(m.vptr, n), np.empty(0), np.empty((0, 3))


@njit(cache=True, error_model="numpy", inline="always")
def _goals_velocities(b, X, Vel, vel0, vptr, vcid, offsets, rot, centre, w, active, alpha, h, g, lin_damp, lbuf):
    """Points ``b * POINT_BLOCK`` on (as many): each one's goal, the mean over its clusters c
    of ``R_c sum_k w_k o_ik + c_c`` (``o_ik`` its offset in cluster c's example k,
    ``Model.offsets``, made once: the same as blending the stretches first,
    ``R (sum_k w_k U_ck q + sum_k w_k s_ik) + c``), and its velocity pulled toward it, with
    gravity and air drag. The block's memberships are contiguous (point-major), so their
    offsets are blended first, ``BLEND`` examples a pass in vector code, into a buffer the size of
    the block (``lbuf[b]``, :func:`_goal_scratch`), reading only the examples in ``active``
    (weight not 0: the clamp zeroes some most steps; never none, the weights sum to 1); no
    per-member goal is stored."""
    n = X.shape[0]
    lo = b * POINT_BLOCK
    hi = min(n, lo + POINT_BLOCK)
    j0, j1 = vptr[lo], vptr[hi]
    l = lbuf[b, : 3 * (j1 - j0)]
    _blend_examples(offsets, j0, j1, w, active, l)
    for i in range(lo, hi):
        gx = gy = gz = 0.0
        for j in range(vptr[i], vptr[i + 1]):
            t = 3 * (j - j0)
            lx, ly, lz = l[t], l[t + 1], l[t + 2]
            c = vcid[j]
            R = rot[c]
            gx += R[0] * lx + R[1] * ly + R[2] * lz + centre[c, 0]
            gy += R[3] * lx + R[4] * ly + R[5] * lz + centre[c, 1]
            gz += R[6] * lx + R[7] * ly + R[8] * lz + centre[c, 2]
        _pull(i, X, Vel, vel0, gx, gy, gz, vptr[i + 1] - vptr[i], alpha, h, g, lin_damp)


@njit(cache=True, error_model="numpy", inline="always")
def _pull(i, X, Vel, vel0, gx, gy, gz, cnt, alpha, h, g, lin_damp):
    """Point i's velocity (kept in ``vel0``) pulled toward its goal (the sum ``g*`` over its
    ``cnt`` clusters), with gravity and air drag."""
    vel0[i, 0] = Vel[i, 0]
    vel0[i, 1] = Vel[i, 1]
    vel0[i, 2] = Vel[i, 2]
    Vel[i, 0] = (Vel[i, 0] + alpha * (gx / cnt - X[i, 0]) / h + h * g[0]) * lin_damp
    Vel[i, 1] = (Vel[i, 1] + alpha * (gy / cnt - X[i, 1]) / h + h * g[1]) * lin_damp
    Vel[i, 2] = (Vel[i, 2] + alpha * (gz / cnt - X[i, 2]) / h + h * g[2]) * lin_damp


@njit(cache=True, error_model="numpy", inline="always")
def _goals_scatter(X, Vel, vel0, ptr, members, vptr, offsets, rot, centre, w, active, alpha, h, g, lin_damp, l, gsum):
    """:func:`_goals_velocities` for all points, cluster by cluster: each cluster's rotation
    read once for its members, their goals added into ``gsum`` (n, 3) in cluster order, as the
    point-major sum adds them, so the numbers are the same (tested). ``offsets`` and ``l`` (3M,
    the blended offsets) are cluster-major here, so the loop reads them in turn. Serial (the
    sums scatter): the small meshes' way, 10-15% faster there."""
    _blend_examples(offsets, 0, vptr[X.shape[0]], w, active, l)
    gsum[:] = 0.0
    for c in range(ptr.shape[0] - 1):
        R = rot[c]
        r0, r1, r2, r3, r4, r5, r6, r7, r8 = R[0], R[1], R[2], R[3], R[4], R[5], R[6], R[7], R[8]
        c0, c1, c2 = centre[c, 0], centre[c, 1], centre[c, 2]
        for j in range(ptr[c], ptr[c + 1]):
            i = members[j]
            t = 3 * j
            lx, ly, lz = l[t], l[t + 1], l[t + 2]
            gsum[i, 0] += r0 * lx + r1 * ly + r2 * lz + c0
            gsum[i, 1] += r3 * lx + r4 * ly + r5 * lz + c1
            gsum[i, 2] += r6 * lx + r7 * ly + r8 * lz + c2
    for i in range(X.shape[0]):
        _pull(i, X, Vel, vel0, gsum[i, 0], gsum[i, 1], gsum[i, 2], vptr[i + 1] - vptr[i], alpha, h, g, lin_damp)


@njit(cache=True, error_model="numpy", inline="always")
def _goals(X, Vel, vel0, m, rot, centre, w, lbuf, lfull, gsum):
    """The goals and the velocities pulled toward them: cluster by cluster
    (:func:`_goals_scatter`) where ``m.scatter``, else over blocks of points in parallel
    (:func:`_goals_velocities`)."""
    active = np.flatnonzero(w).astype(np.uint32)
    vptr, offsets, alpha, h, g, lin_damp = m.vptr, m.offsets, m.p.alpha, m.p.dt, m.gravity, m.lin_damp
    if m.scatter:
        _goals_scatter(X, Vel, vel0, m.ptr, m.members, vptr, offsets, rot, centre, w, active, alpha, h, g, lin_damp, lfull, gsum)
    else:
        vcid = m.vcid
        for b in prange((X.shape[0] + POINT_BLOCK - 1) // POINT_BLOCK):
            _goals_velocities(b, X, Vel, vel0, vptr, vcid, offsets, rot, centre, w, active, alpha, h, g, lin_damp, lbuf)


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
    scatter: bool  # the goals cluster by cluster, serially (small meshes): _goals
    offsets: np.ndarray  # (K, 3M) each example's offsets of the memberships, flat: U_ck q_i (+ the residual from the cluster's linear fit); point-major, cluster-major where scatter
    K: int  # examples, rest included
    D: np.ndarray  # (blocks, K - 1, 6, ROTATION_BLOCK) weight solve's projection (stretch_projection)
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
    rin: np.ndarray  # (blocks, 17, ROTATION_BLOCK) the clusters' maps F (rows 0-8) and rotations, last step's and the one before (9-12, 13-16)
    qout: np.ndarray  # (blocks, 6, ROTATION_BLOCK) Newton's rotations: taken (row 0), quaternion (1-4), turn held (5); see rotations_newton
    taken: np.ndarray  # (C,) bool: Newton's rotation taken
    rot: np.ndarray  # (C, 9) the rotations, row-major
    centre: np.ndarray
    ustretch: np.ndarray  # (blocks, 6, ROTATION_BLOCK) the stretches' U - I (scratch of _stretch)
    rhs: np.ndarray  # (blocks, K - 1, ROTATION_BLOCK) the weight solve's right-hand side


def _sm_step(n_steps, m, s, rec):
    """``n_steps`` fused shape-matching steps on the bundles ``m`` (:class:`Model`) and ``s``
    (:class:`State`) (reference: ``shape_matching.step_reference``): the clusters' maps, their
    rotations (in vector code, over blocks of clusters) and stretches in parallel (in loops
    apart: one loop doing all per cluster compiles to slower code, measured), the few
    rotations Newton leaves the robust way, the weight solve,
    the goals and velocity update, the rigid damping, planes and positions in parallel over blocks of
    points.
    Several steps per call spare the call's cost (about 13 us a call, for numba to unbox the
    bundles: 2.6 us a step at 5 steps a call on Koyama's box), so a run records its frames
    inside the call: ``rec`` (:class:`Recording`) takes positions, velocities and weights
    every ``rec.every`` steps (0: none) and stops at the first frame at rest, if asked.
    Returns (steps made, whether it stopped at rest, clamped, contacts, capped, turns limited,
    max speed) summed / maxed."""
    p = m.p
    X, Vel, vel0, base, t, w, rin, qout, taken, rot, centre, ustretch, rhs = s
    every, rest_speed, rest_after, rest_from, out_X, out_V, out_w = rec
    # plain locals: the threaded loops cannot take the bundles themselves
    ptr, members, wn, mwqb, K, D = m.ptr, m.members, m.wn, m.mwqb, m.K, m.D
    max_iter, tol, h, max_turn = m.max_iter, m.tol, p.dt, p.max_turn
    cos_turn, sin_turn = np.cos(0.5 * max_turn), np.sin(0.5 * max_turn)
    C = ptr.shape[0] - 1
    n = X.shape[0]
    clamped = 0
    contacts = 0
    capped = 0
    limited = 0
    vmax = 0.0
    scratch = _finish_scratch(n, m.key_ptr.shape[0] - 1)
    lbuf, lfull, gsum = _goal_buffers(m, n)
    done = 0
    for k in range(n_steps):
        for c in prange(C):
            _deformation(c, X, ptr, members, wn, mwqb, rin, centre)
        for b in prange(rin.shape[0]):
            rotations_newton(rin[b], qout[b], tol)
        for c in prange(C):
            taken[c] = _take_rotation(c, rin, qout, rot, cos_turn, sin_turn)
        limited += _held(qout)
        for c in range(C):
            if not taken[c]:
                limited += _robust_rotation(c, rin, rot, max_iter, tol, max_turn)
        if K > 1:
            for b in prange(rin.shape[0]):
                _stretch(rin[b], D[b], ustretch[b], rhs[b])
            clamped += _weights(rhs, m.normal_inv, K, p.clamp_weights, p.beta, w)
        _goals(X, Vel, vel0, m, rot, centre, w, lbuf, lfull, gsum)
        cn, cp, vm = _finish(X, Vel, vel0, m.mass, m.k_damp, h, m.pn, m.pc, m.pf, m.pr, m.resting, m.vcap, m.handle, m.key_ptr, m.key_t, m.key_off, base, t[0], scratch)
        t[0] += h
        contacts += cn
        capped += cp
        vmax = max(vmax, vm)
        done = k + 1
        if every > 0 and done % every == 0:
            f = done // every - 1
            out_X[f] = X
            out_V[f] = Vel
            out_w[f] = w
            if vm < rest_speed and rest_after < done and t[0] >= rest_from:  # at rest (and no handle still to move)
                return done, True, clamped, contacts, capped, limited, vmax
    return done, False, clamped, contacts, capped, limited, vmax


class Recording(NamedTuple):
    """What the step records as it goes (:func:`_sm_step`), and when it stops."""

    every: int  # a frame every this many steps (0: none)
    rest_speed: float  # stop at the first frame whose fastest point is slower (-inf: never)
    rest_after: int  # ... made after this many steps of the call
    rest_from: float  # ... and at this time or later (the handles' last key)
    X: np.ndarray  # (frames, n, 3) positions
    Vel: np.ndarray  # (frames, n, 3) velocities
    w: np.ndarray  # (frames, K) weights


PARTS = ("cluster maps (centres, A_pq A_qq)", "rotations (Newton polar in vector code, robust fallback)", "stretches (U = R^T F, weight rhs)", "weights (least squares, clamp)",
         "goals and velocity (blend in vector code, rotate, average)", "damping, planes, positions")


@njit(cache=True, error_model="numpy")
def sm_part(part, reps, m, s):
    """One part of the fused step (``PARTS[part]``; ``len(PARTS)``: none), serially, ``reps``
    times: the benchmark's per-part costs of the compiled step. The state moves on as the
    parts run."""
    p = m.p
    X, Vel, vel0, base, t, w, rin, qout, taken, rot, centre, ustretch, rhs = s
    C = m.ptr.shape[0] - 1
    n = X.shape[0]
    scratch = _finish_scratch(n, m.key_ptr.shape[0] - 1)
    lbuf, lfull, gsum = _goal_buffers(m, n)
    for _ in range(reps):
        if part == 0:
            for c in range(C):
                _deformation(c, X, m.ptr, m.members, m.wn, m.mwqb, rin, centre)
        elif part == 1:
            for b in range(rin.shape[0]):
                rotations_newton(rin[b], qout[b], m.tol)
            for c in range(C):
                taken[c] = _take_rotation(c, rin, qout, rot, np.cos(0.5 * p.max_turn), np.sin(0.5 * p.max_turn))
            for c in range(C):
                if not taken[c]:
                    _robust_rotation(c, rin, rot, m.max_iter, m.tol, p.max_turn)
        elif part == 2:
            if m.K > 1:
                for b in range(rin.shape[0]):
                    _stretch(rin[b], m.D[b], ustretch[b], rhs[b])
        elif part == 3:
            if m.K > 1:
                _weights(rhs, m.normal_inv, m.K, p.clamp_weights, p.beta, w)
        elif part == 4:
            _goals(X, Vel, vel0, m, rot, centre, w, lbuf, lfull, gsum)
        elif part == 5:
            _finish(X, Vel, vel0, m.mass, m.k_damp, p.dt, m.pn, m.pc, m.pf, m.pr, m.resting, m.vcap, m.handle, m.key_ptr, m.key_t, m.key_off, base, t[0], scratch)
            t[0] += p.dt


# The step reads the parameters by name. The class is defined here, at import, from
# Params' fields: numba's disk cache keys a build by its argument types and can only reload
# one whose classes it can import again (a class made per call recompiled every run).
ParamsTuple = namedtuple("ParamsTuple", [f.name for f in dataclasses.fields(Params)])


def typed_params(params: Params) -> ParamsTuple:
    """``params`` as the named tuple the compiled step reads; an omitted value (None) becomes
    NaN, and so do a vector (gravity: the step reads the scene's, ``Model.gravity``) and a name
    (the solver's)."""
    return ParamsTuple(*[float("nan") if getattr(params, k) is None or isinstance(getattr(params, k), (tuple, str)) else getattr(params, k) for k in ParamsTuple._fields])


# two builds: threaded (prange over both cores) for large meshes, serial for small ones,
# where starting threads costs more than the work; both let go of the GIL while they step (the
# drawing server's request and stream threads run meanwhile, as with fem's)
def _clone(fn, name):
    """A copy of ``fn`` under another name: numba's disk cache is keyed by the function's
    name, so two builds of one function would otherwise overwrite each other's cache."""
    g = types.FunctionType(fn.__code__, fn.__globals__, name, fn.__defaults__, fn.__closure__)
    g.__qualname__ = name
    return g


sm_step = njit(cache=True, parallel=True, nogil=True, error_model="numpy")(_clone(_sm_step, "sm_step"))
sm_step_serial = njit(cache=True, nogil=True, error_model="numpy")(_clone(_sm_step, "sm_step_serial"))
