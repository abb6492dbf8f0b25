"""Batched 3x3 polar decomposition that always returns a proper rotation."""

from __future__ import annotations

import numpy as np


def polar_rotations(A: np.ndarray) -> np.ndarray:
    """Rotation factor of the polar decomposition of every ``A (m, 3, 3)``.

    ``R = U diag(1, 1, det(U V^T)) V^T`` from the SVD ``A = U S V^T``: the closest proper
    rotation to ``A`` (Frobenius). Reflections (det < 0) flip the smallest singular
    direction; flat or collapsed matrices still get a rotation, never NaN (non-finite input
    rows give the identity).
    """
    A = np.asarray(A, float)
    R = np.empty_like(A)
    good = np.isfinite(A).all(axis=(1, 2))
    if good.all():
        Ag = A
    else:
        Ag = A[good]
        R[~good] = np.eye(3)
    U, _, Vt = np.linalg.svd(Ag)
    d = np.linalg.det(U @ Vt)
    U[:, :, 2] *= np.where(d < 0, -1.0, 1.0)[:, None]
    Rg = U @ Vt
    if good.all():
        return Rg
    R[good] = Rg
    return R


def limit_turns(R: np.ndarray, R_prev: np.ndarray, F: np.ndarray, max_turn: float) -> tuple[np.ndarray, np.ndarray]:
    """The rotations ``R (m, 3, 3)``, but where ``F`` is inverted or flat (det <= 0) turned at
    most ``max_turn`` radians from ``R_prev``, toward ``R`` (slerp). There the nearest rotation
    is no rotation of the cluster's: as the inverted shape changes it jumps by up to half a
    turn, and each jump kicks the cluster's points (a 2,025-vertex box dropped on a floor
    gained ten times its impact energy from them). Returns (rotations, which were limited)."""
    rel = np.swapaxes(R_prev, 1, 2) @ R
    cos = np.clip(0.5 * (np.trace(rel, axis1=1, axis2=2) - 1), -1.0, 1.0)
    limit = (np.linalg.det(F) <= 0) & (cos < np.cos(max_turn))
    if not limit.any():
        return R, limit
    # here: 0.24 s to import, and only an inverted cluster that turns too far needs it (numpy step)
    from scipy.spatial.transform import Rotation

    v = Rotation.from_matrix(rel[limit]).as_rotvec()
    v *= (max_turn / np.linalg.norm(v, axis=1))[:, None]
    R = R.copy()
    R[limit] = R_prev[limit] @ Rotation.from_rotvec(v).as_matrix()
    return R, limit
