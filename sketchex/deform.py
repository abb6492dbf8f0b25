"""Analytic example shapes: named deformations of the rest mesh.

An example shape need not come from a stroke or a file: bending, twisting, shearing,
tapering or scaling the rest positions gives one with exactly the mesh's vertices, so an
experiment such as Koyama's box demo runs with nothing but the project (its examples are
a bend, a twist, a shear and a shrink of the box).

Every deformation acts about the centre of the rest mesh's bounding box, along ``axis``
(the coordinate ``t`` runs over ``[-L/2, L/2]``, ``L`` the mesh's extent along it):

- ``bend``: the axis becomes a circular arc of ``angle_deg`` in the plane of ``axis`` and
  ``direction``, curving toward ``direction``; lengths along the centre line are kept.
- ``twist``: the cross-section at ``t`` turns about the axis by ``angle_deg * t / L``
  (``angle_deg`` from one end to the other).
- ``shear``: each point moves along ``direction`` by ``strain * t``.
- ``taper``: the cross-section at ``t`` scales by ``1 + taper * 2 t / L`` (ends at
  ``1 - taper`` and ``1 + taper``).
- ``scale``: coordinates scale by ``factor`` (per axis).
"""

from __future__ import annotations

import numpy as np

DEFORMATIONS = ("bend", "twist", "shear", "taper", "scale")
AXES = {"x": 0, "y": 1, "z": 2}


def _frame(V: np.ndarray, axis: str):
    a = AXES[axis]
    lo, hi = V.min(0), V.max(0)
    c = 0.5 * (lo + hi)
    L = float(hi[a] - lo[a])
    if L <= 0:
        raise ValueError(f"the mesh has no extent along {axis}")
    return a, c, L


def bend(V: np.ndarray, axis: str = "y", direction: str = "x", angle_deg: float = 90.0) -> np.ndarray:
    a, c, L = _frame(V, axis)
    b = AXES[direction]
    theta = np.radians(angle_deg)
    X = np.array(V, float, copy=True)
    if abs(theta) < 1e-12:
        return X
    R = L / theta  # radius of the centre line; the centre of curvature at +R along direction
    t = V[:, a] - c[a]
    u = V[:, b] - c[b]
    phi = t / R
    X[:, a] = c[a] + (R - u) * np.sin(phi)
    X[:, b] = c[b] + R - (R - u) * np.cos(phi)
    return X


def twist(V: np.ndarray, axis: str = "y", angle_deg: float = 90.0) -> np.ndarray:
    a, c, L = _frame(V, axis)
    p, q = [i for i in range(3) if i != a]
    phi = np.radians(angle_deg) * (V[:, a] - c[a]) / L
    X = np.array(V, float, copy=True)
    dp, dq = V[:, p] - c[p], V[:, q] - c[q]
    X[:, p] = c[p] + np.cos(phi) * dp - np.sin(phi) * dq
    X[:, q] = c[q] + np.sin(phi) * dp + np.cos(phi) * dq
    return X


def shear(V: np.ndarray, axis: str = "y", direction: str = "x", strain: float = 0.5) -> np.ndarray:
    a, c, _ = _frame(V, axis)
    X = np.array(V, float, copy=True)
    X[:, AXES[direction]] += strain * (V[:, a] - c[a])
    return X


def taper(V: np.ndarray, axis: str = "y", taper: float = 0.5) -> np.ndarray:
    a, c, L = _frame(V, axis)
    s = 1.0 + taper * 2.0 * (V[:, a] - c[a]) / L
    X = np.array(V, float, copy=True)
    for i in range(3):
        if i != a:
            X[:, i] = c[i] + s * (V[:, i] - c[i])
    return X


def scale(V: np.ndarray, factor=(1.0, 1.0, 1.0)) -> np.ndarray:
    lo, hi = V.min(0), V.max(0)
    c = 0.5 * (lo + hi)
    return c + (np.asarray(V, float) - c) * np.asarray(factor, float)


def deform(V: np.ndarray, deformation: str, **params) -> np.ndarray:
    """``V (n, 3)`` deformed by the named deformation (see the module docstring)."""
    if deformation not in DEFORMATIONS:
        raise ValueError(f"unknown deformation {deformation!r} (one of {', '.join(DEFORMATIONS)})")
    return globals()[deformation](np.asarray(V, float), **params)
