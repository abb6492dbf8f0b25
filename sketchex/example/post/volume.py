"""The example's volume: measured for every example, kept on request.

The paper keeps each surface vertex's depth, so a stroke that squashes the outline squashes
the volume with it (its conclusion names this as open). ``pipeline.volume = "preserve"``
gives the volume back along the one direction the stroke says nothing about: depth along the
view rays. Every vertex keeps its screen position (so the silhouette in the stroke's view is
exactly the same, and so is its IoU) and its depth is scaled about the example's mean depth,

    d_i' = d_mean + s (d_i - d_mean),

with the one factor ``s`` that makes the total volume the rest volume (linear in ``s`` for an
orthographic view, found by the secant method for a perspective one). A uniform scale keeps
every tet's orientation (exactly in an orthographic view) and multiplies its volume by about
``s``: tets the stroke squashed come back toward their rest volume together.
"""

from __future__ import annotations

import numpy as np

from ...mesh import signed_volumes

VOLUME_RTOL = 1e-6  # the total volume is matched to this (relative)
MAX_SECANT = 30


def volume_figures(X: np.ndarray, mesh) -> dict:
    """Rest and example volume, their ratio, and the smallest and largest tet volume ratio."""
    rest = mesh.volumes
    vol = signed_volumes(X, mesh.T)
    ratio = vol / rest
    return {"rest_volume": float(rest.sum()), "example_volume": float(vol.sum()), "volume_ratio": float(vol.sum() / rest.sum()),
            "tet_volume_ratio_min": float(ratio.min()), "tet_volume_ratio_max": float(ratio.max())}


def preserve_volume(X: np.ndarray, mesh, camera, active: np.ndarray) -> tuple[np.ndarray, float]:
    """``X`` with every vertex's depth scaled about the mean so the total volume is the rest
    volume, screen positions kept; the new positions and the scale ``s``. ``active``: the
    vertices some tet uses (the others are left where they are)."""
    target = float(mesh.volumes.sum())
    P, d = camera.project(X, check=False)
    dm = float(d[active].mean())

    def at(s):
        Y = camera.unproject(P, dm + s * (d - dm))
        Y[~active] = X[~active]
        return Y

    def excess(s):
        return float(signed_volumes(at(s), mesh.T).sum()) / target - 1.0

    f1 = excess(1.0)
    if abs(f1) <= VOLUME_RTOL:
        return X.copy(), 1.0
    # orthographic: the volume is s times the example's, so this is exact; perspective: a start
    s0, s1 = 1.0, 1.0 / (1.0 + f1)
    if camera.projection == "perspective":  # the scaled depths stay in front of the eye
        near = float(d[active].min())
        s1 = min(s1, 0.99 * dm / max(dm - near, 1e-300)) if near < dm else s1
    f0 = f1
    for _ in range(MAX_SECANT):
        f = excess(s1)
        if abs(f) <= VOLUME_RTOL or f == f0:
            break
        s0, s1, f0 = s1, s1 - f * (s1 - s0) / (f - f0), f
        if not s1 > 0:
            raise ValueError("pipeline.volume = 'preserve': no depth scale gives the rest volume (the example is flat or turned over)")
    return at(s1), float(s1)
