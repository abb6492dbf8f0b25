"""Drawing: the session behind ``sketchex draw``, its server's answers to bad requests, saving
into the experiment file, strokes from SVG files and ``sketchex snapshot``. The page itself
is tested in a real browser in ``test_draw_browser.py``."""

import json
import shutil
import urllib.error
import urllib.parse
import urllib.request

import numpy as np
import pytest
from conftest import ROOT, TRIANGLE
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sketchex.draw.server import KEYS, MAX_BODY, DrawServer
from sketchex.draw.session import MAX_POINTS, DrawSession
from sketchex.experiment.edit import backups
from sketchex.experiment.load import load_mesh
from sketchex.experiment.runner import compute
from sketchex.experiment.schema import ConfigError, load_experiment

PAPER = ROOT / "experiments" / "paper_sphere_triangle.toml"
SQUARE = [[200.0, 200.0], [400.0, 200.0], [400.0, 400.0], [200.0, 400.0]]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    folder = tmp_path_factory.mktemp("draw")
    exp = folder / "exp.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp)
    with DrawServer(session, port=0) as server:
        yield server, session, exp


def post(server, path, body, raw=False, headers=None):
    data = body if raw else json.dumps(body).encode()
    req = urllib.request.Request(server.url.rstrip("/") + path, data=data, method="POST", headers=headers or {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def get(server, path):
    try:
        with urllib.request.urlopen(server.url.rstrip("/") + path, timeout=60) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def test_the_server_answers_on_loopback_only(served):
    server, _, _ = served
    assert server.httpd.server_address[0] == "127.0.0.1"
    status, page = get(server, "/")
    assert status == 200 and b"sketchex draw" in page
    status, js = get(server, "/app.js")
    assert status == 200 and b"pointerdown" in js


def test_a_stroke_makes_its_example_with_what_the_page_shows(served):
    server, session, _ = served
    status, r = post(server, "/api/try", {"view": "front", "name": "t", "points": TRIANGLE})
    assert status == 200
    assert r["iou"] >= 0.99 and r["folds"] == 0 and r["inverted_tets"] == 0 and r["failures"] == []
    m = session.mesh
    edges = np.asarray(r["planar"]["edges"])
    assert len(r["fitted"]) > 3 and len(edges) > 10 and len(np.unique(np.sort(edges, axis=1), axis=0)) == len(edges)  # each edge once
    # the relaxed 2D mesh is a disk's triangulation: vertices - edges + triangles = 1 (Euler)
    assert len(edges) == len(session.examples["t"].planar_T) + len(np.unique(edges)) - 1
    status, surface = get(server, "/api/surface")
    surface = json.loads(surface)
    assert status == 200 and len(surface["rest"]) == len(r["mesh3d"]["example"]) == len(np.unique(m.F)) and "rest" not in r["mesh3d"]
    assert np.asarray(surface["triangles"]).max() == len(surface["rest"]) - 1
    # the same example the library makes
    ref = compute(load_experiment(PAPER)).examples["triangle"]
    np.testing.assert_allclose(session.examples["t"].X, ref.X, atol=1e-12)


def test_the_picture_is_the_view_at_its_pixel_size(served):
    from io import BytesIO

    from PIL import Image

    server, _, _ = served
    status, png = get(server, "/api/picture?view=front")
    assert status == 200
    img = np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(float)
    assert img.shape == (600, 600, 3)
    assert img.std() > 10  # the shaded surface over white
    assert (img[300, 300] < 240).any() and (img[5, 5] > 250).all()  # the sphere in the middle, white in the corner


@pytest.mark.parametrize("path, body, status, words", [
    ("/api/try", b"{not json", 400, "not JSON"),
    ("/api/try", b"[1, 2]", 400, "JSON object"),
    ("/api/try", {"view": "front", "name": "s", "points": [[float(i), 1.0] for i in range(MAX_POINTS + 1)]}, 400, "too many points"),
    ("/api/try", {"view": "side", "name": "s", "points": TRIANGLE}, 404, "unknown view"),
    ("/api/try", b'{"view": "front", "name": "s", "points": [[NaN, 1], [2, 3], [4, 5]]}', 400, "not a number"),
    ("/api/try", b'{"view": "front", "name": "s", "points": [[1e999, 1], [2, 3], [4, 5]]}', 400, "finite"),
    ("/api/try", {"view": "front", "name": "s", "points": [[1, "2"], [2, 3], [4, 5]]}, 400, "pairs of numbers"),
    ("/api/try", {"view": "front", "name": "s", "points": [[100, 100], [300, 300], [300, 100], [100, 300]]}, 422, "crosses itself"),
    ("/api/try", {"view": "front", "name": "s", "points": [[100, 100], [102, 100], [101, 102]]}, 422, "spans only"),
    ("/api/save", {"view": "front", "name": "s", "points": TRIANGLE, "path": "/tmp/elsewhere.toml"}, 400, "unknown key 'path'"),
    ("/api/save", {"view": "front", "name": "../../elsewhere", "points": TRIANGLE}, 400, "must be letters, digits"),
    ("/api/save", {"view": "front", "points": TRIANGLE}, 400, "missing key 'name'"),
    ("/api/save", {"view": "front", "name": "s", "points": [[100, 100], [300, 300], [300, 100], [100, 300]]}, 422, "crosses itself"),
    ("/api/delete", {"name": "no-such-stroke"}, 404, "no stroke named"),
    ("/api/write", {"file": "x"}, 404, "no such endpoint"),
    ("/api/try", b"[" * 100000 + b"]" * 100000, 400, "nested too deeply"),
    ("/api/try", {"view": "front", "name": "s", "points": [[1e300, 1], [2, 3e300], [4, 5]]}, 422, "keep it within"),
    ("/api/save", {"view": "front", "name": "a\u0000b", "points": TRIANGLE}, 400, "must be letters, digits"),
    ("/api/save", {"view": "front", "name": " padded ", "points": TRIANGLE}, 400, "must be letters, digits"),
    ("/api/save", {"view": "front", "name": "s" * 300, "points": TRIANGLE}, 400, "at most 64 characters"),
    ("/api/try", b'{"view": "front", "name": "s", "points": [[18446744073709551616, 1], [2, 3], [4, 5]]}', 422, "keep it within"),  # 2^64
    ("/api/try", b'{"view": "front", "name": "s", "points": [[1' + b"0" * 400 + b', 1], [2, 3], [4, 5]]}', 400, "finite"),  # beyond any float
    ("/api/try", {"view": ["front"], "name": "s", "points": TRIANGLE}, 404, "unknown view"),
    ("/api/try", {"view": "front", "name": 7, "points": TRIANGLE}, 400, "name must be a string"),
    ("/api/try", {"view": "front", "name": "s", "points": {"x": 1}}, 400, "list of [x, y] pairs"),
    ("/api/restore", {"backup": "../exp.toml"}, 404, "no backup named"),
    ("/api/restore", {"backup": 3}, 400, "must be a string"),
])
def test_bad_requests_get_a_4xx_with_one_line_and_change_nothing(served, path, body, status, words):
    server, _, exp = served
    before = exp.read_bytes()
    files = sorted(p.name for p in exp.parent.iterdir())
    got, answer = post(server, path, body, raw=isinstance(body, bytes))
    assert got == status, answer
    assert words in answer["error"] and "\n" not in answer["error"]
    assert exp.read_bytes() == before
    assert sorted(p.name for p in exp.parent.iterdir()) == files  # no backup, no stray file


@pytest.mark.parametrize("headers, status, words", [
    ({"Content-Type": "text/plain"}, 415, "application/json"),  # what a page of another origin can send without asking
    ({"Content-Type": "application/json", "Origin": "http://evil.example"}, 403, "refused"),
    ({"Content-Type": "application/json", "Origin": "http://localhost:1"}, 403, "refused"),
    ({"Content-Type": "application/json", "Host": "evil.example:80"}, 403, "is not this server"),  # DNS rebinding
    ({"Content-Type": "application/json", "Content-Length": "-5"}, 400, "Content-Length"),
])
def test_other_pages_cannot_write(served, headers, status, words):
    server, _, exp = served
    before = exp.read_bytes()
    got, answer = post(server, "/api/save", {"view": "front", "name": "pwned", "points": TRIANGLE}, headers=headers)
    assert got == status and words in answer["error"], answer
    assert exp.read_bytes() == before


def test_an_oversized_body_is_refused_unread(served):
    server, _, exp = served
    before = exp.read_bytes()
    got, answer = post(server, "/api/try", b"{}", raw=True, headers={"Content-Length": str(MAX_BODY + 1), "Content-Type": "application/json"})
    assert got == 413 and "at most" in answer["error"]
    assert exp.read_bytes() == before


def test_saving_keeps_the_file_and_run_reproduces_the_example(tmp_path):
    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    original = exp.read_text()
    session = DrawSession(exp)
    r = session.try_stroke("front", "square", SQUARE)
    assert r["failures"] == []
    saved = session.save("front", "square", SQUARE)
    assert [b.name for b in backups(exp)] == [saved["backup"]] and (tmp_path / saved["backup"]).read_text() == original
    text = exp.read_text()
    for line in original.splitlines():  # comments, order and formatting of everything else kept
        if line.strip():
            assert line in text, line
    assert text.index("[[strokes]]") < text.index('name = "square"') < text.index("# Dropped onto a floor") < text.index("[simulation]")
    run = compute(load_experiment(exp))
    assert list(run.examples) == ["triangle", "square"]
    np.testing.assert_allclose(run.examples["square"].X, session.examples["square"].X, atol=1e-12)
    # saving again replaces it; deleting it gives back the file as it was
    session.save("front", "square", [[x + 5, y] for x, y in SQUARE])
    assert exp.read_text().count('name = "square"') == 1
    session.delete("square")
    assert exp.read_text() == original


def test_saving_keeps_line_endings_and_permissions_and_refuses_what_breaks_the_file(tmp_path):
    import os
    import stat

    from sketchex.experiment.edit import delete_stroke, save_stroke

    exp = tmp_path / "exp.toml"
    exp.write_bytes(PAPER.read_text().replace("[simulation]", "[simulation]\nexamples = [\"triangle\"]").replace("\n", "\r\n").encode())
    os.chmod(exp, 0o664)
    save_stroke(exp, "sq", "front", SQUARE)
    assert stat.S_IMODE(os.stat(exp).st_mode) == 0o664
    raw = exp.read_bytes()
    assert raw.count(b"\r\n") == raw.count(b"\n")  # CRLF throughout, as it was
    with pytest.raises(ConfigError, match="used by \\[simulation\\]"):
        delete_stroke(exp, "triangle")  # its name would be read as a file
    inline = tmp_path / "inline.toml"
    inline.write_text('strokes = [{ name = "t", view = "front", points = [[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]] }]\n' + PAPER.read_text().split("[[strokes]]")[0])
    before = inline.read_bytes()
    with pytest.raises(ConfigError, match="inline array"):
        save_stroke(inline, "sq", "front", SQUARE)
    assert inline.read_bytes() == before


def test_the_page_keeps_a_multiview_example_whole(tmp_path):
    """A stroke a multi-view example uses cannot be deleted, nor redrawn in the view of its
    partner (two strokes of one example in one view): 409 with the reason, the file unchanged."""
    from sketchex.draw.errors import RequestError

    exp = tmp_path / "e.toml"
    shutil.copy(ROOT / "experiments" / "two_view_example.toml", exp)
    before = exp.read_bytes()
    s = DrawSession(exp)
    with pytest.raises(RequestError) as e:
        s.delete("low_wide")
    assert e.value.status == 409 and "used by the multi-view example 'flat_pebble'" in str(e.value)
    with pytest.raises(RequestError) as e:
        s.save("side", "low_wide", SQUARE)
    assert e.value.status == 409 and "both in view 'side'" in str(e.value)
    assert exp.read_bytes() == before and not (tmp_path / "e.toml.bak").exists()
    s.save("front", "low_wide", SQUARE)  # redrawn in its own view: fine, and the example still combines (a square front
    res = compute(load_experiment(exp), keep_failed=True)  # over a round side: they disagree, and say so)
    mv = res.multiview["flat_pebble"]
    assert mv.views == ("front", "side") and mv.inverted_tets == 0 and any("strokes disagree" in f for f in mv.failures)


def test_an_svg_in_millimetres_is_read_in_its_viewbox_units(tmp_path):
    from sketchex.experiment.svg_stroke import svg_stroke

    for size in ('width="210mm" height="210mm"', 'width="300" height="300"', ""):
        f = tmp_path / "s.svg"
        f.write_text(f'<svg xmlns="http://www.w3.org/2000/svg" {size} viewBox="0 0 600 600">'
                     '<path id="silhouette" d="M 0 0 L 10 0 L 0 10 Z"/><polygon id="a" points="250,200 400,200 300,400"/></svg>')
        np.testing.assert_allclose(svg_stroke(f, "a"), [[250, 200], [400, 200], [300, 400]], atol=1e-9)
        np.testing.assert_allclose(svg_stroke(f), [[250, 200], [400, 200], [300, 400]], atol=1e-9)  # the one shape besides a snapshot's silhouette


def test_a_stroke_from_an_svg_drawn_over_the_snapshot_is_the_typed_stroke(tmp_path):
    """``sketchex snapshot --out front.svg``, a polygon and a path (in a transformed group, as
    drawing programs write them) added over it: the same points, so the same example as the
    points typed in the TOML; a curve is sampled along its length."""
    from typer.testing import CliRunner

    from sketchex.cli import app

    svg = tmp_path / "front.svg"
    r = CliRunner().invoke(app, ["snapshot", str(PAPER), "--view", "front", "--out", str(svg)])
    assert r.exit_code == 0, r.output
    text = svg.read_text()
    assert 'id="silhouette"' in text and 'id="triangle"' in text and 'viewBox="0 0 600 600"' in text
    pts = " ".join(f"{x},{y}" for x, y in TRIANGLE)
    moved = " ".join(f"{x - 10},{y + 20}" for x, y in TRIANGLE)
    extra = (f'<polygon id="drawn" points="{pts}"/>\n<g transform="translate(10,-20)"><polygon id="moved" points="{moved}"/></g>\n'
             '<path id="curvy" d="M 200 200 C 300 150 400 250 400 350 L 200 350 Z"/>\n</svg>')
    svg.write_text(text.replace("</svg>", extra))
    exp = tmp_path / "exp.toml"
    src = PAPER.read_text()
    exp.write_text(src + '\n[[strokes]]\nname = "from_svg"\nview = "front"\nsvg = "front.svg"\nelement = "drawn"\n'
                   '\n[[strokes]]\nname = "moved"\nview = "front"\nsvg = "front.svg"\nelement = "moved"\n'
                   '\n[[strokes]]\nname = "curvy"\nview = "front"\nsvg = "front.svg"\nelement = "curvy"\nspacing_px = 5\n')
    e = load_experiment(exp)
    typed, drawn, moved_s, curvy = e.strokes[0], e.strokes[1], e.strokes[2], e.strokes[3]
    np.testing.assert_allclose(drawn.points, typed.points, atol=1e-9)
    np.testing.assert_allclose(moved_s.points, typed.points, atol=1e-9)  # the group's transform applied
    c = np.asarray(curvy.points)
    assert 40 < len(c) < 80  # the cubic (about 260 px) every 5 px, and the two straight sides' corners
    assert [200.0, 350.0] in c.tolist() and [400.0, 350.0] in c.tolist()
    run = compute(load_experiment(exp))
    np.testing.assert_allclose(run.examples["from_svg"].X, run.examples["triangle"].X, atol=1e-12)


@pytest.mark.parametrize("stroke, words", [
    ('svg = "missing.svg"', "SVG file not found"),
    ('svg = "front.svg"\nelement = "nope"', "no element with id 'nope'"),
    ('svg = "front.svg"\npoints = [[1.0, 2.0], [3.0, 4.0], [5.0, 1.0]]', "give points or svg, not both"),
    ('points = [[1.0, 2.0], [3.0, 4.0], [5.0, 1.0]]\nelement = "x"', "for a stroke read from an svg file"),
])
def test_svg_stroke_errors_are_one_line(tmp_path, stroke, words):
    (tmp_path / "front.svg").write_text('<svg xmlns="http://www.w3.org/2000/svg" width="600" height="600"><polygon id="a" points="1,1 50,1 1,50"/></svg>')
    exp = tmp_path / "exp.toml"
    exp.write_text(PAPER.read_text() + f'\n[[strokes]]\nname = "s"\nview = "front"\n{stroke}\n')
    with pytest.raises(ConfigError) as e:
        load_experiment(exp)
    assert words in str(e.value) and "\n" not in str(e.value) and "exp.toml" in str(e.value)


def test_snapshot_writes_the_view_size_and_refuses_to_overwrite(tmp_path):
    from PIL import Image
    from typer.testing import CliRunner

    from sketchex.cli import app

    out = tmp_path / "front.png"
    r = CliRunner().invoke(app, ["snapshot", str(PAPER), "--view", "front", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert Image.open(out).size == (600, 600)
    r = CliRunner().invoke(app, ["snapshot", str(PAPER), "--view", "front", "--out", str(out)])
    assert r.exit_code == 1 and "exists" in r.output
    r = CliRunner().invoke(app, ["snapshot", str(PAPER), "--view", "top", "--out", str(tmp_path / "x.png")])
    assert r.exit_code == 1 and "no view named 'top'" in r.output
    (tmp_path / "d.png").mkdir()
    for bad, words in ((tmp_path / "no" / "x.png", "does not exist"), (tmp_path / "d.png", "is a folder")):
        r = CliRunner().invoke(app, ["snapshot", str(PAPER), "--view", "front", "--out", str(bad), "--force"])
        assert r.exit_code == 1 and words in r.output and "Traceback" not in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png", "front.png"] and not any((tmp_path / "d.png").iterdir())  # nothing half-written


@pytest.mark.parametrize("path", sorted((ROOT / "experiments").glob("*.toml")), ids=lambda p: p.stem)
def test_saving_then_deleting_a_stroke_gives_every_shipped_file_back_byte_for_byte(tmp_path, path):
    from sketchex.experiment.edit import delete_stroke, save_stroke

    exp = tmp_path / path.name
    shutil.copy(path, exp)
    view = load_experiment(exp).views[0].name
    save_stroke(exp, "zz_new", view, SQUARE)
    assert load_experiment(exp).strokes[-1].name == "zz_new"
    delete_stroke(exp, "zz_new")
    assert exp.read_bytes() == path.read_bytes()


def test_the_page_answers_while_the_session_prepares(tmp_path):
    """``sketchex draw`` serves before the kernels and the mesh are ready: the page and the
    experiment answer at once (ready false, saying what it prepares), a stroke gets a 503
    saying it is still preparing; once prepared, the same stroke makes its example."""
    import time

    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp, prepare=False)
    with DrawServer(session, port=0) as server:
        t = time.perf_counter()
        status, page = get(server, "/")
        state = json.loads(get(server, "/api/experiment")[1])
        assert status == 200 and b"sketchex draw" in page and time.perf_counter() - t < 3
        assert state["ready"] is False and "compiling the kernels" in state["preparing"]
        status, r = post(server, "/api/try", {"view": "front", "name": "t", "points": TRIANGLE})
        assert status == 503 and "still preparing" in r["error"]
        session.prepare()
        assert json.loads(get(server, "/api/experiment")[1])["ready"] is True
        status, r = post(server, "/api/try", {"view": "front", "name": "t", "points": TRIANGLE})
        assert status == 200 and r["iou"] >= 0.99


def raw_request(server, data: bytes, wait: float = 10.0) -> bytes:
    """What the server answers to the bytes ``data`` on a fresh connection (to its close)."""
    import socket

    host, port = server.httpd.server_address[:2]
    with socket.create_connection((host, port), timeout=wait) as s:
        s.sendall(data)
        out = b""
        while chunk := s.recv(65536):
            out += chunk
    return out


@pytest.mark.parametrize("request_bytes", [
    b"GET / HTTP/1.1\r\nHost: {host}\r\n\r\n",
    b"GET /api/picture?view=front HTTP/1.1\r\nHost: {host}\r\n\r\n",
    b"GET /api/experiment HTTP/1.1\r\nHost: {host}\r\n\r\n",
    b"GET /nope HTTP/1.1\r\nHost: {host}\r\n\r\n",
    b"GET / HTTP/1.1\r\nHost: evil.example\r\n\r\n",
    b"PUT / HTTP/1.1\r\nHost: {host}\r\n\r\n",
    b"GET / HTTP/1.1 extra\r\n\r\n",  # the server's own 400
])
def test_everything_served_is_for_this_origin_only_and_runs_no_inline_script(served, request_bytes):
    server, _, _ = served
    host = server.url.split("/")[2].encode()
    answer = raw_request(server, request_bytes.replace(b"{host}", host))
    head = answer.split(b"\r\n\r\n")[0].decode("latin-1").lower()
    status = int(head.split()[1])
    assert status < 500, head
    assert "cross-origin-resource-policy: same-origin" in head and "x-content-type-options: nosniff" in head
    csp = next(line for line in head.splitlines() if line.startswith("content-security-policy:"))
    assert "script-src 'self';" in csp and "unsafe-inline" not in csp and "default-src 'none'" in csp


def test_the_page_has_no_inline_script_or_style():
    import re

    from sketchex.draw.server import HERE

    html = (HERE / "page.html").read_text()
    assert re.findall(r"<script(?![^>]*\bsrc=)", html) == []  # every script is a file
    assert re.findall(r"\son[a-z]+\s*=", html) == [] and " style=" not in html and "<style" not in html
    assert "innerHTML" not in (HERE / "app.js").read_text()  # data is set as text


def test_the_server_keeps_a_backlog_and_closes_silent_connections(tmp_path):
    import socket
    import subprocess
    import time

    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    with DrawServer(DrawSession(exp, prepare=False), port=0, timeout=0.5) as server:
        port = server.httpd.server_address[1]
        listening = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True).stdout.split()
        if listening:  # ss shows a listening socket's backlog as its Send-Q
            assert int(listening[2]) >= 64, listening
        assert server.httpd.request_queue_size >= 64
        t = time.perf_counter()
        with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
            assert s.recv(1) == b""  # closed by the server, not held
        assert time.perf_counter() - t < 5
        status, _ = get(server, "/api/experiment")  # and it still serves
        assert status == 200


def test_host_checks_accept_the_default_port():
    from sketchex.draw.server import allowed_hosts

    assert allowed_hosts(80) == {"127.0.0.1", "localhost", "127.0.0.1:80", "localhost:80"}
    assert allowed_hosts(8765) == {"127.0.0.1:8765", "localhost:8765"}


def test_a_server_on_port_80_answers_its_own_page(tmp_path):
    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    try:
        server = DrawServer(DrawSession(exp, prepare=False), port=80)
    except OSError as exc:
        pytest.skip(f"cannot listen on port 80 here ({exc.strerror})")
    with server:
        for host, status in ((b"127.0.0.1", 200), (b"localhost", 200), (b"127.0.0.1:80", 200), (b"127.0.0.1:81", 403)):
            answer = raw_request(server, b"GET /api/experiment HTTP/1.1\r\nHost: " + host + b"\r\n\r\n")
            assert int(answer.split()[1]) == status, (host, answer[:200])
        answer = raw_request(server, b"GET /api/experiment HTTP/1.1\r\nHost: 127.0.0.1\r\nOrigin: http://127.0.0.1\r\n\r\n")
        assert int(answer.split()[1]) == 200


def test_a_broken_file_is_a_409_with_the_reason(tmp_path):
    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    with DrawServer(DrawSession(exp), port=0) as server:
        exp.write_text(exp.read_text() + "\n[mesh2\n")
        status, body = get(server, "/api/experiment")
        assert status == 409 and "not valid TOML" in json.loads(body)["error"]
        exp.write_text(PAPER.read_text().replace('name = "front"', 'name = "fr ont"'))
        status, body = get(server, "/api/experiment")
        error = json.loads(body)["error"]
        assert status == 409 and "views[0].name" in error and "\n" not in error


def test_saves_write_a_symlinks_target_and_backups_follow_no_symlink(tmp_path, monkeypatch):
    """A symlinked experiment file stays a symlink and its target gets the stroke; a symlink
    where a backup goes is neither followed nor replaced (the backup takes another name)."""
    from datetime import datetime

    from sketchex.experiment import edit

    real = tmp_path / "real"
    real.mkdir()
    target = real / "exp.toml"
    shutil.copy(PAPER, target)
    link = tmp_path / "exp.toml"
    link.symlink_to(target)
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    now = datetime(2030, 1, 2, 3, 4, 5, 6)
    monkeypatch.setattr(edit, "datetime", type("Fixed", (), {"now": staticmethod(lambda: now)}))
    trap = real / f"exp.toml.{now:%Y%m%d-%H%M%S-%f}.bak"
    trap.symlink_to(victim)
    (real / "exp.toml.bak").symlink_to(victim)  # where the one backup used to go
    backup = edit.save_stroke(link, "sq", "front", SQUARE)
    assert link.is_symlink() and link.resolve() == target
    assert 'name = "sq"' in target.read_text() and victim.read_text() == "keep me"
    assert trap.is_symlink() and backup.parent == real and not backup.is_symlink() and backup != trap
    assert backup.read_text() == PAPER.read_text()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == [] and [p for p in real.iterdir() if p.suffix == ".tmp"] == []


def test_several_backups_are_kept_and_a_restore_undoes_a_save(tmp_path):
    from sketchex.experiment.edit import BACKUPS

    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp)
    versions = []
    for i in range(BACKUPS + 2):
        versions.append(exp.read_bytes())
        session.save("front", f"s{i}", [[x + i, y] for x, y in SQUARE])
    kept = backups(exp)
    assert len(kept) == BACKUPS and [b.read_bytes() for b in kept] == versions[-BACKUPS:]  # the newest, oldest first
    last = exp.read_bytes()
    undo = session.restore(kept[-1].name)  # the page's Undo file edit
    assert exp.read_bytes() == versions[-1] and undo["restored"] == kept[-1].name
    redo = session.restore(undo["backup"])  # and its Redo
    assert exp.read_bytes() == last and redo["restored"] == undo["backup"]
    assert len(backups(exp)) == BACKUPS
    from sketchex.draw.errors import RequestError

    with pytest.raises(RequestError) as e:
        session.restore("exp.toml")
    assert e.value.status == 404 and exp.read_bytes() == last


def test_a_slow_stroke_holds_up_only_strokes_of_its_view(tmp_path, monkeypatch):
    """While a stroke is being made in one view, the experiment, a stroke in another view and
    a save are answered; of two strokes waiting for the busy view, the newer supersedes the
    older (409, not made), and the newer is made."""
    import threading

    from sketchex.example import pipeline

    exp = tmp_path / "e.toml"
    shutil.copy(ROOT / "experiments" / "two_view_example.toml", exp)
    session = DrawSession(exp)
    started, release = threading.Event(), threading.Event()
    made = []
    real = pipeline.make_example

    def slow(mp, vp, points, name, *a, **k):
        if name == "first":
            started.set()
            release.wait(60)
        made.append(name)
        return real(mp, vp, points, name, *a, **k)

    monkeypatch.setattr(pipeline, "make_example", slow)
    with DrawServer(session, port=0) as server:
        answers = {}

        def stroke(name):
            answers[name] = post(server, "/api/try", {"view": "front", "name": name, "points": SQUARE})

        threads = [threading.Thread(target=stroke, args=("first",))]
        threads[0].start()
        assert started.wait(60)
        try:
            assert get(server, "/api/experiment")[0] == 200
            assert post(server, "/api/try", {"view": "side", "name": "other", "points": SQUARE})[0] == 200
            assert post(server, "/api/save", {"view": "front", "name": "kept", "points": SQUARE})[0] == 200
            for name in ("older", "newer"):
                asked = session._latest["front"]
                threads.append(threading.Thread(target=stroke, args=(name,)))
                threads[-1].start()
                while session._latest["front"] == asked:  # it has its ticket: it waits for the view
                    threads[-1].join(0.01)
        finally:
            release.set()
        for t in threads:
            t.join(60)
    assert answers["first"][0] == 200 and answers["newer"][0] == 200
    assert answers["older"][0] == 409 and "superseded by a newer stroke" in answers["older"][1]["error"]
    assert made == ["other", "first", "newer"]


def test_the_svg_writes_names_as_text(tmp_path):
    """A name that reaches the SVG (written past validation) is text in it, never markup."""
    import xml.etree.ElementTree as ET

    from sketchex.draw.picture import render_svg
    from sketchex.example import pipeline

    exp = load_experiment(PAPER)
    mesh = load_mesh(exp)
    hostile = '</title><script>alert(1)</script><title a="'
    vp = pipeline.prepare_view(mesh, exp.view("front").camera(), hostile, exp.pipeline.options())
    root = ET.fromstring(render_svg(mesh, vp, {'x"><script>alert(2)</script>': TRIANGLE}))
    ns = "{http://www.w3.org/2000/svg}"
    assert root.findall(f".//{ns}script") == [] and root.findall(".//script") == []
    assert hostile in root.find(f"{ns}title").text
    assert [p.get("id") for p in root.findall(f"{ns}path")] == ["silhouette", 'x"><script>alert(2)</script>']


NUMBER = (st.integers(-2**70, 2**70) | st.floats() | st.sampled_from([2**64, -2**64, 10**400, 0.5]))  # NaN, infinity, past float64, past any float
JSON = st.recursive(st.none() | st.booleans() | NUMBER | st.text(max_size=12), lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3), max_leaves=12)
POINTS = (st.lists(st.lists(NUMBER, min_size=2, max_size=2), min_size=1, max_size=6) | st.lists(st.lists(NUMBER, max_size=3) | JSON, max_size=6)
          | st.lists(st.tuples(st.floats(-50, 700), st.floats(-50, 700)).map(list), min_size=3, max_size=8) | JSON)
FIELDS = {"view": st.sampled_from(["front", "side", ""]) | JSON, "name": st.sampled_from(["triangle", "fz", "a b", "x" * 70]) | st.text(max_size=70) | JSON,
          "points": POINTS, "backup": st.sampled_from(["exp.toml", "../exp.toml", "exp.toml.20300101-000000-000000.bak"]) | st.text(max_size=40) | JSON,
          "action": st.sampled_from(["play", "pause", "step", "reset", "fly"]) | JSON, "vertex": st.integers(-5, 10**6) | NUMBER | JSON,
          "point": st.lists(NUMBER, min_size=3, max_size=3) | JSON,
          "values": st.dictionaries(st.sampled_from(["youngs_modulus", "alpha", "beta", "viscosity", "damping", "gravity", "dt"]), NUMBER | JSON, max_size=3) | JSON}


def _body(path):
    keys = sorted(KEYS[path])
    exact = st.fixed_dictionaries({k: FIELDS[k] for k in keys})
    return exact | exact.flatmap(lambda d: st.dictionaries(st.sampled_from(keys + ["path", "file"]), JSON, max_size=3).map(lambda extra: {**d, **extra})) | JSON


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")
    exp = folder / "exp.toml"
    shutil.copy(PAPER, exp)
    with DrawServer(DrawSession(exp), port=0) as server:
        yield server, exp


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_fuzzing_every_endpoint_finds_no_500_and_no_change_to_the_file(fuzzed, data):
    """Any body to any endpoint, any view asked for a picture: a 4xx with one line (or a 200
    for what is valid), never a 5xx; the file changes only by a save or delete answered 200."""
    server, exp = fuzzed
    before = exp.read_bytes()
    path = data.draw(st.sampled_from(sorted(KEYS) + ["/api/picture", "/api/experiment", "/", "/nope"]))
    if path in KEYS:
        body = data.draw(_body(path))
        raw = data.draw(st.binary(max_size=64)) if data.draw(st.integers(0, 9)) == 0 else json.dumps(body).encode()
        status, answer = post(server, path, raw, raw=True)
    else:
        view = data.draw(st.text(max_size=30))
        status, payload = get(server, path + "?" + urllib.parse.urlencode({"view": view}))
        answer = json.loads(payload) if status >= 400 else {}
    assert status < 500, (path, answer)
    if status >= 400:
        assert isinstance(answer.get("error"), str) and "\n" not in answer["error"]
    if status == 200 and path in ("/api/save", "/api/delete", "/api/restore", "/api/sim/save-params", "/api/sim/save-gesture"):
        exp.write_bytes(before)  # a valid edit: put the file back for the next request
    assert exp.read_bytes() == before


def test_the_page_takes_its_stroke_settings_and_corner_angle_from_the_server(tmp_path):
    """The page turns pointer samples into a stroke with the server's settings, and finds
    corners at the experiment's own ``pipeline.corner_deg`` (one value for the page and the
    fitting): an experiment that changes it is what the page is told."""
    from sketchex.draw.session import PAGE_STROKE
    from sketchex.example.options import Options

    exp = tmp_path / "exp.toml"
    exp.write_text(PAPER.read_text() + "\n[pipeline]\ncorner_deg = 50.0\n")
    for path, corner in ((PAPER, Options().corner_deg), (exp, 50.0)):
        stroke = DrawSession(path, prepare=False).describe()["stroke"]
        assert stroke == dict(PAGE_STROKE, corner_deg=corner)


def test_a_stroke_over_its_time_limit_is_stopped_and_the_next_is_made(tmp_path):
    """A stroke not made within the session's limit answers 409 saying so, leaves no example,
    and the next stroke (within the limit) is made."""
    from sketchex.draw.session import STROKE_SECONDS

    exp = tmp_path / "e.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp, stroke_seconds=0.0)
    with DrawServer(session, port=0) as server:
        status, answer = post(server, "/api/try", {"view": "front", "name": "slow", "points": TRIANGLE})
        assert status == 409 and "over its time limit" in answer["error"] and "no example made" in answer["error"]
        assert "slow" not in session.examples and session._stops["front"] == set()
        session.stroke_seconds = STROKE_SECONDS
        status, answer = post(server, "/api/try", {"view": "front", "name": "next", "points": TRIANGLE})
        assert status == 200 and answer["failures"] == []


def test_cancel_stops_the_strokes_of_its_view_and_the_next_is_made(tmp_path):
    """Cancel (POST /api/cancel) stops a stroke of its view (here one waiting for the view
    while another holds it): it answers 409 "cancelled", not made; the next stroke is made."""
    import threading

    exp = tmp_path / "e.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp)
    with DrawServer(session, port=0) as server:
        assert post(server, "/api/cancel", {"view": "front"}) == (200, {"view": "front", "cancelled": 0})
        answers = {}
        with session._view_locks["front"]:  # the view busy: the stroke waits with its stop
            t = threading.Thread(target=lambda: answers.update(s=post(server, "/api/try", {"view": "front", "name": "c", "points": TRIANGLE})))
            t.start()
            while not session._stops["front"]:
                t.join(0.01)
            assert post(server, "/api/cancel", {"view": "front"}) == (200, {"view": "front", "cancelled": 1})
        t.join(60)
        status, answer = answers["s"]
        assert status == 409 and "stopped (cancelled)" in answer["error"] and "c" not in session.examples
        assert post(server, "/api/try", {"view": "front", "name": "next", "points": TRIANGLE})[0] == 200
        assert post(server, "/api/cancel", {"view": "nope"})[0] == 404


def test_a_file_stroke_made_for_the_live_simulation_keeps_the_time_limit(tmp_path):
    """The live simulation makes the file's strokes it needs (example_of) under the view's
    lock: within the stroke's time limit, or not at all (None), so that it cannot hold the
    view and the simulation without end."""
    exp = tmp_path / "e.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp, stroke_seconds=0.0)
    spec = load_experiment(exp)
    assert session.example_of("triangle", spec) is None and session._stops["front"] == set()
    session.stroke_seconds = 60.0
    assert not session.example_of("triangle", spec).failures
