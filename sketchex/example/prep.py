"""What the pipeline's stages share: the work done once per mesh (:class:`MeshPrep`) and
once per view (:class:`ViewPrep`, its two :class:`Side` s), and one stroke's job
(:class:`StrokeJob`: the validated stroke, its name, the options, the stage clock)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..mesh import TetMesh
from .improved.outline import Outline
from .improved.planar import PictureMap
from .improved.repair import FULL, Effort, Repair
from .options import Options
from .paper.interior import MassSpring
from .shared.arap2d import Arap2D
from .shared.contour import Loops
from .stop import Stop


@dataclass
class MeshPrep:
    """Work that depends only on the mesh (and the method): the paper's interior factorization."""

    mesh: TetMesh
    interior: MassSpring | None
    seconds: float
    active: np.ndarray  # (n,) bool, vertices some tet uses (the others are carried unchanged)


@dataclass(frozen=True)
class Side:
    """One side (front or back) of the projected surface."""

    name: str
    F: np.ndarray  # (f, 3) surface triangles of this side
    loops: Loops
    normals: np.ndarray  # (c, 2) paper contour normals, aligned with loops.vertices
    arap: Arap2D | None  # paper method: this side's own factorization


@dataclass
class ViewPrep:
    """Work that depends only on the mesh and the view, shared by all strokes drawn in it."""

    name: str
    camera: Camera
    P: np.ndarray  # (n, 2) window coordinates of every vertex
    depth: np.ndarray  # (n,) view-space depth
    F: np.ndarray  # (f, 3) surface
    front: Side
    back: Side
    outline: Outline | None = None  # improved: the visible outline
    picture: PictureMap | None = None  # improved: its region, meshed and factored
    repair: Repair | None = None  # improved: what the repair of this view needs
    notes: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)
    coarser: dict = field(default_factory=dict)  # improved: planar node count -> this view with a coarser picture mesh (on first need)

    @property
    def handles(self) -> np.ndarray:
        """Vertices fitted to the stroke: the outline's (improved) or every contour vertex (paper)."""
        if self.picture is not None:
            return np.flatnonzero(self.picture.pinned)
        return np.unique(np.concatenate([self.front.loops.vertices, self.back.loops.vertices]))


class Timer:
    """Seconds per stage: ``tick(stage)`` adds the time since the last tick to ``sec[stage]``;
    with a ``stop`` that is set, a tick raises :class:`~sketchex.example.stop.Stopped` (so a
    stroke stops between any two stages; the stages that loop look at ``stop`` themselves)."""

    def __init__(self, sec: dict, stop: Stop | None = None):
        self.sec, self.t, self.stop = sec, time.perf_counter(), stop

    def __call__(self, stage: str) -> None:
        now = time.perf_counter()
        self.sec[stage] = self.sec.get(stage, 0.0) + now - self.t
        self.t = now
        if self.stop is not None:
            self.stop.check()


@dataclass(frozen=True)
class StrokeJob:
    """One stroke to make an example of: ``S (s, 2)`` validated and closed, in the view's
    pixels; ``tick(stage)`` times the stages into ``tick.sec``; with ``evaluate`` the example
    is measured and checked; ``effort``: how hard the improved method's repair tries
    (:class:`~sketchex.example.improved.repair.Effort`)."""

    S: np.ndarray
    name: str
    options: Options
    tick: "Timer"  # its stop, if any, is the stroke's
    evaluate: bool = True
    effort: Effort = FULL

    @property
    def sec(self) -> dict:
        return self.tick.sec
