"""The drawing page's live simulation (``draw/live.py``) through the server: play, pause,
step, reset over an event stream; the mouse's handle; live parameters; its bounds (no page,
no thread; two pages, one simulation; the server stops, the thread ends)."""

import base64
import http.client
import json
import shutil
import threading
import time
import tomllib

import numpy as np
import pytest
from conftest import ROOT, TRIANGLE

from sketchex.draw.server import DrawServer
from sketchex.draw.session import DrawSession
from sketchex.experiment.edit import backups

PAPER = ROOT / "experiments" / "paper_sphere_triangle.toml"


class Stream:
    """An open ``GET /api/sim/stream``: its frames, read in a thread, as they come."""

    def __init__(self, server, headers=None):
        host, port = server.httpd.server_address[:2]
        self.conn = http.client.HTTPConnection(host, port, timeout=30)
        self.conn.request("GET", "/api/sim/stream", headers=headers or {})
        self.resp = self.conn.getresponse()
        self.frames: list[dict] = []
        if self.resp.status == 200:
            threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        data = None
        try:
            for line in self.resp:
                line = line.decode().rstrip("\n")
                if line.startswith("data: "):
                    data = json.loads(line[6:])
                elif line == "" and data is not None:
                    self.frames.append(data)
                    data = None
        except (OSError, ValueError):
            pass

    def wait(self, pred, timeout=60.0) -> dict:
        t = time.monotonic() + timeout
        while time.monotonic() < t:
            if self.frames and pred(self.frames[-1]):
                return self.frames[-1]
            time.sleep(0.02)
        raise AssertionError(f"no frame as asked in {timeout} s (last: {self.frames[-1] if self.frames else None})")

    def close(self):
        self.resp.close()
        self.conn.close()


def X_of(frame) -> np.ndarray:
    return np.frombuffer(base64.b64decode(frame["X"]), np.float32).reshape(-1, 3)


def post(server, path, body):
    host, port = server.httpd.server_address[:2]
    c = http.client.HTTPConnection(host, port, timeout=60)
    c.request("POST", path, json.dumps(body), {"Content-Type": "application/json"})
    r = c.getresponse()
    return r.status, json.loads(r.read())


@pytest.fixture
def served(tmp_path):
    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp)
    session.live.idle_stop = 1.0
    server = DrawServer(session, port=0).start()
    yield server, session, exp
    server.stop()


def test_play_pause_step_reset_over_the_stream(served):
    server, session, _ = served
    s = Stream(server)
    assert s.resp.getheader("Content-Type") == "text/event-stream" and "script-src 'self'" in s.resp.getheader("Content-Security-Policy")
    first = s.wait(lambda f: f["X"] is not None)
    X0 = X_of(first)
    assert X0.shape == (len(session.surface), 3) and first["names"] == ["rest", "triangle"] and len(first["w"]) == 2
    np.testing.assert_allclose(X0, session.mesh.V[session.surface] + [0.0, 0.8, 0.0], atol=1e-6)  # the file's start: offset 0.8 up
    assert post(server, "/api/sim/control", {"action": "play"})[0] == 200
    f = s.wait(lambda f: f["t"] > 0.3)
    assert X_of(f)[:, 1].mean() < X0[:, 1].mean() - 0.2  # falling
    post(server, "/api/sim/control", {"action": "pause"})
    time.sleep(0.3)
    t = s.frames[-1]["t"]
    time.sleep(0.4)
    assert s.frames[-1]["t"] == t  # paused
    post(server, "/api/sim/control", {"action": "step"})
    f = s.wait(lambda f: f["t"] > t)
    assert f["t"] == pytest.approx(t + 10 / 300)  # one frame: 1/30 s in steps of 1/300
    post(server, "/api/sim/control", {"action": "reset"})
    f = s.wait(lambda f: f["t"] == 0.0)
    np.testing.assert_allclose(X_of(f), X0, atol=1e-6)
    assert post(server, "/api/sim/control", {"action": "fly"}) == (400, {"error": "action must be play, pause, step or reset, got 'fly'"})
    s.close()


def test_frames_are_refused_to_other_hosts_and_origins(served):
    server, _, _ = served
    for headers in ({"Host": "evil.example:80"}, {"Origin": "http://evil.example"}):
        s = Stream(server, headers)
        assert s.resp.status == 403 and "error" in json.loads(s.resp.read())
        s.close()


def test_no_page_no_stepping_and_the_thread_ends(served):
    server, session, _ = served
    live = session.live
    s = Stream(server)
    post(server, "/api/sim/control", {"action": "play"})
    s.wait(lambda f: f["t"] > 0.1)
    s.close()  # the page goes
    time.sleep(0.5)
    made = live.frames_made
    time.sleep(0.5)
    assert live.frames_made == made and live.watchers == 0  # paused without a page
    live.thread.join(timeout=5)
    assert not live.thread.is_alive()  # ended after idle_stop
    # a page again: the same simulation, from where it was
    s = Stream(server)
    f = s.wait(lambda f: f["X"] is not None)
    assert f["t"] > 0.1 and live.thread.is_alive()
    s.close()


def test_play_pressed_before_the_page_watches_plays_once_it_does(served):
    # the page presses play as its stream opens: the play may come first, long after the session
    # was made (longer than idle_stop); the thread it starts must not end at once and forget it
    server, session, _ = served
    time.sleep(session.live.idle_stop + 0.3)
    assert post(server, "/api/sim/control", {"action": "play"})[0] == 200
    time.sleep(0.3)
    s = Stream(server)
    s.wait(lambda f: f["t"] > 0.1, timeout=20)
    s.close()


def test_two_pages_watch_one_simulation_and_the_server_stop_ends_it(served):
    server, session, _ = served
    a, b = Stream(server), Stream(server)
    post(server, "/api/sim/control", {"action": "play"})
    fa = a.wait(lambda f: f["t"] > 0.2)
    fb = b.wait(lambda f: f["seq"] >= fa["seq"])
    same = next(f for f in b.frames if f["seq"] == fa["seq"]) if any(f["seq"] == fa["seq"] for f in b.frames) else None
    if same is not None:  # frames are dropped when a page is slow, never different
        np.testing.assert_array_equal(X_of(same), X_of(fa))
    assert fb["t"] >= fa["t"] and session.live.watchers == 2
    thread = session.live.thread
    server.stop()
    thread.join(timeout=5)
    assert not thread.is_alive()
    a.close()
    b.close()


def test_a_new_stroke_joins_the_running_simulation(served):
    server, session, _ = served
    s = Stream(server)
    post(server, "/api/sim/control", {"action": "play"})
    before = s.wait(lambda f: f["t"] > 0.2)
    status, _ = post(server, "/api/try", {"view": "front", "name": "again", "points": [[x + 5, y] for x, y in TRIANGLE]})
    assert status == 200
    f = s.wait(lambda f: f["names"] == ["rest", "triangle", "again"])
    assert f["t"] > before["t"] and len(f["w"]) == 3  # not restarted
    assert abs(X_of(f)[:, 1].mean() - X_of(before)[:, 1].mean()) < 0.5  # positions carried over
    s.close()


def test_the_mouse_handle_holds_the_grabbed_vertices_at_the_pointer(served):
    server, session, _ = served
    s = Stream(server)
    s.wait(lambda f: f["X"] is not None)
    post(server, "/api/sim/control", {"action": "step"})
    first = s.wait(lambda f: f["t"] > 0)
    top = int(np.argmax(X_of(first)[:, 1]))
    status, r = post(server, "/api/sim/grab", {"vertex": top})
    assert status == 200 and r["held"] >= 1
    p0 = np.array(r["point"])
    post(server, "/api/sim/control", {"action": "play"})
    for k in range(1, 6):
        post(server, "/api/sim/move", {"point": (p0 + [0.1 * k, 0.3, 0.0]).tolist()})
        time.sleep(0.05)
    f = s.wait(lambda f: f["drag_seq"] == 5 and f["held"] > 0)
    verts, targets = session.live.held()
    np.testing.assert_allclose(session.live.sim.state.X[verts], targets, atol=1e-9)  # where the handle puts them
    np.testing.assert_allclose(X_of(f)[top], p0 + [0.5, 0.3, 0.0], atol=1e-4)  # the grabbed vertex at the pointer's point
    post(server, "/api/sim/release", {})
    f = s.wait(lambda f: f["held"] == 0 and f["t"] > 0)
    later = s.wait(lambda g: g["t"] > f["t"] + 0.3)
    assert np.linalg.norm(X_of(later)[top] - (p0 + [0.5, 0.3, 0.0])) > 0.05  # let go: it falls away
    assert post(server, "/api/sim/move", {"point": [0, 0, 0]}) == (409, {"error": "nothing grabbed"})
    # the drag saved as a keyframed handle: the vertices held, the offsets in time from the grab
    status, r = post(server, "/api/sim/save-gesture", {})
    assert status == 200, r
    h = tomllib.loads(session.path.read_text())["simulation"]["handles"][-1]
    assert sorted(h["vertices"]) == sorted(verts.tolist())
    keys = h["keyframes"]
    assert keys[0] == [0.0, [0.0, 0.0, 0.0]] and all(b[0] > a[0] for a, b in zip(keys, keys[1:]))
    np.testing.assert_allclose(keys[-1][1], [0.5, 0.3, 0.0], atol=1e-6)  # where it was let go
    assert post(server, "/api/sim/save-gesture", {})[0] == 409  # saved once
    assert post(server, "/api/sim/grab", {"vertex": 10**9})[0] == 400
    assert post(server, "/api/sim/move", {"point": [0, "a", 0]})[0] in (400, 409)
    s.close()


def test_live_parameters_are_bounded_applied_and_saved(served):
    server, session, exp = served
    s = Stream(server)
    post(server, "/api/sim/control", {"action": "step"})
    s.wait(lambda f: f["t"] > 0)
    for values, msg in (({"beta": 1.5}, "beta"), ({"youngs_modulus": -1.0}, "youngs_modulus"), ({"alpha": 0.5}, "alpha is a shape_matching setting"),
                        ({"dt": 0.1}, "not a live parameter"), ({"beta": "x"}, "finite number"), ({}, "values must be")):
        status, r = post(server, "/api/sim/params", {"values": values})
        assert status == 400 and msg in r["error"] and "\n" not in r["error"], (values, r)
    assert post(server, "/api/sim/params", {"values": {"youngs_modulus": 1e6, "beta": 0.9, "gravity": 4.0}})[0] == 200
    f = s.wait(lambda f: f["params"].get("youngs_modulus") == 1e6)
    assert f["params"]["beta"] == 0.9 and f["params"]["gravity"] == 4.0 and f["t"] > 0  # not restarted
    before = len(backups(exp))
    status, r = post(server, "/api/sim/save-params", {})
    assert status == 200 and len(backups(exp)) == before + 1
    table = tomllib.loads(exp.read_text())["simulation"]
    assert table["youngs_modulus"] == 1e6 and table["beta"] == 0.9 and table["gravity"] == 4.0 and table["floor_height"] == -1.5
    assert post(server, "/api/sim/save-params", {})[0] == 409  # nothing new to save
    s.close()


def test_a_file_without_a_simulation_table_falls_onto_a_floor_under_the_body(tmp_path):
    text = PAPER.read_text()
    exp = tmp_path / "exp.toml"
    exp.write_text(text[: text.index("[simulation]")])
    session = DrawSession(exp)
    server = DrawServer(session, port=0).start()
    try:
        s = Stream(server)
        first = s.wait(lambda f: f["X"] is not None)
        assert first["names"] == ["rest", "triangle"] and first["params"]["solver"] == "fem"  # the default solver, every stroke's example
        V = session.mesh.V
        floor = V[:, 1].min() - 0.02 * session.mesh.diagonal
        host, port = server.httpd.server_address[:2]
        c = http.client.HTTPConnection(host, port, timeout=60)
        c.request("GET", "/api/sim/scene")
        planes = json.loads(c.getresponse().read())["planes"]
        assert len(planes) == 1 and planes[0]["normal"] == [0.0, 1.0, 0.0] and planes[0]["point"][1] == pytest.approx(floor)
        post(server, "/api/sim/control", {"action": "play"})
        f = s.wait(lambda f: f["t"] > 1.0)
        y = X_of(f)[:, 1]
        assert y.min() < V[:, 1].min() - 0.01 * session.mesh.diagonal and y.min() > floor - 0.01  # fell, onto the floor
        s.close()
    finally:
        server.stop()
