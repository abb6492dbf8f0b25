"""Tetrahedral meshes: the type (:class:`TetMesh`) and the checks every mesh passes
(:func:`make_mesh`: finite, used, not degenerate, positively oriented, a manifold surface),
signed volumes, edges, the surface, crossing surface triangles.

Pure numpy/scipy. A mesh is ``V : (n, 3) float`` and ``T : (m, 4) int``; every function
returns new arrays.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..tolerances import DEGENERATE_TET_REL_VOLUME, FLAT_TET_REL

log = logging.getLogger(__name__)


# Outward faces of a positively oriented tet (v0, v1, v2, v3): face i is opposite vertex i.
TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])

TET_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])

class MeshError(ValueError):
    """A mesh that cannot be used, with a one-line reason."""

@dataclass(frozen=True)
class TetMesh:
    """A validated, positively oriented tetrahedral mesh.

    Attributes
    ----------
    V : (n, 3) float
    T : (m, 4) int, every tet with positive signed volume.
    reoriented : int, how many input tets were flipped to positive orientation.
    source : str, where the mesh came from (a path or a primitive description).
    """

    V: np.ndarray
    T: np.ndarray
    reoriented: int = 0
    source: str = ""
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n(self) -> int:
        return len(self.V)

    @property
    def m(self) -> int:
        return len(self.T)

    @property
    def F(self) -> np.ndarray:
        """Boundary faces ``(f, 3) int``, oriented outward."""
        if "F" not in self._cache:
            self._cache["F"] = boundary_faces(self.T)
        return self._cache["F"]

    @property
    def surface_vertices(self) -> np.ndarray:
        """Sorted indices of the vertices on the boundary surface."""
        if "sv" not in self._cache:
            self._cache["sv"] = np.unique(self.F)
        return self._cache["sv"]

    @property
    def interior_vertices(self) -> np.ndarray:
        """Sorted indices of vertices used by a tet but not on the surface."""
        if "iv" not in self._cache:
            used = np.zeros(self.n, bool)
            used[self.T.ravel()] = True
            used[self.surface_vertices] = False
            self._cache["iv"] = np.flatnonzero(used)
        return self._cache["iv"]

    @property
    def edges(self) -> np.ndarray:
        """Unique tet edges ``(e, 2) int`` with ``i < j``."""
        if "E" not in self._cache:
            self._cache["E"] = unique_edges(self.T)
        return self._cache["E"]

    @property
    def volumes(self) -> np.ndarray:
        """Rest signed volumes ``(m,)``, all positive."""
        if "vol" not in self._cache:
            self._cache["vol"] = signed_volumes(self.V, self.T)
        return self._cache["vol"]

    @property
    def diagonal(self) -> float:
        return float(np.linalg.norm(self.V.max(0) - self.V.min(0)))

def signed_volumes(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Signed volume of every tet, ``(m,) float`` (positive = right-handed)."""
    a = V[T[:, 0]]
    return triple_products(V[T[:, 1]] - a, V[T[:, 2]] - a, V[T[:, 3]] - a) / 6.0

def triple_products(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Row-wise ``(a x b) . c`` of ``(m, 3)`` arrays, written out (``np.cross`` costs more in
    overhead than the work on the small meshes strokes are drawn on)."""
    return ((a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]) * c[:, 0] + (a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]) * c[:, 1]
            + (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) * c[:, 2])

def tet_orientation(X: np.ndarray, T: np.ndarray, rest_volumes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(inverted, flat)`` masks of tets deformed to ``X``.

    Inverted: signed volume below ``-FLAT_TET_REL`` times the rest volume (turned inside out).
    Flat: volume within that round-off band (four points on one plane, e.g. three of them
    on one straight line at one depth); reported apart, they are not turned over.
    """
    v = signed_volumes(X, T)
    band = FLAT_TET_REL * np.abs(rest_volumes)
    return v < -band, np.abs(v) <= band

TRIANGLE_EDGES = np.array([[0, 1], [1, 2], [2, 0]])


def unique_edges(T: np.ndarray) -> np.ndarray:
    """Unique undirected edges of the tets ``T : (m, 4)`` or the triangles ``T : (m, 3)``, as
    ``(e, 2)`` with i < j."""
    T = np.asarray(T, np.int64)
    pairs = TET_EDGES if T.shape[1] == 4 else TRIANGLE_EDGES
    E = np.sort(T[:, pairs].reshape(-1, 2), axis=1)
    return np.unique(E, axis=0)

def boundary_faces(T: np.ndarray) -> np.ndarray:
    """Faces owned by exactly one tet, oriented outward (T must be positively oriented)."""
    faces = T[:, TET_FACES].reshape(-1, 3)
    key = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.ravel()] == 1]

def non_manifold(T: np.ndarray) -> tuple[int, int, int]:
    """``(faces, edges, vertices)`` that make the tet mesh ``T`` non-manifold: faces shared by
    more than two tets, and edges and vertices of the boundary surface where it is not a
    surface (an edge with other than two boundary faces, a vertex whose boundary faces form
    more than one fan: two pieces touching at an edge or at a point)."""
    faces, edges, vertices = _non_manifold(T)
    return faces, len(edges), len(vertices)

def _non_manifold(T: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """Faces shared by more than two tets (a count), non-manifold surface edges ``(e, 2)``
    and vertices ``(v,)`` (see :func:`non_manifold`)."""

    key = np.sort(T[:, TET_FACES].reshape(-1, 3), axis=1)
    _, counts = np.unique(key, axis=0, return_counts=True)
    faces = int(np.sum(counts > 2))
    F = np.sort(boundary_faces(T), axis=1)
    if len(F) == 0:
        return faces, np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [0, 2]]])
    fid = np.tile(np.arange(len(F)), 3)
    uniq, inv, ecount = np.unique(E, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    # corners (face, vertex) joined across each edge shared by exactly two faces; a manifold
    # vertex has all its corners in one component
    order = np.argsort(inv, kind="stable")
    pair = ecount[inv[order]] == 2
    first, second = order[pair][0::2], order[pair][1::2]
    nc = 3 * len(F)
    cid = np.arange(nc).reshape(3, -1).T  # corner id of (face f, position k): k * len(F) + f

    def corner_of(h, end):
        f = fid[h]
        k = np.argmax(F[f] == E[h, end][:, None], axis=1)
        return cid[f, k]

    a0, a1, b0, b1 = corner_of(first, 0), corner_of(second, 0), corner_of(first, 1), corner_of(second, 1)
    A = sp.coo_matrix((np.ones(2 * len(a0)), (np.concatenate([a0, b0]), np.concatenate([a1, b1]))), shape=(nc, nc))
    _, comp = connected_components(A, directed=False)
    vert = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])  # the vertex of each corner id
    pairs = np.unique(np.column_stack([vert, comp]), axis=0)
    fans = np.bincount(pairs[:, 0])
    return faces, uniq[ecount != 2], np.flatnonzero(fans > 1)

def make_mesh(V, T, source: str = "") -> TetMesh:
    """Validate ``V``, ``T`` and return a positively oriented :class:`TetMesh`.

    Raises :class:`MeshError` on non-finite coordinates, bad shapes, out-of-range indices,
    repeated vertices in a tet, the same tet listed twice, degenerate (zero-volume) tets, or a
    non-manifold mesh (:func:`non_manifold`). Negatively oriented tets are flipped and
    counted in ``reoriented``. Vertices no tet uses are kept (and carried unchanged).
    """
    where = f"{source}: " if source else ""
    V = np.asarray(V, dtype=np.float64)
    T = np.asarray(T)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise MeshError(f"{where}vertices must be an (n, 3) array, got shape {V.shape}")
    if T.ndim != 2 or T.shape[1] != 4 or len(T) == 0:
        raise MeshError(f"{where}mesh has no tetra cells (tets must be (m, 4), got shape {T.shape})")
    if not np.issubdtype(T.dtype, np.integer):
        if not np.all(np.isfinite(T)) or np.any(T != np.round(T)):
            raise MeshError(f"{where}tet indices must be integers")
    T = T.astype(np.int64)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise MeshError(f"{where}{bad.sum()} vertices have non-finite coordinates (first: vertex {np.flatnonzero(bad)[0]})")
    if T.min() < 0 or T.max() >= len(V):
        i = int(np.flatnonzero((T < 0).any(1) | (T >= len(V)).any(1))[0])
        raise MeshError(f"{where}tet {i} has vertex index out of range 0..{len(V) - 1}: {T[i].tolist()}")
    s = np.sort(T, axis=1)
    rep = (s[:, 1:] == s[:, :-1]).any(axis=1)
    if rep.any():
        i = int(np.flatnonzero(rep)[0])
        raise MeshError(f"{where}{rep.sum()} tets repeat a vertex (first: tet {i} = {T[i].tolist()})")
    _, first, count = np.unique(s, axis=0, return_index=True, return_counts=True)
    if (count > 1).any():
        i = int(first[np.argmax(count > 1)])
        raise MeshError(f"{where}{int(np.sum(count - 1))} tets are listed more than once (first: tet {i} = {T[i].tolist()})")
    vol = signed_volumes(V, T)
    scale = float(np.linalg.norm(V.max(0) - V.min(0)))
    degenerate = np.abs(vol) <= DEGENERATE_TET_REL_VOLUME * max(scale, 1e-300) ** 3
    if degenerate.any():
        i = int(np.flatnonzero(degenerate)[0])
        raise MeshError(f"{where}{degenerate.sum()} degenerate (zero-volume) tets (first: tet {i} = {T[i].tolist()})")
    neg = vol < 0
    if neg.any():
        T = T.copy()
        T[neg] = T[neg][:, [0, 1, 3, 2]]
    nf, ne, nv = non_manifold(T)
    if nf or ne or nv:
        what = ", ".join(f"{k} {w}" for k, w in ((nf, "faces shared by more than two tets"), (ne, "surface edges not shared by exactly two surface triangles"),
                                                  (nv, "vertices where pieces touch at a point")) if k)
        raise MeshError(f"{where}the mesh is not manifold ({what})")
        log.info("%sre-oriented %d negatively oriented tets", where, neg.sum())
    return TetMesh(V=V, T=T, reoriented=int(neg.sum()), source=source)


# ----------------------------------------------------------------------------- file I/O

def crossing_triangles(V: np.ndarray, F: np.ndarray, limit: int = 2_000_000) -> np.ndarray:
    """The pairs ``(k, 2)`` of triangles of ``(V, F)`` that share no vertex and cross each other.

    Candidates are pairs whose bounding boxes meet in a grid of cells about one triangle
    across; a pair crosses when an edge of one passes through the other (the generic case;
    coplanar overlaps are not counted).
    """
    F = np.asarray(F, np.int64)
    lo, hi = V[F].min(1), V[F].max(1)
    size = float(np.median(hi - lo)) or 1.0
    base = V.min(0)
    c0 = np.floor((lo - base) / size).astype(np.int64)
    c1 = np.floor((hi - base) / size).astype(np.int64)
    span = c1 - c0 + 1
    reps = span.prod(1)
    tri = np.repeat(np.arange(len(F)), reps)
    # every cell each triangle's box covers
    k = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
    sx, sy = span[tri, 0], span[tri, 1]
    cell = c0[tri] + np.column_stack([k % sx, (k // sx) % sy, k // (sx * sy)])
    key = (cell[:, 0] * 73856093) ^ (cell[:, 1] * 19349663) ^ (cell[:, 2] * 83492791)
    order = np.lexsort((tri, key))
    key, tri = key[order], tri[order]
    starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    counts = np.diff(np.concatenate([starts, [len(key)]]))
    pairs = []
    total = 0
    for s0, c in zip(starts[counts > 1], counts[counts > 1]):
        t = tri[s0 : s0 + c]
        i, j = np.triu_indices(c, 1)
        pairs.append(np.column_stack([t[i], t[j]]))
        total += len(i)
        if total > limit:
            break
    if not pairs:
        return np.zeros((0, 2), np.int64)
    P = np.unique(np.sort(np.concatenate(pairs), axis=1), axis=0)
    A, B = F[P[:, 0]], F[P[:, 1]]
    share = (A[:, :, None] == B[:, None, :]).any(axis=(1, 2))
    P = P[~share]
    box = (lo[P[:, 0]] <= hi[P[:, 1]]).all(1) & (lo[P[:, 1]] <= hi[P[:, 0]]).all(1)
    P = P[box]
    if len(P) == 0:
        return np.zeros((0, 2), np.int64)

    def edge_hits(T1, T2):
        """Whether an edge of triangles T1 passes through triangles T2 (pairwise)."""
        a, b, c = V[T2[:, 0]], V[T2[:, 1]], V[T2[:, 2]]
        n = np.cross(b - a, c - a)
        hit = np.zeros(len(T1), bool)
        for e0, e1 in ((0, 1), (1, 2), (2, 0)):
            p, q = V[T1[:, e0]], V[T1[:, e1]]
            dp, dq = np.einsum("ij,ij->i", p - a, n), np.einsum("ij,ij->i", q - a, n)
            cross = dp * dq < 0
            t = dp / np.where(cross, dp - dq, 1.0)
            x = p + t[:, None] * (q - p)
            inside = (np.einsum("ij,ij->i", np.cross(b - a, x - a), n) > 0) & (np.einsum("ij,ij->i", np.cross(c - b, x - b), n) > 0) & (np.einsum("ij,ij->i", np.cross(a - c, x - c), n) > 0)
            hit |= cross & inside
        return hit

    A, B = F[P[:, 0]], F[P[:, 1]]
    return P[edge_hits(A, B) | edge_hits(B, A)]
