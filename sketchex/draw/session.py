"""A drawing session on one experiment file: its mesh and views prepared once and kept warm,
a stroke turned into its example (with everything the page shows) in milliseconds, strokes
saved into (or deleted from) that file and no other."""

from __future__ import annotations

import itertools
import math
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..example import pipeline
from ..example.stop import Stop, Stopped
from ..experiment.edit import NoSuchBackup, NoSuchStroke, add_handle, delete_stroke, restore_backup, save_simulation, save_stroke
from ..experiment.load import rest_mesh
from ..experiment.runner import check_stroke
from ..experiment.schema import ConfigError, StrokeSpec, load_experiment
from ..mesh import unique_edges
from ..mesh.tetra import is_surface
from ..warmup import warm_up
from .errors import RequestError
from .live import GRAB_RADIUS, LiveSimulation, example_shapes
from .picture import render_png

MAX_POINTS = 2000  # a stroke with more points than this is refused (the page sends one every 4 px: a few hundred)
# how the page turns its pointer samples into a stroke (app.js strokeFrom): points every spacing_px,
# smoothing passes of neighbour averaging, corners (a turn sharper than the pipeline's corner_deg over
# corner_reach_px) kept; sent with the experiment, so that the page and the pipeline agree on corners
PAGE_STROKE = {"spacing_px": 4.0, "smoothing": 2, "corner_reach_px": 8.0}
STROKE_SECONDS = 10.0  # a stroke's example not made in this long is stopped (409); real meshes' strokes take well under 1 s


PREPARING = "compiling the kernels (the first run on a machine takes minutes, then seconds) and preparing the mesh"


def _rounded(a, digits: int = 4) -> list:
    return np.round(np.asarray(a, float), digits).tolist()


class DrawSession:
    """Everything ``sketchex draw`` serves, for the experiment file ``path``."""

    def __init__(self, path, say=None, prepare: bool = True, stroke_seconds: float = STROKE_SECONDS):
        """``say`` is told of long first steps (tetrahedralizing a surface, compiling the
        kernels on a machine's first run). With ``prepare=False`` the kernels and the mesh's
        factorisations are made later, by :meth:`prepare` (the server answers meanwhile, the
        page says it is preparing, a stroke gets a 503 until it is ready). A stroke whose
        example takes longer than ``stroke_seconds`` is stopped (409)."""
        self.path = Path(path).resolve()
        self.exp = load_experiment(self.path)  # a bad file: ConfigError, one line
        if not self.exp.views:
            raise ConfigError(f"{self.path}: no [[views]] table: the drawing page draws over a view (add one, e.g. eye = [0.0, 0.0, 5.0], target = [0.0, 0.0, 0.0])")
        self._say = say
        self.mesh = None
        self._surface_mesh = None
        # a surface file may take fTetWild a minute: with prepare=False it is meshed by prepare(),
        # behind the page; a tet mesh or a primitive is read here, so a bad one is a line at once
        surface = self.exp.mesh.path is not None and is_surface(self.exp.resolve(self.exp.mesh.path))
        if prepare or not surface:
            self._load_mesh()
        self.options = self.exp.pipeline.options()
        # a view's preparation is not for two strokes at once; strokes in other views, pictures of
        # other views, saves and reads go on meanwhile (the file has its own lock)
        self._view_locks = {v.name: threading.Lock() for v in self.exp.views}
        self._file_lock = threading.Lock()
        self._tickets = itertools.count(1)
        self._latest: dict[str, int] = {}  # view -> the ticket of the newest stroke asked for in it
        self._stops: dict[str, set[Stop]] = {v.name: set() for v in self.exp.views}  # view -> the stops of its strokes waiting or being made
        self.stroke_seconds = stroke_seconds
        self.ready = threading.Event()
        self.preparing = PREPARING
        self.failed: str | None = None
        self.mp = None
        self._views: dict[str, pipeline.ViewPrep] = {}
        self._pictures: dict[str, bytes] = {}
        self.examples: dict[str, object] = {}  # the last example made for each stroke name

        self.live = LiveSimulation(self)
        if prepare:
            self.prepare()

    def _load_mesh(self) -> None:
        """The experiment's mesh (a surface file tetrahedralized, with its notes said), and its
        surface as the page's 3D view has it."""
        rest = rest_mesh(self.exp, self._say)
        self.mesh = rest.mesh
        for note in rest.notes if self._say is not None else ():  # what meshing a surface file did
            self._say(f"warning: {note}")
        used = np.unique(self.mesh.F)
        self._surface = used
        local = np.full(self.mesh.n, -1)
        local[used] = np.arange(len(used))
        self._faces = local[self.mesh.F].tolist()

    def prepare(self) -> None:
        """Mesh a surface file not meshed yet, compile or load the kernels and prepare the mesh;
        then the session is ready (or, if that fails, says why on every request)."""

        try:
            if self.mesh is None:
                self.preparing = f"tetrahedralizing {Path(self.exp.mesh.path).name} (fTetWild: seconds to minutes, once; then cached)"
                self._load_mesh()
                self.preparing = PREPARING
            warm_up(self._say)
            self.mp = pipeline.prepare_mesh(self.mesh, self.options)
        except Exception as exc:  # shown on the page and on every request: the server keeps answering
            self.failed = f"preparing failed: {type(exc).__name__}: {exc}"
            raise
        finally:
            self.ready.set()

    def _wait_ready(self) -> None:
        if not self.ready.is_set():
            raise RequestError(503, f"still preparing: {self.preparing}; the page says when it is ready")
        if self.failed:
            raise RequestError(500, self.failed)

    @property
    def surface(self) -> np.ndarray:
        """``(s,) int``: the mesh vertices on its surface, in the order the page's 3D view has them."""
        return self._surface

    def surface_mesh(self) -> dict:
        """The surface as the page's 3D view draws it, the same for every stroke (so sent once,
        not with each): ``triangles`` (indices into ``rest``) and ``rest`` positions, the rows
        of :attr:`surface`; each stroke's ``mesh3d.example`` has its positions in that order."""
        self._wait_ready()
        if self._surface_mesh is None:
            self._surface_mesh = {"triangles": self._faces, "rest": _rounded(self.mesh.V[self._surface])}
        return self._surface_mesh

    def current_experiment(self):
        """The experiment file as saved now (a file broken meanwhile: 409)."""
        try:
            return load_experiment(self.path)
        except ConfigError as exc:
            raise RequestError(409, f"the experiment file cannot be read now: {str(exc).removeprefix(str(self.path) + ': ')}") from None

    def close(self) -> None:
        """Stop the live simulation (the server stops)."""
        self.live.close()

    # ------------------------------------------------------------------ what the page reads

    def view_names(self) -> list[str]:
        return [v.name for v in self.exp.views]

    def _spec(self, view: str):
        if view not in self.view_names():
            raise RequestError(404, f"unknown view {view!r} (views: {self.view_names()})")
        return self.exp.view(view)

    def prepared(self, view: str) -> pipeline.ViewPrep:
        """The view's preparation, made on first use and kept."""
        spec = self._spec(view)
        if view not in self._views:
            self._views[view] = pipeline.prepare_view(self.mesh, spec.camera(), view, self.options)
        return self._views[view]

    def picture(self, view: str) -> bytes:
        """The PNG to draw over (preparing the view, so the first stroke in it is warm)."""

        self._wait_ready()
        self._spec(view)
        with self._view_locks[view]:
            if view not in self._pictures:
                self._pictures[view] = render_png(self.mesh, self.prepared(view))
            return self._pictures[view]

    def describe(self) -> dict:
        """The experiment as the page needs it: its views (pixel sizes) and its strokes."""
        exp = self.current_experiment()  # as saved now; edited by hand into a broken file meanwhile: 409, nothing changed
        return {"file": self.path.name, "name": exp.name, "ready": self.ready.is_set() and not self.failed, "preparing": self.failed or self.preparing,
                "views": [{"name": v.name, "width": v.width, "height": v.height} for v in exp.views],
                "strokes": [{"name": s.name, "view": s.view, "svg": s.svg, "points": [[float(x), float(y)] for x, y in s.points]} for s in exp.strokes],
                "max_points": MAX_POINTS, "stroke": dict(PAGE_STROKE, corner_deg=exp.pipeline.options().corner_deg)}

    # ------------------------------------------------------------------ strokes

    @staticmethod
    def _check_name(name) -> str:
        if not isinstance(name, str):
            raise RequestError(400, "name must be a string")
        try:
            StrokeSpec(name=name, view="v", points=[(0, 0), (1, 0), (0, 1)])
        except Exception as exc:
            raise RequestError(400, str(exc.errors()[0]["msg"]).removeprefix("Value error, ") if hasattr(exc, "errors") else str(exc)) from None
        return name

    @staticmethod
    def _check_points(points) -> list[list[float]]:
        if not isinstance(points, list):
            raise RequestError(400, "points must be a list of [x, y] pairs")
        if len(points) > MAX_POINTS:
            raise RequestError(400, f"too many points ({len(points)} > {MAX_POINTS}; the page sends one every 4 px)")
        out = []
        for p in points:
            if not (isinstance(p, list) and len(p) == 2 and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p)):
                raise RequestError(400, "points must be a list of [x, y] pairs of numbers")
            try:
                xy = [float(p[0]), float(p[1])]
            except OverflowError:  # an integer beyond any float
                xy = [math.inf]
            if not all(map(math.isfinite, xy)):
                raise RequestError(400, "points must be finite numbers")
            out.append(xy)
        return out

    def try_stroke(self, view: str, name, points) -> dict:
        """The example of stroke ``points`` drawn in ``view``: its figures, the fitted outline,
        the relaxed 2D mesh and the 3D example's surface positions (its triangles and rest
        positions: :meth:`surface_mesh`, read once). A stroke that cannot
        make an example: ``RequestError(422)`` with the reason the CLI gives. A stroke still
        waiting for its view when a newer one is asked for in that view is not made (409): the
        newer one supersedes it. One cancelled (:meth:`cancel`) or not made within
        ``stroke_seconds`` is stopped: 409 with the reason."""
        self._wait_ready()
        name = self._check_name(name)
        points = self._check_points(points)
        spec = self._spec(view)
        try:
            S, warnings = check_stroke(points, spec.camera(), view)
        except ValueError as exc:
            raise RequestError(422, str(exc)) from None
        ticket = self._latest[view] = next(self._tickets)
        with self._stroke_stop(view) as stop, self._view_locks[view]:
            if self._latest[view] != ticket:
                raise RequestError(409, f"stroke {name!r} was superseded by a newer stroke in view {view!r} before it was made")
            vp = self.prepared(view)  # a view's first preparation is not the stroke's time
            t0 = time.perf_counter()
            stop.limit(self.stroke_seconds)
            try:
                ex = pipeline.make_example(self.mp, vp, points, name, self.options, stop=stop)
            except ValueError as exc:
                raise RequestError(422, str(exc)) from None
            except Stopped as exc:
                raise RequestError(409, f"stroke {name!r} was stopped ({exc}) after {time.perf_counter() - t0:.1f} s: no example made") from None
        seconds = time.perf_counter() - t0
        self.examples[name] = ex
        self.live.changed()  # joins the running simulation
        st = ex.stats
        cam = spec.camera()
        return {
            "name": name, "view": view, "server_ms": 1000 * seconds,
            "iou": st.iou, "min_iou": self.options.min_iou, "hausdorff_rel": st.hausdorff_rel, "folds": st.folds, "inverted_tets": st.inverted_tets,
            "failures": list(ex.failures), "warnings": warnings, "rounds": len(st.rounds),
            "stroke": _rounded(ex.stroke, 3), "fitted": _rounded(ex.fitted, 3),
            "planar": {"points": _rounded(ex.planar, 2), "edges": unique_edges(ex.planar_T).tolist()},
            "mesh3d": {"example": _rounded(ex.X[self._surface]), "eye": list(cam.eye), "target": list(cam.target), "up": list(cam.up)},
        }

    @contextmanager
    def _stroke_stop(self, view: str):
        """A stroke's :class:`Stop`, one :meth:`cancel` of ``view`` reaches while it is made or
        waits for the view (its time limit set by the caller, once the view is prepared)."""
        stop = Stop()
        self._stops[view].add(stop)
        try:
            yield stop
        finally:
            stop.close()
            self._stops[view].discard(stop)

    def cancel(self, view: str) -> dict:
        """Stop the strokes of ``view`` being made or waiting for it: each answers 409 at its
        next stage or sweep; ``cancelled``: how many there were."""
        self._spec(view)
        stops = list(self._stops[view])
        for stop in stops:
            stop.cancel("cancelled")
        return {"view": view, "cancelled": len(stops)}

    def save(self, view: str, name, points) -> dict:
        """Stroke ``name`` into the experiment file (replacing one of that name); the file's
        previous version is kept as a new backup (``edit.backups``)."""
        name = self._check_name(name)
        points = self._check_points(points)
        spec = self._spec(view)
        try:
            check_stroke(points, spec.camera(), view)
        except ValueError as exc:
            raise RequestError(422, str(exc)) from None
        with self._file_lock:
            try:
                backup = save_stroke(self.path, name, view, points)
            except ConfigError as exc:  # the file would no longer be a valid experiment (a multi-view example's two strokes in one view)
                raise RequestError(409, str(exc).split(": ", 1)[-1]) from None
        return {"saved": name, "file": self.path.name, "backup": backup.name}

    def delete(self, name) -> dict:
        name = self._check_name(name)
        with self._file_lock:
            try:
                backup = delete_stroke(self.path, name)
            except ConfigError as exc:  # none of that name: 404; one the file still needs: 409
                raise RequestError(404 if isinstance(exc, NoSuchStroke) else 409, str(exc).split(": ", 1)[-1]) from None
        self.examples.pop(name, None)
        self.live.changed()
        return {"deleted": name, "file": self.path.name, "backup": backup.name}

    def restore(self, backup) -> dict:
        """The experiment file as its backup ``backup`` (a file name of ``edit.backups``) has
        it: the page's undo and redo of a save or a delete; what the file was becomes a backup."""
        if not isinstance(backup, str):
            raise RequestError(400, "backup must be a string (a backup's file name)")
        with self._file_lock:
            try:
                made = restore_backup(self.path, backup)
            except ConfigError as exc:  # no such backup: 404; one that is no longer a valid experiment here: 409
                raise RequestError(404 if isinstance(exc, NoSuchBackup) else 409, str(exc).split(": ", 1)[-1]) from None
        self.examples.clear()
        self.live.changed()
        return {"restored": backup, "file": self.path.name, "backup": made.name}

    # ------------------------------------------------------------------ the live simulation

    def example_of(self, name: str, exp):
        """The example of the file's stroke ``name``: the one this session made last, else made
        now, within the stroke's time limit (None: it cannot be made in it, or the stroke is not
        drawn in a view)."""
        if name in self.examples:
            return self.examples[name]
        self._wait_ready()
        stroke = next((s for s in exp.strokes if s.name == name), None)
        if stroke is None or stroke.view not in self._view_locks:
            return None
        try:
            with self._stroke_stop(stroke.view) as stop, self._view_locks[stroke.view]:
                vp = self.prepared(stroke.view)
                stop.limit(self.stroke_seconds)
                ex = pipeline.make_example(self.mp, vp, [[float(x), float(y)] for x, y in stroke.points], name, self.options, stop=stop)
        except (ValueError, Stopped):
            return None
        self.examples[name] = ex
        return ex

    def sim_scene(self) -> dict:
        """What the page draws the live simulation with: the surface's triangles and rest
        positions, the collision planes (a point and a normal each), the grab radius."""

        self._wait_ready()
        sc = self.live.scene()
        return {**self.surface_mesh(), "planes": sc, "grab_radius": GRAB_RADIUS * self.mesh.diagonal,
                "views": [{"name": v.name, "eye": list(v.camera().eye), "target": list(v.camera().target), "up": list(v.camera().up)} for v in self.exp.views]}

    def live_examples(self) -> tuple[list, list[str]]:
        """``(shapes, names)`` the live simulation runs with (``live.example_shapes``)."""

        self._wait_ready()
        return example_shapes(self, self.current_experiment())

    def save_params(self) -> dict:
        """The live parameters into the file's ``[simulation]`` table (a backup kept)."""
        values = self.live.saved_values()
        if not values:
            raise RequestError(409, "no live parameter was changed: nothing to save")
        with self._file_lock:
            try:
                backup = save_simulation(self.path, values)
            except ConfigError as exc:
                raise RequestError(409, str(exc).split(": ", 1)[-1]) from None
        self.live.overrides = {}  # the file has them now
        return {"saved": sorted(values), "file": self.path.name, "backup": backup.name}

    def save_gesture(self) -> dict:
        """The last drag into the file as a keyframed handle (``[[simulation.handles]]``, a backup kept)."""
        handle = self.live.gesture_table()
        defaults = {} if self.current_experiment().simulation is not None else {"floor_height": self.live.default_floor()}
        with self._file_lock:
            try:
                backup = add_handle(self.path, handle, defaults)
            except ConfigError as exc:
                raise RequestError(409, str(exc).split(": ", 1)[-1]) from None
        self.live.gesture = None
        return {"saved": f"a handle of {len(handle['vertices'])} vertices, {len(handle['keyframes'])} keyframes", "file": self.path.name, "backup": backup.name}
