"""Feedback time of the drawing page, measured in a real browser: from pointer-up to the
example drawn on the page (the page's own clock), on the paper's sphere and on a 10k-tet mesh
(the creature at resolution 30, 10,902 tets), each stroke drawn with pointer events.

    python -m sketchex.tools.bench_draw [--out DIR] [--repeats N]

prints a table and writes ``bench_draw.json`` and a screenshot of the page per mesh into DIR.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
from pathlib import Path

import numpy as np

from ..draw.server import DrawServer
from ..draw.session import DrawSession
from ..example import pipeline
from ..example.shared.stroke import outline_strokes
from ..experiment.load import load_mesh
from ..experiment.schema import load_experiment
from .browser import draw_stroke, launch, open_drawing_page, polyline

ROOT = Path(__file__).resolve().parents[2]

CREATURE_TOML = """# The creature at resolution 30 (10,902 tets), seen from the front: the drawing benchmark's 10k-tet mesh.
name = "creature-10k"

[mesh]
primitive = "creature"
resolution = 30

[[views]]
name = "front"
eye = [0.0, 0.0, 5.0]
target = [0.0, 0.0, 0.0]
fov_y_deg = 40.0
width = 600
height = 600
"""


def _cases(folder: Path) -> list[tuple[str, Path, dict]]:
    paper = folder / "paper_sphere_triangle.toml"
    shutil.copy(ROOT / "experiments" / "paper_sphere_triangle.toml", paper) if (ROOT / "experiments").exists() else None
    t = 2 * np.pi * np.arange(48) / 48
    sphere_strokes = {"square": polyline([(200, 200), (400, 200), (400, 400), (200, 400)]), "ellipse": np.column_stack([300 + 160 * np.cos(t), 300 + 110 * np.sin(t)]).tolist(),
                      "triangle": polyline([(300, 120), (470, 420), (130, 420)])}  # the paper's stroke last: the screenshot shows it
    creature = folder / "creature_10k.toml"
    creature.write_text(CREATURE_TOML)
    exp = load_experiment(creature)
    m = load_mesh(exp)
    vp = pipeline.prepare_view(m, exp.views[0].camera(), "front")
    own = outline_strokes(vp.outline.points, points=120)
    creature_strokes = {k: own[k].tolist() for k in ("outline", "inflated", "squashed", "ellipse")}
    return [(f"paper sphere ({load_mesh(load_experiment(paper)).m:,} tets)", paper, sphere_strokes), (f"creature ({m.m:,} tets)", creature, creature_strokes)]


def measure(out: Path, repeats: int = 3) -> list[dict]:
    from playwright.sync_api import sync_playwright  # here: the 'test' extra, optional

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = launch(p)
        for label, path, strokes in _cases(Path(tmp)):
            session = DrawSession(path)
            with DrawServer(session, port=0) as server:
                page = open_drawing_page(browser, server.url)
                feedback, server_ms, ious = [], [], []
                for _ in range(repeats):
                    for name, pts in strokes.items():
                        page.fill("#name", name)
                        if draw_stroke(page, pts) != "done":
                            raise RuntimeError(f"{label}: stroke {name!r} refused: {page.text_content('#message')}")
                        feedback.append(float(page.get_attribute("#result", "data-feedback-ms")))
                        ious.append(float(page.get_attribute("#result", "data-iou")))
                        server_ms.append(session_ms(page))
                shot = out / f"draw_{path.stem}.png"
                page.screenshot(path=str(shot))
                page.close()
            rows.append({"mesh": label, "strokes": len(feedback), "feedback_ms_median": statistics.median(feedback), "feedback_ms_p95": float(np.percentile(feedback, 95)), "feedback_ms_max": max(feedback),
                         "example_ms_median": statistics.median(server_ms), "worst_iou": min(ious), "screenshot": shot.name})
        browser.close()
    (out / "bench_draw.json").write_text(json.dumps(rows, indent=2))
    return rows


def session_ms(page) -> float:
    return float(page.evaluate("state.result ? state.result.server_ms : NaN"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/bench_draw"))
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    rows = measure(a.out, a.repeats)
    print("| mesh | strokes | pointer-up to result on the page, ms: median / p95 (max) | example made, ms (median) | worst IoU |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['mesh']} | {r['strokes']} | {r['feedback_ms_median']:.0f} / {r['feedback_ms_p95']:.0f} ({r['feedback_ms_max']:.0f}) | {r['example_ms_median']:.0f} | {r['worst_iou']:.3f} |")
    print(f"wrote {a.out / 'bench_draw.json'} and the screenshots beside it")


if __name__ == "__main__":
    main()
