"""Colliders as one table of shapes, each with a signed distance (Warp's ``collide.py`` is the
model): a row is a shape kind, its parameters, and its friction and restitution. The body
stays where every collider's signed distance is >= 0.

Kinds (``KINDS``; the parameters in ``data``, 8 numbers a row):

- ``plane``: unit normal ``n`` (0:3), offset ``c`` (3): ``phi = n . x - c`` (the allowed side is
  the one the normal points to; a floor is the plane y = height);
- ``sphere``: centre (0:3), radius (3): ``phi = |x - centre| - radius`` (an obstacle);
- ``box``: centre (0:3), half extents (3:6), axis-aligned: the distance to the box outside it,
  minus the depth inside (an obstacle).

A new shape is one function here (:func:`signed_distance`'s branch, numpy) and its compiled twin
(``_fem_kernels._sdf``), tested against each other. Every collider is drawn in the recording.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("plane", "sphere", "box")
PLANE, SPHERE, BOX = range(3)
DATA = 8  # parameters a row holds
MAX_COLLIDERS = 62  # the compiled step keeps the colliders holding a point as bits of an int64


@dataclass(frozen=True)
class Colliders:
    """``kind (P,) int64``, ``data (P, 8) float``, ``friction (P,)`` (Coulomb coefficient),
    ``restitution (P,)`` (fraction of the normal speed kept at an impact)."""

    kind: np.ndarray
    data: np.ndarray
    friction: np.ndarray
    restitution: np.ndarray

    def __len__(self) -> int:
        return len(self.kind)

    def names(self) -> list[str]:
        return [KINDS[k] for k in self.kind]


def make_colliders(rows=()) -> Colliders:
    """``rows``: ``(kind, params, friction, restitution)`` with ``params`` by kind: plane
    ``(point, normal)``, sphere ``(centre, radius)``, box ``(centre, half_extents)``."""
    rows = list(rows)
    if len(rows) > MAX_COLLIDERS:
        raise ValueError(f"{len(rows)} colliders: at most {MAX_COLLIDERS}")
    kind, data, fr, rs = [], [], [], []
    for name, params, friction, restitution in rows:
        d = np.zeros(DATA)
        if name == "plane":
            point, normal = (np.asarray(a, float).reshape(3) for a in params)
            big = float(np.abs(normal).max())
            if not (big > 0 and np.isfinite(big)):
                raise ValueError("a plane's normal must be finite and not zero")
            nn = normal / big
            nn = nn / np.linalg.norm(nn)
            d[0:3], d[3] = nn, nn @ point
        elif name == "sphere":
            centre, radius = params
            if not float(radius) > 0:
                raise ValueError(f"a sphere's radius must be > 0, got {radius}")
            d[0:3], d[3] = np.asarray(centre, float).reshape(3), float(radius)
        elif name == "box":
            centre, half = (np.asarray(a, float).reshape(3) for a in params)
            if not (half > 0).all():
                raise ValueError(f"a box's half extents must be > 0, got {half.tolist()}")
            d[0:3], d[3:6] = centre, half
        else:
            raise ValueError(f"unknown collider shape {name!r} (one of {', '.join(KINDS)})")
        kind.append(KINDS.index(name))
        data.append(d)
        fr.append(float(friction))
        rs.append(float(restitution))
    return Colliders(np.asarray(kind, np.int64), np.asarray(data, float).reshape(-1, DATA), np.asarray(fr, float), np.asarray(rs, float))


def signed_distance(kind: int, data: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(phi (n,), normal (n, 3))``: the signed distance of points ``X (n, 3)`` to one collider
    (``kind``, ``data (8,)``: a row of the table), positive on the allowed side, and the unit
    direction in which it grows fastest (where the body is pushed)."""
    X = np.asarray(X, float)
    if kind == PLANE:
        nn = data[0:3]
        return X @ nn - data[3], np.broadcast_to(nn, X.shape).copy()
    if kind == SPHERE:
        r = X - data[0:3]
        dist = np.sqrt((r**2).sum(1))
        safe = np.where(dist > 0, dist, 1.0)
        nrm = np.where(dist[:, None] > 0, r / safe[:, None], np.array([0.0, 1.0, 0.0]))
        return dist - data[3], nrm
    if kind == BOX:
        r = X - data[0:3]
        q = np.abs(r) - data[3:6]
        outside = np.maximum(q, 0.0)
        out_len = np.sqrt((outside**2).sum(1))
        inside = np.minimum(q.max(1), 0.0)
        phi = out_len + inside
        # outside: along the offset from the nearest box point; inside: out through the nearest face
        face = np.argmax(q, axis=1)
        n_in = np.zeros_like(r)
        n_in[np.arange(len(r)), face] = np.where(r[np.arange(len(r)), face] >= 0, 1.0, -1.0)
        safe = np.where(out_len > 0, out_len, 1.0)
        n_out = np.sign(r) * outside / safe[:, None]
        return phi, np.where((out_len > 0)[:, None], n_out, n_in)
    raise ValueError(f"unknown collider kind {kind}")


def project(X: np.ndarray, col: Colliders, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``X`` with every ``free`` point behind a collider moved out onto it, collider by
    collider in table order, and ``(n,)`` the last collider each point touched (-1: none)."""
    X = X.copy()
    touched = np.full(len(X), -1, np.int64)
    for q in range(len(col)):
        phi, nrm = signed_distance(col.kind[q], col.data[q], X)
        inside = free & (phi < 0)
        X[inside] -= phi[inside, None] * nrm[inside]
        touched[inside] = q
    return X, touched


def min_distance(X: np.ndarray, col: Colliders) -> np.ndarray:
    """``(n,)``: each point's smallest signed distance over the table (inf without colliders)."""
    out = np.full(len(X), np.inf)
    for q in range(len(col)):
        out = np.minimum(out, signed_distance(col.kind[q], col.data[q], X)[0])
    return out
