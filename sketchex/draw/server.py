"""``sketchex draw``: the drawing page and its JSON API, served on loopback only.

    GET  /                      the page (page.html, app.js beside this module)
    GET  /api/experiment        views (pixel sizes) and strokes of the experiment file
    GET  /api/picture?view=V    the view's picture to draw over (PNG, the view's pixel size)
    GET  /api/surface           the surface the 3D view draws (triangles, rest positions): once, not per stroke
    POST /api/try    {view, name, points}   the stroke's example: figures, fit, 2D mesh, 3D
    POST /api/cancel {view}                 stop the stroke being made in that view (it answers 409)
    POST /api/save   {view, name, points}   into the experiment file (a backup kept)
    POST /api/delete {name}                 out of it
    POST /api/restore {backup}              the file as one of its backups has it (undo, redo)
    GET  /api/sim/scene         the live simulation's surface (faces, rest positions) and planes
    GET  /api/sim/stream        its frames, as server-sent events (text/event-stream)
    POST /api/sim/control {action}          play, pause, step, reset
    POST /api/sim/grab {vertex}             the mouse's handle: the surface vertex pressed on ...
    POST /api/sim/move {point}              ... moved to this point ...
    POST /api/sim/release {}                ... and let go
    POST /api/sim/params {values}           live parameters (the schema's bounds)
    POST /api/sim/save-params {}            into the file's [simulation] table (a backup kept)
    POST /api/sim/save-gesture {}           the last drag, as a keyframed handle there

Bad requests get a 4xx and ``{"error": one line}`` and change nothing: a body that is not
JSON or is larger than ``MAX_BODY``, unknown keys (so no request can name another file),
too many points, numbers that are not finite floats, an unknown view or route; a file edited
into a broken one meanwhile is a 409 with the reason. Other web pages cannot use it: a POST
must say ``Content-Type: application/json`` (which a page of another origin cannot send
without the browser asking first, and this server never says yes), any ``Origin`` must be
this server's own, the ``Host`` must be the loopback address it listens on (no DNS
rebinding), and everything is served ``Cross-Origin-Resource-Policy: same-origin`` (no other
page can load even the picture). The page runs under a Content-Security-Policy allowing only
its own script and style files: no inline script runs, whatever text reaches it. Each request
has its own thread (a slow stroke holds up only strokes of its view) and socket timeout. The
only files ever written are the experiment file the server was started with and its backups.
"""

from __future__ import annotations

import ipaddress
import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, urlparse

from .errors import RequestError
from .session import DrawSession

HERE = Path(__file__).parent
STATIC = {"/": ("page.html", "text/html; charset=utf-8"), "/app.js": ("app.js", "text/javascript; charset=utf-8"), "/page.css": ("page.css", "text/css; charset=utf-8")}
MAX_BODY = 1 << 20  # bytes
KEYS = {"/api/try": {"view", "name", "points"}, "/api/cancel": {"view"}, "/api/save": {"view", "name", "points"}, "/api/delete": {"name"}, "/api/restore": {"backup"},
        "/api/sim/control": {"action"}, "/api/sim/grab": {"vertex"}, "/api/sim/move": {"point"}, "/api/sim/release": set(), "/api/sim/params": {"values"},
        "/api/sim/save-params": set(), "/api/sim/save-gesture": set()}
BACKLOG = 64  # connections waiting to be accepted (a browser opens several at once)
TIMEOUT = 30.0  # seconds a connection may stay silent before it is closed
HEADERS = {  # on every answer
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
    "Cross-Origin-Resource-Policy": "same-origin",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


def allowed_hosts(port: int) -> set[str]:
    """The ``Host`` headers of this server's own page: the loopback address and ``localhost``,
    with the port (and without it on port 80, where browsers leave it out)."""
    hosts = {f"127.0.0.1:{port}", f"localhost:{port}"}
    return hosts | {"127.0.0.1", "localhost"} if port == 80 else hosts


def _reject_constant(c):
    raise ValueError(f"{c} is not a number JSON allows")


def _json_body(raw: bytes, keys: set[str]) -> dict:
    try:
        data = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise RequestError(400, f"the body is not JSON ({exc})") from None
    except RecursionError:
        raise RequestError(400, "the body is not JSON this server reads (nested too deeply)") from None
    if not isinstance(data, dict):
        raise RequestError(400, "the body must be a JSON object")
    unknown = sorted(set(data) - keys)
    if unknown:
        raise RequestError(400, f"unknown key {unknown[0]!r} (expected {sorted(keys)})")
    missing = sorted(keys - set(data))
    if missing:
        raise RequestError(400, f"missing key {missing[0]!r}")
    return data


def make_handler(session: DrawSession, timeout: float = TIMEOUT):
    class Handler(BaseHTTPRequestHandler):
        server_version = "sketchex-draw"

        def setup(self):
            self.timeout = timeout  # the socket's: a silent connection does not hold its thread
            super().setup()

        default_request_version = "HTTP/1.0"  # a malformed request line is answered with headers too

        def log_message(self, fmt, *args):  # quiet: the terminal shows the address only
            pass

        def send_error(self, code, message=None, explain=None):  # the server's own refusals (a bad request line): one JSON line too
            self.close_connection = True
            self._error(code, message or self.responses.get(code, ("error",))[0])

        def end_headers(self):  # every answer, the server's own errors (a malformed request line) too
            for k, v in HEADERS.items():
                self.send_header(k, v)
            super().end_headers()

        def _send(self, status: int, body: bytes, ctype: str):
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def _json(self, status: int, obj):
            self._send(status, json.dumps(obj, allow_nan=False).encode(), "application/json")

        def _error(self, status: int, reason: str):
            self._json(status, {"error": reason})

        def _refused(self) -> str | None:
            """Why this request is not answered (None: it is): not from loopback, or not from
            this server's own page (its Host, its Origin)."""
            try:
                if not ipaddress.ip_address(self.client_address[0]).is_loopback:
                    return "this server answers on loopback only"
            except ValueError:
                return "this server answers on loopback only"
            port = self.server.server_address[1]
            hosts = allowed_hosts(port)
            if self.headers.get("Host") not in hosts:
                return f"Host {self.headers.get('Host')!r} is not this server (127.0.0.1:{port})"
            origin = self.headers.get("Origin")
            if origin is not None and origin not in {f"http://{h}" for h in hosts}:
                return f"requests from {origin!r} are refused: only this server's own page may write"
            return None

        def _answer(self, route):
            """``route(url)`` answers the request; refusals and errors as one-line JSON."""
            if (why := self._refused()) is not None:
                return self._error(403, why)
            try:
                route(urlparse(self.path))
            except RequestError as exc:
                self._error(exc.status, str(exc))
            except Exception as exc:  # a bug, not the user's: say it in one line and keep serving
                self._error(500, f"{type(exc).__name__}: {exc}")

        def _get(self, url):
            if url.path in STATIC:
                name, ctype = STATIC[url.path]
                return self._send(200, (HERE / name).read_bytes(), ctype)
            if url.path == "/favicon.ico":
                return self._send(204, b"", "image/x-icon")
            if url.path == "/api/experiment":
                return self._json(200, session.describe())
            if url.path == "/api/surface":
                return self._json(200, session.surface_mesh())
            if url.path == "/api/sim/scene":
                return self._json(200, session.sim_scene())
            if url.path == "/api/sim/stream":
                return self._stream()
            if url.path == "/api/picture":
                view = parse_qs(url.query).get("view", [None])[0]
                if view is None:
                    raise RequestError(400, "missing query parameter 'view'")
                return self._send(200, session.picture(view), "image/png")
            raise RequestError(404, f"no such page {url.path!r}")

        def _post(self, url):
            if url.path not in KEYS:
                raise RequestError(404, f"no such endpoint {url.path!r}")
            if (self.headers.get("Content-Type") or "").split(";")[0].strip().lower() != "application/json":
                raise RequestError(415, "the body must be sent as Content-Type: application/json")
            try:
                n = int(self.headers.get("Content-Length", "0"))
            except ValueError:
                raise RequestError(400, "bad Content-Length") from None
            if n < 0:
                raise RequestError(400, "bad Content-Length")
            if n > MAX_BODY:
                raise RequestError(413, f"the body is {n} bytes (at most {MAX_BODY})")
            try:
                raw = self.rfile.read(n)
            except TimeoutError:
                raise RequestError(408, f"the body ended before its Content-Length ({n} bytes)") from None
            data = _json_body(raw, KEYS[url.path])
            if url.path == "/api/try":
                return self._json(200, session.try_stroke(data["view"], data["name"], data["points"]))
            if url.path == "/api/cancel":
                return self._json(200, session.cancel(data["view"]))
            if url.path == "/api/save":
                return self._json(200, session.save(data["view"], data["name"], data["points"]))
            if url.path == "/api/restore":
                return self._json(200, session.restore(data["backup"]))
            live = session.live
            if url.path == "/api/sim/control":
                return self._json(200, live.control(data["action"]))
            if url.path == "/api/sim/grab":
                return self._json(200, live.drag("grab", vertex=data["vertex"]))
            if url.path == "/api/sim/move":
                return self._json(200, live.drag("move", point=data["point"]))
            if url.path == "/api/sim/release":
                return self._json(200, live.drag("release"))
            if url.path == "/api/sim/params":
                return self._json(200, live.set_params(data["values"]))
            if url.path == "/api/sim/save-params":
                return self._json(200, session.save_params())
            if url.path == "/api/sim/save-gesture":
                return self._json(200, session.save_gesture())
            return self._json(200, session.delete(data["name"]))

        def _stream(self):
            """The live simulation's frames to this page until it goes (or the server stops)."""
            session._wait_ready()
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.end_headers()
            self.close_connection = True

            def write(b: bytes):
                self.wfile.write(b)
                self.wfile.flush()

            try:
                session.live.stream(write)
            except OSError:  # the page closed (a broken pipe, a reset, a timeout)
                pass

        def do_GET(self):
            self._answer(self._get)

        def do_POST(self):
            self._answer(self._post)

        def _other(self, url):
            raise RequestError(405, f"{self.command} is not answered here (GET the page, POST to the API)")

        def do_HEAD(self):
            self._answer(self._other)

        do_PUT = do_DELETE = do_PATCH = do_OPTIONS = do_HEAD

    return Handler


class _Server(ThreadingHTTPServer):
    request_queue_size = BACKLOG
    daemon_threads = True


class DrawServer:
    """The server on ``127.0.0.1:port`` (0: any free port), in a background thread; a
    connection silent for ``timeout`` seconds is closed."""

    def __init__(self, session: DrawSession, port: int = 8765, timeout: float = TIMEOUT):
        self.session = session
        self.httpd = _Server(("127.0.0.1", port), make_handler(session, timeout))
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def start(self) -> "DrawServer":
        self.thread.start()
        return self

    def stop(self):
        self.session.close()  # the live simulation and its streams end
        self.httpd.shutdown()
        self.httpd.server_close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *a):
        self.stop()
