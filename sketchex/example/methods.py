"""The two ways of making an example from a stroke, behind one small interface.

A :class:`Method` adds its own work to the per-mesh and per-view preparation and runs the
stroke's stages; :func:`pipeline.make_example` does the rest (the stroke's validation, the
volume post-stage, the checks). ``options.method`` names one of :data:`METHODS`.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ..mesh import TetMesh
from .improved.method import ImprovedMethod
from .options import METHOD_NAMES, Options
from .paper.interior import MassSpring
from .paper.method import PaperMethod
from .prep import MeshPrep, StrokeJob, Timer, ViewPrep
from .results import Example


class Method(Protocol):
    name: str

    def prepare_mesh(self, mesh: TetMesh, active: np.ndarray) -> MassSpring | None:
        """The method's work on the mesh alone (``active (n,) bool``: the vertices some tet
        uses); what it returns is ``MeshPrep.interior``."""

    def prepare_view(self, vp: ViewPrep, mesh: TetMesh, active: np.ndarray, options: Options, tick: Timer) -> ViewPrep:
        """``vp`` (projected, its sides' contours found) with the method's per-view work."""

    def make_example(self, mp: MeshPrep, vp: ViewPrep, job: StrokeJob) -> Example:
        """The example of ``job.S`` (validated, closed) drawn in view ``vp``."""


METHODS: dict[str, Method] = {m.name: m for m in (ImprovedMethod(), PaperMethod())}
assert tuple(METHODS) == METHOD_NAMES, "options.METHOD_NAMES names the methods here, in this order"


def method_of(options: Options) -> Method:
    return METHODS[options.method]
