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
