"""Meshes the tests make themselves: pieces, an unused vertex, overlapping pieces."""

import numpy as np

from sketchex import mesh


def join(*meshes, offsets=None):
    """One tet mesh of several pieces, each moved by its offset."""
    offsets = offsets if offsets is not None else [(0.0, 0.0, 0.0)] * len(meshes)
    V, T, base = [], [], 0
    for m, off in zip(meshes, offsets):
        V.append(m.V + np.asarray(off, float))
        T.append(m.T + base)
        base += m.n
    return mesh.make_mesh(np.concatenate(V), np.concatenate(T), source="joined pieces")


def two_overlapping_spheres():
    """Two balls, one behind and beside the other: one outline on screen from the front."""
    s = mesh.sphere(3)
    return join(s, s, offsets=[(-0.45, 0.0, 0.6), (0.45, 0.1, -0.6)])


def two_apart_spheres():
    """Two balls with a gap between them on screen from the front."""
    s = mesh.sphere(3)
    return join(s, s, offsets=[(-1.2, 0.0, 0.0), (1.2, 0.0, 0.0)])


def with_unused_vertex(m):
    """``m`` with one vertex no tet uses, inserted in the middle of the vertex list."""
    k = m.n // 2
    V = np.insert(m.V, k, [5.0, 5.0, 5.0], axis=0)
    T = np.where(m.T >= k, m.T + 1, m.T)
    return mesh.make_mesh(V, T, source="with an unused vertex"), k
