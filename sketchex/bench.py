"""``sketchex bench``: run time against error, measured on this machine.

Rows are dictionaries ``{"section", "setting", ..., "seconds" or "steps_per_second", error
figures}``; ``run_bench`` returns them and ``write_bench`` stores CSV, JSON and PNG plots
(time on one axis, error on the other, the Pareto front marked).
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from . import mesh as mesh_mod
from . import pipeline
from . import shape_matching as sm
from .camera import Camera
from .simulation import Simulator

FRONT = Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), fov_y_deg=40.0)
TRIANGLE = [[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]]
# Koyama's C++ (one thread, g++ -O3, profiler off, dt = 1/300), measured on this kind of machine
PEER = {"box 225, 4 examples": 11913, "box 225, plain": 14755, "box 2,066, plain": 1213, "box 10,034, plain": 108}


def _best(f: Callable, repeat: int) -> tuple[float, object]:
    best, out = math.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


# ----------------------------------------------------------------------------- examples


def bench_examples(quick: bool, log: Callable) -> list[dict]:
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
            sec, e2 = _best(lambda: pipeline.make_example(mp, vp, TRIANGLE, "t", opt, evaluate=False), repeat)
            s = ex.stats
            rows.append({"section": "examples", "knob": "resolution", "setting": f"{method}, {m.m} tets", "method": method, "tets": m.m, "vertices": m.n,
                         "seconds": sec, "prepare_seconds": prep, **{f"stage_{k}": v for k, v in e2.seconds.items()},
                         "iou": s["iou"], "hausdorff_rel": s["hausdorff_rel"], "inverted_tets": s["inverted_tets"], "folds": s["folds"],
                         "interior_residual": s["interior_residual"], "error": 1 - s["iou"]})
            stages = ", ".join(f"{k} {1000 * v:.2f}" for k, v in e2.seconds.items() if k != "total")
            log(f"examples {method:8s} {m.m:7d} tets: {1000 * sec:8.1f} ms per stroke (prepare {prep:.2f} s), IoU {s['iou']:.4f}, inverted {s['inverted_tets']}; ms per stage: {stages}")
    # baseline: a fresh view preparation (projection, contours, factorization) for every stroke
    m = mesh_mod.sphere(5)
    opt = pipeline.Options()
    mp = pipeline.prepare_mesh(m, opt)
    sec, _ = _best(lambda: pipeline.make_example(mp, pipeline.prepare_view(m, FRONT, "front", opt), TRIANGLE, "t", opt, evaluate=False), 3)
    vp = pipeline.prepare_view(m, FRONT, "front", opt)
    shared, _ = _best(lambda: pipeline.make_example(mp, vp, TRIANGLE, "t", opt, evaluate=False), 3)
    rows.append({"section": "examples", "knob": "baseline", "setting": f"fresh factorization per stroke, {m.m} tets", "seconds": sec, "tets": m.m})
    rows.append({"section": "examples", "knob": "baseline", "setting": f"view work shared, {m.m} tets", "seconds": shared, "tets": m.m})
    log(f"examples baseline: fresh view work per stroke {1000 * sec:.1f} ms vs shared {1000 * shared:.1f} ms")
    # knobs that trade time for accuracy
    for tol in (1e-2, 1e-4, 1e-6):
        o = pipeline.Options(method="paper", spring_tol=tol)
        mpp = pipeline.prepare_mesh(m, o)
        vpp = pipeline.prepare_view(m, FRONT, "front", o)
        ex = pipeline.make_example(mpp, vpp, TRIANGLE, "t", o)
        rows.append({"section": "examples", "knob": "spring_tol", "setting": f"paper, mass-spring tol {tol:g}", "seconds": ex.seconds["total"], "iou": ex.stats["iou"],
                     "interior_residual": ex.stats["interior_residual"], "interior_iterations": ex.stats["interior_iterations"], "inverted_tets": ex.stats["inverted_tets"], "error": ex.stats["interior_residual"]})
    for iters in (0, 5, 20, 200):
        o = pipeline.Options(arap_iterations=iters)
        ex = pipeline.make_example(mp, vp, TRIANGLE, "t", o)
        rows.append({"section": "examples", "knob": "arap_iterations", "setting": f"improved, {iters} ARAP iterations", "seconds": ex.seconds["total"], "iou": ex.stats["iou"],
                     "hausdorff_rel": ex.stats["hausdorff_rel"], "folds": ex.stats["folds"], "inverted_tets": ex.stats["inverted_tets"], "error": ex.stats["hausdorff_rel"]})
    for nodes in (300, 800, 1500, 3000):
        o = pipeline.Options(planar_nodes=nodes)
        vpn = pipeline.prepare_view(m, FRONT, "front", o)
        ex = pipeline.make_example(mp, vpn, TRIANGLE, "t", o)
        rows.append({"section": "examples", "knob": "planar_nodes", "setting": f"improved, planar mesh of {len(vpn.picture.Q)} nodes", "seconds": ex.seconds["total"], "iou": ex.stats["iou"],
                     "hausdorff_rel": ex.stats["hausdorff_rel"], "inverted_tets": ex.stats["inverted_tets"], "error": ex.stats["hausdorff_rel"]})
    # growth with mesh size
    pts = [(r["tets"], r["seconds"]) for r in rows if r.get("knob") == "resolution" and r.get("method") == "improved"]
    if len(pts) >= 2:
        k = np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0]
        rows.append({"section": "examples", "knob": "growth", "setting": "per-stroke time ~ tets^k", "exponent": float(k)})
        log(f"examples: per-stroke time grows like tets^{k:.2f}")
    return rows


def bench_methods(log: Callable) -> list[dict]:
    """The literal and the improved method on the shipped experiments' strokes and on
    non-convex meshes and strokes."""
    from .experiment import load_experiment

    root = Path(__file__).resolve().parents[1] / "experiments"
    cases = []
    for f in ("paper_sphere_triangle", "sphere_many_strokes", "sphere_two_views"):
        if (root / f"{f}.toml").exists():
            exp = load_experiment(root / f"{f}.toml")
            m = exp.load_mesh()
            for st in exp.strokes:
                cases.append((f"{f}: {st.name}", m, exp.view(st.view).camera(), st.points))
    ell = [[300 + 230 * np.cos(a), 300 + 140 * np.sin(a)] for a in 2 * np.pi * np.arange(40) / 40]
    pea = [[300 + 250 * np.cos(a), 300 + 110 * np.sin(a)] for a in 2 * np.pi * np.arange(40) / 40]
    L = [[170, 150], [430, 150], [430, 260], [290, 260], [290, 450], [170, 450]]
    cases += [
        ("torus, oblique view, ellipse", mesh_mod.torus(1.0, 0.4, 32, 4), Camera(eye=(0, 3.5, 3.5), target=(0, 0, 0), fov_y_deg=45), ell),
        ("two fused spheres, ellipse", mesh_mod.peanut(4), Camera(eye=(0, 0, 6), target=(0, 0, 0), fov_y_deg=45), pea),
        ("box, L-shaped stroke", mesh_mod.box(size=(1.6, 1.6, 1.6), cells=(6, 6, 6)), FRONT, L),
        ("1k sphere, small circle", mesh_mod.sphere(5), FRONT, [[300 + 100 * np.cos(a), 300 + 100 * np.sin(a)] for a in 2 * np.pi * np.arange(40) / 40]),
    ]
    rows = []
    for name, m, cam, pts in cases:
        for method in ("paper", "improved"):
            opt = pipeline.Options(method=method)
            mp = pipeline.prepare_mesh(m, opt)
            vp = pipeline.prepare_view(m, cam, "v", opt)
            ex = pipeline.make_example(mp, vp, pts, "s", opt)
            s = ex.stats
            rows.append({"section": "methods", "knob": "method", "setting": f"{name} ({method})", "case": name, "method": method, "tets": m.m, "iou": s["iou"], "hausdorff_rel": s["hausdorff_rel"],
                         "folds": s["folds"], "inverted_tets": s["inverted_tets"], "seconds": ex.seconds["total"]})
        a, b = rows[-2], rows[-1]
        log(f"methods {name:38s} paper IoU {a['iou']:.3f} HD {100 * a['hausdorff_rel']:.1f}% folds {a['folds']} inv {a['inverted_tets']} | improved IoU {b['iou']:.3f} HD {100 * b['hausdorff_rel']:.1f}% folds {b['folds']} inv {b['inverted_tets']} {1000 * b['seconds']:.0f} ms")
    return rows


# ----------------------------------------------------------------------------- real meshes

REAL_MESHES = {"cow": "real/cow.vtu", "fandisk": "real/fandisk.vtu", "spot": "spot/spot.vtu", "spot (no interior vertex)": "spot/spot_coarse.vtu"}
REAL_VIEWS = {
    "front": Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), fov_y_deg=40.0),
    "side": Camera(eye=(5.0, 0.0, 0.0), target=(0.0, 0.0, 0.0), projection="orthographic", ortho_height=3.0),
}


def bench_real(quick: bool, log: Callable, data_dir: Path | None) -> list[dict]:
    """Both methods on meshes with self-occluding parts (the project's creature; cow, fandisk
    and Spot when ``data_dir`` holds them), a front perspective and a side orthographic view,
    strokes made from each view's outline (``stroke.outline_strokes``), per stage."""
    from .stroke import outline_strokes

    meshes = {"creature": mesh_mod.creature(24)}
    if data_dir is not None:
        for name, rel in REAL_MESHES.items():
            if quick and name != "cow":
                continue
            if (Path(data_dir) / rel).exists():
                meshes[name] = mesh_mod.load_mesh(Path(data_dir) / rel)
    rows = []
    for name, m in meshes.items():
        for view, cam in REAL_VIEWS.items():
            improved = pipeline.Options()
            t = time.perf_counter()
            vp = pipeline.prepare_view(m, cam, view, improved)
            prep = time.perf_counter() - t
            strokes = outline_strokes(vp.outline.points)
            for method in ("improved", "paper"):
                opt = pipeline.Options(method=method)
                t = time.perf_counter()
                mp = pipeline.prepare_mesh(m, opt)
                vpm = vp if method == "improved" else pipeline.prepare_view(m, cam, view, opt)
                prep_m = time.perf_counter() - t + (prep if method == "improved" else 0.0)  # per-mesh + per-view work
                for sname, S in strokes.items():
                    ex = pipeline.make_example(mp, vpm, S, sname, opt)
                    s = ex.stats
                    rows.append({"section": "real", "knob": "stroke", "setting": f"{name}, {view}, {sname} ({method})", "mesh": name, "view": view, "stroke": sname,
                                 "method": method, "vertices": m.n, "tets": m.m, "prepare_seconds": prep_m, "seconds": ex.seconds["total"],
                                 "evaluate_seconds": ex.seconds.get("evaluate", 0.0), **{f"stage_{k}": v for k, v in ex.seconds.items()},
                                 "iou": s["iou"], "hausdorff_rel": s["hausdorff_rel"], "folds": s["folds"], "inverted_tets": s["inverted_tets"],
                                 "rounds": len(s.get("rounds", [1])), "failed": "; ".join(ex.failures), "error": s["hausdorff_rel"]})
                got = [r for r in rows if r["mesh"] == name and r["view"] == view and r["method"] == method]
                log(f"real {name:26s} {view:5s} {method:8s} IoU >= {min(r['iou'] for r in got):.4f}, Hausdorff <= {100 * max(r['hausdorff_rel'] for r in got):.2f}%, "
                    f"folds {sum(r['folds'] for r in got)}, inverted {sum(r['inverted_tets'] for r in got)}, ms per stroke median {1000 * np.median([r['seconds'] for r in got]):.0f} "
                    f"max {1000 * max(r['seconds'] for r in got):.0f}, failed {sum(bool(r['failed']) for r in got)} of {len(got)}, preparation {prep_m:.2f} s")
    return rows


# ----------------------------------------------------------------------------- simulation


def _box_mesh(n_target: int) -> mesh_mod.TetMesh:
    c = max(2, round(n_target ** (1 / 3)) - 1)
    return mesh_mod.box(size=(1.0, 1.0, 1.0), cells=(c, c, c))


def _steps_per_second(s: Simulator, steps: int, chunk: int = 5) -> float:
    """Steps per second, advancing ``chunk`` steps per call (as a run recording every 5th does)."""
    s.reset(s.V + [0, 0.3, 0])
    s.advance(3)
    t = time.perf_counter()
    for _ in range(steps // chunk):
        s.advance(chunk)
    return (steps // chunk) * chunk / (time.perf_counter() - t)


def _loop_step(V, T, examples) -> Callable:
    """The straightforward way, for the baseline row: a Python loop over clusters, one SVD each."""
    mass = sm.vertex_masses(V, T)
    cl = sm.build_clusters(V, T, mass)
    X = V.copy()
    Vel = np.zeros_like(V)

    def step():
        nonlocal X, Vel
        goal = np.zeros_like(X)
        for c in range(cl.C):
            idx = cl.members[cl.ptr[c] : cl.ptr[c + 1]]
            w = cl.mw[cl.ptr[c] : cl.ptr[c + 1]]
            xc = (w[:, None] * X[idx]).sum(0) / w.sum()
            A = (w[:, None, None] * (X[idx] - xc)[:, :, None] * cl.q[cl.ptr[c] : cl.ptr[c + 1], None, :]).sum(0) @ cl.Aqq[c]
            U_, _, Vt = np.linalg.svd(A)
            if np.linalg.det(U_ @ Vt) < 0:
                U_[:, 2] *= -1
            goal[idx] += (U_ @ Vt @ cl.q[cl.ptr[c] : cl.ptr[c + 1]].T).T + xc
        goal /= cl.count[:, None]
        Vel = Vel + 0.2 * (goal - X) / (1 / 300)
        X = X + Vel / 300

    return step


def bench_simulation(quick: bool, log: Callable, box_dir: Path | None) -> list[dict]:
    rows = []
    cases = []
    if box_dir is not None and (box_dir / "box.ele").exists():
        box = mesh_mod.load_mesh(box_dir / "box.ele")
        shapes = [mesh_mod.load_points(box_dir / f"box_{k}.node", box.n) for k in ("bend", "twist", "shear", "shrink")]
        more = [0.5 * (box.V + x) for x in shapes]  # four more: halfway to each example
        cases += [("box 225, 4 examples", box, shapes, PEER["box 225, 4 examples"]), ("box 225, 1 example", box, shapes[:1], None), ("box 225, 2 examples", box, shapes[:2], None),
                  ("box 225, 8 examples", box, shapes + more, None), ("box 225, plain", box, [], PEER["box 225, plain"])]
    sizes = [2000, 10000] if quick else [2000, 10000, 50000]
    peer_at = {2000: PEER["box 2,066, plain"], 10000: PEER["box 10,034, plain"]}
    for n in sizes:
        m = _box_mesh(n)
        cases.append((f"box {m.n:,}, plain", m, [], peer_at.get(n)))
    for name, m, shapes, peer in cases:
        p = sm.Params(floor_height=-0.6)
        for fast in (True, False):
            s = Simulator(m.V, m.T, shapes, p, fast=fast)
            steps = (3000 if m.n < 1000 else 300 if m.n < 20000 else 60) if fast else (300 if m.n < 1000 else 20 if m.n < 20000 else 5)
            sps = _steps_per_second(s, steps)
            rows.append({"section": "simulation", "knob": "speed", "setting": f"{name}, {'compiled' if fast else 'numpy reference'}", "vertices": m.n, "examples": len(shapes),
                         "steps_per_second": sps, "seconds": 1 / sps, "peer_steps_per_second": peer})
            log(f"simulation {name:22s} {'compiled' if fast else 'numpy':8s}: {sps:9.0f} steps/s" + (f" (peer C++ {peer})" if peer else ""))
    for k, v in PEER.items():
        rows.append({"section": "simulation", "knob": "peer", "setting": f"peer C++: {k}", "steps_per_second": v, "seconds": 1 / v})
    if cases and cases[0][0].startswith("box 225"):
        box, shapes = cases[0][1], cases[0][2]
        sec, _ = _best(lambda: [_loop_step(box.V, box.T, shapes)() for _ in range(5)], 1)
        rows.append({"section": "simulation", "knob": "baseline", "setting": "box 225, Python loop over clusters, SVD each", "steps_per_second": 5 / sec, "seconds": sec / 5})
        log(f"simulation baseline (loop over clusters): {5 / sec:.0f} steps/s")
        rows += _part_costs(box, shapes, log)
        rows += _accuracy(box, shapes, quick, log)
    # growth: steps/s against vertices for the compiled plain step
    pts = [(r["vertices"], r["seconds"]) for r in rows if r.get("knob") == "speed" and "compiled" in r["setting"] and r["examples"] == 0]
    if len(pts) >= 2:
        k = np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0]
        rows.append({"section": "simulation", "knob": "growth", "setting": "step time ~ vertices^k", "exponent": float(k)})
        log(f"simulation: step time grows like vertices^{k:.2f}")
    # growth with examples (box, compiled): the exponent over 1..8 examples and the cost of one more
    ex = sorted((r["examples"], r["seconds"]) for r in rows if r.get("knob") == "speed" and "compiled" in r["setting"] and r["setting"].startswith("box 225") and r["examples"] > 0)
    if len(ex) >= 2:
        k = np.polyfit(np.log([e[0] for e in ex]), np.log([e[1] for e in ex]), 1)[0]
        slope, icpt = np.polyfit([e[0] for e in ex], [e[1] for e in ex], 1)
        rows.append({"section": "simulation", "knob": "growth_examples", "setting": "step time ~ examples^k (box, 1 to 8 examples)", "exponent": float(k),
                     "seconds_per_example": float(slope), "seconds_at_zero": float(icpt)})
        log(f"simulation: step time grows like examples^{k:.2f} ({1e6 * slope:.1f} us per example on {1e6 * icpt:.1f} us)")
    return rows


def _part_costs(box, shapes, log) -> list[dict]:
    """Cost of each part of the step, for the numpy reference and for the compiled step (run
    serially, part by part)."""
    from .rotations import polar_rotations

    mass = sm.vertex_masses(box.V, box.T)
    cl = sm.build_clusters(box.V, box.T, mass)
    ex = sm.prepare_examples(shapes, cl)
    X = shapes[0]
    c, F = sm.cluster_deformation(X, cl)
    R = polar_rotations(F)
    U = np.swapaxes(R, 1, 2) @ F
    w, _ = sm.estimate_weights(U, ex)
    parts = {
        "clusters (centres, A_pq A_qq)": lambda: sm.cluster_deformation(X, cl),
        "polar decomposition (SVD)": lambda: polar_rotations(F),
        "weights (least squares, clamp)": lambda: sm.estimate_weights(U, ex),
        "goals (blend, rotate, average)": lambda: cl.Avg @ sm.member_goals(c, R, cl, w, ex),
        "damping + floor": lambda: sm.collide_floor(X, sm.rigid_damping(X, X * 0, mass, 0.01), X[:, 1] * 0, -0.3, 0.5, 0.2, 0.06, 1 / 300),
    }
    rows = []
    for name, f in parts.items():
        sec, _ = _best(lambda: [f() for _ in range(50)], 3)
        rows.append({"section": "simulation", "knob": "part", "setting": f"numpy part: {name}", "seconds": sec / 50})
        log(f"  numpy part {name:34s} {1e6 * sec / 50:8.1f} us")
    # the compiled step's parts, each run serially on a falling, deforming box
    s = Simulator(box.V, box.T, shapes, sm.Params(floor_height=-0.6))
    s.reset(shapes[0] + [0, 0.3, 0])
    s.advance(50)
    for name, sec in s.part_costs().items():
        rows.append({"section": "simulation", "knob": "part", "setting": f"compiled part: {name}", "seconds": sec})
        log(f"  compiled part {name:40s} {1e6 * sec:8.1f} us")
    return rows


def _accuracy(box, shapes, quick, log) -> list[dict]:
    """Trajectory and weight error against a run with a very small time step (0.5 s of a drop
    with the bend example)."""
    T_end = 0.5
    shapes = shapes[:1]  # one example: weight switching between four makes the drop chaotic

    def traj(dt, rings=1, fast=True):
        # Mueller's alpha is a per-step fraction: the stiffness is alpha / dt^2, so the same
        # material at another dt has alpha scaled by dt^2 (0.2 at 1/300 s)
        p = sm.Params(dt=dt, alpha=min(1.0, 0.2 * (dt * 300) ** 2), floor_height=-0.6)
        s = Simulator(box.V, box.T, shapes, p, rings=rings, fast=fast)
        s.reset(box.V + [0, 0.3, 0], np.tile([0.5, 0, 0], (box.n, 1)))
        n = int(round(T_end / dt))
        ws = []
        t = time.perf_counter()
        for k in range(n):
            s.step()
            if (k + 1) % max(1, n // 50) == 0:
                ws.append(s.state.w.copy())
        return s.state.X.copy(), np.array(ws), n / (time.perf_counter() - t)

    ref_dt = 1 / 3000
    Xr, Wr, _ = traj(ref_dt)
    rows = []
    diag = box.diagonal
    for dt in ([1 / 1000, 1 / 300, 1 / 100] if quick else [1 / 1000, 1 / 600, 1 / 300, 1 / 150, 1 / 100, 1 / 60, 1 / 30]):
        X, W, sps = traj(dt)
        err = float(np.abs(X - Xr).max() / diag)
        werr = float(np.abs(W[-1] - Wr[-1]).max())
        rows.append({"section": "simulation", "knob": "dt", "setting": f"dt = 1/{round(1 / dt)}", "dt": dt, "steps_per_second": sps, "seconds": 1 / sps, "sim_seconds_per_second": sps * dt,
                     "trajectory_error": err, "weight_error": werr, "error": err})
        log(f"simulation dt 1/{round(1 / dt):4d}: {sps:8.0f} steps/s ({sps * dt:6.1f} x real time), trajectory error {100 * err:.2f}% of diagonal, weight error {werr:.3f}")
    for rings in (1, 2):
        X, W, sps = traj(1 / 300, rings=rings)
        err = float(np.abs(X - Xr).max() / diag)
        rows.append({"section": "simulation", "knob": "cluster_rings", "setting": f"{rings}-ring clusters, dt 1/300", "steps_per_second": sps, "seconds": 1 / sps, "trajectory_error": err, "error": err})
    Xn, Wn, sps = traj(1 / 300, fast=False)
    Xf, Wf, spf = traj(1 / 300, fast=True)
    rows.append({"section": "simulation", "knob": "polar", "setting": "numpy step: SVD polar", "steps_per_second": sps, "seconds": 1 / sps, "error": float(np.abs(Xn - Xr).max() / diag)})
    rows.append({"section": "simulation", "knob": "polar", "setting": "compiled step: Newton polar on SO(3)", "steps_per_second": spf, "seconds": 1 / spf, "error": float(np.abs(Xf - Xr).max() / diag),
                 "difference_to_numpy": float(np.abs(Xf - Xn).max() / np.abs(Xn).max())})
    return rows


# ----------------------------------------------------------------------------- cache


def bench_cache(log: Callable) -> list[dict]:
    """Five strokes on one view against five separate runs; a re-run that only changes the simulation."""
    import tempfile

    from .cache import ExampleCache
    from .experiment import PAPER_EXPERIMENT, experiment_from_dict
    from .runner import compute

    strokes = [{"name": f"s{i}", "view": "front", "points": (np.asarray(TRIANGLE) * (1 + 0.03 * i) - 9 * i).tolist()} for i in range(5)]
    base = {**PAPER_EXPERIMENT, "mesh": {"primitive": "sphere", "resolution": 5}}
    base.pop("simulation")
    together = experiment_from_dict({**base, "strokes": strokes})
    t_together, _ = _best(lambda: compute(together), 1)
    t_apart = sum(_best(lambda s=s: compute(experiment_from_dict({**base, "strokes": [s]})), 1)[0] for s in strokes)
    rows = [{"section": "cache", "knob": "views", "setting": "5 strokes, one run (view work shared)", "seconds": t_together},
            {"section": "cache", "knob": "views", "setting": "5 strokes, 5 separate runs", "seconds": t_apart}]
    log(f"cache: 5 strokes in one run {t_together:.2f} s, in 5 runs {t_apart:.2f} s")
    with tempfile.TemporaryDirectory() as d:
        cache = ExampleCache(Path(d))
        sims = [experiment_from_dict({**base, "strokes": strokes[:2], "simulation": {"steps": 50, "alpha": a}}) for a in (0.1, 0.2, 0.3, 0.4)]
        t_cold = sum(_best(lambda e=e: compute(e), 1)[0] for e in sims)
        compute(sims[0], cache=cache)
        t_warm = sum(_best(lambda e=e: compute(e, cache=cache), 1)[0] for e in sims)
    rows += [{"section": "cache", "knob": "sweep", "setting": "alpha sweep (4 points), no cache", "seconds": t_cold},
             {"section": "cache", "knob": "sweep", "setting": "alpha sweep (4 points), examples cached", "seconds": t_warm}]
    log(f"cache: alpha sweep without cache {t_cold:.2f} s, with {t_warm:.2f} s")
    return rows


# ----------------------------------------------------------------------------- driver


def _cold_compile_seconds() -> float:
    """Seconds ``kernels.warm_up`` takes in a fresh process with an empty numba cache."""
    import os
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run([sys.executable, "-c", "from sketchex import kernels; print(kernels.warm_up())"], env={**os.environ, "NUMBA_CACHE_DIR": d},
                           capture_output=True, text=True, check=True)
    return float(r.stdout.split()[-1])


def run_bench(quick: bool = False, log: Callable = print, box_dir: Path | None = None, data_dir: Path | None = None) -> list[dict]:
    from . import kernels

    t = time.perf_counter()
    load = kernels.warm_up()
    rows = [{"section": "setup", "knob": "kernels", "setting": "numba kernels: compile or load from cache", "seconds": load}]
    log(f"numba kernels ready in {load:.2f} s (compiled on first use, then loaded from the on-disk cache)")
    if not quick:
        cold = _cold_compile_seconds()
        rows.append({"section": "setup", "knob": "compile", "setting": "numba kernels: first compile (empty cache)", "seconds": cold})
        log(f"numba kernels: first compile with an empty cache {cold:.1f} s")
    rows += bench_examples(quick, log)
    rows += bench_methods(log)
    rows += bench_real(quick, log, data_dir)
    rows += bench_simulation(quick, log, box_dir)
    rows += bench_cache(log)
    rows.append({"section": "setup", "knob": "total", "setting": "benchmark wall time", "seconds": time.perf_counter() - t})
    return rows


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points no other point beats on both time and error (lower is better)."""
    idx = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for j, (t2, e2) in enumerate(points) if j != i):
            idx.append(i)
    return idx


def _n(x: float) -> str:
    return f"{x:,.0f}"


def _table(intro: str | None, header: list[str], body: list[str]) -> list[str]:
    """Markdown lines of one table (``body`` rows already formatted), with an intro line."""
    return ([intro, ""] if intro else []) + ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + body + [""]


def bench_markdown(rows: list[dict]) -> str:
    """The README's tables (method comparison, speed and accuracy) from benchmark rows."""
    by = lambda section, knob: [r for r in rows if r["section"] == section and r.get("knob") == knob]  # noqa: E731
    out = []
    meth = by("methods", "method")
    if meth:
        cell = lambda r: f"{r['iou']:.3f} / {100 * r['hausdorff_rel']:.1f}% / {r['folds']} / {r['inverted_tets']}"  # noqa: E731
        body = []
        for case in dict.fromkeys(r["case"] for r in meth):
            a, b = (next(r for r in meth if r["case"] == case and r["method"] == m) for m in ("paper", "improved"))
            body.append(f"| {case} | {_n(a['tets'])} | {cell(a)} | {cell(b)} | {1000 * b['seconds']:.0f} |")
        out += _table(None, ["case", "tets", "paper: IoU / Hausdorff / folds / inverted", "improved: IoU / Hausdorff / folds / inverted", "improved, ms per stroke"], body)
    real = by("real", "stroke")
    if real:
        body, stage_body = [], []
        stages = ["fit", "arap", "unproject", "repair", "outline"]
        for name in dict.fromkeys(r["mesh"] for r in real):
            for view in dict.fromkeys(r["view"] for r in real if r["mesh"] == name):
                cells = []
                for method in ("paper", "improved"):
                    g = [r for r in real if r["mesh"] == name and r["view"] == view and r["method"] == method]
                    if not g:
                        cells.append("")
                        continue
                    ms = [1000 * r["seconds"] for r in g]
                    cells.append(f"{min(r['iou'] for r in g):.3f} / {100 * max(r['hausdorff_rel'] for r in g):.1f}% / {sum(r['folds'] for r in g)} / {sum(r['inverted_tets'] for r in g)} / "
                                 f"{np.median(ms):.0f} ({max(ms):.0f}) / {sum(bool(r['failed']) for r in g)}")
                imp = [r for r in real if r["mesh"] == name and r["view"] == view and r["method"] == "improved"]
                body.append(f"| {name} | {_n(imp[0]['vertices'])} / {_n(imp[0]['tets'])} | {view} | {cells[0]} | {cells[1]} | {imp[0]['prepare_seconds']:.2f} |")
                stage_body.append(f"| {name}, {view} | " + " | ".join(f"{np.median([1000 * r.get('stage_' + k, 0.0) for r in imp]):.1f}" for k in stages)
                                  + f" | {np.median([1000 * r['evaluate_seconds'] for r in imp]):.0f} | {max(r['rounds'] for r in imp)} |")
        out += _table("**Real meshes** (strokes made from each view's outline: itself, inflated 1.1, squashed 0.7, sheared, an ellipse and a square around it; "
                      "worst of the six strokes, ms per stroke as median (max), failed = strokes whose example fails its checks):",
                      ["mesh", "vertices / tets", "view", "paper: IoU / Hausdorff / folds / inverted / ms / failed", "improved: IoU / Hausdorff / folds / inverted / ms / failed", "improved per-view preparation, s"], body)
        out += _table("Per stage, improved method, median ms per stroke (outline: the refit rounds' re-tracing; evaluation, the silhouette measured for the checks and the rounds, apart):",
                      ["mesh, view", *stages, "evaluation", "most rounds"], stage_body)
    res = by("examples", "resolution")
    if res:
        out += _table("**Example generation** (triangle stroke, front view, after the per-view preparation):",
                      ["mesh", "method", "ms per stroke", "per-view + per-mesh preparation, s", "IoU", "inverted tets"],
                      [f"| sphere, {_n(r['tets'])} tets | {r['method']} | {1000 * r['seconds']:.1f} | {r['prepare_seconds']:.2f} | {r['iou']:.4f} | {r['inverted_tets']} |" for r in res])
        stages = [k[6:] for k in res[0] if k.startswith("stage_") and k != "stage_total"]
        out += _table("Per stage, improved method (ms per stroke; the same runs):", ["mesh", *stages],
                      [f"| sphere, {_n(r['tets'])} tets | " + " | ".join(f"{1000 * r['stage_' + k]:.2f}" for k in stages) + " |" for r in res if r["method"] == "improved"])
        line = []
        g = by("examples", "growth")
        if g:
            line.append(f"Per-stroke time grows like tets^{g[0]['exponent']:.2f}.")
        base = by("examples", "baseline")
        if len(base) == 2:
            line.append(f"Baseline: a fresh view preparation per stroke costs {1000 * base[0]['seconds']:.0f} ms against {1000 * base[1]['seconds']:.0f} ms shared ({_n(base[0]['tets'])} tets).")
        out += [" ".join(line), ""]
    speed = by("simulation", "speed")
    if speed:
        body = []
        for r in speed:
            if "compiled" not in r["setting"]:
                continue
            name = r["setting"].rsplit(", compiled", 1)[0]
            ref = next((x for x in speed if x["setting"] == f"{name}, numpy reference"), None)
            peer = r.get("peer_steps_per_second")
            body.append(f"| {name} | {_n(r['steps_per_second'])} | {_n(ref['steps_per_second']) if ref else ''} | {_n(peer) if peer else ''} |")
        out += _table("**Simulation** (steps per second, dt = 1/300 s, a drop onto a floor; the compiled step advances 5 steps per call as a run does):",
                      ["mesh", "compiled", "numpy reference", "Koyama's C++"], body)
        line = []
        loop = by("simulation", "baseline")
        if loop:
            line.append(f"Baseline, a Python loop over clusters with one SVD each: {_n(loop[0]['steps_per_second'])} steps/s on the box.")
        g, ge = by("simulation", "growth"), by("simulation", "growth_examples")
        if g:
            line.append(f"Step time grows like vertices^{g[0]['exponent']:.2f}.")
        if ge:
            e = ge[0]
            line.append(f"With examples it grows like examples^{e['exponent']:.2f} (1 to 8 on the box: {1e6 * e['seconds_per_example']:.1f} us per example on {1e6 * e['seconds_at_zero']:.1f} us).")
        out += [" ".join(line), ""]
    parts = by("simulation", "part")
    if parts:
        num = [r for r in parts if r["setting"].startswith("numpy part: ")]
        com = [r for r in parts if r["setting"].startswith("compiled part: ")]
        us = lambda r: f"{1e6 * r['seconds']:.1f}" if r else ""  # noqa: E731
        label = lambda r, k: r["setting"][k:] if r else ""  # noqa: E731
        pairs = [(num[i] if i < len(num) else None, com[i] if i < len(com) else None) for i in range(max(len(num), len(com)))]
        out += _table("Cost of each part of one step on the box with its four examples, microseconds (the compiled parts run serially here; the step runs clusters, goals and the velocity update on both cores):",
                      ["numpy reference part", "us", "compiled part", "us"], [f"| {label(a, 12)} | {us(a)} | {label(b, 15)} | {us(b)} |" for a, b in pairs])
    dts = by("simulation", "dt")
    if dts:
        out += _table("Trajectory error against a run at dt = 1/3000 s (0.5 s of a drop with the bend example; `alpha` scaled with dt^2 so the material is the same):",
                      ["dt", "steps/s", "x real time", "trajectory error (of the diagonal)", "weight error"],
                      [f"| {r['setting'][5:]} | {_n(r['steps_per_second'])} | {r['sim_seconds_per_second']:.0f} | {100 * r['trajectory_error']:.2f}% | {r['weight_error']:.3f} |" for r in dts])
    polar = [r for r in by("simulation", "polar") if "difference_to_numpy" in r]
    if polar:
        out += [f"The compiled step's Newton polar decomposition differs from the numpy step's SVD by {polar[0]['difference_to_numpy']:.1e} (relative positions after 0.5 s).", ""]
    kern, cold = by("setup", "kernels"), by("setup", "compile")
    if kern:
        first = f"; the first compile, with an empty cache, took {cold[0]['seconds']:.1f} s" if cold else ""
        out += [f"Numba kernels: compiled on first use and cached on disk; loading them from the cache took {kern[0]['seconds']:.2f} s in this run{first}.", ""]
    v, sw = by("cache", "views"), by("cache", "sweep")
    if len(v) == 2 and len(sw) == 2:
        out += [f"**Work a scene does not need:** five strokes in one run {v[0]['seconds']:.2f} s against five runs {v[1]['seconds']:.2f} s; a four-point `simulation.alpha` sweep "
                f"{sw[0]['seconds']:.2f} s without the example cache, {sw[1]['seconds']:.2f} s with it.", ""]
    return "\n".join(out)


def write_bench(rows: list[dict], out: Path) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(rows, indent=2, default=float))
    (out / "bench.md").write_text(bench_markdown(rows) + "\n")
    cols = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("section", "knob", "setting"), k))
    with open(out / "bench.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = [out / "bench.csv", out / "bench.json", out / "bench.md"]
    for section, err_key, title, time_key in (("examples", "error", "example generation: time per stroke vs error", "seconds"), ("simulation", "error", "simulation: time per step vs trajectory error", "seconds")):
        pts = [r for r in rows if r["section"] == section and r.get(err_key) is not None and r.get(time_key)]
        if not pts:
            continue
        fig, ax = plt.subplots(figsize=(7, 4.5))
        xs = [r[time_key] for r in pts]
        ys = [max(r[err_key], 1e-16) for r in pts]
        front = set(pareto(list(zip(xs, ys))))
        for i, r in enumerate(pts):
            ax.scatter(xs[i], ys[i], s=40, c="tab:red" if i in front else "tab:blue", zorder=3)
            ax.annotate(r["setting"], (xs[i], ys[i]), fontsize=6, xytext=(3, 3), textcoords="offset points")
        order = sorted(front, key=lambda i: xs[i])
        ax.plot([xs[i] for i in order], [ys[i] for i in order], "r--", lw=1, label="Pareto front")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("seconds (per stroke)" if section == "examples" else "seconds per step")
        ax.set_ylabel("1 - IoU, residual or Hausdorff" if section == "examples" else "trajectory error (fraction of diagonal)")
        ax.set_title(title)
        ax.legend()
        fig.tight_layout()
        p = out / f"bench_{section}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    speed = [r for r in rows if r.get("knob") in ("speed", "peer", "baseline") and r["section"] == "simulation"]
    if speed:
        fig, ax = plt.subplots(figsize=(8, 4.5))
        names = [r["setting"] for r in speed]
        ax.barh(range(len(speed)), [r["steps_per_second"] for r in speed], color=["tab:gray" if "peer" in n else "tab:orange" if "numpy" in n or "loop" in n else "tab:green" for n in names])
        ax.set_yticks(range(len(speed)), names, fontsize=7)
        ax.set_xscale("log")
        ax.set_xlabel("steps per second")
        ax.set_title("simulation speed: compiled (green), numpy (orange), Koyama's C++ (grey)")
        fig.tight_layout()
        p = out / "bench_speed.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written
