"""The paper's method taken literally (METHOD.md section 2): normal lines, two-step ARAP on
each side, un-projection at the stored depth, mass-springs for the interior. Kept runnable
for comparison; :mod:`sketchex.example.improved.method` is the default."""

from __future__ import annotations

import dataclasses

import numpy as np

from ...polygon import self_crossings
from ..prep import MeshPrep, StrokeJob, ViewPrep
from ..results import Example, ExampleStats, Stage
from ..shared.arap2d import Arap2D
from ..shared.contour import loop_areas
from ..shared.metrics import example_figures
from .fitting import normal_line_hits
from .interior import InteriorResult, MassSpring


def make_paper_example(mp: MeshPrep, vp: ViewPrep, job: StrokeJob) -> Example:
    """One stroke ``job.S`` (validated, closed) of view ``vp`` by the paper's method."""
    S, stroke_name, options, sec, tick, evaluate = job.S, job.name, job.options, job.sec, job.tick, job.evaluate
    mesh, P = mp.mesh, vp.P
    # fit (paper 2.4): each contour point of each side moves along its normal line
    cv = np.concatenate([vp.front.loops.vertices, vp.back.loops.vertices])
    cn = np.concatenate([vp.front.normals, vp.back.normals])
    lh = normal_line_hits(P[cv], cn, S)
    acc = np.zeros_like(P)  # shared vertices take the mean of their sides' hits
    cnt = np.zeros(len(P))
    np.add.at(acc, cv, lh.hits)
    np.add.at(cnt, cv, 1)
    handles = np.unique(cv)
    Q = P.copy()
    Q[handles] = acc[handles] / cnt[handles, None]
    outer = vp.front.loops.loop(int(np.argmax(np.abs(loop_areas(P, vp.front.loops)))))
    tick("fit")
    # two-step ARAP on each side (paper 2.5)
    U, U1, folds1 = P.copy(), P.copy(), 0
    for side in (vp.back, vp.front):  # front last: its interior vertices are its own
        if side.arap is None:
            continue
        r = side.arap.solve(Q, iterations=0)
        own = np.unique(side.F)
        U[own], U1[own] = r.U[own], r.U1[own]
        folds1 += r.folds_step1
    U[handles] = Q[handles]
    tick("arap")
    # back to 3D at the stored depth (paper 2.6)
    sv = mesh.surface_vertices
    Xs = mesh.V.copy()
    Xs[sv] = vp.camera.unproject(U[sv], vp.depth[sv])
    tick("unproject")
    if mp.interior is None:
        ir = InteriorResult.of(Xs, Xs, mesh.T, mesh.volumes)
    else:
        ir = mp.interior.solve(Xs, tol=options.spring_tol, max_iter=options.spring_max_iter)
    tick("interior")
    sec["total"] = sum(sec.values())
    figures, _ = example_figures(mesh, vp, U, ir.X, S if evaluate else None)
    tick("evaluate")
    stats = ExampleStats(method="paper", notes=tuple(vp.notes), contour_points=int(len(cv)), corners=0, fitted_contour_crossings=self_crossings(Q[outer]),
                         line_fallbacks=lh.fallbacks, normal_line_crossings=lh.crossings, folds_step1=int(folds1), arap_iterations=0,
                         interior="mass-spring" if mp.interior is not None else "none: no interior vertex",
                         interior_stage=Stage.RAN if mp.interior is not None else Stage.SKIPPED, interior_iterations=ir.iterations,
                         interior_residual=ir.residual, interior_converged=bool(ir.converged), **figures)
    return Example(stroke_name=stroke_name, view=vp.name, method="paper", stroke=S, contour_vertices=cv, contour_points=P[cv], contour_normals=cn,
                   line_hits=lh.hits, line_hit=lh.hit, handles=handles, fitted=Q[handles], U2d=U, U2d_step1=U1, X_surface=Xs, X_interior_init=ir.X_init,
                   X=ir.X, stats=stats, seconds=sec)


class PaperMethod:
    """The literal baseline (:mod:`sketchex.example.methods`): per mesh, the interior's
    mass-springs factored; per view, each side's ARAP factored; per stroke,
    :func:`make_paper_example`."""

    name = "paper"

    def prepare_mesh(self, mesh, active) -> MassSpring | None:
        if not len(mesh.interior_vertices):
            return None
        fixed = np.union1d(mesh.surface_vertices, np.flatnonzero(~active))  # unused vertices stay put
        return MassSpring(mesh.V, mesh.T, mesh.edges, fixed)

    def prepare_view(self, vp: ViewPrep, mesh, active, options, tick) -> ViewPrep:
        for name in ("front", "back"):
            side = getattr(vp, name)
            if len(side.F):
                setattr(vp, name, dataclasses.replace(side, arap=Arap2D(vp.P, side.F, np.unique(side.loops.vertices))))
        tick("arap_factor")
        return vp

    def make_example(self, mp, vp, job):
        return make_paper_example(mp, vp, job)
