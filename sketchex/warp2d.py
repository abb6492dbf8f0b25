"""A smooth warp of the picture plane defined by a moved polygon (mean value coordinates).

Every point of the plane is written in mean value coordinates of the rest contour polygon
(Floater 2003; Hormann and Floater 2006 for arbitrary polygons) and mapped to the same
combination of the fitted polygon. Points that coincide in the picture move together, so
overlapping layers (front and back, folds, holes) stay consistent; the identity polygon
gives the identity map.
"""

from __future__ import annotations

import numpy as np

from .stroke import roll1


def mean_value_coordinates(Q: np.ndarray, C: np.ndarray, chunk: int = 4_000_000) -> np.ndarray:
    """Mean value coordinates ``(k, c)`` of points ``Q (k, 2)`` w.r.t. the closed polygon ``C (c, 2)``.

    ``w_i = (tan(a_{i-1} / 2) + tan(a_i / 2)) / r_i`` with ``a_i`` the signed angle at ``q``
    between ``v_i - q`` and ``v_{i+1} - q``; ``tan(a / 2) = (d_i x d_{i+1}) / (r_i r_{i+1} + d_i . d_{i+1})``.
    A point on a polygon vertex or edge gets the vertex or linear interpolation.
    """
    Q = np.asarray(Q, float)
    C = np.asarray(C, float)
    k, c = len(Q), len(C)
    out = np.zeros((k, c))
    step = max(1, chunk // max(c, 1))
    scale = float(np.linalg.norm(C.max(0) - C.min(0))) or 1.0
    eps = 1e-12 * scale
    for s in range(0, k, step):
        d = C[None, :, :] - Q[s : s + step, None, :]  # (b, c, 2)
        r = np.linalg.norm(d, axis=2)
        dn = roll1(d, -1, axis=1)
        rn = roll1(r, -1, axis=1)
        cross = d[..., 0] * dn[..., 1] - d[..., 1] * dn[..., 0]
        dot = np.einsum("bcj,bcj->bc", d, dn)
        denom = r * rn + dot
        on_edge = (np.abs(cross) <= eps * np.maximum(r + rn, eps)) & (dot <= 0)
        tan_half = np.where(np.abs(denom) > 1e-300, cross / np.where(np.abs(denom) > 1e-300, denom, 1), 0.0)
        w = (roll1(tan_half, 1, axis=1) + tan_half) / np.maximum(r, 1e-300)
        lam = w / np.where(np.abs(w.sum(1, keepdims=True)) > 1e-300, w.sum(1, keepdims=True), 1.0)
        # degenerate cases: exactly on a vertex, or on an edge
        at_vertex = r <= eps
        rows = np.flatnonzero(at_vertex.any(1) | on_edge.any(1))
        for b in rows:  # points lying on the polygon itself: rare
            lam[b] = 0.0
            v = np.flatnonzero(at_vertex[b])
            if len(v):
                lam[b, v[0]] = 1.0
                continue
            e = int(np.flatnonzero(on_edge[b])[0])
            t = r[b, e] / max(r[b, e] + rn[b, e], 1e-300)
            lam[b, e] = 1 - t
            lam[b, (e + 1) % c] = t
        out[s : s + step] = lam
    return out


def warp_points(Q: np.ndarray, C_rest: np.ndarray, C_moved: np.ndarray) -> np.ndarray:
    """Points ``Q (k, 2)`` carried by the mean value warp taking ``C_rest`` to ``C_moved``."""
    Q = np.asarray(Q, float)
    return Q + mean_value_coordinates(Q, C_rest) @ (np.asarray(C_moved, float) - np.asarray(C_rest, float))
