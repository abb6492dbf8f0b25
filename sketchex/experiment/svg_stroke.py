"""Strokes from SVG files: a path or polygon by id, the file's transforms applied, in the
user units of its ``viewBox`` whatever its printed size (``sketchex snapshot --out VIEW.svg``
writes a picture whose user units are the view's pixels), straight segments kept as they
are, curves sampled every ``spacing`` pixels. Read with svgelements (a well-kept pure-Python SVG parser: transforms, units,
viewBox, every path command, shapes as paths)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import svgelements as se

SVG_SPACING_PX = 2.0  # curves of an SVG stroke are sampled every this many pixels (the view's)


class SvgStrokeError(ValueError):
    """A stroke's SVG source cannot give a closed outline (one-line message)."""


def _shapes(svg):
    return [e for e in svg.elements() if isinstance(e, se.Shape) and not isinstance(e, se.SVG)]


def svg_stroke(path, element: str | None = None, spacing: float = SVG_SPACING_PX) -> np.ndarray:
    """``(s, 2)`` points of the closed outline ``element`` (an id; None: the file's only path
    or polygon) of the SVG file ``path``."""

    path = Path(path)
    if not path.is_file():
        raise SvgStrokeError(f"{path}: SVG file not found")
    try:
        svg = se.SVG.parse(str(path), reify=True)
    except Exception as exc:  # svgelements raises whatever the XML parser raised
        raise SvgStrokeError(f"{path}: not a readable SVG ({type(exc).__name__}: {exc})") from None
    if element is None:  # the one shape drawn: not the snapshot's picture nor its silhouette
        shapes = [e for e in _shapes(svg) if not isinstance(e, se.Image) and e.id != "silhouette"]
        if len(shapes) != 1:
            ids = [e.id for e in shapes if e.id]
            raise SvgStrokeError(f"{path}: {len(shapes)} shapes, name one with element = (ids: {ids[:8]})")
        shape = shapes[0]
    else:
        shape = svg.get_element_by_id(element)
        if shape is None:
            ids = [e.id for e in _shapes(svg) if e.id]
            raise SvgStrokeError(f"{path}: no element with id {element!r} (ids: {ids[:8]})")
        if not isinstance(shape, se.Shape):
            raise SvgStrokeError(f"{path}: element {element!r} is a {type(shape).__name__}, not a path, polygon or other shape (name the shape itself)")
    p = shape if isinstance(shape, se.Path) else se.Path(shape)
    pts: list[tuple[float, float]] = []
    subpaths = 0
    for seg in p.segments():
        if isinstance(seg, se.Move):
            subpaths += 1
            if subpaths > 1:
                raise SvgStrokeError(f"{path}: element {element or shape.id!r} has several subpaths; a stroke is one closed outline")
            pts.append((seg.end.x, seg.end.y))
        elif isinstance(seg, se.Close):
            continue
        elif isinstance(seg, se.Line):
            pts.append((seg.end.x, seg.end.y))
        else:  # a curve: sampled along its length
            k = max(1, math.ceil(seg.length() / spacing))
            for t in np.arange(1, k + 1) / k:
                q = seg.point(float(t))
                pts.append((q.x, q.y))
    S = np.asarray(pts, float)
    if svg.viewbox is not None:  # from the printed size (mm, a scaled width) back to viewBox units
        inv = ~se.Matrix(svg.viewbox_transform)
        S = np.round(np.array([tuple(inv.point_in_matrix_space(se.Point(x, y))) for x, y in S], float), 9)
    if len(S) > 1 and np.allclose(S[0], S[-1]):
        S = S[:-1]  # closed by its last segment
    if len(S) < 3:
        raise SvgStrokeError(f"{path}: element {element or shape.id!r} has {len(S)} points; a stroke needs a closed outline")
    return S
