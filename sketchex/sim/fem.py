"""Example-based elasticity on the tets themselves, implicit: the numpy reference of the
default solver (``simulation.solver = "fem"``).

The material is a hyperelastic solid given in units that mean the same at every resolution:
Young's modulus ``E`` (Pa), Poisson's ratio ``nu`` and the density (kg/m^3). Each tet has
the stable Neo-Hookean energy density of Smith, de Goes and Kim 2018,

    Psi(F) = mu'/2 (I_C - 3) + lam'/2 (J - a)^2 - mu'/2 log(I_C + 1),
    mu' = 4/3 mu,  lam' = lam + 5/6 mu,  a = 1 + mu'/(4/3 lam'),

(``I_C = |F|^2``, ``J = det F``; mu, lam the Lame parameters of ``E`` and ``nu``): it matches
linear elasticity for small strains, is defined for inverted tets and pushes them back.

Examples (Koyama et al. 2012's machinery, on tets): example k gives every tet a right
stretch ``U_tk`` (polar decomposition of its deformation gradient against the rest shape;
``U_t0 = I``). Every step the weights ``w`` (sum 1) minimise ``sum_t V_t |U_t - sum_k w_k
U_tk|^2`` over the current stretches (volume-weighted, so the same body meshed finer gives
the same weights), negative weights are clamped, and ``w <- beta w + (1 - beta) e_0``. Each
tet is then elastic about the rotated blend ``R Ub_t`` (``Ub_t = sum_k w_k U_tk``): its
energy is ``V_t Psi(F_t Ub_t^-1)``, which is 0 exactly at ``F_t = R Ub_t`` for any rotation.
A linear tet's deformation gradient is exact, so an example is an exact equilibrium (there is
no residual from a linear fit to keep, as shape matching's clusters need).

Time integration is backward Euler, solved as the minimum of the incremental potential

    G(x) = sum_i m_i / (2 h^2) |x_i - y_i|^2 + sum_t V_t Psi(F_t(x) Ub_t^-1),
    y = x_n + h v_n + h^2 g,

subject to every collider's signed distance >= 0 (``sim.colliders``), with pinned and handled
vertices fixed, by the quasi-Newton method of Liu, Bouaziz and Kavan 2017: L-BFGS whose initial
Hessian is the Projective-Dynamics-like matrix ``M / h^2 + k L`` (``L = sum_t V_t G_t^T G_t``, the
rest Laplacian, one matrix for x, y and z, factored once), with a projected backtracking line
search (the colliders' projection keeps every iterate outside them; the gradient's component
into a collider a point touches is left out). A tet upright at the step's start may not turn
over, and meets a barrier when squeezed below ``BARRIER_FROM`` of its volume (:func:`barrier`). It stops when no free point moves by more than
``tolerance`` body diagonals per second of velocity. Coulomb friction is in the solve (a
smoothed, lagged model: :func:`friction_energy`), and so is the material's viscosity
(:func:`viscous_energy`, a stress ``2 eta D`` on the rate of deformation ``D``: damping that
leaves rigid motion alone, the same at every resolution and time step); after it,
restitution at the contacts (on the velocities) and air drag.

``step_reference`` is the readable numpy step; ``_fem_kernels`` is its compiled twin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..mesh import signed_volumes
from ..sparse import Factor
from .colliders import Colliders, project, signed_distance
from .scene import handle_offsets
from .shape_matching import clamp_weights, resting_speed, vertex_masses

LBFGS_MEMORY = 5  # curvature pairs kept (Liu et al. 2017 use 5)
ARMIJO = 1e-4  # sufficient decrease of the line search
LINE_SEARCH_HALVINGS = 12  # a step is halved at most this many times
SHORT_STEP = 0.5  # a line search starts where the last one's parabola had its minimum when that is below this, else at 1 (best_step)
CONTACT_REL = 1e-9  # a point within this many body diagonals of a collider touches it
BARRIER_FROM = 0.2  # a guarded tet squeezed below this fraction of its volume meets a barrier (fem.barrier)
GUARD_MIN = 0.0  # a tet above this fraction of its rest volume at a step's start may not turn over in the step: every upright tet (at 1e-4, a sliver in the cow's hoof, held by the barrier near flat, fell below it and turned over; guarding all of them took fewer iterations there)
FRICTION_SLIP_REL = 1e-2  # friction is smoothed below this slip speed, body diagonals per second (IPC's eps_v; smaller is stiffer for the solve: 1e-3 needed many more iterations)


@dataclass(frozen=True)
class Material:
    """Young's modulus (Pa), Poisson's ratio, density (kg/m^3) and viscosity (Pa s), with the
    stable Neo-Hookean constants derived from them."""

    youngs_modulus: float
    poisson_ratio: float
    density: float
    viscosity: float = 0.0

    @property
    def lame(self) -> tuple[float, float]:
        E, nu = self.youngs_modulus, self.poisson_ratio
        return E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))

    @property
    def snh(self) -> tuple[float, float, float]:
        """``(mu', lam', a)`` of the stable Neo-Hookean energy (Smith et al. 2018, section 3.4):
        the same small-strain response as linear elasticity with these Lame parameters."""
        mu, lam = self.lame
        mu_, lam_ = 4.0 / 3.0 * mu, lam + 5.0 / 6.0 * mu
        return mu_, lam_, 1.0 + 0.75 * mu_ / lam_

    @property
    def barrier_stiffness(self) -> float:
        """The barrier's stiffness (:func:`barrier`): the stable Neo-Hookean's ``mu' + lam'``."""
        mu, lam, _ = self.snh
        return mu + lam

    @property
    def hessian_scale(self) -> float:
        """``k`` of the initial Hessian ``M / h^2 + k L``: the stiffness of the energy's
        shear modes (``mu``) up to its compression (``2 mu + lam``), measured best in between."""
        mu, lam = self.lame
        return 2.0 * mu + 0.5 * lam


@dataclass(frozen=True)
class Elements:
    """The rest mesh as the solver uses it: ``T (m, 4)``, inverse rest edge matrices
    ``Dm_inv (m, 3, 3)`` (``F = Ds Dm_inv``, ``Ds``'s columns ``x_j - x_0``), rest volumes
    ``vol (m,)``, lumped masses ``mass (n,)``, and the rest Laplacian ``L (n, n)``."""

    T: np.ndarray
    Dm_inv: np.ndarray
    vol: np.ndarray
    mass: np.ndarray
    L: sp.csr_matrix


def edge_matrices(X: np.ndarray, T: np.ndarray) -> np.ndarray:
    """``(m, 3, 3)``: each tet's edge vectors ``x_j - x_0`` (j = 1..3) as columns."""
    return np.swapaxes(X[T[:, 1:]] - X[T[:, :1]], 1, 2)


def build_elements(V: np.ndarray, T: np.ndarray, density: float) -> Elements:
    """Rest quantities of every tet; tets are taken as oriented (positive volume)."""
    V = np.asarray(V, float)
    T = np.asarray(T, np.int64)
    vol = signed_volumes(V, T)
    if (vol <= 0).any():
        raise ValueError(f"{int((vol <= 0).sum())} tets of the rest mesh are inverted or flat")
    Dm_inv = np.linalg.inv(edge_matrices(V, T))
    # shape-function gradients: rows of Dm_inv for vertices 1..3, minus their sum for vertex 0
    G = np.concatenate([-Dm_inv.sum(1, keepdims=True), Dm_inv], axis=1)  # (m, 4, 3)
    Kt = vol[:, None, None] * np.einsum("mai,mbi->mab", G, G)
    rows = np.repeat(T, 4, axis=1).ravel()
    cols = np.tile(T, (1, 4)).ravel()
    L = sp.csr_matrix((Kt.ravel(), (rows, cols)), shape=(len(V), len(V)))
    return Elements(T, Dm_inv, vol, vertex_masses(V, T, density), L)


# ------------------------------------------------------------------ the energy


def deformation_gradients(X: np.ndarray, T: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``F = Ds B (m, 3, 3)``, with ``B`` the inverse rest edge matrices (or, with examples,
    ``Dm_inv Ub^-1``)."""
    return edge_matrices(X, T) @ B


def cofactor(F: np.ndarray) -> np.ndarray:
    """``dJ/dF (m, 3, 3)``: columns ``f1 x f2, f2 x f0, f0 x f1`` of ``F``'s columns."""
    f0, f1, f2 = F[:, :, 0], F[:, :, 1], F[:, :, 2]
    return np.stack([np.cross(f1, f2), np.cross(f2, f0), np.cross(f0, f1)], axis=2)


def energy_density(F: np.ndarray, snh: tuple[float, float, float]) -> np.ndarray:
    """Stable Neo-Hookean ``Psi(F) (m,)``, 0 at any rotation."""
    mu, lam, a = snh
    IC = (F**2).sum((1, 2))
    J = np.linalg.det(F)
    return 0.5 * mu * (IC - 3) + 0.5 * lam * ((J - a) ** 2 - (1 - a) ** 2) - 0.5 * mu * (np.log(IC + 1) - np.log(4.0))


def stress(F: np.ndarray, snh: tuple[float, float, float]) -> np.ndarray:
    """First Piola-Kirchhoff stress ``dPsi/dF (m, 3, 3)``."""
    mu, lam, a = snh
    IC = (F**2).sum((1, 2))
    J = np.linalg.det(F)
    return (mu * (1 - 1 / (IC + 1)))[:, None, None] * F + (lam * (J - a))[:, None, None] * cofactor(F)


def _scatter(g: np.ndarray, T: np.ndarray, H: np.ndarray) -> None:
    """Add each tet's ``dE/dDs`` ``H (m, 3, 3)`` to the gradient ``g`` of its points: column j
    at vertex j + 1, minus their sum at vertex 0."""
    for j in range(3):
        np.add.at(g, T[:, j + 1], H[:, :, j])
    np.add.at(g, T[:, 0], -H.sum(2))


def barrier(X: np.ndarray, el: Elements, B: np.ndarray, guard: np.ndarray, kb: float) -> tuple[float, np.ndarray]:
    """The energy that keeps a guarded tet from being crushed, and its gradient: ``V kb b(J)``
    with ``b(J) = -(J - J0)^2 log(J / J0)`` below ``J0 = BARRIER_FROM`` (0 above, smooth there,
    infinite at ``J = 0``: IPC's clamped barrier on the volume). Stable Neo-Hookean alone lets a
    tet be flattened at a finite cost (a body's feet under its weight were)."""
    F = deformation_gradients(X, el.T, B)
    J = np.linalg.det(F)
    on = guard & (J < BARRIER_FROM)
    g = np.zeros_like(X)
    if not on.any():
        return 0.0, g
    if (J[on] <= 0).any():
        return np.inf, g
    Jo = J[on]
    lg = np.log(Jo / BARRIER_FROM)
    E = float((el.vol[on] * kb * (-((Jo - BARRIER_FROM) ** 2) * lg)).sum())
    dB = el.vol[on] * kb * (-2.0 * (Jo - BARRIER_FROM) * lg - (Jo - BARRIER_FROM) ** 2 / Jo)
    H = dB[:, None, None] * cofactor(F[on]) @ np.swapaxes(B[on], 1, 2)
    _scatter(g, el.T[on], H)
    return E, g


def viscous_frames(Xs: np.ndarray, el: Elements) -> tuple[np.ndarray, np.ndarray]:
    """The step's start as the viscosity measures from it: each tet's inverse edge matrix
    ``Dn^-1 (m, 3, 3)`` at ``Xs``, and which tets have one (above ``BARRIER_FROM`` of their rest
    volume: a tet squeezed further has the barrier, and its ``Dn^-1`` would be huge)."""
    Ds = edge_matrices(Xs, el.T)
    on = np.linalg.det(Ds) > 6.0 * BARRIER_FROM * el.vol
    Dn_inv = np.zeros_like(Ds)
    Dn_inv[on] = np.linalg.inv(Ds[on])
    return Dn_inv, on


def viscous_energy(X: np.ndarray, Xs: np.ndarray, el: Elements, frames: tuple[np.ndarray, np.ndarray], eta: float, h: float) -> tuple[float, np.ndarray]:
    """The material's viscosity in the solve, and its gradient: ``sum_t eta V_t |D_t|^2 / h``
    with ``D_t = sym((Ds(X) - Ds(Xs)) Dn^-1)`` the step's rate of deformation times ``h`` (the
    symmetric part of the velocity gradient in the current shape: zero for a translation and,
    to first order in the step's turn, for a rotation). Its minimum over a step is
    backward Euler's for the viscous stress ``2 eta D / h``: a material damping, the same at
    every resolution and time step (Rayleigh's stiffness-proportional damping is the same
    idea on the rest shape's strain, which also damps rotations)."""
    Dn_inv, on = frames
    g = np.zeros_like(X)
    if eta <= 0 or not on.any():
        return 0.0, g
    A = edge_matrices(X - Xs, el.T[on]) @ Dn_inv[on]
    D = 0.5 * (A + np.swapaxes(A, 1, 2))
    c = eta * el.vol[on] / h
    H = (2.0 * c)[:, None, None] * D @ np.swapaxes(Dn_inv[on], 1, 2)  # dE/dDs
    _scatter(g, el.T[on], H)
    return float((c * (D * D).sum((1, 2))).sum()), g


def elastic_energy(X: np.ndarray, el: Elements, B: np.ndarray, snh) -> float:
    return float(el.vol @ energy_density(deformation_gradients(X, el.T, B), snh))


def elastic_gradient(X: np.ndarray, el: Elements, B: np.ndarray, snh) -> tuple[float, np.ndarray]:
    """The elastic energy and its gradient ``(n, 3)`` at positions ``X``."""
    F = deformation_gradients(X, el.T, B)
    H = el.vol[:, None, None] * stress(F, snh) @ np.swapaxes(B, 1, 2)  # dE/dDs: columns are vertices 1..3
    g = np.zeros_like(X)
    _scatter(g, el.T, H)
    return float(el.vol @ energy_density(F, snh)), g


# ------------------------------------------------------------------ examples


SQRT_NEWTON_MAX = 40  # Newton steps at most for tr U (from above it takes 4 to 8; a step below round-off ends it)
SQRT_RANK_ONE = 1e-8  # (s1 + s2)(s2 + s3)(s3 + s1) below this of (tr U)^3: F of rank one or nearly (a tet squashed onto a segment, two stretches below about 1e-8 of the third), U = C / sqrt(tr C), off by about that much (the formula loses its digits there)


def right_stretches(F: np.ndarray) -> np.ndarray:
    """The right stretch ``U = sqrt(F^T F) (m, 3, 3)`` of maps ``F (m, 3, 3)`` from the
    invariants (Hoger and Carlson 1984; Franca 1989), without an eigen-decomposition:

        U = (-C^2 + (a^2 - b) C + a c I) / (a b - c),   C = F^T F,

    ``a = tr U``, ``b = ii(U) = (a^2 - tr C) / 2``, ``c = det U = |det F|``. ``a`` is the largest
    root of ``f(a) = b^2 - 2 a c - ii(C)``, a simple one (``f' = 2 (a b - c) = 2 (s1 + s2)(s2 +
    s3)(s3 + s1) > 0``, ``s_i`` the eigenvalues of ``U``) with ``f`` convex beyond it: Newton from
    the bound ``sqrt(3 tr C)`` comes down to it monotonically. The invariants come from ``F``
    (``tr C = |F|^2``, ``ii(C) = |cof F|^2``, ``det F``), not from ``C``, so a squashed tet loses
    no digits to ``C``'s squared condition. Exact at ``F = I``; within 1e-13 of ``R diag(s) R^T``
    for ``s`` from 1e-4 to 10, coinciding or not, flattened or onto a segment (tested); about 4
    times faster in the kernel than the Jacobi eigen-decomposition it replaced."""
    F = np.asarray(F, float)
    C = np.swapaxes(F, 1, 2) @ F
    i1 = (F * F).sum((1, 2))
    cof = cofactor(F)
    i2 = (cof * cof).sum((1, 2))
    c = np.abs((F[:, :, 0] * cof[:, :, 0]).sum(1))
    a = np.sqrt(3.0 * i1)
    on = np.ones(len(F), bool)
    for _ in range(SQRT_NEWTON_MAX):
        b = 0.5 * (a * a - i1)
        fp = 2.0 * (a * b - c)
        on &= fp > 0
        if not on.any():
            break
        step = np.where(on, (b * b - 2.0 * a * c - i2) / np.where(on, fp, 1.0), 0.0)
        a = a - step
        on &= np.abs(step) > 1e-15 * a
    b = 0.5 * (a * a - i1)
    den = a * b - c
    flat = ~(den > SQRT_RANK_ONE * a**3)
    den = np.where(flat, 1.0, den)
    U = (-(C @ C) + (a * a - b)[:, None, None] * C + (a * c)[:, None, None] * np.eye(3)) / den[:, None, None]
    U[flat] = C[flat] / np.sqrt(np.maximum(i1[flat], 1e-300))[:, None, None]
    return U


def tet_stretches(X: np.ndarray, el: Elements) -> np.ndarray:
    """Right stretch ``U = sqrt(F^T F) (m, 3, 3)`` of every tet at ``X`` (:func:`right_stretches`):
    the polar decomposition's ``R^T F`` where ``det F > 0``, and still a rotation-invariant
    measure of the tet's shape (its mirror image's stretch) where it is inverted."""
    return right_stretches(deformation_gradients(X, el.T, el.Dm_inv))


@dataclass(frozen=True)
class TetExamples:
    """``U (K, m, 3, 3)`` every tet's stretch in every example (``U[0] = I``), ``D (m, 9, K-1)``
    their ``U - I`` flattened, ``normal_inv (K-1, K-1)`` the inverse of the volume-weighted,
    regularised normal matrix ``sum_t V_t D_t^T D_t``."""

    U: np.ndarray
    D: np.ndarray
    normal_inv: np.ndarray

    @property
    def K(self) -> int:
        return len(self.U)


def prepare_examples(shapes: list[np.ndarray], el: Elements, regularisation: float = 1e-10) -> TetExamples:
    m = len(el.T)
    U = np.stack([np.broadcast_to(np.eye(3), (m, 3, 3))] + [tet_stretches(np.asarray(S, float), el) for S in shapes])
    K = len(U)
    D = (U[1:] - np.eye(3)).reshape(K - 1, m, 9).transpose(1, 2, 0)
    N = np.einsum("c,cik,cil->kl", el.vol, D, D)
    lam = regularisation * max(np.trace(N) / max(K - 1, 1), 1e-12 * el.vol.sum())
    return TetExamples(U, np.ascontiguousarray(D), np.linalg.inv(N + lam * np.eye(K - 1)))


def estimate_weights(U: np.ndarray, el: Elements, ex: TetExamples, clamp: bool = True, beta: float = 1.0) -> tuple[np.ndarray, int]:
    """``(K,)`` weights (sum 1) from current stretches ``U (m, 3, 3)``: volume-weighted least
    squares, clamping, then the blend toward the rest shape by ``beta``; and how many clamped."""
    b = (U - np.eye(3)).reshape(len(U), 9)
    wk = ex.normal_inv @ np.einsum("c,cik,ci->k", el.vol, ex.D, b)
    w = np.concatenate([[1 - wk.sum()], wk])
    n_clamped = 0
    if clamp:
        w, n_clamped = clamp_weights(w)
    w = beta * w
    w[0] += 1 - beta
    return w, n_clamped


def rest_matrices(el: Elements, ex: TetExamples | None, w: np.ndarray) -> np.ndarray:
    """``B = Dm_inv Ub^-1 (m, 3, 3)``: each tet's rest map toward its blended example (the rest
    shape's ``Dm_inv`` without examples). With weights >= 0 the blend is positive definite."""
    if ex is None or ex.K <= 1:
        return el.Dm_inv
    Ub = np.einsum("k,kmij->mij", w, ex.U)
    return el.Dm_inv @ np.linalg.inv(Ub)


# ------------------------------------------------------------------ the step


@dataclass
class State:
    X: np.ndarray
    Vel: np.ndarray
    w: np.ndarray
    clamped: int = 0
    extras: dict = field(default_factory=dict)


def initial_hessian(el: Elements, h: float, k: float, free: np.ndarray) -> Factor:
    """The factor of ``M / h^2 + k L`` on the free points (one matrix for x, y and z)."""
    A = sp.diags(el.mass / h**2) + k * el.L
    idx = np.flatnonzero(free)
    return Factor(sp.csc_matrix(A[idx][:, idx]))


def _reduced(g: np.ndarray, X: np.ndarray, col: Colliders, reach: float, free: np.ndarray) -> tuple[np.ndarray, list]:
    """The gradient without what pushes a point into a collider it touches (those components
    are held by the collider), zero at fixed points; and for each collider the points it holds."""
    r = np.where(free[:, None], g, 0.0)
    held = []
    for q in range(len(col)):
        phi, nrm = signed_distance(col.kind[q], col.data[q], X)
        gn = (r * nrm).sum(1)
        on = free & (phi <= reach) & (gn > 0)
        r[on] -= gn[on, None] * nrm[on]
        held.append((on, nrm))
    return r, held


def _hold(d: np.ndarray, held: list) -> np.ndarray:
    """The direction ``d`` without its normal components at the points the colliders hold
    (they stay on the collider in this iteration: the subspace the reduced gradient is the
    gradient of, so the line search's predicted decrease is the true one)."""
    d = d.copy()
    for on, nrm in held:
        dn = (d[on] * nrm[on]).sum(1)
        d[on] -= dn[:, None] * nrm[on]
    return d


def friction_energy(X: np.ndarray, Xprev: np.ndarray, fn: np.ndarray, fnrm: np.ndarray, eps: float) -> tuple[float, np.ndarray]:
    """Coulomb friction in the solve (Li et al. 2020's lagged, smoothed model): a point that
    touched a collider with the friction force bound ``fn = mu lambda`` (last step's normal
    force) and normal ``fnrm`` resists its slide ``u`` (the step's move without its normal
    part) with the energy ``fn f0(|u|)``, ``f0(y) = y`` beyond ``eps`` and the smooth
    ``y^2 / eps - y^3 / (3 eps^2) + eps / 3`` below (static friction up to ``eps``). Returns
    the energy and its gradient."""
    u = X - Xprev
    u -= (u * fnrm).sum(1)[:, None] * fnrm
    y = np.sqrt((u * u).sum(1))
    slow = y < eps
    f0 = np.where(slow, y * y / eps - y**3 / (3 * eps * eps) + eps / 3, y)
    f1_over_y = np.where(slow, 2 / eps - y / (eps * eps), 1 / np.where(slow, 1.0, y))
    return float((fn * f0).sum()), (fn * f1_over_y)[:, None] * u


def next_step(step: float, E: float, Et: float, dec: float, bad: bool) -> float:
    """The line search's next trial after ``step`` failed: the minimum of the parabola through
    the energy ``E`` at 0 (slope ``dec / step``) and ``Et`` at ``step``, kept within a tenth and
    a half of ``step`` (a half where a tet turned over or the parabola has no minimum)."""
    slope = dec / step
    curv = Et - E - slope * step
    if bad or not curv > 0:
        return 0.5 * step
    return min(0.5 * step, max(0.1 * step, -slope * step * step / (2.0 * curv)))


def best_step(best: float) -> float:
    """The next line search's first trial, from the last one's :func:`parabola_min` ``best``:
    ``best`` where it is below ``SHORT_STEP``, else 1. Near a contact or a drag the
    quasi-Newton direction overshoots by a steady factor, and a first trial of 1 was refused
    there about half the time (``docs/simulation.md``); elsewhere 1, the quasi-Newton step."""
    return best if best < SHORT_STEP else 1.0


def parabola_min(step: float, E: float, Et: float, dec: float) -> float:
    """The minimum of the parabola through the energy ``E`` at 0 (slope ``dec / step``) and
    ``Et`` at ``step``, as a fraction of the direction (``inf`` where it has none)."""
    curv = Et - E - dec
    if not curv > 0:
        return np.inf
    return -dec * step / (2.0 * curv)


def solve_positions(y: np.ndarray, X0: np.ndarray, Xsafe: np.ndarray, el: Elements, B: np.ndarray, snh, h: float, factor: Factor, free: np.ndarray, col: Colliders,
                    tol_x: float, max_iter: int, reach: float, friction: tuple | None = None, kb: float = 0.0,
                    eta: float = 0.0) -> tuple[np.ndarray, np.ndarray, int, int]:
    """argmin of the incremental potential ``G`` from the start ``X0`` (fixed points at their
    targets), every iterate projected out of the colliders: projected L-BFGS with the
    prefactored initial Hessian, the points a collider holds kept on it within an iteration.
    It stops when the force left (the reduced gradient) would move no point by ``tol_x`` in
    one step (``|r_i| h^2 / m_i``), or neither the step taken nor the best step along its
    direction (:func:`parabola_min`, at most the whole direction) moves any point by more,
    after one iteration at least.

    No tet that is upright at ``Xsafe`` (the step's start, fixed points at their targets;
    above ``GUARD_MIN`` of its rest volume) turns over: an iterate that would turn one is refused by the line search, and the solve
    starts from ``X0`` only if that turns none (else from ``Xsafe``). Tets already inverted
    are free, and the energy (defined for inverted tets) pushes them back. Returns the positions, ``G``'s gradient there, the iterations and the energy evaluations."""
    mh = (el.mass / h**2)[:, None]
    idx = np.flatnonzero(free)

    guard = signed_volumes(Xsafe, el.T) > GUARD_MIN * el.vol
    frames = viscous_frames(Xsafe, el)

    def turned(X):
        return bool((guard & (signed_volumes(X, el.T) <= 0)).any())

    def G(X):
        e, g = elastic_gradient(X, el, B, snh)
        eb, gb = barrier(X, el, B, guard, kb)
        ev, gv = viscous_energy(X, Xsafe, el, frames, eta, h)
        e, g = e + eb + ev, g + gb + gv
        d = X - y
        if friction is not None:
            ef, gf = friction_energy(X, *friction)
            e, g = e + ef, g + gf
        return 0.5 * float((mh * d * d).sum()) + e, g + mh * d

    def H0_inv(r):
        out = np.zeros_like(r)
        out[idx] = factor.solve(r[idx])
        return out

    X, _ = project(X0, col, free)
    if turned(X):
        X, _ = project(Xsafe, col, free)
    E, g = G(X)
    evals = 1
    r, held = _reduced(g, X, col, reach, free)
    S, Y = [], []
    it = 0
    start = 1.0  # the line search's first trial (best_step)
    hm = h * h / el.mass[:, None]
    while it < max_iter and (it == 0 or float(np.abs(r * hm).max()) > tol_x):  # converged: what is left of the force moves no point by tol_x in a step (one iteration at least: a force as small as gravity's in a short step is below that, every step)
        it += 1
        # L-BFGS two-loop recursion (Nocedal and Wright, algorithm 7.4) with H0^-1 by the factor
        q = r.copy()
        a = []
        for s, yv in zip(reversed(S), reversed(Y)):
            rho = 1.0 / float((yv * s).sum())
            ai = rho * float((s * q).sum())
            q -= ai * yv
            a.append((rho, ai))
        z = H0_inv(q)
        for (s, yv), (rho, ai) in zip(zip(S, Y), reversed(a)):
            z += (ai - rho * float((yv * z).sum())) * s
        d = _hold(-z, held)
        if not float((r * d).sum()) < 0:  # not a descent direction (curvature pairs gone stale): start over from H0
            S, Y = [], []
            d = _hold(-H0_inv(r), held)
        step = start
        accepted = False
        for _ in range(LINE_SEARCH_HALVINGS):
            Xn, _ = project(X + step * d, col, free)
            En, gn = G(Xn)
            evals += 1
            dec = float((r * (Xn - X)).sum())
            bad = turned(Xn)
            if En <= E + ARMIJO * dec and not bad:
                accepted = True
                break
            step = next_step(step, E, En, dec, bad)
        if not accepted:  # the pairs misled the search: drop them and search along H0's direction; without pairs, stop where it is
            if not S:
                break
            S, Y = [], []
            continue
        best = parabola_min(step, E, En, dec)
        start = best_step(best)
        s = Xn - X
        rn, held = _reduced(gn, Xn, col, reach, free)
        yv = rn - r
        if float((s * yv).sum()) > 1e-12 * float((s * s).sum()) * float(mh.max()):
            S.append(s)
            Y.append(yv)
            if len(S) > LBFGS_MEMORY:
                S.pop(0)
                Y.pop(0)
        X, E, g, r = Xn, En, gn, rn
        smax = float(np.abs(s).max())
        if max(smax, smax / step * min(1.0, best)) <= tol_x:  # what the best step along the direction would move: a step cut short is no sign of convergence
            break
    return X, g, it, evals


def contact_response(X: np.ndarray, Xprev: np.ndarray, Vel0: np.ndarray, g: np.ndarray, col: Colliders, h: float, reach: float, resting: float,
                     free: np.ndarray) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    """Velocities ``(X - Xprev) / h`` with restitution at the points that touch a collider (the
    positions are the solve's: changing them could turn a tet over), and the friction the
    next step's solve takes (:func:`friction_energy`). The contact force of a touching point is
    what holds it against ``G``'s gradient ``g`` (its normal part ``lambda``); friction resists
    sliding up to ``mu lambda``. A point that arrived faster than ``resting`` (``Vel0``) keeps
    the collider's restitution of its normal speed. Returns velocities, contacts, and each
    point's friction bound ``fn (n,)`` and normal ``fnrm (n, 3)``."""
    Vel = (X - Xprev) / h
    contacts = 0
    fn = np.zeros(len(X))
    fnrm = np.zeros_like(X)
    for q in range(len(col)):
        phi, nrm = signed_distance(col.kind[q], col.data[q], X)
        gn = (g * nrm).sum(1)
        touch = free & (phi <= reach) & (gn > 0)
        contacts += int(touch.sum())
        if not touch.any():
            continue
        fn[touch] = col.friction[q] * gn[touch]
        fnrm[touch] = nrm[touch]
        v, nn = Vel[touch], nrm[touch]
        vn = (v * nn).sum(1)
        vin = (Vel0[touch] * nn).sum(1)
        vn_new = np.where(vin < -resting, np.maximum(vn, -col.restitution[q] * vin), vn)
        Vel[touch] = v + (vn_new - vn)[:, None] * nn
    return Vel, contacts, fn, fnrm


def step_reference(state: State, el: Elements, ex: TetExamples | None, mat: Material, p, factor: Factor, scene, base: np.ndarray, t: float, diagonal: float,
                   speed_cap: float = np.inf) -> State:
    """One backward-Euler step at time ``t`` (the numpy reference of ``_fem_kernels``)."""

    h = p.dt
    X, Vel = state.X, state.Vel
    free = scene.handle < 0
    clamped = 0
    w = state.w
    if ex is not None and ex.K > 1:
        w, clamped = estimate_weights(tet_stretches(X, el), el, ex, p.clamp_weights, p.beta)
    B = rest_matrices(el, ex, w)
    y = X + h * Vel + h * h * scene.gravity
    X0 = X + h * Vel  # start from the motion as it is (gravity's h^2 g is left to the solve)
    Xsafe = X.copy()
    if not free.all():
        held = ~free
        target = base[held] + handle_offsets(scene, t + h)[scene.handle[held]]
        y[held] = X0[held] = Xsafe[held] = target
    reach = CONTACT_REL * diagonal
    fn = state.extras.get("friction", np.zeros(len(X)))
    friction = (X, fn, state.extras.get("friction_normal", np.zeros_like(X)), FRICTION_SLIP_REL * diagonal * h) if fn.any() else None
    Xn, g, iters, evals = solve_positions(y, X0, Xsafe, el, B, mat.snh, h, factor, free, scene.colliders, p.tolerance * diagonal * h, p.max_iterations, reach, friction, mat.barrier_stiffness,
                                           mat.viscosity)
    Vn, contacts, fn, fnrm = contact_response(Xn, X, Vel, g, scene.colliders, h, reach, resting_speed(scene.gravity, h), free)
    if p.linear_damping > 0:
        Vn = Vn * max(0.0, 1 - p.linear_damping * h)
    speed = np.sqrt((Vn**2).sum(1))
    fast = speed > speed_cap
    if fast.any():
        Vn[fast] *= (speed_cap / speed[fast])[:, None]
    Vn[~free] = (Xn[~free] - X[~free]) / h
    return State(Xn, Vn, w, clamped, {"iterations": iters, "evaluations": evals, "contacts": contacts, "capped": int(fast.sum()), "friction": fn, "friction_normal": fnrm})
