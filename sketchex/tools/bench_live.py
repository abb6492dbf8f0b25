"""The drawing page's live simulation, measured in a real browser (headless Chromium): the
frames per second the page shows while the simulation plays, and the time from a pointer move
(a drag of the body in the 3D view) to the frame that includes it drawn (the page's own
clock), and how far the held vertices are from the pointer's place after each move (the
handle goes no farther in a step than keeps the tets it touches upright), on the creature
with its eight examples (``experiments/creature_eight_strokes.toml``, the default solver), on
the paper's ball, and on the cow (``../shared/data/real/cow.vtu``, 17,256 tets, four named
deformations as its examples, dropped 0.3 m onto a floor; skipped, with a line saying so,
when the shared data is not beside the checkout).

    python -m sketchex.tools.bench_live [--out DIR] [--seconds S] [--only NAME ...]

prints a table and writes ``bench_live.json`` into DIR.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from ..draw.server import DrawServer
from ..draw.session import DrawSession
from .browser import launch, open_drawing_page, shown

ROOT = Path(__file__).resolve().parents[2]
CASES = ("creature_eight_strokes.toml", "paper_sphere_triangle.toml", "cow")
COW = ROOT.parent / "shared" / "data" / "real" / "cow.vtu"
# the cow (centred, 2 m long, 0.61 m from its centre to its hooves), stiff enough to stand on its
# legs as the creature's file makes the creature, its examples named deformations of the rest shape
COW_TOML = """name = "cow-live"

[mesh]
path = "{path}"

[[views]]
name = "front"
eye = [0.0, 0.0, 5.0]
target = [0.0, 0.0, 0.0]
fov_y_deg = 40.0

[simulation]
youngs_modulus = 3e6
floor_height = -0.92
dt = 0.02
examples = [
  {{ name = "bend", deformation = "bend", axis = "x", direction = "y", angle_deg = 40.0 }},
  {{ name = "twist", deformation = "twist", axis = "x", angle_deg = 45.0 }},
  {{ name = "taper", deformation = "taper", axis = "x", taper = 0.3 }},
  {{ name = "fat", deformation = "scale", factor = [1.0, 1.2, 1.3] }},
]
"""


def measure_one(browser, path: Path, seconds: float) -> dict:
    session = DrawSession(path)
    with DrawServer(session, port=0) as server:
        page = open_drawing_page(browser, server.url)
        page.click("#sim-play")
        page.wait_for_function("() => Number(document.getElementById('view3d').dataset.t || 0) > 0.5", timeout=300_000)
        fps, t0, n0, s0 = [], time.perf_counter(), shown(page, "frames"), shown(page, "t")
        while time.perf_counter() - t0 < seconds:  # the page's own count of the frames it drew in the last second
            page.wait_for_timeout(250)
            fps.append(shown(page, "fps"))
        wall = time.perf_counter() - t0
        mean_fps = (shown(page, "frames") - n0) / wall
        sim_rate = (shown(page, "t") - s0) / wall
        # a drag: the surface vertex drawn lowest on the screen (a leg), moved about for `seconds`
        leg = int(page.evaluate("() => live.PX.reduce((b, p, i, P) => (p[1] > P[b][1] ? i : b), 0)"))
        start = np.array(page.evaluate(f"""() => {{
            const c = document.getElementById('view3d'), r = c.getBoundingClientRect(), p = live.PX[{leg}];
            return [r.left + c.clientLeft + p[0] * c.clientWidth / c.width, r.top + c.clientTop + p[1] * c.clientHeight / c.height];
        }}"""))
        page.mouse.move(*start)
        page.mouse.down()
        page.wait_for_function("() => live.grab && live.grab.point !== null")
        page.evaluate("() => { live.latencies = []; live.applied = []; live.renderMs = []; }")
        t0, k, behind = time.perf_counter(), 0, []
        while time.perf_counter() - t0 < seconds:
            k += 1
            page.mouse.move(*(start + [40 * np.sin(k / 10), -30 + 20 * np.cos(k / 13)]))
            page.wait_for_timeout(16)
            behind.append(_handle_behind(session))
        page.wait_for_timeout(300)
        lat, applied, render = page.evaluate("() => [live.latencies, live.applied, live.renderMs]")
        page.mouse.up()
        page.close()
    return {"experiment": path.stem, "vertices": session.mesh.n, "tets": session.mesh.m, "surface_vertices": len(session.surface), "examples": len(session.live.names),
            "dt": session.live.sim.p.dt if session.live.sim is not None else None, "fps_shown_median": statistics.median(fps), "fps_mean": mean_fps,
            "sim_seconds_per_second": sim_rate, "moves": k, "latency_ms_median": statistics.median(lat) if lat else None,
            "latency_ms_p90": float(np.percentile(lat, 90)) if lat else None, "latency_ms_max": max(lat) if lat else None,
            "move_applied_ms_median": statistics.median(applied) if applied else None, "render_ms_median": statistics.median(render) if render else None,
            **_spread("behind_pct", [b for b in behind if b is not None])}


def _handle_behind(session) -> float | None:
    """How far the held vertices are from where the mouse's handle is to take them (the
    pointer's place), in percent of the body's diagonal, now (read between the steps' writes:
    a measurement, not a figure the page uses); None when nothing is held."""
    sim = session.live.sim
    held, target = (getattr(sim, "_held", None), getattr(sim, "_hold_target", None)) if sim is not None else (None, None)
    if held is None or target is None or len(held) != len(target):
        return None
    return float(100 * np.linalg.norm(sim.state.X[held] - target, axis=1).max() / sim.diagonal)


def _spread(name: str, values: list[float]) -> dict:
    return {f"{name}_median": float(np.median(values)) if values else None, f"{name}_p90": float(np.percentile(values, 90)) if values else None,
            f"{name}_at_target": float(np.mean(np.asarray(values) < 1e-6)) if values else None}


def measure(out: Path, seconds: float = 5.0, only: list[str] | None = None) -> list[dict]:
    from playwright.sync_api import sync_playwright  # here: the 'test' extra, optional

    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp, sync_playwright() as p:
        browser = launch(p)
        for name in only or CASES:
            if name == "cow":
                if not COW.exists():
                    print(f"cow skipped: {COW} is not there (the shared data beside the checkout)")
                    continue
                path = Path(tmp) / "cow_live.toml"
                path.write_text(COW_TOML.format(path=COW.as_posix()))
            else:
                path = Path(tmp) / name
                shutil.copy(ROOT / "experiments" / name, path)
            rows.append(measure_one(browser, path, seconds))
        browser.close()
    (out / "bench_live.json").write_text(json.dumps(rows, indent=2))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/bench_live"))
    ap.add_argument("--seconds", type=float, default=5.0, help="seconds of playing, then of dragging, measured")
    ap.add_argument("--only", nargs="+", choices=CASES, help="these cases only")
    a = ap.parse_args(argv)
    rows = measure(a.out, a.seconds, a.only)
    print("| experiment | tets (surface vertices) | examples | frames/s shown: median (mean) | simulated s per s | pointer move to moved body drawn, ms: median (p90, max) | of which: move applied on the server, a frame drawn (medians, ms) "
          "| held vertices behind the pointer, % of the diagonal: median (p90); share of moves at it |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        lat = f"{r['latency_ms_median']:.0f} ({r['latency_ms_p90']:.0f}, {r['latency_ms_max']:.0f})" if r["latency_ms_median"] is not None else "-"
        behind = f"{r['behind_pct_median']:.1f} ({r['behind_pct_p90']:.1f}); {100 * r['behind_pct_at_target']:.0f}%" if r["behind_pct_median"] is not None else "-"
        print(f"| {r['experiment']} | {r['tets']:,} ({r['surface_vertices']}) | {r['examples']} | {r['fps_shown_median']:.0f} ({r['fps_mean']:.1f}) | {r['sim_seconds_per_second']:.2f} | {lat} "
              f"| {r['move_applied_ms_median'] or 0:.0f}, {r['render_ms_median'] or 0:.0f} | {behind} |")
    print(f"wrote {a.out / 'bench_live.json'}")


if __name__ == "__main__":
    main()
