"""The visible outline of a view: the boundary of the union of the projected surface.

A real mesh seen from a view has dozens of contour loops; what a person draws over is the
outer boundary of everything the surface covers on screen (METHOD.md section 8), made of
visible pieces of several loops and joined where one part passes in front of another
(T-junctions, points that are on no mesh vertex). Holes are filled: a stroke is an outline.
The union is computed by GEOS (shapely), whose overlay is robust to the thousands of
overlapping, near-degenerate triangles a projected surface is made of.

Pieces of the projected surface that do not touch on screen (two separate components, a
leg seen apart from the body) are joined into one outline by narrow bridges along their
shortest gaps, so that one stroke outlines all of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.spatial import cKDTree

from ...polygon import polygon_area, roll1
from ..shared.contour import front_facing

# A point of the outline within this fraction of the picture's diagonal of a projected
# vertex is that vertex (the overlay keeps input coordinates; this only absorbs round-off).
VERTEX_MATCH_REL = 1e-9
# Bridges between pieces are this fraction of the outline's typical spacing wide.
BRIDGE_WIDTH_REL = 0.5


@dataclass(frozen=True)
class Outline:
    """The visible outline of a projected surface.

    Attributes
    ----------
    points : (b, 2) float, a simple closed polygon with positive shoelace area, no repeated point
    vertex : (b,) int, the mesh vertex at each point, -1 where the point is on no vertex
        (a T-junction, where an occluding contour crosses an occluded one, or a bridge end)
    pieces : int, pieces of the projected surface joined by bridges (1: no bridge)
    bridge : (b,) bool, edge ``i -> i + 1`` runs along a bridge (no surface there)
    """

    points: np.ndarray
    vertex: np.ndarray
    pieces: int
    bridge: np.ndarray

    @property
    def junctions(self) -> int:
        """Outline points that are on no mesh vertex."""
        return int(np.sum(self.vertex < 0))

    @property
    def area(self) -> float:
        return polygon_area(self.points)


def _bridge(a, b, width: float):
    """A thin rectangle joining polygons ``a`` and ``b`` along their shortest gap."""

    line = shapely.shortest_line(a, b)
    p, q = np.asarray(line.coords)
    d = q - p
    length = float(np.linalg.norm(d))
    if length == 0:
        return None
    # reach a little into both pieces so the union is one polygon
    u = d / length
    p, q = p - u * width, q + u * width
    n = np.array([-u[1], u[0]]) * (width / 2)
    return shapely.Polygon([p - n, q - n, q + n, p + n])


def rim(F: np.ndarray) -> np.ndarray:
    """``(f,) bool``: the triangles of ``F`` with a vertex on its boundary (an edge of one
    triangle only).

    For the front-facing triangles of a closed surface the filled union of these is the
    filled union of all: the outer boundary of the union is made of boundary edges (an edge
    with a front-facing triangle on both sides has covered points on both sides), and every
    other covered point is enclosed by them (a front-facing patch maps locally one-to-one, so
    the boundary of its image is in the image of its boundary edges). Taking the triangles
    around the boundary's vertices, not only those on its edges, keeps the rim edge-connected.
    """
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, inv, count = np.unique(e[:, 0] * (int(F.max()) + 1) + e[:, 1], return_inverse=True, return_counts=True)
    on = np.zeros(int(F.max()) + 1, bool)
    on[e[count[inv] == 1].ravel()] = True
    return on[F].any(axis=1)


def visible_outline(P: np.ndarray, F: np.ndarray) -> Outline:
    """The outline of the union of the projected triangles ``F (f, 3)`` over ``P (n, 2)``.

    For a closed surface every covered point is covered by a front-facing triangle, so the
    union of those is the union of all. Holes are filled, so only the rim of the front-facing
    triangles is united (:func:`rim`; 3-8x fewer triangles); pieces that do not touch are
    bridged (see module docstring).
    """

    P = np.asarray(P, float)
    F = np.asarray(F, np.int64)
    tris = F[front_facing(P, F)]
    if len(tris) == 0:
        raise ValueError("the projected surface covers no area from this camera")
    corners = P[tris[rim(tris)]]
    union = shapely.union_all(shapely.polygons(np.concatenate([corners, corners[:, :1]], axis=1)))
    parts = [g for g in getattr(union, "geoms", [union]) if g.geom_type == "Polygon" and g.area > 0]
    if not parts:
        raise ValueError("the projected surface covers no area from this camera")
    filled = np.array([shapely.Polygon(g.exterior) for g in parts], dtype=object)
    filled = filled[np.argsort(-shapely.area(filled), kind="stable")]
    alive = np.ones(len(filled), bool)
    parts = []  # the rim of a contour loop inside the outline is a piece of its own: dropped
    for i, g in enumerate(filled):
        if alive[i]:
            parts.append(g)
            shapely.prepare(g)
            alive[i + 1 :] &= ~shapely.covers(g, filled[i + 1 :])
    merged = parts[0]
    bridges = []
    if len(parts) > 1:
        rest = parts[1:]
        while rest:  # join the nearest piece to what is joined so far
            gaps = [merged.distance(g) for g in rest]
            g = rest.pop(int(np.argmin(gaps)))
            spacing = np.sqrt(merged.area / max(len(merged.exterior.coords), 1))
            bridge = _bridge(merged, g, BRIDGE_WIDTH_REL * spacing)
            bridges += [bridge] if bridge is not None else []
            pieces = [merged, g] + ([bridge] if bridge is not None else [])
            joined = shapely.union_all(pieces)
            if joined.geom_type != "Polygon":  # touching at a point only: widen the bridge
                joined = shapely.union_all(pieces).buffer(0)
                joined = max(getattr(joined, "geoms", [joined]), key=lambda x: x.area)
            merged = shapely.Polygon(joined.exterior)
    B = np.asarray(merged.exterior.coords, float)[:-1]
    used = np.unique(F)
    diag = float(np.linalg.norm(P[used].max(0) - P[used].min(0))) or 1.0
    # points a round-off apart (the overlay's intersections next to a vertex) are one point
    keep = np.linalg.norm(B - roll1(B, 1), axis=1) > VERTEX_MATCH_REL * diag
    keep[0] = True
    B = B[keep]
    if polygon_area(B) < 0:
        B = B[::-1].copy()
    dist, j = cKDTree(P[used]).query(B)
    vertex = np.where(dist <= VERTEX_MATCH_REL * diag, used[j], -1)
    on_bridge = np.zeros(len(B), bool)
    if bridges:  # an edge whose midpoint is on a bridge's outline and in no piece
        mid = shapely.points(0.5 * (B + roll1(B, -1)))
        near = np.min([shapely.distance(b.exterior, mid) for b in bridges], axis=0) <= 1e-6 * diag
        inside = np.any([shapely.contains(p.buffer(1e-6 * diag), mid) for p in parts], axis=0)
        on_bridge = near & ~inside
    return Outline(points=B, vertex=vertex, pieces=len(parts), bridge=on_bridge)
