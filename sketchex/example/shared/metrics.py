"""How an example is judged (METHOD.md section 7): silhouette IoU and Hausdorff distance.

Shapes are rasterised on a fine sample grid by signed edge crossings (winding numbers), so
the union of thousands of projected triangles is one pass over their edges. The compiled
rasteriser (``_metrics_kernels``) is the default; the numpy one here is its reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.ndimage import binary_fill_holes
from scipy.spatial import cKDTree

from ...mesh import tet_orientation
from ...polygon import roll1
from ...tolerances import EDGE_ON_REL_AREA
from . import _metrics_kernels
from .contour import count_folds, signed_areas_2d


@dataclass(frozen=True)
class Grid:
    x0: float
    y0: float
    h: float
    nx: int
    ny: int


def make_grid(points: np.ndarray, samples: int = 1200, margin: float = 0.05) -> Grid:
    """A square-celled grid over the bounding box of ``points (k, 2)``, ``samples`` cells across
    its longer side."""
    lo, hi = points.min(0), points.max(0)
    span = float(max(hi - lo)) or 1.0
    lo = lo - margin * span
    h = span * (1 + 2 * margin) / samples
    nx = int(np.ceil((hi[0] - lo[0] + margin * span) / h)) + 1
    ny = int(np.ceil((hi[1] - lo[1] + margin * span) / h)) + 1
    return Grid(float(lo[0]), float(lo[1]), h, nx, ny)


def nonzero_winding(A: np.ndarray, B: np.ndarray, weight: np.ndarray, g: Grid, compiled: bool = True) -> np.ndarray:
    """Grid samples (centres at ``x0 + (c + 1/2) h``) where the directed edges ``A -> B``, each
    counted ``weight`` times, wind non-zero; ``(ny, nx) bool``."""
    if compiled:
        return _metrics_kernels.nonzero_winding((A[:, 0] - g.x0) / g.h - 0.5, (A[:, 1] - g.y0) / g.h - 0.5, (B[:, 0] - g.x0) / g.h - 0.5,
                                        (B[:, 1] - g.y0) / g.h - 0.5, np.asarray(weight, float), g.nx, g.ny)
    return nonzero_winding_reference(A, B, weight, g)


def nonzero_winding_reference(A: np.ndarray, B: np.ndarray, weight: np.ndarray, g: Grid) -> np.ndarray:
    """numpy twin of :func:`nonzero_winding`: every row crossing of every edge as arrays."""
    ya = (A[:, 1] - g.y0) / g.h - 0.5
    yb = (B[:, 1] - g.y0) / g.h - 0.5
    xa = (A[:, 0] - g.x0) / g.h - 0.5
    xb = (B[:, 0] - g.x0) / g.h - 0.5
    lo = np.clip(np.ceil(np.minimum(ya, yb)), 0, g.ny).astype(np.int64)
    hi = np.clip(np.ceil(np.maximum(ya, yb)), 0, g.ny).astype(np.int64)
    count = hi - lo
    e = np.repeat(np.arange(len(A)), count)
    r = lo[e] + (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count))
    dy = yb[e] - ya[e]
    # interpolate from the lower end, so an edge shared by two triangles crosses each row at
    # bit-identical x whichever way it is directed
    low = ya[e] <= yb[e]
    x0, y0 = np.where(low, xa[e], xb[e]), np.where(low, ya[e], yb[e])
    x1, y1 = np.where(low, xb[e], xa[e]), np.where(low, yb[e], ya[e])
    x = x0 + (r - y0) * (x1 - x0) / (y1 - y0)
    c = np.clip(np.floor(x).astype(np.int64) + 1, 0, g.nx)
    sign = np.where(dy > 0, 1.0, -1.0) * weight[e]
    acc = np.bincount(r * (g.nx + 1) + c, weights=sign, minlength=g.ny * (g.nx + 1)).reshape(g.ny, g.nx + 1)
    return np.abs(np.cumsum(acc, axis=1)[:, : g.nx]) > 0.5


def polygon_mask(S: np.ndarray, g: Grid, compiled: bool = True) -> np.ndarray:
    """Samples inside the closed polygon ``S`` (non-zero winding)."""
    return nonzero_winding(S, roll1(S, -1), np.ones(len(S)), g, compiled)


def triangles_mask(P: np.ndarray, F: np.ndarray, g: Grid, compiled: bool = True) -> np.ndarray:
    """Samples covered by the union of the 2D triangles ``(P, F)``, whatever their orientation."""
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    s = np.sign(area)
    A = np.concatenate([a, b, c])
    B = np.concatenate([b, c, a])
    return nonzero_winding(A, B, np.tile(s, 3), g, compiled)


def fill_holes(M: np.ndarray, compiled: bool = True) -> np.ndarray:
    """``M`` with its holes (False regions not 4-connected to the border) filled."""
    if compiled:
        return _metrics_kernels.fill_holes(M)
    return binary_fill_holes(M)


def overlap_and_boundary(Ms: np.ndarray, Mk: np.ndarray, compiled: bool = True) -> tuple[int, int, np.ndarray, np.ndarray]:
    """Samples in both masks ``(ny, nx) bool``, in either, and the ``(rows, cols)`` of
    ``Ms``'s boundary (its samples with a 4-neighbour outside it or off the grid), row-major."""
    if compiled:
        both, either, r, c = _metrics_kernels.overlap_and_boundary(Ms, Mk)
        return int(both), int(either), r, c
    return overlap_and_boundary_reference(Ms, Mk)


def overlap_and_boundary_reference(Ms: np.ndarray, Mk: np.ndarray) -> tuple[int, int, np.ndarray, np.ndarray]:
    """numpy twin of :func:`overlap_and_boundary`."""
    pad = np.pad(Ms, 1)
    inner = pad[1:-1, 1:-1] & pad[:-2, 1:-1] & pad[2:, 1:-1] & pad[1:-1, :-2] & pad[1:-1, 2:]
    r, c = np.nonzero(Ms & ~inner)
    return int(np.sum(Ms & Mk)), int(np.sum(Ms | Mk)), r, c


def _densify(S: np.ndarray, h: float) -> np.ndarray:
    A, B = S, roll1(S, -1)
    k = np.maximum(1, np.ceil(np.linalg.norm(B - A, axis=1) / h).astype(int))
    e = np.repeat(np.arange(len(S)), k)
    t = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)) / k[e]
    return A[e] + t[:, None] * (B[e] - A[e])


@dataclass(frozen=True)
class Silhouette:
    """iou; hausdorff (pixels) and hausdorff_rel (over the stroke's bounding-box diagonal);
    covered (ny, nx) bool, the filled silhouette's samples on ``grid``."""

    iou: float
    hausdorff: float
    hausdorff_rel: float
    covered: np.ndarray | None = field(default=None, repr=False, compare=False)
    grid: Grid | None = None

    def inward_gaps(self, points: np.ndarray, normals: np.ndarray, reach: float) -> np.ndarray:
        """``(k,)``: how far (pixels) inward, along ``-normals (k, 2)`` (unit), the silhouette
        begins from each of ``points (k, 2)``: 0 where a point is covered, ``reach`` where
        nothing is covered within ``reach``. Half-sample steps, so short by at most that."""
        g, M = self.grid, self.covered
        steps = np.arange(0.0, reach + 0.5 * g.h, 0.5 * g.h)
        q = np.asarray(points, float)[:, None, :] - steps[None, :, None] * np.asarray(normals, float)[:, None, :]
        c = np.rint((q[..., 0] - g.x0) / g.h - 0.5).astype(np.int64)
        r = np.rint((q[..., 1] - g.y0) / g.h - 0.5).astype(np.int64)
        inside = (c >= 0) & (c < g.nx) & (r >= 0) & (r < g.ny)
        hit = np.zeros(c.shape, bool)
        hit[inside] = M[r[inside], c[inside]]
        return np.where(hit.any(axis=1), steps[np.argmax(hit, axis=1)], reach)


def silhouette_fidelity(P: np.ndarray, F: np.ndarray, S: np.ndarray, samples: int = 1200, compiled: bool = True) -> Silhouette:
    """Compare the union of projected triangles ``(P, F)`` with the stroke polygon ``S``.

    The stroke is an outline, so holes of the silhouette (a torus seen from above) are
    filled before comparing: only the outer outline is judged. ``compiled=False`` rasterises
    with numpy and SciPy (the reference).
    """
    used = P[F.ravel()]
    g = make_grid(np.concatenate([used, S]), samples=samples)
    Ms = fill_holes(triangles_mask(P, F, g, compiled), compiled)
    Mk = polygon_mask(S, g, compiled)
    both, union, r, c = overlap_and_boundary(Ms, Mk, compiled)
    iou = float(both / union) if union else 0.0
    B = np.column_stack([g.x0 + (c + 0.5) * g.h, g.y0 + (r + 0.5) * g.h])
    diag = float(np.linalg.norm(S.max(0) - S.min(0)))
    if len(B) == 0:
        return Silhouette(iou, np.inf, np.inf, Ms, g)
    # outline samples to the stroke: to its points half a cell apart, which overestimates the
    # distance to the polygon by at most a quarter cell (never under)
    d1 = float(cKDTree(_densify(S, g.h / 2)).query(B)[0].max())
    d2 = float(cKDTree(B).query(_densify(S, g.h))[0].max())
    hd = max(d1, d2)
    return Silhouette(iou, hd, hd / diag, Ms, g)


# ----------------------------------------------------------------------------- an example's figures


def example_figures(mesh, vp, U: np.ndarray, X: np.ndarray, S: np.ndarray | None) -> tuple[dict, Silhouette | None]:
    """The structure of an example (folds per side of the view ``vp``, inverted and flat tets)
    and, with the stroke ``S``, its silhouette fidelity, depth kept and how far its vertices
    are outside the stroke: the fields of ``ExampleStats`` they fill; and the silhouette
    (None without ``S``).

    ``U (n, 2)``: its 2D positions (surface rows), ``X (n, 3)``: the example.
    """

    sv = vp.P[mesh.surface_vertices]
    eps = EDGE_ON_REL_AREA * float(np.linalg.norm(sv.max(0) - sv.min(0))) ** 2

    def side_folds(side):
        return count_folds(U, side.F, signed_areas_2d(vp.P, side.F), eps) if len(side.F) else 0

    out = {"folds_front": side_folds(vp.front), "folds_back": side_folds(vp.back)}
    out["folds"] = out["folds_front"] + out["folds_back"]
    inv, flat = tet_orientation(X, mesh.T, mesh.volumes)
    out.update(inverted_tets=int(inv.sum()), flat_tets=int(flat.sum()))
    if S is None:
        return out, None
    Pn, dn = vp.camera.project(X, check=False)
    fid = silhouette_fidelity(Pn, mesh.F, S)
    sv = mesh.surface_vertices
    out.update(iou=fid.iou, hausdorff_px=fid.hausdorff, hausdorff_rel=fid.hausdorff_rel,
               depth_error_rel=float(np.max(np.abs(dn[sv] - vp.depth[sv]) / np.abs(vp.depth[sv]))),
               outside_stroke_rel=outside_polygon(Pn[np.concatenate([mesh.surface_vertices, mesh.interior_vertices])], S) / float(np.linalg.norm(S.max(0) - S.min(0))))
    return out, fid


def outside_polygon(Q: np.ndarray, S: np.ndarray) -> float:
    """How far (pixels) the farthest of the points ``Q (k, 2)`` lies outside the polygon ``S``."""

    poly = shapely.Polygon(S)
    out = ~shapely.contains_xy(poly, Q[:, 0], Q[:, 1])
    if not out.any():
        return 0.0
    return float(shapely.distance(poly, shapely.points(Q[out])).max())


def failures(X: np.ndarray, stats, min_iou: float) -> list[str]:
    """What an example's own checks find wrong: non-finite positions, inverted tets, folded
    triangles, silhouette IoU below ``min_iou`` (empty: it passes)."""
    out = []
    if not np.isfinite(X).all():
        out.append("non-finite positions")
    if stats.inverted_tets:
        out.append(f"{stats.inverted_tets} inverted tets")
    if stats.folds:
        out.append(f"{stats.folds} folded triangles")
    if not (stats.iou is not None and stats.iou >= min_iou):
        out.append(f"IoU {stats.iou:.3f} below pipeline.min_iou = {min_iou:g}" if stats.iou is not None else "not evaluated")
    return out
