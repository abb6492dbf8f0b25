"""The drawing page in a real browser: Debian's Chromium, headless, driven by Playwright with
pointer (mouse) events. ``.ci/run`` installs Chromium; without it the tests skip, saying so
(or fail, where ``SKETCHEX_SYSTEM_TESTS`` says it must be there)."""

import shutil

import numpy as np
import pytest
from conftest import ROOT, needs_system

from sketchex.draw.server import DrawServer
from sketchex.draw.session import DrawSession
from sketchex.experiment.schema import load_experiment
from sketchex.tools.browser import open_drawing_page

PAPER = ROOT / "experiments" / "paper_sphere_triangle.toml"
TRIANGLE = [(300, 120), (470, 420), (130, 420)]


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    from sketchex.tools.browser import CHROMIUM, launch

    needs_system(f"Chromium ({CHROMIUM}) for the drawing page's browser test", CHROMIUM.exists(), "chromium")
    with sync_playwright() as p:
        b = launch(p)
        yield b
        b.close()


def open_page(browser, exp):
    """The drawing page on experiment file ``exp``: (page, session, server, dialogs seen, page errors)."""
    session = DrawSession(exp)
    server = DrawServer(session, port=0).start()
    errors, dialogs = [], []

    def listen(page):
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("dialog", lambda d: (dialogs.append(d.message), d.accept() if ANSWER["confirm"] else d.dismiss()))

    page = open_drawing_page(browser, server.url, before=listen)
    return page, session, server, dialogs, errors


ANSWER = {"confirm": True}  # what the user answers the page's questions (confirm)


@pytest.fixture
def page_on(browser, tmp_path):
    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    ANSWER["confirm"] = True
    page, session, server, _, errors = open_page(browser, exp)
    yield page, session, exp
    assert errors == []
    page.close()
    server.stop()


@pytest.fixture(params=[PAPER])
def asked(browser, tmp_path, request):
    """The page on an experiment, with the questions it asks (and the answers given by ANSWER)."""
    exp = tmp_path / "exp.toml"
    shutil.copy(request.param, exp)
    ANSWER["confirm"] = True
    page, session, server, dialogs, errors = open_page(browser, exp)
    yield page, exp, dialogs
    assert errors == []
    page.close()
    server.stop()


def draw(page, corners):
    from sketchex.tools.browser import draw_stroke, polyline

    return draw_stroke(page, polyline(corners))


def overlay_pixels(page, rgb, alpha: int = 100):
    """Pixels of the overlay canvas within 40 of colour ``rgb`` and more opaque than ``alpha`` (of 255)."""
    return page.evaluate("""([rgb, alpha]) => {
        const c = document.getElementById('overlay'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i + 3] > alpha && Math.abs(d[i] - rgb[0]) < 40 && Math.abs(d[i + 1] - rgb[1]) < 40 && Math.abs(d[i + 2] - rgb[2]) < 40) n++;
        return n; }""", [list(rgb), alpha])


def test_draw_a_triangle_see_its_example_save_and_run_it(page_on, tmp_path):
    page, session, exp = page_on
    page.fill("#name", "drawn")
    assert draw(page, TRIANGLE) == "done"
    iou = float(page.get_attribute("#result", "data-iou"))
    assert iou >= 0.99
    assert float(page.text_content("#iou")) >= 0.99 and page.text_content("#inverted") == "0" and page.text_content("#folds") == "0"
    assert "passes its checks" in page.text_content("#verdict")
    # the relaxed 2D mesh drawn over the picture (thin half-transparent lines): two pixels an edge at least
    assert overlay_pixels(page, (59, 111, 216), alpha=30) > 2 * page.evaluate("state.result.planar.edges.length") > 200
    assert overlay_pixels(page, (46, 125, 50)) > 20  # and the fitted outline
    assert page.evaluate("document.getElementById('view3d').getContext('2d').getImageData(0, 0, 400, 340).data.some((v, i) => i % 4 === 3 && v > 0)")
    page.click("#save")
    page.wait_for_function("() => document.getElementById('message').className === 'ok'")
    assert "saved drawn" in page.text_content("#message")
    assert page.locator("#strokes li[data-name='drawn']").count() == 1
    # the saved file, run as a user runs it, gives the example the page showed
    from typer.testing import CliRunner

    from sketchex.cli import app
    from sketchex.mesh import load_mesh

    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["run", str(exp), "--out", str(out), "--no-record", "--no-cache"])
    assert r.exit_code == 0, r.output
    X = load_mesh(out / "examples" / "drawn.vtu").V
    np.testing.assert_allclose(X, session.examples["drawn"].X, atol=1e-9)


def test_a_bad_stroke_is_refused_on_the_page_with_the_cli_reason(page_on):
    page, _, exp = page_on
    before = exp.read_bytes()
    assert draw(page, [(150, 150), (450, 450), (450, 150), (150, 450)]) == "refused"  # a bow tie
    assert "crosses itself" in page.get_attribute("#message", "data-error")
    page.click("#save")  # nothing valid to save: refused too, the file unchanged
    page.wait_for_function("() => document.getElementById('message').dataset.error.includes('crosses itself')")
    assert exp.read_bytes() == before


def test_undo_and_delete(page_on):
    page, _, exp = page_on
    page.fill("#name", "s")
    draw(page, TRIANGLE)
    first = page.evaluate("state.points")
    draw(page, [(200, 200), (400, 200), (400, 400), (200, 400)])
    assert page.evaluate("state.points") != first
    page.click("#undo")
    page.wait_for_function("() => document.getElementById('result').dataset.state === 'done'")
    assert page.evaluate("state.points") == first
    page.click("#redo")
    page.wait_for_function("() => document.getElementById('result').dataset.state === 'done'")
    assert page.evaluate("state.points") != first
    page.click("#undo")
    page.wait_for_function("() => document.getElementById('result').dataset.state === 'done'")
    page.click("#save")
    page.wait_for_function("() => document.getElementById('message').className === 'ok'")
    assert 'name = "s"' in exp.read_text()
    page.fill("#name", "s")
    page.click("#delete")
    page.wait_for_function("() => document.getElementById('message').textContent.startsWith('deleted')")
    assert 'name = "s"' not in exp.read_text() and exp.read_text() == PAPER.read_text()


def test_the_page_says_it_is_preparing_until_it_is_ready(browser, tmp_path):
    """A cold ``sketchex draw``: the page loads at once and says it is preparing; when the
    session is ready it becomes the drawing page and a stroke makes its example."""
    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp, prepare=False)
    server = DrawServer(session, port=0).start()
    page = browser.new_page(viewport={"width": 1200, "height": 820})
    try:
        page.goto(server.url)
        page.wait_for_selector("body[data-preparing='1']", timeout=3000)
        assert "Preparing" in page.inner_text("#result")
        session.prepare()
        page.wait_for_selector("body[data-ready='1']")
        page.wait_for_function("() => document.getElementById('picture').complete && document.getElementById('picture').naturalWidth > 0")
        assert draw(page, TRIANGLE) == "done"
    finally:
        page.close()
        server.stop()


def message_is(page, start):
    page.wait_for_function("(s) => document.getElementById('message').textContent.startsWith(s)", arg=start)


def click(page, button, start):
    """Click ``button`` and wait for the page's message to start with ``start``."""
    page.evaluate("() => message('')")
    page.click(button)
    message_is(page, start)


def view3d_painted(page) -> bool:
    return page.evaluate("document.getElementById('view3d').getContext('2d').getImageData(0, 0, 400, 340).data.some((v, i) => i % 4 === 3 && v > 0)")


def test_hostile_names_are_refused_and_what_reaches_the_page_is_text(browser, tmp_path, monkeypatch):
    """Names that are markup: the schema refuses them (one line naming the key); written past
    that check, the page opens, draws and saves with them, shows them as text, and no script
    runs, not even one put into the page as HTML (the Content-Security-Policy)."""
    from sketchex.experiment import schema

    view, name, stroke = '<img src=x onerror="window.pwned=1">', "<script>window.pwned=2</script>", "<svg onload=window.pwned=3>"
    exp = tmp_path / "exp.toml"
    exp.write_text(PAPER.read_text().replace('name = "front"', f"name = '{view}'").replace('view = "front"', f"view = '{view}'")
                   .replace('name = "paper-sphere-triangle"', f"name = '{name}'"))
    with pytest.raises(schema.ConfigError, match=r"exp.toml: name: experiment name .* must be letters"):
        DrawSession(exp)
    monkeypatch.setattr(schema, "_checked_name", lambda v, kind: v)  # the file as an older sketchex, or a hand, wrote it
    ANSWER["confirm"] = True
    page, session, server, dialogs, errors = open_page(browser, exp)
    try:
        assert page.text_content("#view option") == view and name in page.text_content("#file")
        assert page.text_content("#strokes li") .startswith("triangle (" + view)
        page.fill("#name", stroke)
        assert draw(page, [(470, 420), (130, 420), (-40, 120)]) == "done"  # partly outside the image: a warning naming the view
        assert page.text_content("#result strong") == stroke and view in page.text_content("#result .hint")
        page.click("#save")
        page.wait_for_function("() => document.getElementById('message').className === 'ok'")
        assert page.locator("#strokes li").nth(1).get_attribute("data-name") == stroke
        page.evaluate("document.body.insertAdjacentHTML('beforeend', '<img src=x onerror=\"window.pwned=4\"><script>window.pwned=5</script>')")
        page.wait_for_timeout(300)
        assert page.evaluate("window.pwned") is None and dialogs == [] and errors == []
        assert [s.name for s in schema.load_experiment(exp).strokes] == ["triangle", stroke]
    finally:
        page.close()
        server.stop()


def test_the_stroke_list_is_filled_when_the_page_opens(page_on):
    page, _, _ = page_on
    assert page.locator("#strokes li").count() == 1 and page.get_attribute("#strokes li", "data-name") == "triangle"


def test_a_refused_stroke_clears_the_3d_panel(page_on):
    page, _, _ = page_on
    assert draw(page, TRIANGLE) == "done" and view3d_painted(page)
    assert draw(page, [(150, 150), (450, 450), (450, 150), (150, 450)]) == "refused"
    assert not view3d_painted(page)


def test_delete_asks_first(asked):
    page, exp, dialogs = asked
    before = exp.read_bytes()
    page.fill("#name", "triangle")
    ANSWER["confirm"] = False
    click(page, "#delete", "not deleted")
    assert len(dialogs) == 1 and "Delete stroke triangle" in dialogs[0] and exp.read_bytes() == before
    ANSWER["confirm"] = True
    click(page, "#delete", "deleted triangle")
    assert len(dialogs) == 2 and 'name = "triangle"' not in exp.read_text()


def test_after_a_save_the_next_stroke_has_a_fresh_name_and_file_edits_undo(page_on):
    page, _, exp = page_on
    page.fill("#name", "drawn")
    draw(page, TRIANGLE)
    click(page, "#save", "saved drawn")
    fresh = page.input_value("#name")
    assert fresh not in ("drawn", "triangle")
    draw(page, [(200, 200), (400, 200), (400, 400), (200, 400)])
    click(page, "#save", f"saved {fresh}")
    assert [s.name for s in load_experiment(exp).strokes] == ["triangle", "drawn", fresh]
    click(page, "#undo-file", "undone")
    assert [s.name for s in load_experiment(exp).strokes] == ["triangle", "drawn"]
    click(page, "#undo-file", "undone")
    assert exp.read_text() == PAPER.read_text() and page.locator("#strokes li").count() == 1
    click(page, "#redo-file", "redone")
    assert [s.name for s in load_experiment(exp).strokes] == ["triangle", "drawn"]


@pytest.mark.parametrize("asked", [ROOT / "experiments" / "two_view_example.toml"], indirect=True)
def test_switching_views_with_an_unsaved_stroke_asks(asked):
    page, exp, dialogs = asked
    page.fill("#name", "new")
    assert draw(page, TRIANGLE) == "done"
    ANSWER["confirm"] = False
    page.evaluate("() => message('')")
    page.select_option("#view", "side")
    message_is(page, "still in view front")
    assert len(dialogs) == 1 and "not saved" in dialogs[0]
    assert page.evaluate("state.view") == "front" and page.input_value("#view") == "front" and page.evaluate("state.points") is not None
    click(page, "#save", "saved new")
    page.select_option("#view", "side")  # saved: nothing to ask
    page.wait_for_function("() => state.view === 'side'")
    assert len(dialogs) == 1
    draw(page, [(200, 200), (400, 200), (400, 400), (200, 400)])
    ANSWER["confirm"] = True
    page.select_option("#view", "front")
    page.wait_for_function("() => state.view === 'front'")
    assert len(dialogs) == 2 and page.evaluate("state.points") is None


def test_the_iou_colour_is_the_checks(browser, tmp_path):
    """The IoU shows red exactly when it is below the check's min_iou (here 1: every IoU fails)."""
    exp = tmp_path / "exp.toml"
    exp.write_text(PAPER.read_text() + "\n[pipeline]\nmin_iou = 1.0\n")
    page, session, server, _, errors = open_page(browser, exp)
    try:
        assert draw(page, TRIANGLE) == "done"
        assert float(page.text_content("#iou")) < 1.0
        assert page.get_attribute("#iou", "class") == "bad" and "fails" in page.text_content("#verdict")
    finally:
        page.close()
        server.stop()
    assert errors == []


def test_a_slow_stroke_is_busy_can_be_cancelled_and_is_superseded(page_on, monkeypatch):
    """A stroke whose example takes long: the page says it is busy and offers Cancel; saving
    works meanwhile; a new stroke supersedes it and the page shows the new stroke's example,
    not the old one's when it comes."""
    import threading

    from sketchex.example import pipeline
    from sketchex.tools.browser import polyline

    page, session, exp = page_on
    release = threading.Event()
    real = pipeline.make_example

    def slow(mp, vp, points, name, *a, **k):
        if name.startswith("slow"):
            release.wait(60)
        return real(mp, vp, points, name, *a, **k)

    monkeypatch.setattr(pipeline, "make_example", slow)

    def draw_only(corners):  # draw, and do not wait for the example
        box = page.locator("#overlay").bounding_box()
        pts = polyline(corners)
        page.mouse.move(box["x"] + pts[0][0], box["y"] + pts[0][1])
        page.mouse.down()
        for x, y in pts[1:] + pts[:1]:
            page.mouse.move(box["x"] + x, box["y"] + y)
        page.mouse.up()

    try:
        page.fill("#name", "slow1")
        draw_only(TRIANGLE)
        page.wait_for_selector("#busy", state="visible")
        assert page.get_attribute("#result", "data-state") == "busy"
        click(page, "#save", "saved slow1")  # the file is not waiting for the view
        page.click("#cancel")
        page.wait_for_function("() => document.getElementById('result').dataset.state === 'cancelled'")
        assert page.is_hidden("#busy") and not view3d_painted(page)
        page.fill("#name", "slow2")
        draw_only(TRIANGLE)
        page.wait_for_selector("#busy", state="visible")
        page.fill("#name", "quick")
        draw_only([(200, 200), (400, 200), (400, 400), (200, 400)])  # supersedes slow2
        release.set()
        page.wait_for_function("() => document.getElementById('result').dataset.state === 'done'")
        page.wait_for_timeout(300)  # slow2's answer, if it came, would be drawn by now
        assert page.text_content("#result strong") == "quick" and page.evaluate("state.result.name") == "quick"
        assert page.is_hidden("#busy")
    finally:
        release.set()
