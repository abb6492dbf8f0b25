"""Front/back split of a projected surface, contour loops and contour normals (paper 2.1-2.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...polygon import roll1
from ...tolerances import EDGE_ON_REL_AREA, STRAIGHT_CONTOUR_DEG


def signed_areas_2d(P: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Signed area of every 2D triangle ``F (f, 3)`` over points ``P (n, 2)`` (x right, y down)."""
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    d1, d2 = b - a, c - a
    return 0.5 * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def front_facing(P: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(f,) bool``: outward triangles that face the camera.

    An outward face seen from outside is counter-clockwise in y-up NDC, so clockwise
    (negative signed area) in y-down pixel coordinates.
    """
    return signed_areas_2d(P, F) < 0


def edge_on(P: np.ndarray, F: np.ndarray) -> np.ndarray:
    """``(f,) bool``: triangles whose projected area is zero to round-off (orientation undefined)."""
    diag = np.linalg.norm(P.max(0) - P.min(0)) if len(P) else 1.0
    return np.abs(signed_areas_2d(P, F)) <= EDGE_ON_REL_AREA * diag**2


@dataclass(frozen=True)
class Loops:
    """Ordered contour loops of one side.

    Attributes
    ----------
    vertices : (c,) int, contour vertices (global indices), loop after loop, in loop order
    offsets : (L + 1,) int, loop ``l`` is ``vertices[offsets[l]:offsets[l + 1]]``
    outward : (c, 2) float, unit outward perpendicular (mean of the two edges' outward perps)
    """

    vertices: np.ndarray
    offsets: np.ndarray
    outward: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def loop(self, i: int) -> np.ndarray:
        return self.vertices[self.offsets[i] : self.offsets[i + 1]]

    def slice(self, i: int) -> slice:
        return slice(self.offsets[i], self.offsets[i + 1])


def _rot90(d: np.ndarray) -> np.ndarray:
    return np.column_stack([-d[:, 1], d[:, 0]])


def contour_loops(P: np.ndarray, F: np.ndarray) -> Loops:
    """Boundary edges of the 2D triangle mesh ``F`` chained into ordered loops.

    A boundary (contour) edge belongs to exactly one triangle of ``F``. Edges are directed
    as in their triangle; at a vertex where the contour touches itself the next edge is
    found by walking the triangle fan of the incoming edge, so loops follow the mesh, not
    the picture.
    """
    F = np.asarray(F, np.int64)
    f = len(F)
    if f == 0:
        return Loops(np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros((0, 2)))
    # half-edge h = 3 t + k runs F[t, k] -> F[t, k + 1]
    src = F.ravel()
    dst = F[:, [1, 2, 0]].ravel()
    nv = int(max(src.max(), dst.max())) + 1
    key = src * nv + dst
    twin_key = dst * nv + src
    order = np.argsort(key)
    pos = np.searchsorted(key[order], twin_key)
    pos = np.minimum(pos, len(key) - 1)
    has_twin = key[order][pos] == twin_key
    twin = np.where(has_twin, order[pos], -1)
    boundary = np.flatnonzero(twin < 0)
    if len(boundary) == 0:
        return Loops(np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros((0, 2)))

    def nxt(h):
        return 3 * (h // 3) + (h % 3 + 1) % 3

    # From boundary half-edge (a -> b), walk the fan around b until a boundary edge leaves b.
    cur = nxt(boundary)
    for _ in range(4 * f):
        t = twin[cur]
        done = t < 0
        if done.all():
            break
        cur = np.where(done, cur, nxt(np.where(done, 0, t)))
    index_of = np.full(3 * f, -1)
    index_of[boundary] = np.arange(len(boundary))
    succ = index_of[cur]
    assert (succ >= 0).all()

    # Cycles of the permutation `succ`, walked all at once.
    nb = len(boundary)
    label = np.full(nb, -1)
    starts = []
    rank = np.zeros(nb, np.int64)
    for s in range(nb):  # a walk along the contour (O(contour length)), not over the mesh
        if label[s] >= 0:
            continue
        starts.append(s)
        label[s] = s
        k, j = 0, succ[s]
        while j != s:
            k += 1
            label[j] = s
            rank[j] = k
            j = succ[j]
    lengths = np.bincount(np.searchsorted(np.sort(starts), label), minlength=len(starts))
    starts_sorted = np.sort(starts)
    loop_id = np.searchsorted(starts_sorted, label)
    order = np.lexsort((rank, loop_id))
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    he = boundary[order]
    verts = src[he]
    # outward perpendicular of each edge: away from its triangle's third vertex
    a, b = P[src[he]], P[dst[he]]
    third = P[F[he // 3, (he % 3 + 2) % 3]]
    perp = _rot90(b - a)
    flip = np.einsum("ij,ij->i", perp, third - a) > 0
    perp[flip] *= -1
    perp /= np.maximum(np.linalg.norm(perp, axis=1, keepdims=True), 1e-300)
    # vertex i of a loop is the start of edge i and the end of edge i-1
    prev_edge = np.concatenate([roll1(np.arange(offsets[i], offsets[i + 1]), 1) for i in range(len(lengths))])
    outward = perp + perp[prev_edge]
    norm = np.linalg.norm(outward, axis=1, keepdims=True)
    outward = np.where(norm > 1e-12, outward / np.maximum(norm, 1e-300), perp)
    return Loops(verts, offsets, outward)


def loop_neighbours(loops: Loops) -> tuple[np.ndarray, np.ndarray]:
    """Positions in ``loops.vertices`` of each contour vertex's previous and next vertex."""
    idx = np.arange(len(loops.vertices))
    start = np.repeat(loops.offsets[:-1], np.diff(loops.offsets))
    length = np.repeat(np.diff(loops.offsets), np.diff(loops.offsets))
    local = idx - start
    prev = start + (local - 1) % length
    nxt = start + (local + 1) % length
    return prev, nxt


def contour_normals(P: np.ndarray, loops: Loops, straight_deg: float = STRAIGHT_CONTOUR_DEG) -> np.ndarray:
    """The paper's contour normals ``(c, 2)``, unit, outward.

    ``n_A`` is the average of the unit vectors from A to its two contour neighbours (the
    angle bisector), flipped where it points inward (concave points); where the contour is
    within ``straight_deg`` of straight at A the bisector is ill-defined and the
    perpendicular of the chord through the neighbours is used instead.
    """
    prev, nxt = loop_neighbours(loops)
    A = P[loops.vertices]
    u1 = P[loops.vertices[prev]] - A
    u2 = P[loops.vertices[nxt]] - A
    u1 /= np.maximum(np.linalg.norm(u1, axis=1, keepdims=True), 1e-300)
    u2 /= np.maximum(np.linalg.norm(u2, axis=1, keepdims=True), 1e-300)
    n = u1 + u2
    cos = np.clip(np.einsum("ij,ij->i", u1, u2), -1, 1)
    straight = np.degrees(np.pi - np.arccos(cos)) < straight_deg
    chord = _rot90(P[loops.vertices[nxt]] - P[loops.vertices[prev]])
    n = np.where(straight[:, None], chord, n)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    inward = np.einsum("ij,ij->i", n, loops.outward) < 0
    n[inward] *= -1
    return n


def loop_areas(P: np.ndarray, loops: Loops) -> np.ndarray:
    """Signed shoelace area of each loop."""
    _, nxt = loop_neighbours(loops)
    a, b = P[loops.vertices], P[loops.vertices[nxt]]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return 0.5 * np.add.reduceat(cross, loops.offsets[:-1]) if len(loops) else np.zeros(0)


def points_in_triangles(Q: np.ndarray, P: np.ndarray, F: np.ndarray, chunk: int = 2_000_000) -> np.ndarray:
    """``(k,) bool``: query points ``Q (k, 2)`` strictly inside any triangle of ``(P, F)``."""
    inside = np.zeros(len(Q), bool)
    if len(Q) == 0 or len(F) == 0:
        return inside
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    lo = np.minimum(np.minimum(a, b), c)
    hi = np.maximum(np.maximum(a, b), c)
    step = max(1, chunk // len(F))
    for s in range(0, len(Q), step):
        q = Q[s : s + step, None, :]
        box = ((q >= lo) & (q <= hi)).all(-1)
        qi, ti = np.nonzero(box)
        if len(qi) == 0:
            continue
        qq = Q[s + qi]

        def side(u, v):
            return (v[:, 0] - u[:, 0]) * (qq[:, 1] - u[:, 1]) - (v[:, 1] - u[:, 1]) * (qq[:, 0] - u[:, 0])

        s1, s2, s3 = side(a[ti], b[ti]), side(b[ti], c[ti]), side(c[ti], a[ti])
        hit = ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))
        inside[s + qi[hit]] = True
    return inside


def folded(U: np.ndarray, F: np.ndarray, rest_area: np.ndarray, eps_area: float) -> np.ndarray:
    """``(f,) bool``: triangles turned over with respect to the rest mesh.

    Only strict reversals count: a triangle edge-on at rest or squeezed edge-on (|area| at
    most ``eps_area``, e.g. three contour vertices placed on one straight stroke segment)
    has no orientation to lose.
    """
    a = signed_areas_2d(U, F)
    return (np.abs(rest_area) > eps_area) & (np.abs(a) > eps_area) & (np.sign(a) != np.sign(rest_area))


def count_folds(U: np.ndarray, F: np.ndarray, rest_area: np.ndarray, eps_area: float) -> int:
    """Number of :func:`folded` triangles."""
    return int(folded(U, F, rest_area, eps_area).sum())
