"""Debian's Chromium, headless, driven by Playwright (which cannot download its own browsers
here): for the drawing page's browser test, its benchmark and its screenshots."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

CHROMIUM = Path("/usr/bin/chromium")
# no network beyond loopback: without these Chromium keeps trying Google's hosts
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class BrowserMissing(RuntimeError):
    """No Chromium to drive (one-line message saying how to install it)."""


def chromium(install: bool = False) -> Path:
    """The Chromium binary; with ``install`` and root, Debian's package is installed if missing."""
    if CHROMIUM.exists():
        return CHROMIUM
    if install and shutil.which("apt-get") and os.geteuid() == 0:
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        subprocess.run(["apt-get", "update", "-qq"], check=False, env=env, capture_output=True)
        subprocess.run(["apt-get", "install", "-y", "-qq", "chromium"], check=False, env=env, capture_output=True)
        if CHROMIUM.exists():
            return CHROMIUM
    raise BrowserMissing(f"Chromium not found at {CHROMIUM}: install Debian's chromium package (apt-get install chromium; .ci/run does)")


def launch(playwright, install: bool = False):
    """A headless Chromium browser from a Playwright instance."""
    return playwright.chromium.launch(executable_path=str(chromium(install)), args=FLAGS, headless=True)


VIEWPORT = {"width": 1200, "height": 820}  # the page's layout: the view, its panels beside it


def open_drawing_page(browser, url: str, before=None):
    """A page of Chromium ``browser`` on the drawing page at ``url``, ready to draw (the session
    prepared, the view's picture loaded); ``before(page)`` is called before it loads (to
    listen to its errors and dialogs)."""
    page = browser.new_page(viewport=VIEWPORT)
    if before is not None:
        before(page)
    page.goto(url)
    page.wait_for_selector("body[data-ready='1']")
    page.wait_for_function("() => document.getElementById('picture').complete && document.getElementById('picture').naturalWidth > 0")
    return page


def shown(page, key: str) -> float:
    """The 3D view's figure ``key`` (its ``data-`` attribute: frames, t, fps, ...), 0 when unset."""
    return float(page.evaluate(f"() => Number(document.getElementById('view3d').dataset.{key} || 0)"))


def draw_stroke(page, points) -> str:
    """Draw the closed polyline ``points`` (pixels of the view) on the drawing page with
    pointer events, as a hand would (down, moves, up, back to the start); wait for the page's
    answer: "done" (an example) or "refused"."""
    box = page.locator("#overlay").bounding_box()
    pts = [tuple(map(float, p)) for p in points]
    page.mouse.move(box["x"] + pts[0][0], box["y"] + pts[0][1])
    page.mouse.down()
    for x, y in pts[1:] + pts[:1]:
        page.mouse.move(box["x"] + x, box["y"] + y)
    page.mouse.up()
    page.wait_for_function("() => ['done', 'refused'].includes(document.getElementById('result').dataset.state)")
    return page.get_attribute("#result", "data-state")


def polyline(corners, per_edge: int = 20) -> list[tuple[float, float]]:
    """Points along the closed polygon ``corners``, ``per_edge`` per side (a hand's samples)."""
    out = []
    for i, a in enumerate(corners):
        c = corners[(i + 1) % len(corners)]
        out += [(a[0] + (c[0] - a[0]) * t / per_edge, a[1] + (c[1] - a[1]) * t / per_edge) for t in range(per_edge)]
    return out
