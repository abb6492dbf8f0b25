"""Tetrahedral meshes: load, validate, orient, surface, edges, primitives.

Pure numpy/scipy (meshio only for file I/O). A mesh is ``V : (n, 3) float`` and
``T : (m, 4) int``; every function returns new arrays.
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


def make_mesh(V, T, source: str = "") -> TetMesh:
    """Validate ``V``, ``T`` and return a positively oriented :class:`TetMesh`.

    Raises :class:`MeshError` on non-finite coordinates, bad shapes, out-of-range indices,
    repeated vertices in a tet, or degenerate (zero-volume) tets. Negatively oriented tets
    are flipped and counted in ``reoriented``.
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


def load_mesh(path) -> TetMesh:
    """Read any tetrahedral mesh meshio reads (``.msh``, ``.vtu``, ``.vtk``, ``.mesh``, ``.ele``...)."""

    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    m = _meshio_read(path)
    tets = [c.data for c in m.cells if c.type == "tetra"]
    if not tets:
        kinds = ", ".join(sorted({c.type for c in m.cells})) or "none"
        raise MeshError(f"{path}: mesh has no tetra cells (found: {kinds})")
    V = np.asarray(m.points, dtype=np.float64)
    if V.ndim == 2 and V.shape[1] == 2:
        raise MeshError(f"{path}: mesh is 2D, a 3D tetrahedral mesh is needed")
    return make_mesh(V[:, :3] if V.ndim == 2 else V, np.concatenate(tets), source=str(path))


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


PRIMITIVES = {"sphere": sphere, "box": box, "torus": torus, "peanut": peanut}
