"""Tetrahedral meshes: load, validate, orient, surface, edges, primitives.

Pure numpy/scipy (meshio only for file I/O). A mesh is ``V : (n, 3) float`` and
``T : (m, 4) int``; every function returns new arrays.

About 490 lines: every mesh the runner sees comes through :func:`make_mesh` (checks,
orientation, surface), from a file or a primitive; the primitives, the creature's lattice
the longest, sit beside the checks they must pass.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

from .tolerances import DEGENERATE_TET_REL_VOLUME, FLAT_TET_REL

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


def unique_edges(T: np.ndarray) -> np.ndarray:
    """Unique undirected edges of the tets ``T : (m, 4)``, as ``(e, 2)`` with i < j."""
    E = np.sort(T[:, TET_EDGES].reshape(-1, 2), axis=1)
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
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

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


def _meshio_read(path: Path):
    """``meshio.read`` with its failures (exceptions, even ``sys.exit``, and console noise) as one MeshError."""
    import contextlib
    import io

    import meshio

    try:
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            return meshio.read(path)
    except (Exception, SystemExit) as exc:  # meshio raises many types, and exits on unknown formats
        detail = str(exc).splitlines()[0] if str(exc) and not isinstance(exc, SystemExit) else "unknown or corrupt format"
        raise MeshError(f"{path}: cannot read mesh ({detail})") from None


def load_mesh(path, source: str | None = None) -> TetMesh:
    """Read any tetrahedral mesh meshio reads (``.msh``, ``.vtu``, ``.vtk``, ``.mesh``, ``.ele``...);
    ``source``: what to call it (default: the path)."""
    return tet_mesh_from(read_mesh_file(path), path, source)


def read_mesh_file(path):
    """The meshio mesh in ``path`` (any cells), or a one-line :class:`MeshError`."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    return _meshio_read(path)


def tet_mesh_from(raw, path, source: str | None = None) -> TetMesh:
    """The :class:`TetMesh` of the tetra cells of a meshio mesh ``raw`` read from ``path``."""
    tets = [c.data for c in raw.cells if c.type == "tetra"]
    if not tets:
        kinds = ", ".join(sorted({c.type for c in raw.cells})) or "none"
        raise MeshError(f"{path}: mesh has no tetra cells (found: {kinds})")
    V = np.asarray(raw.points, dtype=np.float64)
    if V.ndim == 2 and V.shape[1] == 2:
        raise MeshError(f"{path}: mesh is 2D, a 3D tetrahedral mesh is needed")
    return make_mesh(V[:, :3] if V.ndim == 2 else V, np.concatenate(tets), source=str(path) if source is None else source)


def load_points(path, n: int) -> np.ndarray:
    """Vertex positions ``(n, 3)`` from a mesh file or a tetgen ``.node`` file (same vertex order)."""
    path = Path(path)
    if not path.exists():
        raise MeshError(f"{path}: example file not found")
    if path.suffix == ".node":
        try:
            rows = [ln.split("#")[0].split() for ln in path.read_text().splitlines()]
            rows = [r for r in rows if r]
            count, dim = int(rows[0][0]), int(rows[0][1])
            data = np.array([[float(x) for x in r[1 : 1 + dim]] for r in rows[1 : 1 + count]])
        except (ValueError, IndexError):
            raise MeshError(f"{path}: not a readable tetgen .node file") from None
    else:
        data = np.asarray(_meshio_read(path).points, dtype=np.float64)
    if data.shape != (n, 3):
        raise MeshError(f"{path}: has {data.shape[0]} points, the mesh has {n}")
    if not np.isfinite(data).all():
        raise MeshError(f"{path}: non-finite coordinates")
    return data


def save_mesh(path, V: np.ndarray, T: np.ndarray) -> None:
    """Write ``V``, ``T`` with meshio, keeping point order and cells."""
    import meshio

    meshio.write(path, meshio.Mesh(np.asarray(V, np.float64), [("tetra", np.asarray(T, np.int64))]))


# ----------------------------------------------------------------------------- primitives


def _fibonacci_sphere(count: int, radius: float, phase: float) -> np.ndarray:
    i = np.arange(count) + 0.5
    z = 1.0 - 2.0 * i / count
    theta = np.pi * (1.0 + 5**0.5) * i + phase
    r = np.sqrt(1.0 - z * z)
    return radius * np.column_stack([r * np.cos(theta), z, r * np.sin(theta)])


def sphere(resolution: int = 1, radius: float = 1.0) -> TetMesh:
    """A ball of concentric point shells, tetrahedralised by Delaunay.

    ``resolution`` is the number of shells: 1 gives about 200 tets (the paper's sphere,
    with one interior shell point set), 3 about 1,000 vertices, 12 about 100k tets.
    """
    if resolution < 1:
        raise MeshError(f"sphere resolution must be >= 1, got {resolution}")
    h = 1.0 / (resolution + 1.0)
    shells = []
    r = 1.0
    k = 0
    while r > 0.55 * h:
        count = max(4, int(round(14.5 * r * r / (h * h))))
        shells.append(_fibonacci_sphere(count, r, phase=0.7 * k))
        r -= h
        k += 1
    shells.append(np.zeros((1, 3)))
    P = np.concatenate(shells) * radius
    T = Delaunay(P).simplices
    vol = signed_volumes(P, T)
    T = T[np.abs(vol) > 1e-9 * radius**3]  # qhull may leave flat tets between cospherical points
    return make_mesh(P, T, source=f"sphere(resolution={resolution})")


def _kuhn_grid(nx: int, ny: int, nz: int, periodic_x: bool = False):
    """Structured grid points (as integer indices) and Kuhn tets (6 per cell), conforming."""
    gx = nx if periodic_x else nx + 1
    idx = np.arange(gx * (ny + 1) * (nz + 1)).reshape(gx, ny + 1, nz + 1)
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()

    def corner(di, dj, dk):
        ii = (i + di) % gx if periodic_x else i + di
        return idx[ii, j + dj, k + dk]

    c = {(a, b, d): corner(a, b, d) for a in (0, 1) for b in (0, 1) for d in (0, 1)}
    tets = []
    for perm in ([0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]):
        step = [0, 0, 0]
        chain = [c[(0, 0, 0)]]
        for axis in perm:
            step[axis] = 1
            chain.append(c[tuple(step)])
        tets.append(np.column_stack(chain))
    return idx, np.concatenate(tets)


def box(size=(1.0, 1.0, 1.0), cells=(4, 4, 4)) -> TetMesh:
    """An axis-aligned box centred at the origin, Kuhn-subdivided into 6 tets per cell."""
    nx, ny, nz = (int(c) for c in cells)
    if min(nx, ny, nz) < 1:
        raise MeshError(f"box cells must be >= 1, got {cells}")
    idx, T = _kuhn_grid(nx, ny, nz)
    g = np.stack(np.meshgrid(np.linspace(-0.5, 0.5, nx + 1), np.linspace(-0.5, 0.5, ny + 1), np.linspace(-0.5, 0.5, nz + 1), indexing="ij"), -1)
    P = g.reshape(-1, 3) * np.asarray(size, float)
    return make_mesh(P, T, source=f"box(size={tuple(size)}, cells={tuple(cells)})")


def torus(major: float = 1.0, minor: float = 0.4, segments: int = 24, cross: int = 4) -> TetMesh:
    """A solid torus around the y axis: a squircle-to-disc grid swept around the ring."""
    if segments < 3 or cross < 1:
        raise MeshError(f"torus needs segments >= 3 and cross >= 1, got {segments}, {cross}")
    idx, T = _kuhn_grid(segments, cross, cross, periodic_x=True)
    a = np.linspace(-1.0, 1.0, cross + 1)
    u, v = np.meshgrid(a, a, indexing="ij")
    du, dv = u * np.sqrt(1 - v * v / 2), v * np.sqrt(1 - u * u / 2)  # square -> disc
    phi = 2 * np.pi * np.arange(segments) / segments
    rho = np.broadcast_to(major + minor * du[None], (segments,) + du.shape)
    P = np.stack([rho * np.cos(phi)[:, None, None], np.broadcast_to(minor * dv[None], rho.shape), rho * np.sin(phi)[:, None, None]], -1)
    return make_mesh(P.reshape(-1, 3), T, source=f"torus(major={major}, minor={minor})")


def peanut(resolution: int = 3, waist: float = 0.45) -> TetMesh:
    """Two fused spheres: a ball stretched along x and pinched in the middle."""
    base = sphere(resolution)
    V = base.V.copy()
    x = V[:, 0] * 1.8
    pinch = 1.0 - waist * np.exp(-(x**2) / 0.35)
    V = np.column_stack([x, V[:, 1] * pinch, V[:, 2] * pinch])
    return make_mesh(V, base.T, source=f"peanut(resolution={resolution})")


# The creature: (centre, radii) of fused ellipsoids -- a body, a head in front of it (+z,
# toward the default front camera), four legs, two ears and a tail.
CREATURE_PARTS = (
    ((0.0, 0.0, 0.0), (0.85, 0.42, 0.42)),  # body
    ((0.0, 0.30, 0.62), (0.30, 0.28, 0.28)),  # head, in front of the body
    ((-0.17, 0.58, 0.66), (0.07, 0.16, 0.07)),  # ears
    ((0.17, 0.58, 0.66), (0.07, 0.16, 0.07)),
    ((-0.55, -0.48, 0.22), (0.11, 0.30, 0.11)),  # legs (cut by the sole, CREATURE_SOLE)
    ((0.55, -0.48, 0.22), (0.11, 0.30, 0.11)),
    ((-0.55, -0.48, -0.22), (0.11, 0.30, 0.11)),
    ((0.55, -0.48, -0.22), (0.11, 0.30, 0.11)),
    ((0.95, 0.12, 0.0), (0.28, 0.06, 0.06)),  # tail
)
CREATURE_LEGS = range(4, 8)
CREATURE_SOLE = -0.72  # the legs end on flat soles at one height, so that the creature stands on all four (rounded tips on the lattice differ in length by up to 5 cm, and it rocked and fell over)


def _creature_field(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Signed field of the fused ellipsoids (negative inside; the union is their minimum)
    and its gradient, ``(n,)`` and ``(n, 3)``."""
    best = np.full(len(X), np.inf)
    grad = np.zeros_like(X)
    for k, (c, r) in enumerate(CREATURE_PARTS):
        r = np.asarray(r)
        q = (X - np.asarray(c)) / r
        rho = np.linalg.norm(q, axis=1)
        f = (rho - 1.0) * r.min()  # about a distance near the surface
        g = q / np.maximum(rho, 1e-12)[:, None] / r * r.min()
        if k in CREATURE_LEGS:  # cut by the sole: the larger of the two fields
            below = CREATURE_SOLE - X[:, 1] > f
            f = np.where(below, CREATURE_SOLE - X[:, 1], f)
            g[below] = (0.0, -1.0, 0.0)
        take = f < best
        best[take], grad[take] = f[take], g[take]
    return best, grad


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



def _creature_trouble(P, step, surface, T, F, h):
    """The creature's surface moved by ``step``, and the surface vertices whose step turns a
    tet or makes the surface pass through itself (where two ellipsoids meet)."""
    Q = P.copy()
    Q[surface] += step
    bad = signed_volumes(Q, T) <= 0.05 * h**3 / 6
    if bad.any():
        return Q, np.isin(surface, T[bad])
    return Q, np.isin(surface, F[crossing_triangles(Q, F).ravel()])


def creature(resolution: int = 24) -> TetMesh:
    """A self-occluding creature of fused ellipsoids (:data:`CREATURE_PARTS`): seen from the
    front its head is in front of its body, its ears and legs stick out of the outline.

    Built on the box primitive's lattice (``resolution`` cubes across the longest side): the cubes whose
    centre is inside are kept (and the cubes around any point where two of them would touch
    only at an edge or a corner, so that the surface is manifold), then the surface vertices
    are moved onto the implicit surface by Newton steps, each halved where a tet would turn or
    the surface would pass through itself (where two ellipsoids meet).
    """
    if resolution < 8:
        raise MeshError(f"creature resolution must be >= 8, got {resolution}")
    lo, hi = np.array([-1.05, -0.82, -0.45]), np.array([1.25, 0.78, 0.92])
    h = float((hi - lo).max()) / resolution
    nx, ny, nz = (int(np.ceil(e / h)) for e in hi - lo)
    idx, T_all = _kuhn_grid(nx, ny, nz)  # tet t belongs to cube t % (nx ny nz)
    g = np.stack(np.meshgrid(*(lo[k] + h * np.arange(n + 1) for k, n in enumerate((nx, ny, nz))), indexing="ij"), -1)
    P = g.reshape(-1, 3)
    ncube = nx * ny * nz
    centres = P[T_all[:ncube * 6]].mean(axis=1).reshape(6, ncube, 3).mean(axis=0)
    occupied = _creature_field(centres)[0] < 0
    cube_of = np.tile(np.arange(ncube), 6)
    for _ in range(20):  # fill around where pieces touch until the surface is manifold
        T = T_all[occupied[cube_of]]
        _, edges, verts = _non_manifold(T)
        bad = np.union1d(edges.ravel(), verts)
        if len(bad) == 0:
            break
        vi, vj, vk = np.unravel_index(bad, (nx + 1, ny + 1, nz + 1))
        for di in (-1, 0):
            for dj in (-1, 0):
                for dk in (-1, 0):
                    a, b, c = vi + di, vj + dj, vk + dk
                    ok = (a >= 0) & (a < nx) & (b >= 0) & (b < ny) & (c >= 0) & (c < nz)
                    occupied[np.ravel_multi_index((a[ok], b[ok], c[ok]), (nx, ny, nz))] = True
    else:
        raise MeshError("creature: could not make the lattice surface manifold")
    used = np.unique(T)
    remap = np.full(len(P), -1)
    remap[used] = np.arange(len(used))
    P, T = P[used], remap[T]
    neg = signed_volumes(P, T) < 0
    T[neg] = T[neg][:, [0, 1, 3, 2]]
    F = boundary_faces(T)
    surface = np.unique(F)
    for _ in range(8):  # Newton steps onto f = 0, halved per vertex where a tet would turn or the surface cross itself
        f, gr = _creature_field(P[surface])
        step = -(f / np.maximum(np.einsum("ij,ij->i", gr, gr), 1e-12))[:, None] * gr
        step = np.clip(step, -0.5 * h, 0.5 * h)
        for _ in range(8):
            Q, hit = _creature_trouble(P, step, surface, T, F, h)
            if not hit.any():
                break
            step[hit] *= 0.5
        else:
            for _ in range(20):  # the vertices still in trouble stay where they are
                Q, hit = _creature_trouble(P, step, surface, T, F, h)
                if not hit.any():
                    break
                step[hit] = 0.0
        P = Q
    return make_mesh(P, T, source=f"creature(resolution={resolution})")


PRIMITIVES = {"sphere": sphere, "box": box, "torus": torus, "peanut": peanut, "creature": creature}
