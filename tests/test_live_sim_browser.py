"""The drawing page's simulation panel in headless Chromium: play, frames shown in the 3D
view, the weights plotted, a leg dragged and let go, live parameters, a second page, closing
the page."""

import base64
import shutil
import time
import tomllib

import numpy as np
from conftest import ROOT
from test_draw_browser import ANSWER, TRIANGLE, browser, draw, open_page  # noqa: F401 (browser: the fixture)

from sketchex.tools.browser import shown

CREATURE = ROOT / "experiments" / "creature_eight_strokes.toml"
PAPER = ROOT / "experiments" / "paper_sphere_triangle.toml"


def canvas_png(page) -> bytes:
    return base64.b64decode(page.evaluate("() => document.getElementById('view3d').toDataURL('image/png').split(',')[1]"))


def wait_frames(page, more: int = 3, timeout: float = 60_000):
    n = shown(page, "frames")
    page.wait_for_function(f"() => Number(document.getElementById('view3d').dataset.frames || 0) >= {n + more}", timeout=timeout)


def on_screen(page, vertex: int) -> np.ndarray:
    """Where the page drew surface vertex ``vertex`` in its newest frame, in page pixels."""
    return np.array(page.evaluate(f"""() => {{
        const c = document.getElementById('view3d'), r = c.getBoundingClientRect(), p = live.PX[{vertex}];
        return [r.left + c.clientLeft + p[0] * c.clientWidth / c.width, r.top + c.clientTop + p[1] * c.clientHeight / c.height];
    }}"""))


def opened(browser, exp, idle_stop=2.0):  # noqa: F811
    ANSWER["confirm"] = True
    page, session, server, _, errors = open_page(browser, exp)
    session.live.idle_stop = idle_stop
    return page, session, server, errors


def test_play_see_frames_drag_a_leg_and_let_go(browser, tmp_path):  # noqa: F811
    exp = tmp_path / "creature.toml"
    shutil.copy(CREATURE, exp)
    page, session, server, errors = opened(browser, exp)
    try:
        blank = canvas_png(page)
        page.click("#sim-play")
        page.wait_for_function("() => Number(document.getElementById('view3d').dataset.t || 0) > 0.6", timeout=120_000)  # landed
        shot = canvas_png(page)
        assert shot != blank
        wait_frames(page, 5)
        assert canvas_png(page) != shot  # the body moves in the 3D view
        w = page.evaluate("() => JSON.parse(document.getElementById('weights').dataset.w)")
        assert len(w) == 9  # rest and the eight examples
        assert page.evaluate("() => document.getElementById('sim-legend').textContent").startswith("restfront_outline")
        # a leg: the surface vertex drawn lowest on the screen
        leg = int(page.evaluate("() => live.PX.reduce((b, p, i, P) => (p[1] > P[b][1] ? i : b), 0)"))
        start = on_screen(page, leg)
        page.mouse.move(*start)
        page.mouse.down()
        page.wait_for_function("() => document.getElementById('view3d').dataset.grabbed !== undefined")
        page.wait_for_function("() => live.grab && live.grab.point !== null")
        target = start + [-50.0, -40.0]
        for k in range(1, 11):
            page.mouse.move(*(start + (target - start) * k / 10))
            page.wait_for_timeout(30)
        page.wait_for_function("() => Number(document.getElementById('view3d').dataset.latencyMs || -1) >= 0")
        wait_frames(page, 3)
        held = session.live.held()
        assert held is not None and len(held[0]) > 3
        verts, targets = held
        deadline = time.monotonic() + 5  # the handle goes no farther in a step than keeps the tets upright: a loaded machine's few frames may not have got there yet
        while not np.allclose(session.live.sim.state.X[verts], targets, atol=1e-9) and time.monotonic() < deadline:
            time.sleep(0.05)
        np.testing.assert_allclose(session.live.sim.state.X[verts], targets, atol=1e-9)  # where the handle puts them
        assert np.linalg.norm(on_screen(page, leg) - target) < 3.0  # the leg under the pointer
        page.mouse.up()
        page.wait_for_function("() => document.getElementById('view3d').dataset.grabbed === undefined")
        deadline = time.monotonic() + 10
        while session.live.held() is not None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert session.live.held() is None and session.live.sim._held is None  # let go
        w1 = page.evaluate("() => document.getElementById('weights').dataset.w")
        wait_frames(page, 30)
        assert np.linalg.norm(on_screen(page, leg) - target) > 5.0  # it springs back from where it was let go
        assert page.evaluate("() => document.getElementById('weights').dataset.w") != w1  # the weights move
        page.click("#sim-save-gesture")  # the drag, as a keyframed handle in the file
        page.wait_for_function("() => document.getElementById('message').textContent.startsWith('saved a handle')")
        handle = tomllib.loads(exp.read_text())["simulation"]["handles"][-1]
        assert sorted(handle["vertices"]) == sorted(verts.tolist()) and len(handle["keyframes"]) > 3
    finally:
        page.close()
        server.stop()
    assert errors == []


def test_a_new_stroke_while_it_plays_shows_its_example_then_the_simulation_with_it(browser, tmp_path):  # noqa: F811
    exp = tmp_path / "paper.toml"
    shutil.copy(PAPER, exp)
    page, _, server, errors = opened(browser, exp)
    try:
        page.click("#sim-play")
        page.wait_for_function("() => Number(document.getElementById('view3d').dataset.t || 0) > 0.2", timeout=60_000)
        assert page.get_attribute("#view3d", "data-showing") == "simulation"
        page.fill("#name", "fresh")
        assert draw(page, [(x + 10, y) for x, y in TRIANGLE]) == "done"
        assert page.get_attribute("#view3d", "data-showing") == "example"
        assert "fresh" in page.text_content("#sim-status")
        shot = canvas_png(page)
        wait_frames(page, 5)
        assert page.get_attribute("#view3d", "data-showing") == "example" and canvas_png(page) == shot  # the example stays while frames come
        page.wait_for_function("() => document.getElementById('sim-legend').textContent.endsWith('fresh')")  # it joins the running simulation
        page.wait_for_function("() => document.getElementById('view3d').dataset.showing === 'simulation'", timeout=10_000)
        assert canvas_png(page) != shot  # the simulation in the view again
    finally:
        page.close()
        server.stop()
    assert errors == []


def test_live_parameters_from_the_page(browser, tmp_path):  # noqa: F811
    exp = tmp_path / "paper.toml"
    shutil.copy(PAPER, exp)
    page, session, server, errors = opened(browser, exp)
    try:
        page.click("#sim-step")
        page.wait_for_selector("#param-beta")
        page.fill("#param-beta", "1.5")
        page.click("#sim-apply")
        page.wait_for_function("() => document.getElementById('message').dataset.error.includes('beta')")
        assert session.live.overrides == {}
        page.fill("#param-beta", "0.9")
        page.fill("#param-youngs_modulus", "1000000")
        page.click("#sim-apply")
        page.wait_for_function("() => document.getElementById('message').textContent.startsWith('applied')")
        assert session.live.overrides == {"youngs_modulus": 1e6, "beta": 0.9}
        page.click("#sim-step")
        deadline = time.monotonic() + 20
        while (session.live.sim is None or session.live.sim.p.beta != 0.9) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert session.live.sim.p.beta == 0.9 and session.live.sim.p.youngs_modulus == 1e6
        page.click("#sim-save-params")
        page.wait_for_function("() => document.getElementById('message').textContent.startsWith('saved')")
        table = tomllib.loads(exp.read_text())["simulation"]
        assert table["beta"] == 0.9 and table["youngs_modulus"] == 1e6
        assert not page.is_disabled("#undo-file")  # the save is a file edit the page can undo
    finally:
        page.close()
        server.stop()
    assert errors == []


def test_a_second_page_watches_and_closing_the_pages_pauses_then_stops_the_thread(browser, tmp_path):  # noqa: F811
    exp = tmp_path / "paper.toml"
    shutil.copy(PAPER, exp)
    page, session, server, errors = opened(browser, exp, idle_stop=1.0)
    live = session.live
    try:
        page.click("#sim-play")
        page.wait_for_function("() => Number(document.getElementById('view3d').dataset.t || 0) > 0.1", timeout=60_000)
        other = browser.new_page()
        other.goto(server.url)
        other.wait_for_selector("body[data-ready='1']")
        other.click("#sim-show")  # watching only: it opens the stream with its first button
        other.click("#sim-play")
        other.wait_for_function("() => Number(document.getElementById('view3d').dataset.frames || 0) > 3")
        assert live.watchers == 2
        t_other, t_page = shown(other, "t"), shown(page, "t")
        assert abs(t_other - t_page) < 0.5  # the same simulation, not a second one from the start
        other.close()
        wait_frames(page, 3)  # the first page still watches
        page.close()
        deadline = time.monotonic() + 10
        while live.watchers and time.monotonic() < deadline:
            time.sleep(0.05)
        assert live.watchers == 0
        made = live.frames_made
        time.sleep(0.5)
        assert live.frames_made == made  # paused without a page
        live.thread.join(timeout=5)
        assert not live.thread.is_alive()  # and stopped after idle_stop
    finally:
        server.stop()
    assert errors == []
