"""The example pipeline's parameters, one source: each default, bound and description is
written here once; the experiment schema's ``[pipeline]`` table is built from these fields."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

from ..settings import check_bounds, setting
from ..tolerances import CORNER_ANGLE_DEG, OUTLINE_REACH_REL, STRAIGHT_CONTOUR_DEG

MethodName = Literal["improved", "paper"]
METHOD_NAMES = get_args(MethodName)  # example.methods.METHODS holds them


@dataclass(frozen=True)
class Options:
    """How an example is made from a stroke (defaults: the improved method)."""

    method: MethodName = setting("improved", "'paper': the method of the paper taken literally")
    straight_deg: float = setting(STRAIGHT_CONTOUR_DEG, "contour normals: below this deviation from straight, use the edge perpendicular", gt=0, lt=90)
    corner_deg: float = setting(CORNER_ANGLE_DEG, "stroke vertices turning more than this are corners the contour must reach", gt=0, lt=180)
    arap_iterations: int = setting(200, "flip-safe ARAP iterations (improved: of the outline region's mesh)", ge=0)
    arap_tol: float = setting(1e-5, "ARAP iterations stop when no vertex moves more than this (of the mesh's size)", gt=0)
    spring_tol: float = setting(1e-6, "paper: mass-spring tolerance", gt=0)
    spring_max_iter: int = setting(2000, "paper: mass-spring iterations at most", ge=1)
    planar_nodes: int = setting(1500, "improved: most nodes of the outline region's mesh", ge=50, le=20000)
    outline_reach: float = setting(OUTLINE_REACH_REL, "improved: how far (fraction of the stroke's diagonal) the repair may move outline vertices, and any surface vertex beyond the stroke", ge=0, le=0.05)
    max_rounds: int = setting(5, "improved: fit rounds while the example's silhouette misses the stroke (the first fit, then nudges of the last map and re-traces of the example's own outline, in turn)", ge=1, le=10)
    volume: Literal["keep_depth", "preserve"] = setting("keep_depth", "'keep_depth': every surface vertex keeps its depth (the paper); 'preserve': depths scaled along the view rays to give the rest volume back, the silhouette unchanged")
    min_iou: float = setting(0.95, "an example whose silhouette IoU is below this fails its checks (so do non-finite positions, inverted tets and folded triangles)", ge=0, le=1)

    def __post_init__(self):
        if self.method not in METHOD_NAMES:
            raise ValueError(f"method must be one of {METHOD_NAMES}, got {self.method!r}")
        check_bounds(self)
