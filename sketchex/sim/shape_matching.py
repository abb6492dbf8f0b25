"""Example-based shape matching (Mueller et al. 2005; Koyama et al. 2012), the numpy reference.

Clusters overlap: by default one per vertex, the vertex and its 1-ring (Koyama's choice);
``rings = 2`` takes the 2-ring. For cluster c with members i, masses m_i, rest positions
x0_i and current x_i:

    q_i = x0_i - c0,  p_i = x_i - c,  A_pq = sum m_i p_i q_i^T,  A_qq = (sum m_i q_i q_i^T)^-1
    F_c = A_pq A_qq = R_c U_c  (polar decomposition: R_c rotation, U_c symmetric stretch)

Example k gives U_ck (precomputed; U_c0 = I). Every step the weights w (sum 1) minimise
``sum_c |U_c - sum_k w_k U_ck|^2`` (global: one vector; or one per cluster), negative weights
are clamped with the sum kept at 1, and ``w <- beta w + (1 - beta) e_0``. The goal of member i
is ``g_ci = R_c (sum_k w_k U_ck) q_i + c``; each point takes the mean of its clusters' goals.
Integration (Mueller): ``v += alpha (g - x) / h + h g_ext; x += h v``, then damping and
collision planes.

``step_reference`` is the plain, vectorised numpy step (readable, tested); the compiled
step in ``kernels`` must give the same positions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..mesh import TET_EDGES, signed_volumes
from ..tolerances import CLUSTER_MAX_CONDITION
from .params import Params  # noqa: F401  (the step's parameters, one source)
from .rotations import limit_turns, polar_rotations
from .scene import Scene, handle_offsets, scene_for

MAX_CLAMP_ROUNDS = 8  # negative-weight clamping: a hard bound (each round zeroes >= 1 weight)


@dataclass(frozen=True)
class Clusters:
    """CSR cluster membership: cluster c holds ``members[ptr[c]:ptr[c+1]]``.

    cid : (M,) cluster of each membership row; q : (M, 3) rest offsets from the cluster
    centre; mw : (M,) member mass (the point's mass over its number of clusters); Aqq : (C, 3, 3) inverse rest moment; count : (n,) clusters
    per vertex.
    """

    ptr: np.ndarray
    members: np.ndarray
    cid: np.ndarray
    mw: np.ndarray
    q: np.ndarray
    Aqq: np.ndarray
    count: np.ndarray
    W: sp.csr_matrix  # (C, n): centre = W @ X (member masses over cluster mass)
    Avg: sp.csr_matrix  # (n, M): goal of a point = mean of its memberships' goals

    @property
    def C(self) -> int:
        return len(self.ptr) - 1


def vertex_masses(V: np.ndarray, T: np.ndarray, density: float = 1.0) -> np.ndarray:
    """Lumped masses ``(n,)``: a quarter of each tet's mass to each of its vertices."""
    vol = np.abs(signed_volumes(V, T))
    m = np.bincount(T.ravel(), weights=np.repeat(vol / 4, 4), minlength=len(V)) * density
    return np.maximum(m, 1e-12 * max(m.max(), 1e-300))


def _moment_condition(V: np.ndarray, R: sp.csr_matrix, mass: np.ndarray) -> np.ndarray:
    """Condition number of each cluster's moment matrix (rows of ``R``: members)."""
    R = R.tocsr()
    cid = np.repeat(np.arange(R.shape[0]), np.diff(R.indptr))
    members = R.indices
    count = np.bincount(members, minlength=len(V))
    mw = mass[members] / count[members]
    M = np.bincount(cid, weights=mw, minlength=R.shape[0])
    c = np.stack([np.bincount(cid, weights=mw * V[members, k], minlength=R.shape[0]) for k in range(3)], 1) / M[:, None]
    q = V[members] - c[cid]
    Q = np.zeros((R.shape[0], 3, 3))
    np.add.at(Q, cid, mw[:, None, None] * q[:, :, None] * q[:, None, :])
    lam = np.linalg.eigvalsh(Q)
    return lam[:, 2] / np.maximum(lam[:, 0], 1e-300 * np.maximum(lam[:, 2], 1e-300))


def build_clusters(V: np.ndarray, T: np.ndarray, mass: np.ndarray, rings: int = 1, max_condition: float = CLUSTER_MAX_CONDITION) -> Clusters:
    """One cluster per vertex: the vertex and its ``rings``-ring over tet edges.

    A cluster whose members lie nearly in a plane or on a line (its moment matrix's
    condition number above ``max_condition``: slivers at a surface, a thin leg) takes one
    ring more, until it does not or has grown three rings: the rotation of a near-flat
    cluster is decided by round-off, and such clusters made free fall itself unstable
    (the creature's shape drifted from rigid by 60% of its size in 1,500 steps, the cow's by
    5e-6 and growing tenfold every 150 steps; with the default threshold both stay within
    1e-11 of rigid over 3,000 steps, and a box's clusters, at most 12, are untouched).
    """
    n = len(V)
    e = T[:, TET_EDGES].reshape(-1, 2)
    A = sp.coo_matrix((np.ones(len(e) * 2), (np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]]))), shape=(n, n)).tocsr()
    A = (A + sp.identity(n, format="csr")).astype(bool).astype(np.int8)
    R = A
    for _ in range(rings - 1):
        R = (R @ A).astype(bool).astype(np.int8)
    R = R.tocsr()
    for _ in range(3):
        bad = _moment_condition(V, R, mass) > max_condition
        if not bad.any():
            break
        grown = (R @ A).astype(bool).astype(np.int8).tocsr()
        keep = sp.diags_array((~bad).astype(float))
        R = (keep @ R + sp.diags_array(bad.astype(float)) @ grown).astype(bool).astype(np.int8).tocsr()
    R.sort_indices()
    ptr, members = R.indptr.astype(np.int64), R.indices.astype(np.int64)
    cid = np.repeat(np.arange(n), np.diff(ptr))
    count = np.bincount(members, minlength=n)
    # each point's mass is shared among its clusters (as in FastLSM, Rivers and James 2007):
    # every cluster's goal pull then has zero net momentum, so averaging goals over
    # overlapping clusters conserves the body's momentum (it otherwise drifts or flies off)
    mw = mass[members] / count[members]
    M = np.bincount(cid, weights=mw, minlength=n)
    c0 = np.stack([np.bincount(cid, weights=mw * V[members, k], minlength=n) for k in range(3)], 1) / M[:, None]
    q = V[members] - c0[cid]
    Aqq_inv = np.zeros((n, 3, 3))
    np.add.at(Aqq_inv, cid, mw[:, None, None] * q[:, :, None] * q[:, None, :])
    # flat clusters (all members in a plane) have a singular moment: regularise those only,
    # so that F = A_pq A_qq is exactly I at rest everywhere else
    lam = np.linalg.eigvalsh(Aqq_inv)
    flat = lam[:, 0] <= 1e-9 * lam[:, 2]
    reg = np.where(flat, 1e-9 * lam[:, 2], 0.0)[:, None, None] * np.eye(3)
    Aqq = np.linalg.inv(Aqq_inv + reg)
    W = sp.csr_matrix((mw / M[cid], (cid, members)), shape=(n, n))
    Avg = sp.csr_matrix((1.0 / count[members], (members, np.arange(len(members)))), shape=(n, len(members)))
    return Clusters(ptr, members, cid, mw, q, Aqq, count, W, Avg)


def cluster_deformation(X: np.ndarray, cl: Clusters) -> tuple[np.ndarray, np.ndarray]:
    """Current centres ``(C, 3)`` and best-fit linear maps ``F = A_pq A_qq (C, 3, 3)``."""
    c = cl.W @ X
    p = X[cl.members] - c[cl.cid]
    Apq = np.add.reduceat(cl.mw[:, None, None] * p[:, :, None] * cl.q[:, None, :], cl.ptr[:-1], axis=0)
    return c, Apq @ cl.Aqq


def cluster_frames(X: np.ndarray, cl: Clusters) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centres ``c (C, 3)``, best-fit maps ``F``, their rotations ``R`` and symmetric right
    stretches ``U = R^T F`` (each ``(C, 3, 3)``) at positions ``X``."""
    c, F = cluster_deformation(X, cl)
    R = polar_rotations(F)
    U = np.swapaxes(R, 1, 2) @ F
    return c, F, R, 0.5 * (U + np.swapaxes(U, 1, 2))


def stretch_tensors(X: np.ndarray, cl: Clusters) -> np.ndarray:
    """Right stretch tensors ``U = R^T F (C, 3, 3)`` of every cluster at positions ``X``."""
    return cluster_frames(X, cl)[3]


@dataclass(frozen=True)
class Examples:
    """Precomputed example stretches and the weight solver's fixed normal matrix.

    U : (K, C, 3, 3) stretch of every cluster in every example, U[0] = I (the rest shape)
    residual : (K, M, 3) each member's offset from its cluster's best linear fit in example k,
        in the example's rotation-free frame (R_ck^T r); zero for the rest shape
    normal_inv : (K-1, K-1) inverse of the regularised normal matrix (global weights)
    cluster_normal_inv : (C, K-1, K-1) per-cluster inverses (per-cluster weights)
    D : (C, 9, K-1) U_ck - I flattened
    """

    U: np.ndarray
    D: np.ndarray
    normal_inv: np.ndarray
    cluster_normal_inv: np.ndarray
    residual: np.ndarray

    @property
    def K(self) -> int:
        return len(self.U)


def prepare_examples(shapes: list[np.ndarray], cl: Clusters, regularisation: float = 1e-10) -> Examples:
    """Stretch tensors of each example shape (rest shape first is implied) and the normal
    matrix ``N = sum_c D_c^T D_c + lambda I``, with ``lambda`` a small fraction of its trace so
    that coinciding examples do not make it singular."""
    C = cl.C
    U = [np.broadcast_to(np.eye(3), (C, 3, 3)).copy()]
    res = [np.zeros((len(cl.members), 3))]
    for S in shapes:
        S = np.asarray(S, float)
        c, F, R, Uk = cluster_frames(S, cl)
        U.append(Uk)
        r = S[cl.members] - (np.einsum("mij,mj->mi", F[cl.cid], cl.q) + c[cl.cid])
        res.append(np.einsum("mji,mj->mi", R[cl.cid], r))
    U = np.stack(U)
    K = len(U)
    D = (U[1:] - np.eye(3)).reshape(K - 1, C, 9).transpose(1, 2, 0) if K > 1 else np.zeros((C, 9, 0))
    N = np.einsum("cik,cil->kl", D, D)
    lam = regularisation * max(np.trace(N) / max(K - 1, 1), 1e-12)
    normal_inv = np.linalg.inv(N + lam * np.eye(K - 1)) if K > 1 else np.zeros((0, 0))
    Nc = np.einsum("cik,cil->ckl", D, D)
    lam_c = regularisation * np.maximum(np.trace(Nc, axis1=1, axis2=2) / max(K - 1, 1), 1e-12)
    cluster_normal_inv = np.linalg.inv(Nc + lam_c[:, None, None] * np.eye(K - 1)) if K > 1 else np.zeros((C, 0, 0))
    return Examples(U, D, normal_inv, cluster_normal_inv, np.stack(res))


def clamp_weights(w: np.ndarray) -> tuple[np.ndarray, int]:
    """Weights with negatives set to zero and the rest rescaled to sum 1 (last axis).

    Bounded: one pass, no iteration (the peer's loop that cycles among subnormals cannot
    happen). Rows whose positive part vanishes fall back to the rest shape (e_0).
    Returns the weights and how many entries were clamped.
    """
    neg = w < 0
    clamped = int(neg.sum())
    w = np.where(neg, 0.0, w)
    s = w.sum(axis=-1, keepdims=True)
    rest = np.zeros_like(w)
    rest[..., 0] = 1.0
    tiny = s < 1e-12
    w = np.where(tiny, rest, w / np.where(tiny, 1.0, s))
    return w, clamped


def estimate_weights(U: np.ndarray, ex: Examples, per_cluster: bool = False, clamp: bool = True, beta: float = 1.0):
    """Example weights from current stretches ``U (C, 3, 3)``: ``(K,)`` global or ``(C, K)``.

    Least squares with sum 1 (rest weight = 1 - others), clamping, then blending by beta.
    Returns ``(w, clamped_count)``.
    """
    b = (U - np.eye(3)).reshape(len(U), 9)
    if per_cluster:
        rhs = np.einsum("cik,ci->ck", ex.D, b)
        wk = np.einsum("ckl,cl->ck", ex.cluster_normal_inv, rhs)
        w = np.concatenate([1 - wk.sum(1, keepdims=True), wk], axis=1)
    else:
        rhs = np.einsum("cik,ci->k", ex.D, b)
        wk = ex.normal_inv @ rhs
        w = np.concatenate([[1 - wk.sum()], wk])
    n_clamped = 0
    if clamp:
        w, n_clamped = clamp_weights(w)
    w = beta * w
    w[..., 0] += 1 - beta
    return w, n_clamped


def blended_stretch(w: np.ndarray, ex: Examples) -> np.ndarray:
    """``sum_k w_k U_ck (C, 3, 3)``, guarded to stay positive definite.

    With clamped weights (non-negative, sum 1) the blend is a convex combination of SPD
    matrices and already SPD; without clamping, eigenvalues are floored at ``STRETCH_FLOOR``.
    """
    Ub = np.einsum("k,kcij->cij", w, ex.U) if w.ndim == 1 else np.einsum("ck,kcij->cij", w, ex.U)
    if w.ndim == 1 and (w >= 0).all() or w.ndim == 2 and (w >= 0).all():
        return Ub
    lam, Q = np.linalg.eigh(Ub)
    lam = np.maximum(lam, STRETCH_FLOOR)
    return np.einsum("cij,cj,ckj->cik", Q, lam, Q)


STRETCH_FLOOR = 0.05


@dataclass
class State:
    X: np.ndarray
    Vel: np.ndarray
    w: np.ndarray  # current weights (K,) or (C, K)
    clamped: int = 0
    extras: dict = field(default_factory=dict)


def rigid_damping(X: np.ndarray, Vel: np.ndarray, mass: np.ndarray, k: float) -> np.ndarray:
    """Mueller 2007 damping: pull velocities toward the body's rigid motion by the factor k."""
    if k <= 0:
        return Vel
    M = mass.sum()
    xc = mass @ X / M
    vc = mass @ Vel / M
    r = X - xc
    L = np.sum(mass[:, None] * np.cross(r, Vel - vc), axis=0)
    I = np.einsum("i,ij,ik->jk", mass, r, r)
    I = np.trace(I) * np.eye(3) - I
    omega = np.linalg.lstsq(I, L, rcond=None)[0] if np.abs(I).max() > 0 else np.zeros(3)
    dv = vc + np.cross(omega, r) - Vel
    return Vel + k * dv


def member_goals(c: np.ndarray, R: np.ndarray, cl: Clusters, w: np.ndarray | None = None, ex: Examples | None = None, residuals: bool = True) -> np.ndarray:
    """Goals of every membership row ``(M, 3)``: ``R_c (Ub_c q_i + sum_k w_k s_cki) + c`` with
    ``Ub = sum_k w_k U_ck``; without examples (or ``w``) plain shape matching ``R_c q_i + c``."""
    if ex is None or ex.K <= 1 or w is None:
        local = cl.q
    else:
        local = np.einsum("mij,mj->mi", blended_stretch(w, ex)[cl.cid], cl.q)
        if residuals:
            local = local + (np.einsum("k,kmi->mi", w, ex.residual) if w.ndim == 1 else np.einsum("mk,kmi->mi", w[cl.cid], ex.residual))
    return np.einsum("mij,mj->mi", R[cl.cid], local) + c[cl.cid]


def goals(X: np.ndarray, cl: Clusters, w: np.ndarray | None = None, ex: Examples | None = None, residuals: bool = True) -> np.ndarray:
    """Per-point goals ``(n, 3)`` at positions ``X``: the mean over each point's clusters of
    :func:`member_goals` (what the step pulls toward)."""
    c, _, R, _ = cluster_frames(X, cl)
    return cl.Avg @ member_goals(c, R, cl, w, ex, residuals)


def step_reference(state: State, V0: np.ndarray, mass: np.ndarray, cl: Clusters, ex: Examples | None, p: Params, speed_cap: float = np.inf,
                   scene: "Scene | None" = None, base: np.ndarray | None = None, t: float = 0.0) -> State:
    """One time step at time ``t``, plain numpy (the readable reference for the compiled
    step). ``scene`` (:mod:`sim.scene`): gravity, planes and handles (None: gravity along -y
    and the floor of ``p``); ``base``: the start positions the handles' offsets are from."""

    if scene is None:
        scene = scene_for(len(V0), p)
    X, Vel = state.X, state.Vel
    vel0 = Vel.copy()
    h = p.dt
    clamped = 0
    c, F, R, U = cluster_frames(X, cl)
    R, limited = limit_turns(R, state.extras.get("rot", np.broadcast_to(np.eye(3), R.shape)), F, p.max_turn)  # the clusters start unrotated
    if limited.any():
        U = np.swapaxes(R, 1, 2) @ F
        U = 0.5 * (U + np.swapaxes(U, 1, 2))
    if ex is not None and ex.K > 1:
        w, clamped = estimate_weights(U, ex, p.per_cluster_weights, p.clamp_weights, p.beta)
    else:
        w = state.w
    goal = cl.Avg @ member_goals(c, R, cl, w, ex, p.example_residuals)
    Vel = Vel + p.alpha * (goal - X) / h + h * scene.gravity
    if p.linear_damping > 0:
        Vel = Vel * max(0.0, 1 - p.linear_damping * h)
    Vel = rigid_damping(X, Vel, mass, 1 - np.exp(-p.damping * h))
    speed = np.sqrt((Vel**2).sum(1))
    fast = speed > speed_cap  # stability guard (counted): Mueller's alpha = 1 is only marginally stable
    if fast.any():
        Vel = Vel.copy()
        Vel[fast] *= (speed_cap / speed[fast])[:, None]
    free = scene.handle < 0
    Xn, Vel, contacts = collide_planes(X, Vel, vel0, scene, resting_speed(scene.gravity, h), h, free)
    if not free.all():
        Xn, Vel = move_handles(Xn, Vel, X, scene, V0 if base is None else base, t + h, h)
    return State(Xn, Vel, w, clamped, {"capped": int(fast.sum()), "contacts": contacts, "turns_limited": int(limited.sum()), "rot": R})


def resting_speed(gravity, dt: float) -> float:
    """Normal speed below which a plane contact is resting, not an impact: what gravity
    (a vector, or its size) adds in two steps."""
    return 2.0 * float(np.linalg.norm(gravity)) * dt


def collide_planes(X: np.ndarray, Vel: np.ndarray, vel0: np.ndarray, scene, resting: float, h: float, free: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Velocity-level contact with each plane ``n . x >= c`` of ``scene`` in turn, then the
    position update (``free`` points only; the others are the handles').

    A point whose next position would pass a plane either bounces (an impact: moving into it
    faster than ``resting`` already before this step's goal pull, ``vel0``; normal velocity
    reflected by the plane's restitution) or lands exactly on the plane (a resting contact,
    such as a point whose goal lies below the floor: no kick up, so a body can come to rest);
    its tangential velocity is reduced by the plane's friction. Points left behind a plane by
    another plane's response are put back on it. Returns positions, velocities, contacts.
    """
    Vel = Vel.copy()
    contacts = 0
    for q in range(scene.planes):
        nn, c = scene.normal[q], scene.offset[q]
        hit = free & ((X + h * Vel) @ nn < c)
        contacts += int(hit.sum())
        vn = Vel[hit] @ nn
        impact = vel0[hit] @ nn < -resting
        vn_new = np.where(impact, -scene.restitution[q] * vn, (c - X[hit] @ nn) / h)
        Vel[hit] = (Vel[hit] - vn[:, None] * nn) * (1 - scene.friction[q]) + vn_new[:, None] * nn
    Xn = X + h * Vel
    for q in range(scene.planes):
        nn, c = scene.normal[q], scene.offset[q]
        d = c - Xn @ nn
        back = free & (d > 0)
        Xn[back] += d[back, None] * nn
    return Xn, Vel, contacts


def move_handles(Xn: np.ndarray, Vel: np.ndarray, X: np.ndarray, scene, base: np.ndarray, t_next: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Handled points where their handles put them at ``t_next``, with the velocity that takes
    them there from ``X`` in one step."""

    Xn, Vel = Xn.copy(), Vel.copy()
    held = scene.handle >= 0
    target = base[held] + handle_offsets(scene, t_next)[scene.handle[held]]
    Vel[held] = (target - X[held]) / h
    Xn[held] = target
    return Xn, Vel
