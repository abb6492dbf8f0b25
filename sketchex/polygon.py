"""The package's 2D polygon toolkit: closed polylines ``S (s, 2)`` in pixel coordinates
(strokes, contour loops, outlines), their areas, crossings, arc lengths and nearest points."""

from __future__ import annotations

import numpy as np


def roll1(a: np.ndarray, step: int, axis: int = 0) -> np.ndarray:
    """``np.roll(a, step, axis)`` along one axis, at a fraction of its overhead (it is called a
    few dozen times per stroke on arrays of a few dozen rows)."""
    a = np.asarray(a)
    n = a.shape[axis]
    return a.take((np.arange(n) - step) % n if n else np.arange(0), axis=axis)


def polygon_area(S: np.ndarray) -> float:
    """Signed shoelace area of the closed polygon ``S (s, 2)``."""
    x, y = S[:, 0], S[:, 1]
    return 0.5 * float(np.sum(x * roll1(y, -1) - roll1(x, -1) * y))


def segments_cross(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Proper crossings of segments ``A-B`` with ``C-D`` (broadcasting over leading axes)."""

    def orient(p, q, r):
        return (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0])

    d1, d2 = orient(C, D, A), orient(C, D, B)
    d3, d4 = orient(A, B, C), orient(A, B, D)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def self_crossings(S: np.ndarray, closed: bool = True, chunk: int = 512) -> int:
    """Number of pairs of non-adjacent segments of the polyline ``S`` that cross."""
    S = np.asarray(S, float)
    A = S
    B = roll1(S, -1) if closed else S[1:]
    A = A[: len(B)]
    s = len(A)
    if s < (4 if closed else 3):  # every pair of segments is adjacent
        return 0
    total = 0
    for i0 in range(0, s, chunk):
        i = np.arange(i0, min(s, i0 + chunk))[:, None]
        j = np.arange(i0 + 2, s)[None, :]  # j > i + 1: each non-adjacent pair once
        hit = segments_cross(A[i], B[i], A[j], B[j]) & (j > i + 1)
        if closed and i0 == 0:
            hit[0, -1] = False  # the last segment meets the first
        total += int(np.sum(hit))
    return total


def arc_lengths(S: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex of the closed polygon ``S`` and the total, ``(s + 1,)``."""
    seg = np.linalg.norm(roll1(S, -1) - S, axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def point_at(S: np.ndarray, cum: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points at arc-length fractions ``t`` (any real, taken mod 1) along the closed polygon."""
    total = cum[-1]
    u = np.mod(np.asarray(t, float), 1.0) * total
    i = np.clip(np.searchsorted(cum, u, side="right") - 1, 0, len(S) - 1)
    seg = cum[i + 1] - cum[i]
    w = np.where(seg > 0, (u - cum[i]) / np.where(seg > 0, seg, 1), 0.0)
    return S[i] + w[:, None] * (S[(i + 1) % len(S)] - S[i])


def turning_angles(S: np.ndarray) -> np.ndarray:
    """Absolute turning angle (degrees) at each vertex of the closed polygon."""
    d_in = S - roll1(S, 1)
    d_out = roll1(S, -1) - S
    cross = d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0]
    dot = np.einsum("ij,ij->i", d_in, d_out)
    return np.degrees(np.abs(np.arctan2(cross, dot)))


def nearest_on_polygon(Q: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest points on the closed polygon ``S`` to ``Q (k, 2)`` and their distances."""
    A, B = S, roll1(S, -1)
    d = B - A
    t = np.einsum("ksj,sj->ks", Q[:, None, :] - A[None], d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    t = np.clip(t, 0, 1)
    X = A[None] + t[..., None] * d[None]
    dist = np.linalg.norm(X - Q[:, None, :], axis=2)
    j = np.argmin(dist, axis=1)
    k = np.arange(len(Q))
    return X[k, j], dist[k, j]
