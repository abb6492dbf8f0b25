"""The picture of a view to draw over: the surface as the view's camera sees it, shaded, with
its contour lines and its visible outline, at the view's own pixel size (PNG), and the same
as an SVG whose paths a drawing program can trace over (``sketchex snapshot``)."""

from __future__ import annotations

import base64
import io
from xml.sax.saxutils import escape, quoteattr

import numpy as np

SURFACE_RGB = np.array([0.80, 0.82, 0.86])  # lit surface, front-facing
BACK_RGB = np.array([0.62, 0.60, 0.66])  # back-facing (seen through nothing: only where nothing is in front)
CONTOUR_RGB = "#5a6474"
OUTLINE_RGB = "#1b1f27"


def _shades(mesh, vp) -> tuple[np.ndarray, np.ndarray]:
    """Triangles far to near and their colours: Lambert shading by the view direction."""
    Xv = vp.camera.to_view(mesh.V)
    F = vp.F
    n = np.cross(Xv[F[:, 1]] - Xv[F[:, 0]], Xv[F[:, 2]] - Xv[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    centre = Xv[F].mean(axis=1)
    ray = -centre if vp.camera.projection == "perspective" else np.tile([0.0, 0.0, 1.0], (len(F), 1))
    ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-300)
    facing = np.einsum("ij,ij->i", n, ray)
    light = 0.35 + 0.65 * np.abs(facing)
    rgb = np.where((facing >= 0)[:, None], SURFACE_RGB, BACK_RGB) * light[:, None]
    order = np.argsort(-vp.depth[F].mean(axis=1), kind="stable")  # far first: the near ones paint over
    return order, np.clip(rgb, 0, 1)


def render_png(mesh, vp, strokes: dict | None = None) -> bytes:
    """The view ``vp`` of ``mesh`` as a PNG of exactly the camera's ``width x height`` pixels:
    the shaded surface, its contour lines (thin) and its visible outline (thick); ``strokes``
    ``{name: (s, 2) points}`` drawn over it in red."""
    import matplotlib  # here: 0.1-0.25 s to import, and only the picture needs it (the page answers before)

    matplotlib.use("Agg")
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.figure import Figure

    w, h = vp.camera.width, vp.camera.height
    fig = Figure(figsize=(w / 100, h / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.axis("off")
    fig.patch.set_facecolor("white")
    order, rgb = _shades(mesh, vp)
    P = vp.P
    ax.add_collection(PolyCollection(P[vp.F[order]], facecolors=rgb[order], edgecolors=rgb[order], linewidths=0.3, antialiased=True))
    segs = []
    for side in (vp.front, vp.back):
        for i in range(len(side.loops)):
            L = P[side.loops.loop(i)]
            segs += [np.vstack([L, L[:1]])]
    ax.add_collection(LineCollection(segs, colors=CONTOUR_RGB, linewidths=0.6, alpha=0.8))
    if vp.outline is not None:
        B = vp.outline.points
        ax.plot(*np.vstack([B, B[:1]]).T, color=OUTLINE_RGB, lw=1.6)
    for S in (strokes or {}).values():
        S = np.asarray(S, float)
        ax.plot(*np.vstack([S, S[:1]]).T, color="#d62728", lw=1.5)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def _path(points: np.ndarray) -> str:
    return "M " + " L ".join(f"{x:.3f} {y:.3f}" for x, y in points) + " Z"


def render_svg(mesh, vp, strokes: dict | None = None) -> str:
    """An SVG of the view's pixel size, in pixel units (``viewBox 0 0 width height``, so a
    path drawn over it is a stroke in the view's pixels): the PNG picture as background, the
    visible outline as ``<path id="silhouette">``, each stroke as ``<path id=NAME>``."""
    w, h = vp.camera.width, vp.camera.height
    png = base64.b64encode(render_png(mesh, vp)).decode()
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:xlink="http://www.w3.org/1999/xlink" width="{w}" height="{h}" viewBox="0 0 {w} {h}">',
             f'  <title>view {escape(vp.name)}: draw a closed path over it; strokes.svg / strokes.element name it in the experiment</title>',
             f'  <image id="picture" x="0" y="0" width="{w}" height="{h}" xlink:href="data:image/png;base64,{png}"/>']
    if vp.outline is not None:
        parts.append(f'  <path id="silhouette" d="{_path(vp.outline.points)}" fill="none" stroke="#1b1f27" stroke-width="1.5"/>')
    for name, S in (strokes or {}).items():
        parts.append(f'  <path id={quoteattr(name)} d="{_path(np.asarray(S, float))}" fill="none" stroke="#d62728" stroke-width="1.5"/>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"
