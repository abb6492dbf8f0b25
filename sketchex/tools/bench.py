"""``sketchex bench``: run time against error, measured on this machine.

Measuring only: every figure is a :class:`Row` with named fields (filtered by those fields,
never by their labels); :mod:`sketchex.tools.report` turns rows into the tables of docs/benchmarks.md and
the plots, :func:`logging_.bench.record_bench` into a recording.

Sections: ``examples`` (the paper's sphere across resolutions, both methods, per stage; the
knobs that trade time for accuracy), ``methods`` (both methods on the shipped strokes and
non-convex meshes), ``real`` (meshes with self-occluding parts: the creature, and cow,
fandisk, Spot when the data is there), ``volume`` and ``multiview`` (the paper's open
problems: :mod:`.bench_future`), ``simulation`` (steps per second against Koyama's
C++ and the numpy reference, per part, accuracy against time step), ``material`` (the
default solver's material across resolutions and on real meshes, its speed:
:mod:`.bench_material`), ``cache`` (work a scene does not need).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from .. import mesh as mesh_mod
from ..camera import Camera
from ..example import pipeline
from ..example.shared.stroke import outline_strokes
from ..experiment.cache import ExampleCache
from ..experiment.load import load_mesh
from ..experiment.runner import compute
from ..experiment.schema import experiment_from_dict, load_experiment, paper_experiment_data
from ..warmup import warm_up
from .bench_future import bench_multiview, bench_volume
from .bench_material import bench_material
from .bench_sim import bench_simulation
from .rows import Row, best_of

FRONT = Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), fov_y_deg=40.0)
TRIANGLE = [[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]]
REAL_MESHES = {"cow": "real/cow.vtu", "fandisk": "real/fandisk.vtu", "spot": "spot/spot.vtu", "spot (no interior vertex)": "spot/spot_coarse.vtu"}
REAL_VIEWS = {
    "front": Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), fov_y_deg=40.0),
    "side": Camera(eye=(5.0, 0.0, 0.0), target=(0.0, 0.0, 0.0), projection="orthographic", ortho_height=3.0),
}


def _example_row(section: str, knob: str, setting: str, ex, **kw) -> Row:
    s = ex.stats
    return Row(section, knob, setting, iou=s.iou, hausdorff_rel=s.hausdorff_rel, folds=s.folds, inverted_tets=s.inverted_tets, **kw)


# ----------------------------------------------------------------------------- examples


def bench_examples(quick: bool, log: Callable) -> list[Row]:
    rows = []
    resolutions = [1, 3, 5] if quick else [1, 3, 5, 8, 11, 14]
    for res in resolutions:
        m = mesh_mod.sphere(res)
        for method in ("improved", "paper"):
            if method == "paper" and res > (5 if quick else 8):
                continue  # the literal mass-spring takes minutes per stroke at 100k tets
            opt = pipeline.Options(method=method)
            t = time.perf_counter()
            mp = pipeline.prepare_mesh(m, opt)
            vp = pipeline.prepare_view(m, FRONT, "front", opt)
            prep = time.perf_counter() - t
            ex = pipeline.make_example(mp, vp, TRIANGLE, "t", opt)  # evaluated once for the error figures
            repeat = 5 if m.m < 10_000 else 2
            sec, e2 = best_of(lambda: pipeline.make_example(mp, vp, TRIANGLE, "t", opt, evaluate=False), repeat)
            s = ex.stats
            rows.append(_example_row("examples", "resolution", f"{method}, {m.m} tets", ex, method=method, tets=m.m, vertices=m.n, seconds=sec, prepare_seconds=prep,
                                     stages=dict(e2.seconds), interior_residual=s.interior_residual, error=1 - s.iou))
            stages = ", ".join(f"{k} {1000 * v:.2f}" for k, v in e2.seconds.items() if k not in ("total", "evaluate"))
            log(f"examples {method:8s} {m.m:7d} tets: {1000 * sec:8.1f} ms per stroke (prepare {prep:.2f} s), IoU {s.iou:.4f}, inverted {s.inverted_tets}; ms per stage: {stages}")
    # baseline: a fresh view preparation (projection, contours, factorization) for every stroke
    m = mesh_mod.sphere(5)
    opt = pipeline.Options()
    mp = pipeline.prepare_mesh(m, opt)
    sec, _ = best_of(lambda: pipeline.make_example(mp, pipeline.prepare_view(m, FRONT, "front", opt), TRIANGLE, "t", opt, evaluate=False), 3)
    vp = pipeline.prepare_view(m, FRONT, "front", opt)
    shared, _ = best_of(lambda: pipeline.make_example(mp, vp, TRIANGLE, "t", opt, evaluate=False), 3)
    rows.append(Row("examples", "baseline", f"fresh factorization per stroke, {m.m} tets", seconds=sec, tets=m.m, variant="fresh"))
    rows.append(Row("examples", "baseline", f"view work shared, {m.m} tets", seconds=shared, tets=m.m, variant="shared"))
    log(f"examples baseline: fresh view work per stroke {1000 * sec:.1f} ms vs shared {1000 * shared:.1f} ms")
    # knobs that trade time for accuracy
    for tol in (1e-2, 1e-4, 1e-6):
        o = pipeline.Options(method="paper", spring_tol=tol)
        ex = pipeline.make_example(pipeline.prepare_mesh(m, o), pipeline.prepare_view(m, FRONT, "front", o), TRIANGLE, "t", o)
        rows.append(_example_row("examples", "spring_tol", f"paper, mass-spring tol {tol:g}", ex, method="paper", seconds=ex.seconds["total"],
                                 interior_residual=ex.stats.interior_residual, interior_iterations=ex.stats.interior_iterations, error=ex.stats.interior_residual))
    for iters in (0, 5, 20, 200):
        o = pipeline.Options(arap_iterations=iters)
        ex = pipeline.make_example(mp, vp, TRIANGLE, "t", o)
        rows.append(_example_row("examples", "arap_iterations", f"improved, {iters} ARAP iterations", ex, method="improved", seconds=ex.seconds["total"], error=ex.stats.hausdorff_rel))
    for nodes in (300, 800, 1500, 3000):
        o = pipeline.Options(planar_nodes=nodes)
        vpn = pipeline.prepare_view(m, FRONT, "front", o)
        ex = pipeline.make_example(mp, vpn, TRIANGLE, "t", o)
        rows.append(_example_row("examples", "planar_nodes", f"improved, planar mesh of {len(vpn.picture.Q)} nodes", ex, method="improved", seconds=ex.seconds["total"],
                                 error=ex.stats.hausdorff_rel))
    pts = [(r.tets, r.seconds) for r in rows if r.knob == "resolution" and r.method == "improved"]
    if len(pts) >= 2:
        k = np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0]
        rows.append(Row("examples", "growth", "per-stroke time ~ tets^k", exponent=float(k)))
        log(f"examples: per-stroke time grows like tets^{k:.2f}")
    return rows


def bench_methods(log: Callable) -> list[Row]:
    """The literal and the improved method on the shipped experiments' strokes and on
    non-convex meshes and strokes."""

    root = Path(__file__).resolve().parents[2] / "experiments"
    cases = []
    for f in ("paper_sphere_triangle", "sphere_many_strokes", "sphere_two_views"):
        if (root / f"{f}.toml").exists():
            exp = load_experiment(root / f"{f}.toml")
            m = load_mesh(exp)
            for st in exp.strokes:
                cases.append((f"{f}: {st.name}", m, exp.view(st.view).camera(), st.points))
    ring = lambda rx, ry: [[300 + rx * np.cos(a), 300 + ry * np.sin(a)] for a in 2 * np.pi * np.arange(40) / 40]  # noqa: E731
    cases += [
        ("torus, oblique view, ellipse", mesh_mod.torus(1.0, 0.4, 32, 4), Camera(eye=(0, 3.5, 3.5), target=(0, 0, 0), fov_y_deg=45), ring(230, 140)),
        ("two fused spheres, ellipse", mesh_mod.peanut(4), Camera(eye=(0, 0, 6), target=(0, 0, 0), fov_y_deg=45), ring(250, 110)),
        ("box, L-shaped stroke", mesh_mod.box(size=(1.6, 1.6, 1.6), cells=(6, 6, 6)), FRONT, [[170, 150], [430, 150], [430, 260], [290, 260], [290, 450], [170, 450]]),
        ("1k sphere, small circle", mesh_mod.sphere(5), FRONT, ring(100, 100)),
    ]
    rows = []
    for name, m, cam, pts in cases:
        for method in ("paper", "improved"):
            opt = pipeline.Options(method=method)
            ex = pipeline.make_example(pipeline.prepare_mesh(m, opt), pipeline.prepare_view(m, cam, "v", opt), pts, "s", opt)
            rows.append(_example_row("methods", "method", f"{name} ({method})", ex, case=name, method=method, tets=m.m, seconds=ex.seconds["total"]))
        a, b = rows[-2], rows[-1]
        log(f"methods {name:38s} paper IoU {a.iou:.3f} HD {100 * a.hausdorff_rel:.1f}% folds {a.folds} inv {a.inverted_tets} | "
            f"improved IoU {b.iou:.3f} HD {100 * b.hausdorff_rel:.1f}% folds {b.folds} inv {b.inverted_tets} {1000 * b.seconds:.0f} ms")
    return rows


# ----------------------------------------------------------------------------- real meshes


def bench_real(quick: bool, log: Callable, data_dir: Path | None, methods: tuple[str, ...] = ("improved", "paper")) -> list[Row]:
    """``methods`` (both by default) on meshes with self-occluding parts (the project's
    creature; cow, fandisk and Spot when ``data_dir`` holds them), a front perspective and a
    side orthographic view, strokes made from each view's outline (``stroke.outline_strokes``),
    per stage; the log line of each mesh and view gives the stroke times' median, p95 and max."""
    meshes = {"creature": mesh_mod.creature(24)}
    if data_dir is not None:
        for name, rel in REAL_MESHES.items():
            if quick and name != "cow":
                continue
            if (Path(data_dir) / rel).exists():
                meshes[name] = mesh_mod.load_mesh(Path(data_dir) / rel)
    rows = []
    views = list(REAL_VIEWS.items())[:1] if quick else REAL_VIEWS.items()  # quick: the front view only
    for name, m in meshes.items():
        for view, cam in views:
            improved = pipeline.Options()
            t = time.perf_counter()
            vp = pipeline.prepare_view(m, cam, view, improved)
            prep = time.perf_counter() - t
            strokes = outline_strokes(vp.outline.points)
            for method in methods:
                opt = pipeline.Options(method=method)
                t = time.perf_counter()
                mp = pipeline.prepare_mesh(m, opt)
                vpm = vp if method == "improved" else pipeline.prepare_view(m, cam, view, opt)
                prep_m = time.perf_counter() - t + (prep if method == "improved" else 0.0)  # per-mesh + per-view work
                got = []
                for sname, S in strokes.items():  # seconds: the stroke's whole wall time, its checks (the evaluation) included
                    ex = pipeline.make_example(mp, vpm, S, sname, opt)
                    got.append(_example_row("real", "stroke", f"{name}, {view}, {sname} ({method})", ex, mesh=name, view=view, stroke=sname, method=method,
                                            vertices=m.n, tets=m.m, prepare_seconds=prep_m, seconds=ex.seconds["total"] + ex.seconds.get("evaluate", 0.0), evaluate_seconds=ex.seconds.get("evaluate", 0.0),
                                            stages=dict(ex.seconds), rounds=max(1, len(ex.stats.rounds)), failed="; ".join(ex.failures), error=ex.stats.hausdorff_rel))
                rows += got
                log(f"real {name:26s} {view:5s} {method:8s} IoU >= {min(r.iou for r in got):.4f}, Hausdorff <= {100 * max(r.hausdorff_rel for r in got):.2f}%, "
                    f"folds {sum(r.folds for r in got)}, inverted {sum(r.inverted_tets for r in got)}, ms per stroke median {1000 * np.median([r.seconds for r in got]):.0f} "
                    f"p95 {1000 * np.percentile([r.seconds for r in got], 95):.0f} max {1000 * max(r.seconds for r in got):.0f}, failed {sum(bool(r.failed) for r in got)} of {len(got)}, preparation {prep_m:.2f} s")
    return rows


# ----------------------------------------------------------------------------- cache


def bench_cache(log: Callable) -> list[Row]:
    """Five strokes on one view against five separate runs; a re-run that only changes the simulation."""

    strokes = [{"name": f"s{i}", "view": "front", "points": (np.asarray(TRIANGLE) * (1 + 0.03 * i) - 9 * i).tolist()} for i in range(5)]
    base = {**paper_experiment_data(), "mesh": {"primitive": "sphere", "resolution": 5}}
    base.pop("simulation")
    together = experiment_from_dict({**base, "strokes": strokes})
    t_together, _ = best_of(lambda: compute(together), 1)
    t_apart = sum(best_of(lambda s=s: compute(experiment_from_dict({**base, "strokes": [s]})), 1)[0] for s in strokes)
    rows = [Row("cache", "views", "5 strokes, one run (view work shared)", variant="together", seconds=t_together),
            Row("cache", "views", "5 strokes, 5 separate runs", variant="apart", seconds=t_apart)]
    log(f"cache: 5 strokes in one run {t_together:.2f} s, in 5 runs {t_apart:.2f} s")
    with tempfile.TemporaryDirectory() as d:
        cache = ExampleCache(Path(d))
        sims = [experiment_from_dict({**base, "strokes": strokes[:2], "simulation": {"steps": 50, "solver": "shape_matching", "alpha": a}}) for a in (0.1, 0.2, 0.3, 0.4)]
        t_cold = sum(best_of(lambda e=e: compute(e), 1)[0] for e in sims)
        compute(sims[0], cache=cache)
        t_warm = sum(best_of(lambda e=e: compute(e, cache=cache), 1)[0] for e in sims)
    rows += [Row("cache", "sweep", "alpha sweep (4 points), no cache", variant="cold", seconds=t_cold),
             Row("cache", "sweep", "alpha sweep (4 points), examples cached", variant="cached", seconds=t_warm)]
    log(f"cache: alpha sweep without cache {t_cold:.2f} s, with {t_warm:.2f} s")
    return rows


# ----------------------------------------------------------------------------- driver


def _cold_compile_seconds() -> float:
    """Seconds ``warmup.warm_up`` takes in a fresh process with an empty numba cache."""

    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run([sys.executable, "-c", "from sketchex.warmup import warm_up; print(warm_up())"], env={**os.environ, "NUMBA_CACHE_DIR": d},
                           capture_output=True, text=True, check=True)
    return float(r.stdout.split()[-1])


SECTIONS = ("examples", "methods", "real", "volume", "multiview", "simulation", "material", "cache")


def run_bench(quick: bool = False, log: Callable = print, box_dir: Path | None = None, data_dir: Path | None = None, sections=SECTIONS,
              methods: tuple[str, ...] = ("improved", "paper")) -> list[Row]:
    """The rows of ``sections``, in order (``quick``: smaller meshes, fewer settings, no cold
    compile; ``methods``: the real meshes' section runs these only)."""

    t = time.perf_counter()
    load = warm_up()
    rows = [Row("setup", "kernels", "numba kernels: compile or load from cache", seconds=load)]
    log(f"numba kernels ready in {load:.2f} s (compiled on first use, then loaded from the on-disk cache)")
    if not quick and set(sections) == set(SECTIONS):
        cold = _cold_compile_seconds()
        rows.append(Row("setup", "compile", "numba kernels: first compile (empty cache)", seconds=cold))
        log(f"numba kernels: first compile with an empty cache {cold:.1f} s")
    run = {"examples": lambda: bench_examples(quick, log), "methods": lambda: bench_methods(log), "real": lambda: bench_real(quick, log, data_dir, methods),
           "volume": lambda: bench_volume(quick, log), "multiview": lambda: bench_multiview(quick, log), "simulation": lambda: bench_simulation(quick, log, box_dir),
           "material": lambda: bench_material(quick, log, data_dir, box_dir), "cache": lambda: bench_cache(log)}
    for name in SECTIONS:
        if name in sections:
            rows += run[name]()
    rows.append(Row("setup", "total", "benchmark wall time", seconds=time.perf_counter() - t))
    return rows
