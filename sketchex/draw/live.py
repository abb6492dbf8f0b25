"""The drawing page's live simulation: one per session (so one per experiment file the server
serves), stepped in its own thread, built as ``sketchex run`` builds it from the file's
``[simulation]`` table (``runner.start_simulation``), with the examples of the strokes the
session has made (and those of the file's strokes, made when it starts).

The thread steps only while a page watches (an open event stream, ``stream``) and the page
said play (or asked for steps); it pauses when the last page goes, and ends after
``idle_stop`` seconds without one, or when the session closes. Every page on the server
watches the same simulation. A new or edited stroke's example, or new parameters, rebuild the
simulator, the positions and velocities carried over. The mouse's drag is the simulator's live
handle (``Simulator.hold``): the vertices within ``GRAB_RADIUS`` body diagonals of the one
grabbed follow the pointer's point, translated with it; the last drag can be saved into the
file as a keyframed handle (``gesture_table``).
"""

from __future__ import annotations

import base64
import json
import logging
import math
import threading
import time

import numpy as np

from ..experiment.runner import RunError, scene_of, start_simulation
from ..experiment.schema import DeformationSpec, SimulationSpec, Source
from ..mesh import load_points
from ..sim.build import EvaluationPace
from ..sim.scene import scene_for
from .errors import RequestError as LiveError

log = logging.getLogger(__name__)

FPS = 30.0  # frames a second the thread makes while it plays (more while the mouse drags: a frame after each move's step)
SEND_GAP = 0.5 / FPS  # seconds a stream leaves between two frames at least, but for one with a new drag move (sent at once)
BATCH = 0.5  # of a period: a frame's steps stop after this much wall time (the frame goes out, the rest waits)
MAX_BEHIND = 2.0  # frames: the simulation's time lags the clock by no more (a step slower than real time slows it down)
GRAB_RADIUS = 0.08  # body diagonals: the vertices the mouse's handle holds, around the one grabbed
IDLE_STOP = 10.0  # seconds without a watching page after which the thread ends
KEEPALIVE = 1.0  # seconds: a stream with no new frame says so this often (a closed page is found out)
FLOOR_BELOW = 0.02  # body diagonals: the default floor's gap under the rest shape
LIVE_PARAMS = ("youngs_modulus", "alpha", "beta", "viscosity", "damping", "gravity")  # what the page may change while it runs


def _finite(v) -> bool:
    """A JSON number that is a finite float (not a bool, not an integer past any float)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _pydantic_line(exc) -> str:
    if hasattr(exc, "errors"):
        e = exc.errors()[0]
        where = ".".join(str(x) for x in e.get("loc", ()))
        return (f"{where}: " if where else "") + str(e["msg"]).removeprefix("Value error, ")
    return str(exc)


class LiveSimulation:
    """The session's simulation (``session.live_examples()`` gives the examples it runs with)."""

    def __init__(self, session, idle_stop: float = IDLE_STOP):
        self.session = session
        self.idle_stop = idle_stop
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self.sim = None
        self.names: list[str] = []
        self.overrides: dict = {}  # live parameters set from the page (not yet in the file)
        self.playing = False
        self._pending = 0  # frames asked for by "step"
        self._owed = 0.0  # steps the clock has asked for and the thread not made yet
        self._dirty = False  # examples or parameters changed: rebuild at the next frame
        self._broken = False  # the simulator could not be built from what there is (the error says why)
        self._frame: str | None = None
        self.seq = 0
        self.watchers = 0
        self._idle_since = time.monotonic()
        self.thread: threading.Thread | None = None
        self._ending = False  # the thread has decided to end (idle): it steps no more
        self._closed = threading.Event()
        self._grab = None  # (vertices, their positions at the grab, the grabbed point there)
        self._gesture = None  # the drag under way, as keyframes (``gesture_table``)
        self.gesture = None  # the last one let go
        self.drag_seq = 0  # the last drag move asked for
        self._drag = threading.Lock()  # the drag's wishes, apart from the simulator's lock (a step under way does not hold them up)
        self._want = None  # the newest: ("hold", vertices, targets, drag_seq) or ("release", ...)
        self._applied_seq = 0  # the last drag move handed to the simulator (frames say which they include)
        self._wake = threading.Event()  # a drag move: stepped and sent at once
        self._pace = EvaluationPace()
        self._frame_drag = 0  # the drag move the frame sent includes
        self.error: str | None = None
        self.frames_made = 0

    # ------------------------------------------------------------------ what it runs

    def spec(self, overrides: dict | None = None):
        """The file's simulation table as saved now, with ``overrides`` (default: the live
        parameters) on it; a file without one: the default solver, gravity, a floor just under the body."""
        exp = self.session.current_experiment()
        table = exp.simulation.model_dump(exclude_unset=True) if exp.simulation is not None else {"floor_height": self.default_floor()}
        table["solver"] = exp.simulation.solver if exp.simulation is not None else table.get("solver", "fem")  # a live parameter never switches it
        try:
            return SimulationSpec.model_validate({**table, **(self.overrides if overrides is None else overrides)})
        except Exception as exc:  # pydantic's ValidationError: the bound it breaks, one line
            raise LiveError(400, _pydantic_line(exc)) from None

    def default_floor(self) -> float:
        V = self.session.mesh.V
        return float(V[:, 1].min() - FLOOR_BELOW * self.session.mesh.diagonal)

    def _build(self) -> None:
        """The simulator of the spec and examples now; the state carried over from the last."""
        spec = self.spec()
        shapes, names = self.session.live_examples()
        if spec.start != "rest" and spec.start not in names:
            spec = spec.model_copy(update={"start": "rest"})
        old = self.sim
        sim, _, _ = start_simulation(spec, self.session.mesh, shapes, names, self.session.path.name)
        if old is not None:  # carried over: positions, velocities, and the start and time the scene's handles move from
            sim.reset(old.state.X, old.state.Vel)
            sim._base[:] = old._base
            sim._t[0] = old.time
            if old._held is not None:
                sim.hold(old._held, old._hold_target)
        self.sim, self.names, self._dirty = sim, names, False

    def scene(self) -> list[dict]:
        """The collision planes of the simulation (built or not yet): a point and a normal each."""

        with self._cond:
            sc = self.sim.scene if self.sim is not None else None
        if sc is None:
            spec = self.spec()
            sc = scene_for(self.session.mesh.n, spec.params(), scene_of(spec, self.session.mesh, self.session.path.name))
        return [{"point": (sc.normal[i] * sc.offset[i]).tolist(), "normal": sc.normal[i].tolist()} for i in range(sc.planes)]

    def changed(self) -> None:
        """The examples changed (a stroke made, deleted, a file restored): rebuilt at the next frame."""
        with self._cond:
            self._dirty, self._broken = self.sim is not None, False
            self._cond.notify_all()

    # ------------------------------------------------------------------ the thread

    def _ensure_thread(self) -> None:
        if self._closed.is_set():
            raise LiveError(503, "the server is stopping")
        if self.thread is None or not self.thread.is_alive() or self._ending:
            # idle from now (not from the session's start or the last page's going: a thread just
            # started for a button pressed before the page's stream opens must wait for it)
            self._idle_since, self._ending = time.monotonic(), False
            self.thread = threading.Thread(target=self._loop, name="sketchex-live-sim", daemon=True)
            self.thread.start()

    def _loop(self) -> None:
        period = 1.0 / FPS
        clock = None  # the wall-clock time the simulation's time has caught up with (None: not playing)
        last_pub = 0.0
        while True:
            self._wake.clear()  # a drag move from here on wakes the wait below
            with self._cond:
                while not self._closed.is_set() and (self.watchers == 0 or not (self.playing or self._pending or self._dirty or (self.sim is None and not self._broken))):
                    clock = None
                    if self.watchers == 0 and time.monotonic() - self._idle_since > self.idle_stop:
                        self.playing, self._ending = False, True  # a page arriving now starts another thread
                        return
                    self._cond.wait(0.1)
                if self._closed.is_set():
                    return
                try:
                    built = self.sim is None or self._dirty
                    if built:
                        self._build()
                    moved = self._apply_drag()
                    sim, now, n, frame = self.sim, time.perf_counter(), 0, self._pending and not self.playing
                    if self.playing:
                        dt = sim.p.dt
                        self._owed = 1.0 if clock is None else min(self._owed + (now - clock) / dt, MAX_BEHIND * period / dt)
                        clock = now
                        # a frame's steps when they are due; a drag move at once (one step ahead of the clock at most)
                        n = int(self._owed) if self._owed >= 1 else (1 if moved and self._owed > -1 else 0)
                    elif frame:  # "step": one frame's steps
                        n, self._pending, clock = max(1, round(period / sim.p.dt)), self._pending - 1, None
                except (RunError, LiveError, FloatingPointError, ValueError) as exc:
                    self._failed(exc)
                    continue
            try:  # the steps without the lock: the page's requests and the streams go on meanwhile
                stepped = self._steps(sim, n, playing=not frame)
            except (FloatingPointError, ValueError) as exc:
                with self._cond:
                    self._failed(exc)
                continue
            with self._cond:
                if self.sim is sim:  # not reset meanwhile
                    if stepped:
                        self._record_drag(sim)
                    if self.playing:
                        self._owed -= stepped
                    self.frames_made += stepped > 0
                    if stepped or built or not self.playing:
                        self.error = None
                        self._publish()
                        last_pub = now
                # the next frame a period after the last, and not before a step is owed; a drag move at once
                owed_in = (1.0 - self._owed) * sim.p.dt if self.playing else 0.0
                wait = max(last_pub + period - time.perf_counter(), owed_in)
            if self._want is None:
                self._wake.wait(timeout=max(0.0, wait))

    def _failed(self, exc) -> None:
        """The simulator could not be built or stepped: paused, the error shown (the lock held)."""
        self.error, self.playing, self._pending = str(exc).split("\n")[0], False, 0
        self._broken, self._dirty = self.sim is None, False  # not tried again until something changes
        self._publish()
        self._cond.wait(0.5)

    def _steps(self, sim, n: int, playing: bool = True) -> int:
        """Up to ``n`` steps of ``sim``, one call at a time; ``playing``: stops early after
        the step in which a new drag move arrived (the frame goes out now, the move is applied
        at once) or after ``BATCH`` of a period (slow steps: a frame a step, the simulation
        slower than the clock)."""
        done, t0 = 0, time.perf_counter()
        while done < n:
            self._advance(sim, 1)
            done += 1
            if playing and (self._want is not None or time.perf_counter() - t0 > BATCH / FPS):
                break
        return done

    def _advance(self, sim, n: int) -> None:
        """``n`` steps of ``sim``: fem's compiled step in the build that is faster now
        (``sim.build.EvaluationPace``) when it is large enough for threads; shape matching paces itself."""
        if not (getattr(sim, "solver", None) == "fem" and sim.fast and (sim.threaded or self._pace.now is not None)):
            sim.advance(n)
            return
        on = self._pace.build(sim.threaded)
        if sim.threaded != on:
            sim.use_threads(on)
        e0, t = sim.evaluations, time.perf_counter()
        sim.advance(n)
        self._pace.record(on, time.perf_counter() - t, sim.evaluations - e0)

    def _publish(self) -> None:
        """The frame pages are sent: the surface's positions (float32, base64) and the weights."""
        sim = self.sim
        X = sim.state.X[self.session.surface].astype(np.float32) if sim is not None else None
        ok = X is not None and bool(np.isfinite(X).all())
        if X is not None and not ok:
            self.error, self.playing = "the simulation diverged (reset, or soften the parameters)", False
        w = sim.state.w if sim is not None else np.ones(1)
        w = w if w.ndim == 1 else w.mean(0)
        self.seq += 1
        self._frame_drag = self._applied_seq
        self._frame = json.dumps({
            "seq": self.seq, "t": sim.time if sim is not None else 0.0, "playing": self.playing, "names": ["rest"] + self.names,
            "w": [float(x) for x in w] if np.isfinite(w).all() else [], "X": base64.b64encode(X.tobytes()).decode() if ok else None,
            "held": int(len(sim._held)) if sim is not None and sim._held is not None else 0, "drag_seq": self._applied_seq, "error": self.error,
            "params": self.params_now(),
        }, allow_nan=False)
        self._cond.notify_all()

    def params_now(self) -> dict:
        if self.sim is None:
            return {}
        p = self.sim.p
        keys = ("youngs_modulus", "viscosity") if p.solver == "fem" else ("alpha", "damping")
        return {"solver": p.solver, **{k: getattr(p, k) for k in keys}, "beta": p.beta, "gravity": -p.gravity_vector[1] if isinstance(p.gravity, (int, float)) else list(p.gravity)}

    def stream(self, write) -> None:
        """Send frames to one page through ``write(bytes)`` (an event stream) until it fails
        (the page closed) or the session closes: the newest frame at most ``FPS`` a second."""
        with self._cond:
            self._ensure_thread()
            self.watchers += 1
            self._cond.notify_all()
        try:
            last, last_drag, sent_at = -1, 0, 0.0
            while not self._closed.is_set():
                with self._cond:
                    self._cond.wait_for(lambda: self.seq != last or self._closed.is_set(), timeout=KEEPALIVE)
                    if self._closed.is_set():
                        break
                    moved = self._frame_drag != last_drag
                wait = sent_at + SEND_GAP - time.perf_counter()
                if wait > 0 and not moved:
                    time.sleep(wait)
                with self._cond:
                    frame, seq, drag = self._frame, self.seq, self._frame_drag
                if frame is not None and seq != last:
                    write(f"event: frame\ndata: {frame}\n\n".encode())
                    last, last_drag, sent_at = seq, drag, time.perf_counter()
                else:
                    write(b": still here\n\n")
        finally:
            with self._cond:
                self.watchers -= 1
                if self.watchers == 0:
                    self._idle_since = time.monotonic()
                self._cond.notify_all()

    def close(self) -> None:
        """Stop the thread and every stream (the server stops)."""
        self._closed.set()
        with self._cond:
            self._cond.notify_all()
        if self.thread is not None:
            self.thread.join(timeout=5)

    # ------------------------------------------------------------------ the page's requests

    def control(self, action) -> dict:
        if action not in ("play", "pause", "step", "reset"):
            raise LiveError(400, f"action must be play, pause, step or reset, got {action!r}")
        with self._cond:
            self._ensure_thread()
            self._broken = False
            if action == "play":
                self.playing = True
            elif action == "pause":
                self.playing = False
            elif action == "step":
                self.playing = False
                self._pending += 1
            else:
                self.playing, self._pending = False, 0
                with self._drag:
                    self._grab = self._gesture = self._want = None
                self.sim = None  # built again from the file, at its start
            self._cond.notify_all()
            return self.status()

    def status(self) -> dict:
        return {"playing": self.playing, "watchers": self.watchers, "running": self.thread is not None and self.thread.is_alive(), "seq": self.seq,
                "frames": self.frames_made, "error": self.error, "names": ["rest"] + self.names, "params": self.params_now()}

    def drag(self, action, vertex=None, point=None) -> dict:
        """``grab`` surface vertex ``vertex`` (the page's index), ``move`` the grabbed point
        to ``point`` (x, y, z), ``release``. Answered at once, without waiting for a step
        under way: the thread hands the newest wish to the simulator before its next frame."""
        sim = self.sim
        if sim is None:
            raise LiveError(409, "no simulation yet: press play (or step) first")
        with self._drag:
            if action == "grab":
                surf = self.session.surface
                if not (isinstance(vertex, int) and not isinstance(vertex, bool) and 0 <= vertex < len(surf)):
                    raise LiveError(400, f"vertex must be a surface vertex index, 0..{len(surf) - 1}")
                X = sim.state.X.copy()  # as the last frame left it (or the step under way has it: close enough to choose vertices)
                v = int(surf[vertex])
                verts = np.flatnonzero(np.linalg.norm(X - X[v], axis=1) <= GRAB_RADIUS * self.session.mesh.diagonal)
                verts = verts[(sim._scene0 if sim._scene0 is not None else sim.scene).handle[verts] < 0]
                if len(verts) == 0:
                    raise LiveError(409, "that vertex is held by the scene (a pin or handle)")
                self._grab = (verts, X[verts].copy(), X[v].copy())
                self._gesture = {"vertices": verts, "t0": sim.time, "keys": [(0.0, (0.0, 0.0, 0.0))]}
                self._want = ("hold", verts, X[verts].copy(), self.drag_seq)
                return {"held": int(len(verts)), "point": X[v].tolist()}
            if action == "move":
                if self._grab is None:
                    raise LiveError(409, "nothing grabbed")
                if not (isinstance(point, list) and len(point) == 3 and all(_finite(c) for c in point)):
                    raise LiveError(400, "point must be [x, y, z], finite numbers")
                verts, X0, p0 = self._grab
                offset = np.asarray(point, float) - p0
                self.drag_seq += 1
                self._want = ("hold", verts, X0 + offset, self.drag_seq)
                self._wake.set()
                return {"drag_seq": self.drag_seq}
            if action == "release":
                if self._grab is not None and self._gesture is not None:
                    self._record_key(sim.time, self._gesture.get("last", np.zeros(3)))
                    self.gesture = self._gesture
                self._grab = self._gesture = None
                self._want = ("release", None, None, self.drag_seq)
                self._wake.set()
                return {"released": True}
            raise LiveError(400, f"action must be grab, move or release, got {action!r}")

    def _apply_drag(self) -> bool:
        """The page's newest drag wish to the simulator (the thread's, between steps); whether there was one."""
        with self._drag:
            want, self._want = self._want, None
        if want is None or self.sim is None:
            return False
        kind, verts, targets, seq = want
        if kind == "hold":
            self.sim.hold(verts, targets)
        else:
            self.sim.release()
        self._applied_seq = seq
        return True

    def _record_drag(self, sim) -> None:
        """After a frame's steps: where the drag under way has taken the held vertices (the
        handle goes no farther in a step than keeps the tets upright, ``Simulator.hold``), so
        that the saved gesture replays the motion the body made, not the pointer's."""
        with self._drag:
            if self._grab is None or self._gesture is None or sim._held is None:
                return
            verts, X0, _ = self._grab
            self._record_key(sim.time, sim.state.X[verts[0]] - X0[0])

    def _record_key(self, t: float, offset) -> None:
        """A keyframe of the drag under way: the grabbed point's offset at simulated time
        ``t``, one per time (the newest kept)."""
        g = self._gesture
        dt = t - g["t0"]
        key = (round(dt, 6), tuple(round(float(x), 6) for x in offset))
        if key[0] <= g["keys"][-1][0]:
            if len(g["keys"]) > 1:
                g["keys"][-1] = key
        else:
            g["keys"].append(key)
        g["last"] = np.asarray(offset, float)

    def gesture_table(self) -> dict:
        """The last drag (grab to release) as a ``[[simulation.handles]]`` table: the vertices
        it held (their indices) and the grabbed point's offsets in time from the grab."""
        g = self.gesture
        if g is None or len(g["keys"]) < 2:
            raise LiveError(409, "no drag to save: drag the body in the 3D view, let go, then save it")
        return {"vertices": [int(i) for i in g["vertices"]], "keyframes": [[t, list(o)] for t, o in g["keys"]]}

    def held(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The held vertices and where the handle puts them (for tests and the bench)."""
        with self._cond:
            sim = self.sim
            if sim is None or sim._held is None:
                return None
            return sim._held.copy(), sim._base[sim._held].copy()

    def set_params(self, values) -> dict:
        """Live parameters (``LIVE_PARAMS``), validated as the file's ``[simulation]`` table
        would be; the simulator rebuilt with them, its state carried over."""
        if not isinstance(values, dict) or not values:
            raise LiveError(400, f"values must be an object of some of {list(LIVE_PARAMS)}")
        bad = sorted(set(values) - set(LIVE_PARAMS))
        if bad:
            raise LiveError(400, f"{bad[0]!r} is not a live parameter (live: {list(LIVE_PARAMS)})")
        for k, v in values.items():
            if not _finite(v):
                raise LiveError(400, f"{k} must be a finite number")
        new = {**self.overrides, **{k: float(v) for k, v in values.items()}}
        self.spec(new)  # refused here, with the schema's own bound, before anything changes
        with self._cond:
            self.overrides = new
            self._dirty, self._broken = self.sim is not None, False
            self._cond.notify_all()
        return {"params": new}

    def saved_values(self) -> dict:
        """What saving the live parameters writes into the file's ``[simulation]`` table."""
        exp = self.session.current_experiment()
        return ({} if exp.simulation is not None else {"floor_height": self.default_floor()}) | self.overrides


def example_shapes(session, exp) -> tuple[list[np.ndarray], list[str]]:
    """The live simulation's examples: the file's simulation examples (the session's example of
    a stroke where it made one, else made now; multi-view ones skipped), then every other
    stroke the session has made."""

    shapes, names = [], []
    sources = exp.example_sources() if exp.simulation is not None else [(s.name, Source.STROKE) for s in exp.strokes]
    for name, src in sources:
        if isinstance(src, DeformationSpec):
            shapes.append(src.shape(session.mesh.V))
        elif src is Source.STROKE:
            ex = session.example_of(name, exp)
            if ex is None:
                continue
            shapes.append(ex.X)
        elif src is Source.VIEWS:
            log.info("live simulation: multi-view example %s skipped", name)
            continue
        else:
            shapes.append(load_points(exp.resolve(src), session.mesh.n))
        names.append(name)
    for name, ex in sorted(session.examples.items()):
        if name not in names:
            shapes.append(ex.X)
            names.append(name)
    return shapes, names
