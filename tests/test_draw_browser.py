"""The drawing page in a real browser: Debian's Chromium, headless, driven by Playwright with
pointer (mouse) events. ``.ci/run`` installs Chromium; without it the tests skip, saying so
(or fail, where ``SKETCHEX_SYSTEM_TESTS`` says it must be there)."""

import shutil

import numpy as np
import pytest
from conftest import ROOT, needs_system

from sketchex.draw.server import DrawServer
from sketchex.draw.session import DrawSession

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


@pytest.fixture
def page_on(browser, tmp_path):
    exp = tmp_path / "exp.toml"
    shutil.copy(PAPER, exp)
    session = DrawSession(exp)
    server = DrawServer(session, port=0).start()
    page = browser.new_page(viewport={"width": 1200, "height": 820})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url)
    page.wait_for_selector("body[data-ready='1']")
    page.wait_for_function("document.getElementById('picture').complete && document.getElementById('picture').naturalWidth > 0")
    yield page, session, exp
    assert errors == []
    page.close()
    server.stop()


def draw(page, corners):
    from sketchex.tools.browser import draw_stroke, polyline

    return draw_stroke(page, polyline(corners))


def overlay_pixels(page, rgb):
    """Pixels of the overlay canvas within 40 of colour ``rgb``."""
    return page.evaluate("""(rgb) => {
        const c = document.getElementById('overlay'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 100 && Math.abs(d[i] - rgb[0]) < 40 && Math.abs(d[i + 1] - rgb[1]) < 40 && Math.abs(d[i + 2] - rgb[2]) < 40) n++;
        return n; }""", list(rgb))


def test_draw_a_triangle_see_its_example_save_and_run_it(page_on, tmp_path):
    page, session, exp = page_on
    page.fill("#name", "drawn")
    assert draw(page, TRIANGLE) == "done"
    iou = float(page.get_attribute("#result", "data-iou"))
    assert iou >= 0.99
    assert float(page.text_content("#iou")) >= 0.99 and page.text_content("#inverted") == "0" and page.text_content("#folds") == "0"
    assert "passes its checks" in page.text_content("#verdict")
    assert overlay_pixels(page, (59, 111, 216)) > 500  # the relaxed 2D mesh is drawn over the picture
    assert overlay_pixels(page, (46, 125, 50)) > 20  # and the fitted outline
    assert page.evaluate("document.getElementById('view3d').getContext('2d').getImageData(0, 0, 400, 340).data.some((v, i) => i % 4 === 3 && v > 0)")
    page.click("#save")
    page.wait_for_function("document.getElementById('message').className === 'ok'")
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
    page.wait_for_function("document.getElementById('message').dataset.error.includes('crosses itself')")
    assert exp.read_bytes() == before


def test_undo_and_delete(page_on):
    page, _, exp = page_on
    page.fill("#name", "s")
    draw(page, TRIANGLE)
    first = page.evaluate("state.points")
    draw(page, [(200, 200), (400, 200), (400, 400), (200, 400)])
    assert page.evaluate("state.points") != first
    page.click("#undo")
    page.wait_for_function("document.getElementById('result').dataset.state === 'done'")
    assert page.evaluate("state.points") == first
    page.click("#save")
    page.wait_for_function("document.getElementById('message').className === 'ok'")
    assert 'name = "s"' in exp.read_text()
    page.click("#delete")
    page.wait_for_function("document.getElementById('message').textContent.startsWith('deleted')")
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
        page.wait_for_function("document.getElementById('picture').complete && document.getElementById('picture').naturalWidth > 0")
        assert draw(page, TRIANGLE) == "done"
    finally:
        page.close()
        server.stop()
