"""Polar decompositions of 3x3 maps, compiled (numba): the rotations of the simulation
step's clusters (``_step_kernels``). Reference: ``rotations.polar_rotations`` (SVD).

- :func:`rotations_newton`: the step's own, a block of clusters at a time in vector code,
  three Newton steps on SO(3) each from a start predicted by last step's turn;
- :func:`_rotation_robust`: what Newton leaves (a start too far off, an inverted or a
  collapsed cluster): Newton until it converges (:func:`_polar_newton`), else Higham's scaled
  Newton iteration or Mueller et al. 2016's (:func:`_polar_scalar`, :func:`extract_rotation`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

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


@njit(cache=True, error_model="numpy", fastmath=FAST, inline="always")
def _newton_step(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z):
    """One step of :func:`_polar_newton` with no branch (where the Hessian is not positive
    definite it is no step, and flagged), so that a loop over clusters of a few of these
    compiles to vector code. Returns (Hessian positive definite, the step's squared size,
    quaternion)."""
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
    pd = (h00 > 0) & (c00 > 0) & (det > 1e-12 * t * t * t)
    c11 = h00 * h22 - h02 * h02
    c12 = h01 * h02 - h00 * h12
    c22 = h00 * h11 - h01 * h01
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


@njit(cache=True, error_model="numpy", fastmath=FAST)
def rotations_newton(rin, qout, tol):
    """One block's rotations (``rin (17, B)``, ``qout (5, B)``: ``State.rin[b]``,
    ``State.qout[b]``) by three Newton steps on SO(3) each, in vector code: the loop has no
    branch and runs over a whole block of contiguous rows, so LLVM runs it four clusters at a
    time (32 ns a cluster for the three steps, against about 50 a step in scalar code).
    ``rin``: rows 0-8 the maps F, 9-12 last step's quaternions, 13-16 the step's before;
    ``qout``: row 0 1 where the rotation is taken (every Hessian positive definite, the last
    step shorter than ``sqrt(tol)``, F not 0), rows 1-4 its quaternion.

    The start is last step's rotation turned on by last step's turn, ``q1 q0^-1 q1``: a body
    turning steadily starts one step nearer. Newton's convergence is quadratic, so three steps
    from there leave :func:`_rotation_robust` a few clusters in a thousand. The rotation of F
    is that of F / |F|max, so a collapsed cluster does not underflow."""
    for c in range(rin.shape[1]):
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = rin[0, c], rin[1, c], rin[2, c], rin[3, c], rin[4, c], rin[5, c], rin[6, c], rin[7, c], rin[8, c]
        sc = max(abs(f00), abs(f01), abs(f02), abs(f10), abs(f11), abs(f12), abs(f20), abs(f21), abs(f22))
        big = sc > 1e-290  # 0 or subnormal (whose inverse overflows) says nothing
        si = 1.0 / sc if big else 0.0
        f00, f01, f02, f10, f11, f12, f20, f21, f22 = f00 * si, f01 * si, f02 * si, f10 * si, f11 * si, f12 * si, f20 * si, f21 * si, f22 * si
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
        ok2, _, w, x, y, z = _newton_step(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z)
        ok3, size, w, x, y, z = _newton_step(f00, f01, f02, f10, f11, f12, f20, f21, f22, w, x, y, z)
        qout[0, c] = 1.0 if big & ok1 & ok2 & ok3 & (size < tol) else 0.0
        qout[1, c], qout[2, c], qout[3, c], qout[4, c] = w, x, y, z


@njit(cache=True, error_model="numpy", fastmath=FAST)
def _rotation_robust(f, qw, qx, qy, qz, max_iter, tol):
    """The rotation of ``f (9,)`` where :func:`rotations_newton` did not take it: Newton's
    iteration from last step's rotation ``q`` until it converges, where it cannot go on (far
    from it, or an inverted cluster) the robust way (:func:`_polar_scalar`); F of 0 keeps
    ``q``. Returns the quaternion."""
    sc = 0.0
    for a in range(9):
        sc = max(sc, abs(f[a]))
    if not sc > 1e-290:
        return qw, qx, qy, qz
    si = 1.0 / sc
    g00, g01, g02, g10, g11, g12, g20, g21, g22 = f[0] * si, f[1] * si, f[2] * si, f[3] * si, f[4] * si, f[5] * si, f[6] * si, f[7] * si, f[8] * si
    ok, w, x, y, z, _, _, _, _, _, _, _, _, _ = _polar_newton(g00, g01, g02, g10, g11, g12, g20, g21, g22, qw, qx, qy, qz, max_iter, tol)
    if not ok:
        w, x, y, z, _, _, _, _, _, _, _, _, _ = _polar_scalar(g00, g01, g02, g10, g11, g12, g20, g21, g22, qw, qx, qy, qz, max_iter, tol)
    return w, x, y, z
