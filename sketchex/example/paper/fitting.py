"""The paper's contour-to-stroke correspondence (2.4): each contour point moves to the nearest
crossing of the line through it along its normal with the stroke."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...polygon import nearest_on_polygon, roll1, segments_cross


@dataclass(frozen=True)
class LineHits:
    """Result of the paper's normal-line fitting.

    hits : (k, 2) fitted positions (line crossing, or fallback)
    hit : (k,) bool, True where the normal line crossed the stroke
    fallbacks : number of points that used the fallback (nearest point on the stroke)
    crossings : number of pairs of correspondence segments (point -> hit) that cross
    """

    hits: np.ndarray
    hit: np.ndarray
    fallbacks: int
    crossings: int


def correspondence_crossings(C: np.ndarray, H: np.ndarray) -> int:
    """How many pairs of segments ``C_i -> H_i`` cross each other."""
    if len(C) < 2:
        return 0
    hit = segments_cross(C[:, None], H[:, None], C[None], H[None])
    return int(np.triu(hit, 1).sum())


def normal_line_hits(C: np.ndarray, N: np.ndarray, S: np.ndarray) -> LineHits:
    """The paper's fitting: intersect the line ``C_i + t N_i`` with the stroke segments.

    The nearest crossing (smallest ``|t|``, either direction) wins; a line that misses the
    stroke falls back to the nearest point on the stroke. Vectorised over points x segments.

    Parameters
    ----------
    C : (k, 2) contour points, N : (k, 2) unit normals, S : (s, 2) closed stroke polygon
    """
    A, B = S, roll1(S, -1)
    d = B - A  # (s, 2)
    denom = N[:, None, 0] * d[None, :, 1] - N[:, None, 1] * d[None, :, 0]  # cross(N, d)
    w = A[None] - C[:, None]  # (k, s, 2)
    ok = np.abs(denom) > 1e-12
    safe = np.where(ok, denom, 1.0)
    t = (w[..., 0] * d[None, :, 1] - w[..., 1] * d[None, :, 0]) / safe
    u = (w[..., 0] * N[:, None, 1] - w[..., 1] * N[:, None, 0]) / safe
    valid = ok & (u >= 0) & (u <= 1)
    score = np.where(valid, np.abs(t), np.inf)
    j = np.argmin(score, axis=1)
    k = np.arange(len(C))
    hit = np.isfinite(score[k, j])
    H = C + t[k, j][:, None] * N
    if (~hit).any():
        H[~hit] = nearest_on_polygon(C[~hit], S)[0]
    return LineHits(hits=H, hit=hit, fallbacks=int((~hit).sum()), crossings=correspondence_crossings(C, H))
