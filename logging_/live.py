"""A run's simulation streamed to a Rerun viewer as it is computed (``sketchex run --live``).

The body's surface, its example weights and the scene's colliders, frame by frame as the
step makes them (the compiled step hands its frames over every ``CALL_STEPS`` steps), to:

- ``viewer``: a native Rerun viewer, started as ``sketchex view`` starts it (it needs a display);
- ``web``: a web viewer on localhost (a gRPC server and the viewer's page; the process keeps
  serving after the run until Ctrl-C, so the viewer can be looked at);
- a ``rerun+http://...`` URL: a viewer or a server already running (``rerun --port N --save
  live.rrd`` writes what it receives to a file: the tests read the stream back from it).

The run folder is written as without ``--live``: the stream is a view of the run, not part of it.
"""

from __future__ import annotations

import socket
import subprocess
import time
import uuid

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .recording import _log_colliders, _normals
from .viewer import ViewerError, _env, _free_port, _rerun

TARGETS = ("viewer", "web")
WEB_PORT = 9090  # the web viewer's page (its gRPC server takes a free port)


def check_target(to: str) -> str:
    """``to`` if it names a live target (:data:`TARGETS` or a ``rerun+http(s)://`` URL), else
    a ValueError saying what ``--live`` takes."""
    if to in TARGETS or to.startswith(("rerun+http://", "rerun+https://")):
        return to
    raise ValueError(f"--live: expected viewer, web or a rerun+http:// URL, got {to!r} (give the experiment before --live)")


def _spawn_viewer(wait: float = 20.0) -> str:
    """A native Rerun viewer started (the venv's binary, as ``sketchex view`` starts it), and
    the URL it listens on; a RuntimeError with the reason when it cannot start here."""

    try:
        exe = _rerun()
    except ViewerError as exc:
        raise RuntimeError(f"--live viewer: {exc}; try --live web") from None
    port = _free_port()
    proc = subprocess.Popen([exe, "--port", str(port)], env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t = time.monotonic()
    while time.monotonic() - t < wait:
        if proc.poll() is not None:
            why = (proc.stderr.read() or "").strip().splitlines()
            raise RuntimeError(f"--live viewer: the Rerun viewer could not start here (exit {proc.returncode}{': ' + why[-1][:300] if why else ''}); try --live web")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return f"rerun+http://127.0.0.1:{port}/proxy"
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"--live viewer: the Rerun viewer did not answer within {wait:.0f} s; try --live web")


class LiveStream:
    """The stream of one run (:func:`check_target`'s ``to``); ``say`` is told where to look."""

    def __init__(self, to: str, name: str, say=print):
        self.to = check_target(to)
        self.say = say
        self.rec = rr.RecordingStream("sketchex", recording_id=str(uuid.uuid4()))
        self.url = None
        bp = rrb.Blueprint(rrb.Horizontal(rrb.Spatial3DView(origin="/world", name=f"{name}: live"), rrb.TimeSeriesView(origin="/metrics/weights", name="example weights"),
                                          column_shares=[3, 1]), collapse_panels=True)
        if to == "viewer":
            self.rec.connect_grpc(_spawn_viewer(), default_blueprint=bp)
        elif to == "web":
            grpc = self.rec.serve_grpc(default_blueprint=bp)
            rr.serve_web_viewer(web_port=WEB_PORT, open_browser=False, connect_to=grpc)
            self.url = f"http://127.0.0.1:{WEB_PORT}/?url={grpc}"
            say(f"live: {self.url}")
        else:
            self.rec.connect_grpc(to, default_blueprint=bp)
        self.frames = 0

    def start(self, mesh, colliders, names: list[str]) -> None:
        """The body's topology, its rest shape, the colliders and the weights' series names."""
        rec = self.rec
        used = np.unique(mesh.F)  # the surface only, as the recording draws it
        remap = np.full(mesh.n, -1)
        remap[used] = np.arange(len(used))
        self.used, self.F = used, remap[mesh.F]
        self.names = ["rest"] + list(names)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        rec.log("world/sim/mesh", rr.Mesh3D.from_fields(triangle_indices=self.F, albedo_factor=[120, 200, 140]), static=True)
        if colliders is not None:
            _log_colliders(rec, colliders, mesh.V.mean(0), 3 * mesh.diagonal)
        for n in self.names:
            rec.log(f"metrics/weights/{n}", rr.SeriesLines(names=n), static=True)

    def frame(self, t: float, X: np.ndarray, w: np.ndarray) -> None:
        """One frame at time ``t``: positions ``X (n, 3)``, weights ``w``."""
        rec = self.rec
        rec.set_time("frame", sequence=self.frames)
        rec.set_time("sim_time", duration=t)
        P = X[self.used]
        rec.log("world/sim/mesh", rr.Mesh3D.from_fields(vertex_positions=P.astype(np.float32), vertex_normals=_normals(P, self.F).astype(np.float32)))
        w = w if w.ndim == 1 else w.mean(0)
        for n, v in zip(self.names, w):
            rec.log(f"metrics/weights/{n}", rr.Scalars(float(v)))
        self.frames += 1

    def close(self, wait: bool = True) -> None:
        """Everything sent; with ``wait``, a web viewer served until Ctrl-C (its page reads
        from this process's server)."""
        self.rec.flush()
        if wait and self.to == "web":
            self.say(f"live: the run is done; the viewer stays at {self.url} until Ctrl-C")
            try:
                while True:
                    time.sleep(3600)
            except KeyboardInterrupt:
                pass
        self.rec.disconnect()
