"""Strokes: closed polylines in pixel coordinates (paper 2.3), validated and closed; the
benchmark's strokes made from a view's outline."""

from __future__ import annotations

import numpy as np
import shapely

from ...polygon import arc_lengths, point_at, polygon_area, roll1, self_crossings
from ...tolerances import STROKE_DUPLICATE_PX, STROKE_LOOP_REL, STROKE_MIN_REL_AREA


class StrokeError(ValueError):
    """A stroke that cannot define an outline."""


def outer_boundary(S: np.ndarray) -> tuple[np.ndarray, int]:
    """The outer boundary of what the self-crossing closed polyline ``S`` encloses, and how
    many small loops (a shaky hand's curls, an end drawn past the start) it dropped: the
    stroke's regions (shapely's ``make_valid``) are its largest and loops of at most
    ``STROKE_LOOP_REL`` of its area, whose holes and loops are left out. A :class:`StrokeError`
    where it encloses several regions of comparable size (a figure eight)."""
    parts = shapely.make_valid(shapely.Polygon(S))
    polys = [g for g in getattr(parts, "geoms", [parts]) if g.geom_type == "Polygon" and g.area > 0]
    polys += [q for g in getattr(parts, "geoms", []) if g.geom_type == "MultiPolygon" for q in g.geoms]
    if not polys:
        raise StrokeError("stroke encloses (near-)zero area")
    polys.sort(key=lambda g: -g.area)
    big = [g for g in polys[1:] if g.area > STROKE_LOOP_REL * polys[0].area]
    if big:
        raise StrokeError(f"stroke crosses itself into {len(big) + 1} separate regions (the second {100 * big[0].area / polys[0].area:.0f}% of the first); "
                          "draw one outline")
    R = np.asarray(polys[0].exterior.coords)[:-1]
    if np.sign(polygon_area(R)) != np.sign(polygon_area(S)):  # the stroke's own direction
        R = R[::-1]
    return R, len(polys) - 1 + len(polys[0].interiors)


def close_stroke(points, notes: list | None = None) -> np.ndarray:
    """Validate a stroke and return it as a closed polygon ``(s, 2)`` without repeated points.

    The last point is joined to the first. A stroke that crosses itself in small loops is
    resolved to its outer boundary (:func:`outer_boundary`; ``notes`` is told). Raises
    :class:`StrokeError` for non-finite values, fewer than 3 distinct points, (near-)zero
    area, or self-crossings that enclose several separate regions.
    """
    S = np.asarray(points, dtype=np.float64)
    if S.ndim != 2 or S.shape[1] != 2:
        raise StrokeError(f"stroke points must be a list of [x, y] pairs, got shape {S.shape}")
    if not np.isfinite(S).all():
        raise StrokeError("stroke has non-finite coordinates")
    keep = np.ones(len(S), bool)
    keep[1:] = np.linalg.norm(np.diff(S, axis=0), axis=1) > STROKE_DUPLICATE_PX
    S = S[keep]
    if len(S) > 1 and np.linalg.norm(S[-1] - S[0]) <= STROKE_DUPLICATE_PX:
        S = S[:-1]
    if len(np.unique(np.round(S / STROKE_DUPLICATE_PX), axis=0)) < 3:
        raise StrokeError(f"stroke needs at least 3 distinct points, got {len(S)}")
    # drop collinear interior points of straight runs (they carry no shape)
    prev, nxt = roll1(S, 1), roll1(S, -1)
    cross = (S[:, 0] - prev[:, 0]) * (nxt[:, 1] - prev[:, 1]) - (S[:, 1] - prev[:, 1]) * (nxt[:, 0] - prev[:, 0])
    span = np.linalg.norm(nxt - prev, axis=1)
    between = np.einsum("ij,ij->i", S - prev, nxt - S) > 0
    straight = (np.abs(cross) <= 1e-9 * np.maximum(span, 1e-300) ** 2) & between
    if (~straight).sum() >= 3:
        S = S[~straight]
    n = self_crossings(S)
    if n:
        S, loops = outer_boundary(S)
        if self_crossings(S):
            raise StrokeError(f"stroke crosses itself ({n} crossing{'s' if n > 1 else ''}); draw a simple outline")
        if notes is not None:
            notes.append(f"the stroke crosses itself ({n} crossing{'s' if n > 1 else ''}): its outer boundary is used"
                         + (f", {loops} small loop{'s' if loops > 1 else ''} left out" if loops else ""))
    extent = S.max(0) - S.min(0)
    area = polygon_area(S)
    if abs(area) <= STROKE_MIN_REL_AREA * max(extent[0] * extent[1], 1e-300) or min(extent) <= STROKE_DUPLICATE_PX:
        raise StrokeError(f"stroke encloses (near-)zero area ({abs(area):.3g} px^2)")
    return S


def outline_strokes(B: np.ndarray, points: int = 160) -> dict[str, np.ndarray]:
    """Strokes made from a view's outline ``B (b, 2)`` (the benchmark's and tests' strokes):
    the outline itself resampled to ``points`` points, inflated by 1.1, squashed to 0.7 of its
    height, sheared by 0.3, and an ellipse and a square around it."""
    B = np.asarray(B, float)
    R = point_at(B, arc_lengths(B), np.arange(points) / points)
    c = R.mean(0)
    lo, hi = B.min(0), B.max(0)
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    t = 2 * np.pi * np.arange(96) / 96
    s = 1.1 * float(half.max())
    return {
        "outline": R,
        "inflated": c + 1.1 * (R - c),
        "squashed": np.column_stack([R[:, 0], c[1] + 0.7 * (R[:, 1] - c[1])]),
        "sheared": np.column_stack([R[:, 0] + 0.3 * (R[:, 1] - c[1]), R[:, 1]]),
        "ellipse": np.column_stack([mid[0] + 1.2 * half[0] * np.cos(t), mid[1] + 1.2 * half[1] * np.sin(t)]),
        "square": mid + s * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]),
    }
