"""Built-in meshes (``[mesh] primitive``): the paper's sphere, a box, a torus, a peanut and the
creature (an implicit body of fused ellipsoids, on a lattice)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

from .core import MeshError, TetMesh, _non_manifold, boundary_faces, crossing_triangles, make_mesh, signed_volumes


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
