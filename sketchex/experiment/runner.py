"""Runs an experiment: examples from strokes (and the simulation), then writes the run
folder through :mod:`.run_folder` (whole or not at all; an existing run only with ``force``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import shapely

from ..example import pipeline
from ..example.post.multiview import combine_views
from ..example.results import Example, Stage
from ..example.shared.stroke import StrokeError, close_stroke
from ..mesh import TetMesh, load_points
from ..sim.colliders import SPHERE, signed_distance
from ..sim.fem_simulator import make_simulator
from ..sim.scene import make_scene
from ..tolerances import STROKE_MAX_PX, STROKE_MIN_PX
from ..warmup import warm_up
from . import run_folder
from .cache import ExampleCache, example_key, mesh_digest
from .load import rest_mesh
from .run_folder import MeshFigures, MultiViewFigures, RunMetrics, SimulationFigures, SimulationFrames, StrokeFigures, ViewFigures
from .schema import DeformationSpec, Experiment, Source

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]  # (task, done, total)


class RunError(ValueError):
    """A run that cannot start or finish, with a one-line reason."""


class CheckError(RunError):
    """Examples that fail their own checks: one line per failed stroke (or failed view of a
    multi-view example) in ``lines``; ``examples`` and ``multiview``: every example made, to report."""

    def __init__(self, lines: list[str], kept: Path | None = None, examples: dict | None = None, multiview: dict | None = None):
        self.lines, self.kept, self.examples, self.multiview = lines, kept, examples or {}, multiview or {}
        super().__init__("\n".join(lines))


def failure_lines(exp: Experiment, failures: dict[str, list[str]]) -> list[str]:
    """What failed its checks, naming the file and the stroke or example: one line per stroke,
    one per failed check of a multi-view example (each names its view)."""
    strokes = {s.name: i for i, s in enumerate(exp.strokes)}
    multi = {e.name: i for i, e in enumerate(exp.examples)}
    out = []
    for n, why in failures.items():
        if n in multi:
            out += [f"{exp.source}: examples[{multi[n]}] ({n!r}): {w}" for w in why]
        else:
            out.append(f"{exp.source}: strokes[{strokes[n]}] ({n!r}): example fails its checks: {'; '.join(why)}")
    return out


@dataclass
class RunResult:
    experiment: Experiment
    mesh: TetMesh
    mesh_prep: pipeline.MeshPrep
    views: dict[str, pipeline.ViewPrep]
    examples: dict[str, Example]
    metrics: RunMetrics
    simulation: object | None = None  # sim.results.SimResult
    simulation_examples: tuple[str, ...] = ()  # the examples the simulation ran with (its weights after the rest shape's)
    cached: frozenset = frozenset()  # strokes whose examples came from the cache
    multiview: dict = field(default_factory=dict)  # name -> example.results.MultiViewExample

    @property
    def failures(self) -> dict[str, list[str]]:
        """Strokes and multi-view examples whose examples fail their own checks, with what failed."""
        return {n: ex.failures for n, ex in (self.examples | self.multiview).items() if ex.failures}


def compute(exp: Experiment, progress: Progress | None = None, cache: ExampleCache | None = None, need_views: bool = False, keep_failed: bool = False,
            say: Callable[[str], None] | None = None, live=None) -> RunResult:
    """Everything an experiment asks for, in memory (no files written).

    With a ``cache``, examples found there are not regenerated; a view whose strokes are all
    cached is not prepared unless ``need_views`` (the recording shows its projection).
    Examples that fail their checks raise :class:`CheckError` before the simulation, unless
    ``keep_failed`` (then everything runs and the result says what failed). ``say`` is told
    of long first steps (compiling the kernels on a machine's first run).
    """
    progress = progress or (lambda *a: None)
    opts = exp.pipeline.options()
    t0 = time.perf_counter()
    progress("mesh", 0, 1)  # a surface file is tetrahedralized here (seconds, then cached)
    rest = rest_mesh(exp, say, progress)
    mesh = rest.mesh
    progress("mesh", 1, 1)
    t_load = time.perf_counter() - t0
    examples: dict[str, Example] = {}
    keys: dict[str, str] = {}
    if cache is not None and exp.strokes:
        mh = mesh_digest(mesh.V, mesh.T)
        pj = exp.pipeline.model_dump(mode="json")
        for s in exp.strokes:
            view = exp.view(s.view).model_dump(mode="json")
            view.pop("name")  # a renamed view is the same camera
            keys[s.name] = example_key(mh, view, s.points, pj)
            hit = cache.get(keys[s.name])
            if hit is not None:
                examples[s.name] = hit
    todo = [s for s in exp.strokes if s.name not in examples]
    warnings = rest.notes + preflight(exp, mesh, todo)  # a bad stroke or view is an error before any compiling or solving
    compile_seconds = None
    if todo or exp.simulation is not None:
        compile_seconds = warm_up(say)  # compiled once per machine, then loaded from disk
    mp = pipeline.prepare_mesh(mesh, opts) if todo else None
    views: dict[str, pipeline.ViewPrep] = {}
    wanted = [v for v in exp.views  # a view nobody draws in (or whose strokes are all cached) costs nothing
              if any(s.view == v.name for s in todo) or (need_views and any(s.view == v.name for s in exp.strokes))]
    for k, v in enumerate(wanted):
        progress("preparing views", k, len(wanted))
        views[v.name] = pipeline.prepare_view(mesh, v.camera(), v.name, opts)
    if wanted:
        progress("preparing views", len(wanted), len(wanted))
    total = len(exp.strokes)
    done = total - len(todo)
    for s in todo:
        progress("examples", done, total)
        i = exp.strokes.index(s)
        try:
            examples[s.name] = pipeline.make_example(mp, views[s.view], s.points, s.name, opts)
        except ValueError as exc:
            raise RunError(f"strokes[{i}] ({s.name!r}): {exc}") from None
        if cache is not None:
            cache.put(keys[s.name], examples[s.name])
        done += 1
    examples = {s.name: examples[s.name] for s in exp.strokes}  # the file's order
    progress("examples", total, total)
    multiview = _multiview(exp, mesh, examples, views, opts)
    failed = {n: ex.failures for n, ex in (examples | multiview).items() if ex.failures}
    if failed and not keep_failed:
        raise CheckError(failure_lines(exp, failed), examples=examples, multiview=multiview)
    simulation = None
    sim_names: list[str] = []
    if exp.simulation is not None:
        simulation, sim_names = _simulate(exp, mesh, examples | multiview, progress, live)
    generated = {s.name for s in todo}
    strokes = {}
    for name, ex in examples.items():
        cached = name not in generated
        state = "hit" if cached else ("miss" if cache is not None else "off")
        strokes[name] = StrokeFigures(ex.view, state, _stages(ex, cached, todo, mp), ex.seconds, ex.stats)
    mesh_figures = MeshFigures(mesh.source, mesh.n, mesh.m, int(len(mesh.surface_vertices)), int(len(mesh.interior_vertices)), int(len(mesh.F)), mesh.reoriented,
                               load_seconds=t_load, prepare_seconds=mp.seconds if mp else None, prepared=mp is not None, tetrahedralized=rest.tetrahedralized)
    metrics = RunMetrics(experiment=exp.name, status="failed" if failed else "ok", warnings=tuple(warnings), failed={n: tuple(w) for n, w in failed.items()},
                         method=opts.method, kernel_load_seconds=compile_seconds, mesh=mesh_figures,
                         views={v.name: _view_figures(v.name, views.get(v.name), exp, todo) for v in exp.views}, strokes=strokes,
                         examples={n: run_folder.typed(MultiViewFigures, ex.as_dict()) for n, ex in multiview.items()},  # its own figures, typed
                         simulation=SimulationFigures(tuple(sim_names), simulation.stats) if simulation is not None else None)
    return RunResult(exp, mesh, mp, views, examples, metrics, simulation, tuple(sim_names), cached=frozenset(examples) - generated, multiview=multiview)


def _multiview(exp: Experiment, mesh: TetMesh, examples: dict[str, Example], views: dict, opts) -> dict:
    """The multi-view examples of ``exp`` from their strokes' single-view examples; a view they
    are judged in is prepared (into ``views``) if its strokes all came from the cache."""

    if not exp.examples:
        return {}
    out = {}
    for spec in exp.examples:
        parts = []
        for n in spec.strokes:
            ex = examples[n]
            if ex.view not in views:
                views[ex.view] = pipeline.prepare_view(mesh, exp.view(ex.view).camera(), ex.view, opts)
            parts.append((views[ex.view], ex))
        try:
            out[spec.name] = combine_views(spec.name, mesh, parts, opts.min_iou, options=opts)
        except ValueError as exc:
            raise RunError(f"{exp.source}: examples[{exp.examples.index(spec)}] ({spec.name!r}): {exc}") from None
    return out


def preflight(exp: Experiment, mesh: TetMesh, strokes=None) -> list[str]:
    """Refuse what cannot make a sensible example, before any work; return warnings.

    Refused (:class:`RunError`, one line naming the file and the view or stroke): a view
    whose camera has mesh vertices at or behind its eye, or whose image holds none of the
    mesh; a stroke that is not a simple outline, spans fewer than ``STROKE_MIN_PX`` pixels
    either way, or lies wholly outside its view's image. Warned: part of the mesh or of a
    stroke outside the image. ``strokes``: those to check (default: all).
    """
    strokes = exp.strokes if strokes is None else strokes
    src = exp.source
    if exp.simulation is not None:
        scene_of(exp.simulation, mesh, src)  # a pin or handle that selects nothing: before any work
        for i, (name, source) in enumerate(exp.example_sources()):  # an example file that is not there
            if isinstance(source, str) and not exp.resolve(source).is_file():
                raise RunError(f"{src}: simulation.examples[{i}]: {source!r} is not a stroke, a multi-view example ([[examples]]) nor a file ({exp.resolve(source)} not found)")
    warnings = []
    used = np.unique(mesh.T)
    for i, v in enumerate(exp.views):
        cam = v.camera()
        where = f"{src}: views[{i}] ({v.name!r})"
        try:
            P, _ = cam.project(mesh.V[used])
        except ValueError as exc:
            raise RunError(f"{where}: {exc}") from None
        inside = (P[:, 0] >= 0) & (P[:, 0] <= cam.width) & (P[:, 1] >= 0) & (P[:, 1] <= cam.height)
        if not inside.any():
            raise RunError(f"{where}: the mesh is entirely outside the {cam.width} x {cam.height} image (it projects to x {P[:, 0].min():.0f}..{P[:, 0].max():.0f}, "
                           f"y {P[:, 1].min():.0f}..{P[:, 1].max():.0f}); move the camera")
        if not inside.all():
            warnings.append(f"{where}: {100 * (1 - inside.mean()):.0f}% of the mesh's vertices are outside the image")
    for s in strokes:
        i = exp.strokes.index(s)
        try:
            _, warned = check_stroke(s.points, exp.view(s.view).camera(), s.view)
        except ValueError as exc:
            raise RunError(f"{src}: strokes[{i}] ({s.name!r}): {exc}") from None
        warnings += [f"{src}: strokes[{i}] ({s.name!r}): {w}" for w in warned]
    return warnings


def check_stroke(points, cam, view: str) -> tuple[np.ndarray, list[str]]:
    """A stroke of view ``view`` (camera ``cam``) as a closed polygon, and warnings; a
    ``ValueError`` with the one-line reason for one that cannot make an example (not a simple
    outline, smaller than ``STROKE_MIN_PX`` either way, wholly outside the image)."""

    P = np.asarray(points, dtype=np.float64)
    far = float(np.abs(P).max()) if P.size and np.isfinite(P).all() else 0.0
    if far > STROKE_MAX_PX:
        raise StrokeError(f"the stroke reaches {far:.3g} px; keep it within {STROKE_MAX_PX:g} px of the image of view {view!r}")
    notes = []
    S = close_stroke(points, notes)
    ext = S.max(0) - S.min(0)
    if min(ext) < STROKE_MIN_PX:
        raise StrokeError(f"the stroke spans only {ext[0]:.1f} x {ext[1]:.1f} px (at least {STROKE_MIN_PX:g} px each way)")
    inside = (S[:, 0] >= 0) & (S[:, 0] <= cam.width) & (S[:, 1] >= 0) & (S[:, 1] <= cam.height)
    if not inside.any():
        if not shapely.Polygon(S).intersects(shapely.box(0, 0, cam.width, cam.height)):
            raise StrokeError(f"the stroke lies wholly outside view {view!r}'s {cam.width} x {cam.height} image")
    return S, notes + ([f"{int((~inside).sum())} of its {len(S)} points are outside the image of view {view!r}"] if not inside.all() else [])


def _view_figures(name: str, vp, exp: Experiment, todo: list) -> ViewFigures:
    ran = tuple(s.name for s in todo if s.view == name)
    m = {}
    if vp is not None:
        m.update(seconds=vp.seconds, notes=tuple(vp.notes), contour_loops=len(vp.front.loops), handles=int(len(vp.handles)))
        if vp.outline is not None:
            m.update(outline_points=int(len(vp.outline.points)), outline_junctions=vp.outline.junctions, outline_pieces=vp.outline.pieces,
                     planar_nodes=int(len(vp.picture.Q)), planar_triangles=int(len(vp.picture.T)))
    return ViewFigures(vp is not None, tuple(s.name for s in exp.strokes if s.view == name), ran, **m)


def _stages(ex, cached: bool, todo: list, mp) -> dict[str, Stage]:
    """Per stage: ran, reused (computed once per view or mesh and shared), cached or skipped."""
    names = ("projection", "contours", "arap_factorization", "fit", "arap", "unproject", "interior")
    if ex.method == "improved":
        names = ("projection", "contours", "outline", "arap_factorization", "fit", "arap", "unproject", "interior", "repair", "refit")
    if cached:
        return {k: Stage.CACHED for k in names}
    first = next(s.name for s in todo if s.view == ex.view) == ex.stroke_name
    per_view = Stage.RAN if first else Stage.REUSED
    ran = Stage.RAN
    if ex.method == "paper":
        factor = Stage.SKIPPED if mp.interior is None else (Stage.RAN if todo[0].name == ex.stroke_name else Stage.REUSED)
        return {"projection": per_view, "contours": per_view, "arap_factorization": per_view, "fit": ran, "arap": ran, "unproject": ran,
                "interior_factorization": factor, "interior": ex.stats.interior_stage}
    rep = ex.stats.repair
    return {"projection": per_view, "contours": per_view, "outline": per_view, "arap_factorization": per_view, "fit": ran, "arap": ran, "unproject": ran,
            "interior": ex.stats.interior_stage, "repair": ran if rep.tets_before + rep.triangles_before else Stage.SKIPPED,
            "refit": ran if len(ex.stats.rounds) > 1 else Stage.SKIPPED}


def _simulate(exp: Experiment, mesh: TetMesh, examples: dict, progress: Progress, live=None):
    """The simulation table of ``exp``, with the examples from strokes or files; its frames
    streamed to ``live`` (``logging_.live.LiveStream``) as they are made, if given."""

    spec = exp.simulation
    shapes, names = [], []
    for name, src in exp.example_sources():
        try:
            if isinstance(src, DeformationSpec):
                shapes.append(src.shape(mesh.V))
            else:
                shapes.append(examples[name].X if isinstance(src, Source) else load_points(exp.resolve(src), mesh.n))
        except ValueError as exc:
            raise RunError(f"{exp.source}: simulation.examples: {name}: {exc}") from None
        names.append(name)
    sim, X0, Vel = start_simulation(spec, mesh, shapes, names, exp.source)
    if live is not None:
        live.start(mesh, sim.scene.colliders, names)
    try:
        result = sim.run(spec.steps, spec.record_every, progress, spec.stop_at_rest, on_frame=live.frame if live is not None else None)
    except FloatingPointError as exc:
        raise RunError(f"simulation: {exc}") from None
    return result, names


def start_simulation(spec, mesh: TetMesh, shapes: list, names: list[str], where: str = "experiment"):
    """The simulator of the simulation table ``spec`` on ``mesh`` with the example shapes
    ``shapes`` (named ``names``), reset to its start (``spec.start``, ``offset``, initial
    velocities): ``(sim, X0, Vel)``. A bad table is a RunError naming ``where``."""

    try:
        sim = make_simulator(mesh.V, mesh.T, shapes, spec.params(), scene=scene_of(spec, mesh, where))
    except ValueError as exc:
        raise RunError(f"{where}: simulation: {exc}") from None
    start = mesh.V if spec.start == "rest" else shapes[names.index(spec.start)]
    X0 = start + np.asarray(spec.offset)
    check_start(X0, mesh, sim.scene, spec, where)
    Vel = np.tile(np.asarray(spec.initial_velocity, float), (mesh.n, 1))
    if any(spec.initial_angular_velocity):  # a spin about the start shape's centre of mass
        c = (sim.mass[:, None] * X0).sum(0) / sim.mass.sum()
        Vel += np.cross(np.asarray(spec.initial_angular_velocity, float), X0 - c)
    sim.reset(X0, Vel)
    return sim, X0, Vel


def _collider_key(spec, q: int) -> str:
    """The key of the collider table's row ``q``: the planes, the planes among the colliders,
    the floor, then the other colliders (``scene_of``, ``sim.scene.scene_for``)."""
    keys = ([f"simulation.planes[{i}]" for i in range(len(spec.planes))] + [f"simulation.colliders[{i}]" for i, c in enumerate(spec.colliders) if c.shape == "plane"]
            + (["simulation.floor_height"] if spec.floor_height is not None else []) + [f"simulation.colliders[{i}]" for i, c in enumerate(spec.colliders) if c.shape != "plane"])
    return keys[q]


def check_start(X0: np.ndarray, mesh: TetMesh, scene, spec, where: str) -> None:
    """A body that starts inside a collider, or a collider inside the body, would be slammed
    out: a RunError naming the key."""

    free = scene.handle < 0
    col = scene.colliders
    tol = 1e-9 * mesh.diagonal
    for q in range(len(col)):
        phi, _ = signed_distance(col.kind[q], col.data[q], X0[free])
        inside = phi < -tol
        if inside.any():
            raise RunError(f"{where}: {_collider_key(spec, q)}: {int(inside.sum())} vertices of the start shape are {'behind' if col.kind[q] == 0 else 'inside'} it (up to {-phi.min():.3g}); "
                           "move it or the start (simulation.offset)")
        if col.kind[q] != 0 and _contains(X0, mesh.T, col.data[q, 0:3]):
            what = "sphere" if col.kind[q] == SPHERE else "box"
            raise RunError(f"{where}: {_collider_key(spec, q)}: the {what} starts inside the body (its centre {np.round(col.data[q, 0:3], 4).tolist()} is in a tet); move it or the start")


def _contains(X: np.ndarray, T: np.ndarray, p: np.ndarray) -> bool:
    """Whether the point ``p`` lies in some tet of ``X``, ``T``."""
    A = X[T[:, 1:]] - X[T[:, :1]]  # (m, 3, 3): rows are edges
    det = np.linalg.det(A)
    ok = np.abs(det) > 0
    b = np.linalg.solve(np.swapaxes(A[ok], 1, 2), (p - X[T[ok, 0]])[:, :, None])[:, :, 0]
    return bool(((b >= 0).all(1) & (b.sum(1) <= 1)).any())


def scene_of(spec, mesh: TetMesh, where: str = "experiment"):
    """The simulation table's scene (gravity, planes, pins, handles: ``sim.scene``); pins and
    handles select vertices of the rest mesh. A selection of no vertex is a RunError naming
    ``where`` (the file) and the key."""

    handles = []
    for kind, items in (("pins", spec.pins), ("handles", spec.handles)):
        for i, sel in enumerate(items):
            try:
                verts = sel.select(mesh.V)
            except ValueError as exc:
                raise RunError(f"{where}: simulation.{kind}[{i}]: {exc}") from None
            if len(verts) == 0:
                raise RunError(f"{where}: simulation.{kind}[{i}]: selects no vertex of the mesh (its box is {np.round(mesh.V.min(0), 3).tolist()} to {np.round(mesh.V.max(0), 3).tolist()})")
            handles.append((verts, [(0.0, (0.0, 0.0, 0.0))] if kind == "pins" else sel.keyframes))
    planes = [(q.point, q.normal, q.friction, q.restitution) for q in spec.planes] + [(c.point, c.normal, c.friction, c.restitution) for c in spec.colliders
                                                                                      if c.shape == "plane"]
    try:
        return make_scene(mesh.n, spec.params().gravity_vector, planes, handles, [c.row() for c in spec.colliders if c.shape != "plane"])
    except ValueError as exc:
        raise RunError(f"{where}: simulation.colliders: {exc}") from None


def write_outputs(res: RunResult, folder: run_folder.RunWriter) -> None:
    """The run's files but the recording and FAILED, through ``folder``."""
    for name, ex in (res.examples | res.multiview).items():
        folder.example(name, ex.X, res.mesh.T)
    folder.config(res.experiment)
    folder.mesh(res.mesh.V, res.mesh.T)  # the rest mesh: the examples' and frames' tets (made from a surface file, or as read)
    if res.simulation is not None:
        folder.simulation(SimulationFrames.of(res.simulation, res.simulation_examples))
    folder.metrics(res.metrics)


def run(exp: Experiment, out, force: bool = False, progress: Progress | None = None, record: bool = True, cache: ExampleCache | None = None,
        keep_failed: bool = False, say: Callable[[str], None] | None = None, live=None) -> RunResult:
    """Compute the experiment and write the run folder ``out`` (:mod:`.run_folder`).

    Examples that fail their checks stop the run with a :class:`CheckError` (nothing is
    written), unless ``keep_failed``: then everything is written, ``metrics.json`` says
    ``"status": "failed"`` with what failed, a ``FAILED`` file lists it, and the
    :class:`CheckError` is raised after writing (``kept`` names the folder).
    """
    out = run_folder.check_target(out, force)  # before any work
    res = compute(exp, progress, cache=cache, need_views=record, keep_failed=keep_failed, say=say, live=live)
    lines = failure_lines(exp, res.failures)
    with run_folder.write_run(out, force) as folder:
        write_outputs(res, folder)
        if record:
            try:
                from logging_ import record_run  # here: rerun takes about a second to import, and only a recorded run needs it
            except ImportError:  # recording needs rerun-sdk
                log.warning("rerun-sdk not installed: no recording written")
            else:
                record_run(res, folder.recording)
        if lines:
            folder.failed(lines)
    if lines:
        raise CheckError(lines, kept=out, examples=res.examples, multiview=res.multiview)
    return res
