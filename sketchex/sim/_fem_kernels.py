"""Compiled twin of :mod:`sketchex.sim.fem` (numba): the default solver's whole step in one
call (weights, the tets' rest maps toward their blended example, the projected L-BFGS solve
with the prefactored initial Hessian's triangular solves, the contacts, the drag), and
several steps a call with the frames recorded inside it, as the shape-matching step does.

Two builds, threaded (the passes over the tets and the points on both cores; the triangular
solves serial, the three coordinates in one sweep) and serial; every sum is made per block
and added in block order, so both give the same numbers bit for bit (tested). ``fem_steps`` is tested against ``fem.step_reference``, the
signed distances against ``colliders.signed_distance``, the stretches against ``fem.tet_stretches``.

The handles' paths and the weights' solve are the shape-matching step's
(``_step_kernels``), and the solver's constants are ``fem``'s: numba's disk cache reloads this
file's builds while this file is unchanged, so a change to those helpers or constants needs the
cache cleared (``NUMBA_CACHE_DIR`` or ``__pycache__``).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from . import fem
from ._step_kernels import _clone, _handle_offset
from ._step_kernels import _weights as _weight_solve
from .colliders import PLANE, SPHERE
from .fem import ARMIJO, BARRIER_FROM, LINE_SEARCH_HALVINGS, SHORT_STEP, SQRT_NEWTON_MAX, SQRT_RANK_ONE

BLOCK = 256  # tets a block of the weights' sums takes (the threaded build's unit of work)
PARTS = ("weights (stretches, least squares, clamp)", "rest maps toward the blend (B = Dm^-1 Ub^-1)", "energy and gradient (per tet, gathered per point)",
         "L-BFGS (two-loop recursion, dot products)", "initial Hessian solves (3 triangular pairs)", "line search and colliders (projection, reduced gradient)",
         "contacts, drag, handles")


class Model(NamedTuple):
    """What the step reads and never writes (``FemSimulator.model``)."""

    T: np.ndarray  # (m, 4)
    Dm_inv: np.ndarray  # (m, 3, 3)
    vol: np.ndarray  # (m,)
    mass: np.ndarray  # (n,)
    vt_ptr: np.ndarray  # (n + 1,) point -> its (tet, corner) rows of vt_row
    vt_row: np.ndarray  # (4m,) 4 tet + corner
    K: int
    U: np.ndarray  # (K, m, 6) examples' stretches: xx, yy, zz, xy, xz, yz
    D: np.ndarray  # (m, 9, K - 1)
    normal_inv: np.ndarray  # (K - 1, K - 1)
    clamp: bool
    beta: float
    mu: float  # stable Neo-Hookean constants (fem.Material.snh)
    lam: float
    a: float
    kb: float  # the barrier's stiffness (fem.Material.barrier_stiffness)
    h: float
    tol_x: float
    max_iter: int
    reach: float  # contact distance
    eps_f: float  # friction's smoothing slip (fem.FRICTION_SLIP_REL)
    resting: float
    vcap: float
    eta_h: float  # the viscosity over the time step (fem.viscous_energy)
    lin_damp: float
    gravity: np.ndarray  # (3,)
    ckind: np.ndarray  # (P,) colliders (sim.colliders)
    cdata: np.ndarray  # (P, 8)
    cfric: np.ndarray
    crest: np.ndarray
    handle: np.ndarray  # (n,)
    key_ptr: np.ndarray
    key_t: np.ndarray
    key_off: np.ndarray
    free_idx: np.ndarray  # (nf,) the free points, in the factor's order
    perm_r: np.ndarray  # the initial Hessian's factors on the free points (sparse.Factor.triangular)
    perm_c: np.ndarray
    Lp: np.ndarray
    Li: np.ndarray
    Lx: np.ndarray
    Up: np.ndarray
    Ui: np.ndarray
    Ux: np.ndarray
    Ud: np.ndarray
    threads: bool


class State(NamedTuple):
    """What the step moves on, and its scratch."""

    X: np.ndarray
    Vel: np.ndarray
    w: np.ndarray
    base: np.ndarray
    t: np.ndarray
    B: np.ndarray  # (m, 3, 3) rest maps toward the blend
    Ht: np.ndarray  # (m, 4, 3) each tet's gradient by corner
    e: np.ndarray  # (m,) each tet's energy
    ep: np.ndarray  # (n,) each point's inertia energy
    Xp: np.ndarray  # (n, 3) positions at the start of the step
    Xs: np.ndarray  # (n, 3) ... with the fixed points at their targets: the solve's safe start
    Jt: np.ndarray  # (m,) det F of each tet
    guard: np.ndarray  # (m,) bool: the tets that may not turn over in this step
    Dn: np.ndarray  # (m, 3, 3) inverse edge matrices at the step's start, for the viscosity (fem.viscous_frames)
    von: np.ndarray  # (m,) bool: the tets that have one
    fn: np.ndarray  # (n,) each point's friction bound mu lambda from the last step (fem.friction_energy)
    fnrm: np.ndarray  # (n, 3) ... and its contact normal
    y: np.ndarray  # (n, 3) inertial target
    Xt: np.ndarray  # (n, 3) trial positions
    g: np.ndarray  # (n, 3) gradient, and at the trial
    gt: np.ndarray
    r: np.ndarray  # (n, 3) reduced gradient, and at the trial
    rt: np.ndarray
    d: np.ndarray  # (n, 3) direction
    S: np.ndarray  # (memory, n, 3) curvature pairs
    Y: np.ndarray
    rho: np.ndarray  # (memory,)
    alph: np.ndarray
    work: np.ndarray  # (nf, 3) the solves' scratch
    held: np.ndarray  # (n,) the colliders holding each point, as bits, and at the trial
    heldt: np.ndarray
    blocks: np.ndarray  # (tet blocks, K - 1) the weights' block sums
    offs: np.ndarray  # (handles, 3) the handles' offsets


def build_model(el, ex, mat, p, scene, factor, free, diagonal, vcap, resting) -> Model:
    mu, lam, a = mat.snh
    n = len(el.mass)
    T = np.ascontiguousarray(el.T, np.int64)
    order = np.argsort(T.ravel(), kind="stable")
    vt_ptr = np.concatenate([[0], np.cumsum(np.bincount(T.ravel(), minlength=n))]).astype(np.int64)
    if ex is not None and ex.K > 1:
        U = ex.U
        U6 = np.ascontiguousarray(np.stack([U[..., 0, 0], U[..., 1, 1], U[..., 2, 2], U[..., 0, 1], U[..., 0, 2], U[..., 1, 2]], -1))
        D, ninv, K = ex.D, ex.normal_inv, ex.K
    else:
        U6, D, ninv, K = np.zeros((1, len(T), 6)), np.zeros((len(T), 9, 0)), np.zeros((0, 0)), 1
    tri = strict_factors(factor.triangular())
    col = scene.colliders
    return Model(T, np.ascontiguousarray(el.Dm_inv), el.vol, el.mass, vt_ptr, order.astype(np.int64), K, U6, np.ascontiguousarray(D), np.ascontiguousarray(ninv),
                 bool(p.clamp_weights), float(p.beta), mu, lam, a, mat.barrier_stiffness, float(p.dt), float(p.tolerance * diagonal * p.dt), int(p.max_iterations), fem.CONTACT_REL * diagonal,
                 fem.FRICTION_SLIP_REL * diagonal * float(p.dt), float(resting), float(vcap), float(mat.viscosity / p.dt), float(max(0.0, 1 - p.linear_damping * p.dt)), np.asarray(scene.gravity, float),
                 col.kind, np.ascontiguousarray(col.data), col.friction, col.restitution, scene.handle, scene.key_ptr, scene.key_t, scene.key_offset,
                 np.flatnonzero(free).astype(np.int64), *tri, n >= PARALLEL_FROM)


PARALLEL_FROM = 320  # points; below this the serial build (starting threads costs more than the work)


def make_state(m: Model, X, Vel, w, base, t) -> State:
    n, nt, nf = len(X), len(m.T), len(m.free_idx)
    mem = fem.LBFGS_MEMORY
    z = lambda: np.zeros((n, 3))  # noqa: E731
    B = np.ascontiguousarray(m.Dm_inv.copy())
    return State(X, Vel, w, base, t, B, np.zeros((nt, 4, 3)), np.zeros(nt), np.zeros(n), z(), z(), np.zeros(nt), np.zeros(nt, np.bool_), np.zeros((nt, 3, 3)), np.zeros(nt, np.bool_), np.zeros(n), z(), z(), z(), z(), z(), z(), z(), z(), np.zeros((mem, n, 3)),
                 np.zeros((mem, n, 3)), np.zeros(mem), np.zeros(mem), np.zeros((nf, 3)), np.zeros(n, np.int64), np.zeros(n, np.int64),
                 np.zeros((-(-nt // BLOCK), max(m.K - 1, 1))), np.zeros((max(len(m.key_ptr) - 1, 1), 3)))


# ------------------------------------------------------------------ colliders


@njit(cache=True, error_model="numpy", inline="always")
def _sdf(kind, d, x, y, z):
    """Signed distance and unit normal of one collider (row ``d``) at ``(x, y, z)``
    (reference: ``colliders.signed_distance``)."""
    if kind == PLANE:
        return d[0] * x + d[1] * y + d[2] * z - d[3], d[0], d[1], d[2]
    if kind == SPHERE:
        rx, ry, rz = x - d[0], y - d[1], z - d[2]
        dist = np.sqrt(rx * rx + ry * ry + rz * rz)
        if dist > 0:
            return dist - d[3], rx / dist, ry / dist, rz / dist
        return dist - d[3], 0.0, 1.0, 0.0
    # BOX
    rx, ry, rz = x - d[0], y - d[1], z - d[2]
    qx, qy, qz = abs(rx) - d[3], abs(ry) - d[4], abs(rz) - d[5]
    ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
    out = np.sqrt(ox * ox + oy * oy + oz * oz)
    if out > 0:
        return out, np.sign(rx) * ox / out, np.sign(ry) * oy / out, np.sign(rz) * oz / out
    if qx >= qy and qx >= qz:
        return qx, 1.0 if rx >= 0 else -1.0, 0.0, 0.0
    if qy >= qz:
        return qy, 0.0, 1.0 if ry >= 0 else -1.0, 0.0
    return qz, 0.0, 0.0, 1.0 if rz >= 0 else -1.0


@njit(cache=True, error_model="numpy")
def signed_distances(kind, d, X, phi, nrm):
    """:func:`_sdf` over points ``X (n, 3)`` (the tests' entry)."""
    for i in range(X.shape[0]):
        phi[i], nrm[i, 0], nrm[i, 1], nrm[i, 2] = _sdf(kind, d, X[i, 0], X[i, 1], X[i, 2])


@njit(cache=True, error_model="numpy", inline="always")
def _project_point(i, X, ckind, cdata):
    """Point ``i`` moved out of every collider it is behind, in table order (reference: ``colliders.project``)."""
    for q in range(ckind.shape[0]):
        phi, nx, ny, nz = _sdf(ckind[q], cdata[q], X[i, 0], X[i, 1], X[i, 2])
        if phi < 0:
            X[i, 0] -= phi * nx
            X[i, 1] -= phi * ny
            X[i, 2] -= phi * nz


@njit(cache=True, error_model="numpy", inline="always")
def _reduce_point(i, X, g, r, ckind, cdata, reach, fixed):
    """Point ``i``'s reduced gradient (reference: ``fem._reduced``); returns the colliders that
    hold it, as bits."""
    if fixed:
        r[i, 0] = r[i, 1] = r[i, 2] = 0.0
        return 0
    r[i, 0], r[i, 1], r[i, 2] = g[i, 0], g[i, 1], g[i, 2]
    held = 0
    for q in range(ckind.shape[0]):
        phi, nx, ny, nz = _sdf(ckind[q], cdata[q], X[i, 0], X[i, 1], X[i, 2])
        gn = r[i, 0] * nx + r[i, 1] * ny + r[i, 2] * nz
        if phi <= reach and gn > 0:
            r[i, 0] -= gn * nx
            r[i, 1] -= gn * ny
            r[i, 2] -= gn * nz
            held |= 1 << q
    return held


@njit(cache=True, error_model="numpy", inline="always")
def _hold_point(i, X, d, ckind, cdata, held):
    """Point ``i``'s direction without its normal components at the colliders that hold it
    (reference: ``fem._hold``)."""
    for q in range(ckind.shape[0]):
        if held >> q & 1:
            _, nx, ny, nz = _sdf(ckind[q], cdata[q], X[i, 0], X[i, 1], X[i, 2])
            dn = d[i, 0] * nx + d[i, 1] * ny + d[i, 2] * nz
            d[i, 0] -= dn * nx
            d[i, 1] -= dn * ny
            d[i, 2] -= dn * nz


# ------------------------------------------------------------------ per tet


@njit(cache=True, error_model="numpy", inline="always")
def _tet_edges(t, X, T):
    """Tet ``t``'s edge matrix ``Ds`` (column j: ``x_(j+1) - x_0``), row-major scalars."""
    i0, i1, i2, i3 = T[t, 0], T[t, 1], T[t, 2], T[t, 3]
    return (X[i1, 0] - X[i0, 0], X[i2, 0] - X[i0, 0], X[i3, 0] - X[i0, 0], X[i1, 1] - X[i0, 1], X[i2, 1] - X[i0, 1], X[i3, 1] - X[i0, 1],
            X[i1, 2] - X[i0, 2], X[i2, 2] - X[i0, 2], X[i3, 2] - X[i0, 2])


@njit(cache=True, error_model="numpy", inline="always")
def _times(d00, d01, d02, d10, d11, d12, d20, d21, d22, b):
    """``Ds b`` for a 3x3 ``b``, row-major scalars."""
    return (d00 * b[0, 0] + d01 * b[1, 0] + d02 * b[2, 0], d00 * b[0, 1] + d01 * b[1, 1] + d02 * b[2, 1], d00 * b[0, 2] + d01 * b[1, 2] + d02 * b[2, 2],
            d10 * b[0, 0] + d11 * b[1, 0] + d12 * b[2, 0], d10 * b[0, 1] + d11 * b[1, 1] + d12 * b[2, 1], d10 * b[0, 2] + d11 * b[1, 2] + d12 * b[2, 2],
            d20 * b[0, 0] + d21 * b[1, 0] + d22 * b[2, 0], d20 * b[0, 1] + d21 * b[1, 1] + d22 * b[2, 1], d20 * b[0, 2] + d21 * b[1, 2] + d22 * b[2, 2])


@njit(cache=True, error_model="numpy", inline="always")
def _tet_F(t, X, T, B):
    """``F = Ds B[t]`` of tet ``t``, row-major scalars."""
    d00, d01, d02, d10, d11, d12, d20, d21, d22 = _tet_edges(t, X, T)
    return _times(d00, d01, d02, d10, d11, d12, d20, d21, d22, B[t])


@njit(cache=True, error_model="numpy", inline="always")
def _tet_energy_grad(t, d00, d01, d02, d10, d11, d12, d20, d21, d22, B, vol, mu, lam, a, Ht, e, Jt, guard, kb):
    """Tet ``t``'s energy ``V Psi(F)`` into ``e[t]`` (with the barrier of a guarded tet,
    ``fem.barrier``), ``det F`` into ``Jt[t]`` and its gradient by corner into ``Ht[t]``, from
    its edge matrix ``d`` (reference: ``fem.energy_density``, ``fem.stress``, ``fem.elastic_gradient``)."""
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = _times(d00, d01, d02, d10, d11, d12, d20, d21, d22, B[t])
    # cofactor columns: f1 x f2, f2 x f0, f0 x f1 (f_j the columns of F)
    c00, c10, c20 = f11 * f22 - f21 * f12, f21 * f02 - f01 * f22, f01 * f12 - f11 * f02
    c01, c11, c21 = f12 * f20 - f22 * f10, f22 * f00 - f02 * f20, f02 * f10 - f12 * f00
    c02, c12, c22 = f10 * f21 - f20 * f11, f20 * f01 - f00 * f21, f00 * f11 - f10 * f01
    J = f00 * c00 + f10 * c10 + f20 * c20
    Jt[t] = J
    IC = f00 * f00 + f01 * f01 + f02 * f02 + f10 * f10 + f11 * f11 + f12 * f12 + f20 * f20 + f21 * f21 + f22 * f22
    v = vol[t]
    e[t] = v * (0.5 * mu * (IC - 3) + 0.5 * lam * ((J - a) ** 2 - (1 - a) ** 2) - 0.5 * mu * (np.log(IC + 1) - np.log(4.0)))
    s = v * mu * (1 - 1 / (IC + 1))
    k = v * lam * (J - a)
    if guard[t] and J < BARRIER_FROM:
        if J > 0:
            lg = np.log(J / BARRIER_FROM)
            e[t] += v * kb * (-(J - BARRIER_FROM) ** 2 * lg)
            k += v * kb * (-2.0 * (J - BARRIER_FROM) * lg - (J - BARRIER_FROM) ** 2 / J)
        else:
            e[t] = np.inf
    p00, p01, p02 = s * f00 + k * c00, s * f01 + k * c01, s * f02 + k * c02
    p10, p11, p12 = s * f10 + k * c10, s * f11 + k * c11, s * f12 + k * c12
    p20, p21, p22 = s * f20 + k * c20, s * f21 + k * c21, s * f22 + k * c22
    b = B[t]
    h = Ht[t]
    # H = V P B^T: column j is the gradient at vertex j + 1; vertex 0 takes minus their sum
    for j in range(3):
        h[j + 1, 0] = p00 * b[j, 0] + p01 * b[j, 1] + p02 * b[j, 2]
        h[j + 1, 1] = p10 * b[j, 0] + p11 * b[j, 1] + p12 * b[j, 2]
        h[j + 1, 2] = p20 * b[j, 0] + p21 * b[j, 1] + p22 * b[j, 2]
    for c in range(3):
        h[0, c] = -(h[1, c] + h[2, c] + h[3, c])


@njit(cache=True, error_model="numpy", inline="always")
def _tet_viscous(t, d00, d01, d02, d10, d11, d12, d20, d21, d22, Dn, vol, eta_h, Ht, e):
    """Tet ``t``'s viscosity (reference: ``fem.viscous_energy``) added to ``e[t]`` and ``Ht[t]``:
    ``eta V |D|^2 / h``, ``D = sym((Ds(X) - Ds(Xs)) Dn) = sym(Ds(X) Dn - I)`` (``Dn`` the inverse
    edge matrix at the step's start ``Xs``), from the edge matrix ``d = Ds(X)``, in scalars."""
    b = Dn[t]
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b[0, 0], b[0, 1], b[0, 2], b[1, 0], b[1, 1], b[1, 2], b[2, 0], b[2, 1], b[2, 2]
    a00, a01, a02 = d00 * b00 + d01 * b10 + d02 * b20, d00 * b01 + d01 * b11 + d02 * b21, d00 * b02 + d01 * b12 + d02 * b22
    a10, a11, a12 = d10 * b00 + d11 * b10 + d12 * b20, d10 * b01 + d11 * b11 + d12 * b21, d10 * b02 + d11 * b12 + d12 * b22
    a20, a21, a22 = d20 * b00 + d21 * b10 + d22 * b20, d20 * b01 + d21 * b11 + d22 * b21, d20 * b02 + d21 * b12 + d22 * b22
    a00, a11, a22 = a00 - 1.0, a11 - 1.0, a22 - 1.0
    s01, s02, s12 = 0.5 * (a01 + a10), 0.5 * (a02 + a20), 0.5 * (a12 + a21)  # D, symmetric
    cv = eta_h * vol[t]
    e[t] += cv * (a00 * a00 + a11 * a11 + a22 * a22 + 2.0 * (s01 * s01 + s02 * s02 + s12 * s12))
    c2 = 2.0 * cv
    h = Ht[t]
    for j in range(3):  # dE/dDs = 2 cv D Dn^-T: column j is vertex j + 1's
        bj0, bj1, bj2 = b[j, 0], b[j, 1], b[j, 2]
        g0 = c2 * (a00 * bj0 + s01 * bj1 + s02 * bj2)
        g1 = c2 * (s01 * bj0 + a11 * bj1 + s12 * bj2)
        g2 = c2 * (s02 * bj0 + s12 * bj1 + a22 * bj2)
        h[j + 1, 0] += g0
        h[j + 1, 1] += g1
        h[j + 1, 2] += g2
        h[0, 0] -= g0
        h[0, 1] -= g1
        h[0, 2] -= g2


@njit(cache=True, error_model="numpy", inline="always")
def _right_stretch(f00, f01, f02, f10, f11, f12, f20, f21, f22):
    """``sqrt(F^T F)`` from the invariants, as ``xx, yy, zz, xy, xz, yz`` (reference:
    ``fem.right_stretches``)."""
    k00, k10, k20 = f11 * f22 - f21 * f12, f21 * f02 - f01 * f22, f01 * f12 - f11 * f02  # cof F, by columns
    k01, k11, k21 = f12 * f20 - f22 * f10, f22 * f00 - f02 * f20, f02 * f10 - f12 * f00
    k02, k12, k22 = f10 * f21 - f20 * f11, f20 * f01 - f00 * f21, f00 * f11 - f10 * f01
    c00, c11, c22 = f00 * f00 + f10 * f10 + f20 * f20, f01 * f01 + f11 * f11 + f21 * f21, f02 * f02 + f12 * f12 + f22 * f22
    c01, c02, c12 = f00 * f01 + f10 * f11 + f20 * f21, f00 * f02 + f10 * f12 + f20 * f22, f01 * f02 + f11 * f12 + f21 * f22
    i1 = c00 + c11 + c22
    i2 = k00 * k00 + k10 * k10 + k20 * k20 + k01 * k01 + k11 * k11 + k21 * k21 + k02 * k02 + k12 * k12 + k22 * k22
    c = abs(f00 * k00 + f10 * k10 + f20 * k20)
    a = np.sqrt(3.0 * i1)
    for _ in range(SQRT_NEWTON_MAX):
        b = 0.5 * (a * a - i1)
        fp = 2.0 * (a * b - c)
        if not fp > 0:
            break
        step = (b * b - 2.0 * a * c - i2) / fp
        a -= step
        if not abs(step) > 1e-15 * a:
            break
    b = 0.5 * (a * a - i1)
    den = a * b - c
    if not den > SQRT_RANK_ONE * a * a * a:  # rank one: C / sqrt(tr C)
        r = 1.0 / np.sqrt(max(i1, 1e-300))
        return c00 * r, c11 * r, c22 * r, c01 * r, c02 * r, c12 * r
    k1, k0, r = a * a - b, a * c, 1.0 / den
    return ((k1 * c00 + k0 - (c00 * c00 + c01 * c01 + c02 * c02)) * r, (k1 * c11 + k0 - (c01 * c01 + c11 * c11 + c12 * c12)) * r,
            (k1 * c22 + k0 - (c02 * c02 + c12 * c12 + c22 * c22)) * r, (k1 * c01 - (c00 * c01 + c01 * c11 + c02 * c12)) * r,
            (k1 * c02 - (c00 * c02 + c01 * c12 + c02 * c22)) * r, (k1 * c12 - (c01 * c02 + c11 * c12 + c12 * c22)) * r)


@njit(cache=True, error_model="numpy")
def stretches(X, T, Dm_inv, out):
    """Every tet's stretch ``sqrt(F^T F)`` into ``out (m, 6)`` (the tests' entry)."""
    for t in range(T.shape[0]):
        out[t, 0], out[t, 1], out[t, 2], out[t, 3], out[t, 4], out[t, 5] = _tet_stretch(t, X, T, Dm_inv)


@njit(cache=True, error_model="numpy", inline="always")
def _tet_stretch(t, X, T, Dm_inv):
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = _tet_F(t, X, T, Dm_inv)
    return _right_stretch(f00, f01, f02, f10, f11, f12, f20, f21, f22)


# ------------------------------------------------------------------ the step's parts
# Only the passes over tets and points run in parallel
# (prange); the L-BFGS vector algebra is a few sweeps over 3n numbers, serial (and so summed
# in one order in both builds).


def _weight_blocks(X, T, Dm_inv, vol, D, blocks):
    """Per block of tets, ``sum_t V_t D_t^T (U_t - I)`` into ``blocks[b]``."""
    nt = T.shape[0]
    kk = D.shape[2]
    for b in prange(blocks.shape[0]):
        for k in range(kk):
            blocks[b, k] = 0.0
        for t in range(b * BLOCK, min(nt, (b + 1) * BLOCK)):
            uxx, uyy, uzz, uxy, uxz, uyz = _tet_stretch(t, X, T, Dm_inv)
            v = vol[t]
            Dt = D[t]
            for k in range(kk):
                blocks[b, k] += v * (Dt[0, k] * (uxx - 1) + Dt[4, k] * (uyy - 1) + Dt[8, k] * (uzz - 1) + (Dt[1, k] + Dt[3, k]) * uxy + (Dt[2, k] + Dt[6, k]) * uxz
                                     + (Dt[5, k] + Dt[7, k]) * uyz)


@njit(cache=True, error_model="numpy")
def _weights(m, s):
    """The weights from the tets' stretches (per tet-block sums of ``V D^T (U - I)``, added in
    block order), clamped and blended by beta (reference: ``fem.estimate_weights``). Returns
    the count of clamped weights."""
    K = m.K
    w, blocks = s.w, s.blocks
    kk = K - 1
    nb = blocks.shape[0]
    if m.threads:
        _weight_blocks_threaded(s.X, m.T, m.Dm_inv, m.vol, m.D, blocks)
    else:
        _weight_blocks_serial(s.X, m.T, m.Dm_inv, m.vol, m.D, blocks)
    return _weight_solve(blocks.reshape(nb, kk, 1), m.normal_inv, K, m.clamp, m.beta, w)  # the shape-matching step's solve, clamp and blend


@njit(cache=True, error_model="numpy")
def _rest_maps(m, s):
    """Every tet's ``B = Dm^-1 Ub^-1``, ``Ub = sum_k w_k U_tk`` (reference: ``fem.rest_matrices``)."""
    if m.threads:
        _rest_maps_threaded(m.K, m.U, s.w, m.Dm_inv, s.B)
    else:
        _rest_maps_serial(m.K, m.U, s.w, m.Dm_inv, s.B)


def _rest_maps_k(K, U, w, Dm_inv, B):
    for t in prange(Dm_inv.shape[0]):
        xx = yy = zz = xy = xz = yz = 0.0
        for k in range(K):
            xx += w[k] * U[k, t, 0]
            yy += w[k] * U[k, t, 1]
            zz += w[k] * U[k, t, 2]
            xy += w[k] * U[k, t, 3]
            xz += w[k] * U[k, t, 4]
            yz += w[k] * U[k, t, 5]
        i00, i11, i22 = yy * zz - yz * yz, xx * zz - xz * xz, xx * yy - xy * xy  # Ub^-1 by its cofactors
        i01, i02, i12 = xz * yz - xy * zz, xy * yz - xz * yy, xy * xz - xx * yz
        det = xx * i00 + xy * i01 + xz * i02
        i00, i11, i22, i01, i02, i12 = i00 / det, i11 / det, i22 / det, i01 / det, i02 / det, i12 / det
        dm = Dm_inv[t]
        for r in range(3):
            B[t, r, 0] = dm[r, 0] * i00 + dm[r, 1] * i01 + dm[r, 2] * i02
            B[t, r, 1] = dm[r, 0] * i01 + dm[r, 1] * i11 + dm[r, 2] * i12
            B[t, r, 2] = dm[r, 0] * i02 + dm[r, 1] * i12 + dm[r, 2] * i22


@njit(cache=True, error_model="numpy")
def _energy_grad(m, s, X, g):
    """``G(X)`` (inertia and elasticity; reference: ``fem.solve_positions``' ``G``) and its
    gradient into ``g``: per tet in parallel, gathered per point in parallel, summed serially;
    and whether a tet of ``s.guard`` is turned over at ``X``."""
    if m.threads:
        return _energy_grad_threaded(X, s.y, m.T, s.B, m.vol, m.mass, m.vt_ptr, m.vt_row, m.mu, m.lam, m.a, m.kb, m.h, s.Ht, s.e, s.ep, g, s.Jt, s.guard, s.Xp, s.fn, s.fnrm, m.eps_f,
                                     s.Dn, s.von, m.eta_h)
    return _energy_grad_serial(X, s.y, m.T, s.B, m.vol, m.mass, m.vt_ptr, m.vt_row, m.mu, m.lam, m.a, m.kb, m.h, s.Ht, s.e, s.ep, g, s.Jt, s.guard, s.Xp, s.fn, s.fnrm, m.eps_f,
                                   s.Dn, s.von, m.eta_h)


def _energy_grad_k(X, y, T, B, vol, mass, vt_ptr, vt_row, mu, lam, a, kb, h, Ht, e, ep, g, Jt, guard, Xp, fn, fnrm, eps, Dn, von, eta_h):
    """The energy and gradient (the friction's and the viscosity's too: reference
    ``fem.friction_energy``, ``fem.viscous_energy``), and whether a guarded tet is turned over
    (``det F <= 0``)."""
    nt, n = T.shape[0], X.shape[0]
    for t in prange(nt):
        d00, d01, d02, d10, d11, d12, d20, d21, d22 = _tet_edges(t, X, T)
        _tet_energy_grad(t, d00, d01, d02, d10, d11, d12, d20, d21, d22, B, vol, mu, lam, a, Ht, e, Jt, guard, kb)
        if eta_h > 0 and von[t]:
            _tet_viscous(t, d00, d01, d02, d10, d11, d12, d20, d21, d22, Dn, vol, eta_h, Ht, e)
    ih2 = 1.0 / (h * h)
    for i in prange(n):
        mi = mass[i] * ih2
        g0 = g1 = g2 = 0.0
        for r in range(vt_ptr[i], vt_ptr[i + 1]):
            row = vt_row[r]
            t, c = row // 4, row % 4
            g0 += Ht[t, c, 0]
            g1 += Ht[t, c, 1]
            g2 += Ht[t, c, 2]
        d0, d1, d2 = X[i, 0] - y[i, 0], X[i, 1] - y[i, 1], X[i, 2] - y[i, 2]
        g[i, 0], g[i, 1], g[i, 2] = g0 + mi * d0, g1 + mi * d1, g2 + mi * d2
        ep[i] = 0.5 * mi * (d0 * d0 + d1 * d1 + d2 * d2)
        if fn[i] > 0:  # friction: the slide u (the step's move without its normal part)
            nx, ny, nz = fnrm[i, 0], fnrm[i, 1], fnrm[i, 2]
            u0, u1, u2 = X[i, 0] - Xp[i, 0], X[i, 1] - Xp[i, 1], X[i, 2] - Xp[i, 2]
            un = u0 * nx + u1 * ny + u2 * nz
            u0, u1, u2 = u0 - un * nx, u1 - un * ny, u2 - un * nz
            yy = np.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            if yy < eps:
                f0 = yy * yy / eps - yy * yy * yy / (3 * eps * eps) + eps / 3
                f1y = 2 / eps - yy / (eps * eps)
            else:
                f0 = yy
                f1y = 1 / yy
            ep[i] += fn[i] * f0
            g[i, 0] += fn[i] * f1y * u0
            g[i, 1] += fn[i] * f1y * u1
            g[i, 2] += fn[i] * f1y * u2
    E = 0.0
    for i in range(n):
        E += ep[i]
    turned = False
    for t in range(nt):
        E += e[t]
        turned |= guard[t] and not Jt[t] > 0
    return E, turned


@njit(cache=True, error_model="numpy")
def _dot(a, b):
    tot = 0.0
    for i in range(a.shape[0]):
        tot += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1] + a[i, 2] * b[i, 2]
    return tot


@njit(cache=True, error_model="numpy")
def _axpy(alpha, x, y):
    """``y += alpha x``."""
    for i in range(x.shape[0]):
        y[i, 0] += alpha * x[i, 0]
        y[i, 1] += alpha * x[i, 1]
        y[i, 2] += alpha * x[i, 2]


@njit(cache=True, error_model="numpy")
def _apply_H0_inv(m, s, q, z):
    """``z = H0^-1 q`` on the free points (0 on the fixed ones), the three coordinates at
    once (each factor entry read once for all three), on SuperLU's factors without their
    diagonals (:func:`strict_factors`; reference: ``sparse.Factor.solve``)."""
    fi = m.free_idx
    nf = fi.shape[0]
    perm_r, perm_c, Lp, Li, Lx, Up, Ui, Ux, Ud = m.perm_r, m.perm_c, m.Lp, m.Li, m.Lx, m.Up, m.Ui, m.Ux, m.Ud
    w = s.work
    for k in range(nf):
        i = perm_r[k]
        w[i, 0], w[i, 1], w[i, 2] = q[fi[k], 0], q[fi[k], 1], q[fi[k], 2]
    for j in range(nf):  # L y = Pr b (unit diagonal)
        y0, y1, y2 = w[j, 0], w[j, 1], w[j, 2]
        for p in range(Lp[j], Lp[j + 1]):
            r, l = Li[p], Lx[p]
            w[r, 0] -= l * y0
            w[r, 1] -= l * y1
            w[r, 2] -= l * y2
    for j in range(nf - 1, -1, -1):  # U z = y
        d = 1.0 / Ud[j]
        z0, z1, z2 = w[j, 0] * d, w[j, 1] * d, w[j, 2] * d
        w[j, 0], w[j, 1], w[j, 2] = z0, z1, z2
        for p in range(Up[j], Up[j + 1]):
            r, u = Ui[p], Ux[p]
            w[r, 0] -= u * z0
            w[r, 1] -= u * z1
            w[r, 2] -= u * z2
    z[:] = 0.0
    for k in range(nf):
        i = perm_c[k]
        z[fi[k], 0], z[fi[k], 1], z[fi[k], 2] = w[i, 0], w[i, 1], w[i, 2]


def strict_factors(tri):
    """SuperLU's factors (``sparse.Factor.triangular``) with L's unit diagonal and U's
    diagonal taken out of the columns (U's kept apart), so the solves' inner loops have no test."""
    perm_r, perm_c, Lp, Li, Lx, Up, Ui, Ux, Ud = tri

    def strict(ptr, idx, val, keep):
        col = np.repeat(np.arange(len(ptr) - 1), np.diff(ptr))
        k = keep(idx, col)
        return np.concatenate([[0], np.cumsum(np.bincount(col[k], minlength=len(ptr) - 1))]).astype(np.int64), np.ascontiguousarray(idx[k]), np.ascontiguousarray(val[k])

    return (perm_r, perm_c, *strict(Lp, Li, Lx, lambda i, c: i > c), *strict(Up, Ui, Ux, lambda i, c: i < c), Ud)


@njit(cache=True, error_model="numpy")
def _project(m, X):
    for i in range(X.shape[0]):
        if m.handle[i] < 0:
            _project_point(i, X, m.ckind, m.cdata)


@njit(cache=True, error_model="numpy")
def _reduce(m, X, g, r, held):
    for i in range(X.shape[0]):
        held[i] = _reduce_point(i, X, g, r, m.ckind, m.cdata, m.reach, m.handle[i] >= 0)


@njit(cache=True, error_model="numpy")
def _hold(m, X, d, held):
    for i in range(X.shape[0]):
        if held[i]:
            _hold_point(i, X, d, m.ckind, m.cdata, held[i])


@njit(cache=True, error_model="numpy")
def _next_step(step, E, Et, dec, bad):
    """Reference: ``fem.next_step``."""
    slope = dec / step
    curv = Et - E - slope * step
    if bad or not curv > 0:
        return 0.5 * step
    return min(0.5 * step, max(0.1 * step, -slope * step * step / (2.0 * curv)))


@njit(cache=True, error_model="numpy")
def _parabola_min(step, E, Et, dec):
    """Reference: ``fem.parabola_min``."""
    curv = Et - E - dec
    if not curv > 0:
        return np.inf
    return -dec * step / (2.0 * curv)


@njit(cache=True, error_model="numpy")
def _best_step(best):
    """Reference: ``fem.best_step``."""
    return best if best < SHORT_STEP else 1.0


@njit(cache=True, error_model="numpy")
def _guard(m, s):
    """``s.guard``: the tets upright at the safe start ``s.Xs`` (above ``fem.GUARD_MIN`` of their
    rest volume): none of them may turn over; and the viscosity's frames there (``s.Dn``, ``s.von``)."""
    X, T = s.Xs, m.T
    for t in range(T.shape[0]):
        i0, i1, i2, i3 = T[t, 0], T[t, 1], T[t, 2], T[t, 3]
        ax, ay, az = X[i1, 0] - X[i0, 0], X[i1, 1] - X[i0, 1], X[i1, 2] - X[i0, 2]
        bx, by, bz = X[i2, 0] - X[i0, 0], X[i2, 1] - X[i0, 1], X[i2, 2] - X[i0, 2]
        cx, cy, cz = X[i3, 0] - X[i0, 0], X[i3, 1] - X[i0, 1], X[i3, 2] - X[i0, 2]
        det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
        s.guard[t] = det > 6.0 * fem.GUARD_MIN * m.vol[t]
        s.von[t] = on = det > 6.0 * BARRIER_FROM * m.vol[t]
        if on and m.eta_h > 0:  # the viscosity's frame (fem.viscous_frames): the inverse of [a b c] (columns)
            Dn = s.Dn[t]
            Dn[0, 0], Dn[0, 1], Dn[0, 2] = (by * cz - bz * cy) / det, (bz * cx - bx * cz) / det, (bx * cy - by * cx) / det
            Dn[1, 0], Dn[1, 1], Dn[1, 2] = (az * cy - ay * cz) / det, (ax * cz - az * cx) / det, (ay * cx - ax * cy) / det
            Dn[2, 0], Dn[2, 1], Dn[2, 2] = (ay * bz - az * by) / det, (az * bx - ax * bz) / det, (ax * by - ay * bx) / det


@njit(cache=True, error_model="numpy")
def _solve(m, s):
    """Projected L-BFGS from ``s.X`` (reference: ``fem.solve_positions``): ``s.X`` becomes
    the solution, ``s.g`` the gradient there. Returns the iterations and the energy
    evaluations."""
    X, g, r, d, S, Y, rho, alph = s.X, s.g, s.r, s.d, s.S, s.Y, s.rho, s.alph
    Xt, gt, rt, held, heldt = s.Xt, s.gt, s.rt, s.held, s.heldt
    mem = S.shape[0]
    n = X.shape[0]
    mh_max = m.mass.max() / (m.h * m.h)
    _guard(m, s)
    _project(m, X)
    E, turned = _energy_grad(m, s, X, g)
    if turned:  # the start turns an upright tet over: start from the step's start
        X[:] = s.Xs
        _project(m, X)
        E, turned = _energy_grad(m, s, X, g)
    _reduce(m, X, g, r, held)
    evals = 1
    npairs = 0
    head = 0  # the oldest pair's slot (a ring of mem slots)
    it = 0
    start = 1.0  # the line search's first trial: the best step along the last direction (at most 1)
    h2 = m.h * m.h
    while it < m.max_iter:
        left = 0.0  # the force left moves no point by tol_x in a step: converged
        for i in range(n):
            left = max(left, max(abs(r[i, 0]), abs(r[i, 1]), abs(r[i, 2])) * h2 / m.mass[i])
        if it > 0 and not left > m.tol_x:  # one iteration at least (as fem.solve_positions)
            break
        it += 1
        d[:] = r  # two-loop recursion, newest pair first (Nocedal and Wright, algorithm 7.4)
        for j in range(npairs):
            slot = (head + npairs - 1 - j) % mem
            alph[slot] = rho[slot] * _dot(S[slot], d)
            _axpy(-alph[slot], Y[slot], d)
        _apply_H0_inv(m, s, d, Xt)
        for j in range(npairs):
            slot = (head + j) % mem
            _axpy(alph[slot] - rho[slot] * _dot(Y[slot], Xt), S[slot], Xt)
        for i in range(n):
            for c in range(3):
                d[i, c] = -Xt[i, c]
        _hold(m, X, d, held)
        if not _dot(r, d) < 0:  # not a descent direction (stale pairs): start over from H0
            npairs = 0
            head = 0
            _apply_H0_inv(m, s, r, Xt)
            for i in range(n):
                for c in range(3):
                    d[i, c] = -Xt[i, c]
            _hold(m, X, d, held)
        step = start
        Et = 0.0
        accepted = False
        for _ in range(LINE_SEARCH_HALVINGS):
            for i in range(n):
                for c in range(3):
                    Xt[i, c] = X[i, c] + step * d[i, c]
            _project(m, Xt)
            Et, turned = _energy_grad(m, s, Xt, gt)
            evals += 1
            dec = 0.0
            for i in range(n):
                dec += r[i, 0] * (Xt[i, 0] - X[i, 0]) + r[i, 1] * (Xt[i, 1] - X[i, 1]) + r[i, 2] * (Xt[i, 2] - X[i, 2])
            if Et <= E + ARMIJO * dec and not turned:
                accepted = True
                break
            step = _next_step(step, E, Et, dec, turned)
        if not accepted:  # the pairs misled the search: drop them, search along H0's direction; without pairs, stop where it is
            if npairs == 0:
                break
            npairs = 0
            head = 0
            continue
        best = _parabola_min(step, E, Et, dec)
        start = _best_step(best)
        _reduce(m, Xt, gt, rt, heldt)
        sy = ss = smax = 0.0
        for i in range(n):
            for c in range(3):
                sc = Xt[i, c] - X[i, c]
                sy += sc * (rt[i, c] - r[i, c])
                ss += sc * sc
                smax = max(smax, abs(sc))
        if sy > 1e-12 * ss * mh_max:  # keep the pair (s, y) in the slot after the newest
            slot = (head + npairs) % mem
            for i in range(n):
                for c in range(3):
                    S[slot, i, c] = Xt[i, c] - X[i, c]
                    Y[slot, i, c] = rt[i, c] - r[i, c]
            rho[slot] = 1.0 / sy
            if npairs < mem:
                npairs += 1
            else:
                head = (head + 1) % mem
        X[:] = Xt
        g[:] = gt
        r[:] = rt
        held[:] = heldt
        E = Et
        if max(smax, smax / step * min(1.0, best)) <= m.tol_x:  # what the best step along the direction would move: a step cut short is no sign of convergence
            break
    return it, evals


@njit(cache=True, error_model="numpy")
def _contacts(m, s):
    """Velocities from the step, restitution at the contacts, and the friction the next step
    takes (reference: ``fem.contact_response``). Returns the contacts."""
    X, Xp, Vel, g, fn, fnrm = s.X, s.Xp, s.Vel, s.g, s.fn, s.fnrm
    h = m.h
    contacts = 0
    for i in range(X.shape[0]):
        v0, v1, v2 = (X[i, 0] - Xp[i, 0]) / h, (X[i, 1] - Xp[i, 1]) / h, (X[i, 2] - Xp[i, 2]) / h
        u0, u1, u2 = Vel[i, 0], Vel[i, 1], Vel[i, 2]  # the velocity it arrived with
        fn[i] = 0.0
        for q in range(m.ckind.shape[0] if m.handle[i] < 0 else 0):
            phi, nx, ny, nz = _sdf(m.ckind[q], m.cdata[q], X[i, 0], X[i, 1], X[i, 2])
            gn = g[i, 0] * nx + g[i, 1] * ny + g[i, 2] * nz
            if not (phi <= m.reach and gn > 0):
                continue
            contacts += 1
            fn[i] = m.cfric[q] * gn
            fnrm[i, 0], fnrm[i, 1], fnrm[i, 2] = nx, ny, nz
            vn = v0 * nx + v1 * ny + v2 * nz
            vin = u0 * nx + u1 * ny + u2 * nz
            vn_new = max(vn, -m.crest[q] * vin) if vin < -m.resting else vn
            v0, v1, v2 = v0 + (vn_new - vn) * nx, v1 + (vn_new - vn) * ny, v2 + (vn_new - vn) * nz
        Vel[i, 0], Vel[i, 1], Vel[i, 2] = v0, v1, v2
    return contacts


@njit(cache=True, error_model="numpy")
def _damp(m, s):
    """Air drag, the speed cap, the fixed points' velocities. Returns (capped points, max speed)."""
    X, Vel, Xp = s.X, s.Vel, s.Xp
    n = X.shape[0]
    if m.lin_damp != 1.0:
        for i in range(n):
            for c in range(3):
                Vel[i, c] *= m.lin_damp
    capped = 0
    vmax = 0.0
    for i in range(n):
        sp2 = Vel[i, 0] ** 2 + Vel[i, 1] ** 2 + Vel[i, 2] ** 2
        if sp2 > m.vcap * m.vcap:
            f = m.vcap / np.sqrt(sp2)
            for c in range(3):
                Vel[i, c] *= f
            capped += 1
        if m.handle[i] >= 0:
            for c in range(3):
                Vel[i, c] = (X[i, c] - Xp[i, c]) / m.h
        vmax = max(vmax, Vel[i, 0] ** 2 + Vel[i, 1] ** 2 + Vel[i, 2] ** 2)
    return capped, np.sqrt(vmax)


@njit(cache=True, error_model="numpy")
def _predict(m, s):
    """The inertial target ``y = x + h v + h^2 g``, the solve's start ``x + h v`` and its safe
    start ``x`` (``s.Xs``), the fixed points at their handles' places at ``t + h``."""
    X, Vel, Xp, y = s.X, s.Vel, s.Xp, s.y
    h = m.h
    offs = s.offs
    for k in range(m.key_ptr.shape[0] - 1):
        _handle_offset(k, s.t[0] + h, m.key_ptr, m.key_t, m.key_off, offs[k])
    for i in range(X.shape[0]):
        k = m.handle[i]
        for c in range(3):
            Xp[i, c] = s.Xs[i, c] = X[i, c]
            if k >= 0:
                X[i, c] = y[i, c] = s.Xs[i, c] = s.base[i, c] + offs[k, c]
            else:
                X[i, c] = X[i, c] + h * Vel[i, c]
                y[i, c] = X[i, c] + h * h * m.gravity[c]


@njit(cache=True, nogil=True, error_model="numpy")  # the GIL let go while it steps: a server's other threads (the drawing page's requests) run meanwhile
def _fem_steps(n_steps, m, s, rec):
    """``n_steps`` backward-Euler steps (reference: ``fem.step_reference``), recording as
    ``_step_kernels._sm_step`` does. Returns (steps made, stopped at rest, clamped, contacts,
    capped, iterations, most iterations in a step, energy evaluations, max speed)."""
    every, rest_speed, rest_after, rest_from, out_X, out_V, out_w = rec
    clamped = contacts = capped = iters = iters_max = evals = 0
    vmax = 0.0
    done = 0
    for k in range(n_steps):
        if m.K > 1:
            clamped += _weights(m, s)
            _rest_maps(m, s)
        _predict(m, s)
        it, ev = _solve(m, s)
        iters += it
        evals += ev
        iters_max = max(iters_max, it)
        contacts += _contacts(m, s)
        cp, vm = _damp(m, s)
        capped += cp
        vmax = max(vmax, vm)
        s.t[0] += m.h
        done = k + 1
        if every > 0 and done % every == 0:
            f = done // every - 1
            out_X[f] = s.X
            out_V[f] = s.Vel
            out_w[f] = s.w
            if vm < rest_speed and rest_after < done and s.t[0] >= rest_from:
                return done, True, clamped, contacts, capped, iters, iters_max, evals, vmax
    return done, False, clamped, contacts, capped, iters, iters_max, evals, vmax


def _builds(fn, name):
    """The threaded (prange over both cores) and the serial build of a pass over tets or points."""
    return (njit(cache=True, parallel=True, error_model="numpy")(_clone(fn, name + "_threaded")), njit(cache=True, error_model="numpy")(_clone(fn, name + "_serial")))


_weight_blocks_threaded, _weight_blocks_serial = _builds(_weight_blocks, "weight_blocks")
_rest_maps_threaded, _rest_maps_serial = _builds(_rest_maps_k, "rest_maps")
_energy_grad_threaded, _energy_grad_serial = _builds(_energy_grad_k, "energy_grad")


def fem_steps(n_steps: int, m: Model, s: State, rec):
    """:func:`_fem_steps`; its passes over tets and points in the build ``m.threads`` names."""
    return _fem_steps(n_steps, m, s, rec)


@njit(cache=True, error_model="numpy")
def fem_part(part, reps, m, s):
    """One part of the step (``PARTS[part]``), serially, ``reps`` times, on the current state
    (the benchmark's per-part costs); the state is left as the parts leave it."""
    for _ in range(reps):
        if part == 0:
            if m.K > 1:
                _weights(m, s)
        elif part == 1:
            if m.K > 1:
                _rest_maps(m, s)
        elif part == 2:
            _energy_grad(m, s, s.X, s.g)
            _guard(m, s)
        elif part == 3:
            d, S = s.d, s.S
            for j in range(S.shape[0]):  # a full two-loop recursion's vector work
                _axpy(-1e-300 * _dot(S[j], d), s.Y[j], d)
            for j in range(S.shape[0]):
                _axpy(1e-300 * _dot(s.Y[j], d), S[j], d)
        elif part == 4:
            _apply_H0_inv(m, s, s.r, s.Xt)
        elif part == 5:
            _project(m, s.Xt)
            _reduce(m, s.Xt, s.g, s.rt, s.heldt)
            _hold(m, s.Xt, s.d, s.heldt)
        elif part == 6:
            _contacts(m, s)
            _damp(m, s)


def part_times(steps: int, m: Model, s: State) -> np.ndarray:
    """Seconds each part of the step costs in ``steps`` steps: the steps run (serially) to count
    the iterations and energy evaluations a step makes, then each part is timed alone and
    multiplied by how often the steps call it."""
    rec = (0, -np.inf, 0, -np.inf, np.empty((0, len(s.X), 3)), np.empty((0, len(s.X), 3)), np.empty((0, m.K)))
    X0, V0, w0, t0 = s.X.copy(), s.Vel.copy(), s.w.copy(), s.t.copy()
    evals = iters = 0
    m = m._replace(threads=False)
    for _ in range(steps):  # counted one step at a time
        out = _fem_steps(1, m, s, rec)
        iters += out[5]
        evals += out[7]
    calls = np.array([steps, steps, steps + evals, iters, iters, iters + evals, steps], float)
    tot = np.zeros(len(PARTS))
    for k in range(len(PARTS)):
        fem_part(k, 1, m, s)  # compiled
        reps = 20
        t = time.perf_counter()
        fem_part(k, reps, m, s)
        tot[k] = (time.perf_counter() - t) / reps * calls[k]
    s.X[:], s.Vel[:], s.w[:], s.t[:] = X0, V0, w0, t0
    return tot
