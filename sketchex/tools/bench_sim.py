"""The simulation's benchmark rows: steps per second against Koyama's C++ and the numpy
reference, per part, accuracy against time step (see :mod:`sketchex.tools.bench`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from .. import mesh as mesh_mod
from ..deform import deform
from ..sim import shape_matching as sm
from ..sim.rotations import polar_rotations
from ..sim.scene import make_scene
from ..sim.simulator import CALL_STEPS, PARALLEL_FROM, Simulator
from .rows import Row, best_of

# Koyama's C++, his simulation code unchanged, headless, one thread, 32-bit floats, compiled
# with full optimisation for this processor (his clamp loop capped at 1,000 rounds), dt = 1/300 s,
# a floor; medians of 8 runs alternated with sketchex on this 2-core machine (issue 16). The 2k
# and 10k boxes are regular lattices over his box's extent with his examples interpolated.
PEER = {"box 225, 4 examples": 19554, "box 225, no examples": 26995, "box 2,025, 4 examples": 1270, "box 2,025, no examples": 1451,
        "box 10,125, 4 examples": 214, "box 10,125, no examples": 246}
LATTICES = ((4, 8, 4), (8, 24, 8), (14, 44, 14))  # cells of the 225, 2,025 and 10,125-vertex boxes (his extent 0.5 x 1.4 x 0.5)
HIS_CENTRE = (0.0, 0.8, 0.0)  # the centre of his box (y from 0.1 to 1.5)


def koyama_lattice(cells: tuple, files) -> tuple[mesh_mod.TetMesh, list[np.ndarray], str]:
    """The project's box over Koyama's box's extent with ``cells`` cells, and his four examples
    on it: interpolated (trilinear, his box is a 5 x 9 x 5 lattice) from his files when
    ``files`` (``koyama_files``) has them, else the analytic ones; and which it was."""

    b = mesh_mod.box(size=(0.5, 1.4, 0.5), cells=cells)
    box = mesh_mod.TetMesh(b.V + np.asarray(HIS_CENTRE), b.T, 0, f"box {cells} over Koyama's extent")
    if files is None:
        return box, [deform(b.V, kind, **kw) + np.asarray(HIS_CENTRE) for _, kind, kw in KOYAMA_ANALYTIC], "analytic examples"
    from scipy.interpolate import RegularGridInterpolator  # here: 0.45 s to import, for one benchmark's field

    his, shapes = files
    axes = [np.unique(np.round(his.V[:, a], 9)) for a in range(3)]
    index = [np.searchsorted(ax, np.round(his.V[:, a], 9)) for a, ax in enumerate(axes)]
    out = []
    for X in shapes:
        grid = np.zeros((len(axes[0]), len(axes[1]), len(axes[2]), 3))
        grid[index[0], index[1], index[2]] = X - his.V
        out.append(box.V + RegularGridInterpolator(axes, grid)(np.clip(box.V, [a[0] for a in axes], [a[-1] for a in axes])))
    return box, out, "his examples, interpolated"



def _box_mesh(n_target: int) -> mesh_mod.TetMesh:
    c = max(2, round(n_target ** (1 / 3)) - 1)
    return mesh_mod.box(size=(1.0, 1.0, 1.0), cells=(c, c, c))


def _steps_per_second(s: Simulator, steps: int) -> float:
    """Steps per second of a run recording every 5th step: the calls ``Simulator.run`` makes
    (its frames recorded inside the compiled calls, ``CALL_STEPS`` steps a call at most), without
    the frames' figures, which a run works out after the stepping and does not time."""
    s.reset(s.V + [0, 0.3, 0])
    s.advance(3)
    rec = s._recording(CALL_STEPS // 5, 5)
    done = 0
    t = time.perf_counter()
    while done < steps:
        done += s._advance(min(CALL_STEPS, steps - done), rec)[0]
    return done / (time.perf_counter() - t)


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


# experiments/koyama_box.toml in code: his demo on the project's box with analytic examples
# (tested to give the same shapes as the shipped file)
KOYAMA_ANALYTIC = (("bend", "bend", dict(axis="y", direction="x", angle_deg=90.0)), ("twist", "twist", dict(axis="y", angle_deg=90.0)),
                   ("shear", "shear", dict(axis="x", direction="y", strain=1.0)), ("shrink", "scale", dict(factor=(1.0, 0.5, 1.0))))
KOYAMA_DROP = dict(steps=1500, floor_height=-0.5, velocity=(0.6, 0.0, 0.0))  # his box starts 0.3 up; the project's box (centred) 1.1


def koyama_analytic() -> tuple[mesh_mod.TetMesh, list[np.ndarray]]:
    """The project's 225-vertex box (0.5 x 1.4 x 0.5, 4 x 8 x 4 cells) and its four analytic examples."""

    box = mesh_mod.box(size=(0.5, 1.4, 0.5), cells=(4, 8, 4))
    return box, [deform(box.V, kind, **kw) for _, kind, kw in KOYAMA_ANALYTIC]


def koyama_files(box_dir: Path | None):
    """Koyama's box and his four example files, or None when they are not there."""
    if box_dir is None or not (Path(box_dir) / "box.ele").exists():
        return None
    box = mesh_mod.load_mesh(Path(box_dir) / "box.ele")
    return box, [mesh_mod.load_points(Path(box_dir) / f"box_{k}.node", box.n) for k in ("bend", "twist", "shear", "shrink")]


def _koyama_demo(label: str, box, shapes, lift: float, log: Callable) -> Row:
    """His demo (the box dropped with its four examples), its weights and energies recorded."""
    s = Simulator(box.V, box.T, shapes, sm.Params(floor_height=KOYAMA_DROP["floor_height"]))
    s.reset(box.V + [0.0, lift, 0.0], np.tile(np.asarray(KOYAMA_DROP["velocity"], float), (box.n, 1)))
    res = s.run(KOYAMA_DROP["steps"], 5)
    st = res.stats
    log(f"simulation Koyama's demo, {label:26s}: {st.steps_per_second:7.0f} steps/s, max speed {st.max_speed:.2f} m/s, min tet volume ratio {st.min_tet_volume_ratio:.2f}, "
        f"final weights {np.round(res.weights[-1], 2).tolist()}")
    return Row("simulation", "koyama", label, case=label, variant="compiled", vertices=box.n, tets=box.m, examples=len(shapes), steps_per_second=st.steps_per_second,
               seconds=1 / st.steps_per_second, series=dict(times=res.times.tolist(), weights=res.weights.tolist(), kinetic=res.kinetic.tolist(), elastic=res.elastic.tolist(),
                                                              max_speed=st.max_speed, min_tet_volume_ratio=st.min_tet_volume_ratio))


def bench_simulation(quick: bool, log: Callable, box_dir: Path | None) -> list[Row]:
    rows = []
    files = koyama_files(box_dir)
    analytic = koyama_analytic()
    box, ex4 = files if files is not None else analytic  # the box of the part costs and accuracy rows
    more = [0.5 * (box.V + x) for x in ex4]  # four more: halfway to each example
    box_name = "box 225" if files is not None else "box 225 (analytic examples)"
    # the peer's variants: his box (or the project's, analytic) and the 2k and 10k lattices, with
    # his four examples and with none
    cases = [(f"{box_name}, 4 examples", box, ex4, PEER["box 225, 4 examples"] if files is not None else None),
             (f"{box_name}, no examples", box, [], PEER["box 225, no examples"] if files is not None else None)]
    for cells in LATTICES[1:]:
        m, shapes, how = koyama_lattice(cells, files)
        for label, sh in (("4 examples", shapes), ("no examples", [])):
            key = f"box {m.n:,}, {label}"
            cases.append((key + (f" ({how})" if sh else ""), m, sh, PEER.get(key) if files is not None else None))
    if files is not None:
        cases.append(("box 225 (analytic examples), 4 examples", analytic[0], analytic[1], None))
    cases += [(f"{box_name}, 1 example", box, ex4[:1], None), (f"{box_name}, 2 examples", box, ex4[:2], None), (f"{box_name}, 8 examples", box, ex4 + more, None)]
    if not quick:
        m = _box_mesh(50000)
        cases.append((f"box {m.n:,}, no examples", m, [], None))
    for name, m, shapes, peer in cases:
        p = sm.Params(floor_height=-0.6)
        # the compiled step as a run picks it (the pace from PARALLEL_FROM vertices), the serial
        # build on one thread, and the numpy reference
        for variant in ("compiled", "one thread", "numpy"):
            fast = variant != "numpy"
            s = Simulator(m.V, m.T, shapes, p, fast=fast)
            if variant == "one thread":
                s.use_threads(False)
            steps = (3000 if m.n < 1000 else 1000 if m.n < 5000 else 300 if m.n < 20000 else 60) if fast else (300 if m.n < 1000 else 20 if m.n < 20000 else 5)
            if quick:  # the figures' plumbing, not their precision
                steps = max(steps // 10, 5)
            sps = float(np.median([_steps_per_second(s, steps) for _ in range(3 if fast and not quick else 1)]))  # the median of 3 (the peer's figures are medians)
            rows.append(Row("simulation", "speed", f"{name}, {variant}", case=name, variant=variant, vertices=m.n, examples=len(shapes), steps_per_second=sps, seconds=1 / sps,
                            peer_steps_per_second=peer, parallel_from=PARALLEL_FROM))
            log(f"simulation {name:22s} {variant:10s}: {sps:9.0f} steps/s" + (f" (peer C++ {peer})" if peer else ""))
    for k, v in PEER.items():
        rows.append(Row("simulation", "peer", f"peer C++: {k}", case=k, variant="peer", steps_per_second=v, seconds=1 / v))
    rows.append(_koyama_demo("analytic examples, project's box", *analytic, 1.1, log))
    if files is not None:
        rows.append(_koyama_demo("his files", *files, 0.3, log))
    sec, _ = best_of(lambda: [_loop_step(box.V, box.T, ex4)() for _ in range(5)], 1)
    rows.append(Row("simulation", "baseline", f"{box_name}, Python loop over clusters, SVD each", variant="loop", steps_per_second=5 / sec, seconds=sec / 5))
    log(f"simulation baseline (loop over clusters): {5 / sec:.0f} steps/s")
    rows += _part_costs(box, ex4, log)
    rows += _accuracy(box, ex4, quick, log)
    speed = [r for r in rows if r.knob == "speed" and r.variant == "compiled"]
    pts = [(r.vertices, r.seconds) for r in speed if r.examples == 0]
    if len(pts) >= 2:  # growth: step time against vertices for the compiled plain step
        k = np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0]
        rows.append(Row("simulation", "growth", "step time ~ vertices^k", exponent=float(k)))
        log(f"simulation: step time grows like vertices^{k:.2f}")
    ex = sorted((r.examples, r.seconds) for r in speed if r.case.startswith(box_name + ",") and r.examples > 0)
    if len(ex) >= 2:  # growth with examples (box, compiled): the exponent over 1..8 and the cost of one more
        k = np.polyfit(np.log([e[0] for e in ex]), np.log([e[1] for e in ex]), 1)[0]
        slope, icpt = np.polyfit([e[0] for e in ex], [e[1] for e in ex], 1)
        rows.append(Row("simulation", "growth_examples", "step time ~ examples^k (box, 1 to 8 examples)", exponent=float(k), seconds_per_example=float(slope), seconds_at_zero=float(icpt)))
        log(f"simulation: step time grows like examples^{k:.2f} ({1e6 * slope:.1f} us per example on {1e6 * icpt:.1f} us)")
    return rows


def _part_costs(box, shapes, log) -> list[Row]:
    """Cost of each part of the step, for the numpy reference and for the compiled step (run
    serially, part by part)."""

    mass = sm.vertex_masses(box.V, box.T)
    cl = sm.build_clusters(box.V, box.T, mass)
    ex = sm.prepare_examples(shapes, cl)
    X = shapes[0]
    c, F = sm.cluster_deformation(X, cl)
    R = polar_rotations(F)
    U = np.swapaxes(R, 1, 2) @ F
    w, _ = sm.estimate_weights(U, ex)

    floor = make_scene(len(X), planes=[((0.0, -0.3, 0.0), (0.0, 1.0, 0.0), 0.5, 0.2)])
    free = np.ones(len(X), bool)
    parts = {
        "clusters (centres, A_pq A_qq)": lambda: sm.cluster_deformation(X, cl),
        "polar decomposition (SVD)": lambda: polar_rotations(F),
        "weights (least squares, clamp)": lambda: sm.estimate_weights(U, ex),
        "goals (blend, rotate, average)": lambda: cl.Avg @ sm.member_goals(c, R, cl, w, ex),
        "damping + floor": lambda: sm.collide_planes(X, sm.rigid_damping(X, X * 0, mass, 0.01), X * 0, floor, 0.06, 1 / 300, free),
    }
    rows = []
    for name, f in parts.items():
        sec, _ = best_of(lambda: [f() for _ in range(50)], 3)
        rows.append(Row("simulation", "part", name, variant="numpy", seconds=sec / 50))
        log(f"  numpy part {name:34s} {1e6 * sec / 50:8.1f} us")
    s = Simulator(box.V, box.T, shapes, sm.Params(floor_height=-0.6))  # the compiled parts, serially, on a falling, deforming box
    s.reset(shapes[0] + [0, 0.3, 0])
    s.advance(50)
    for name, sec in s.part_costs().items():
        rows.append(Row("simulation", "part", name, variant="compiled", seconds=sec))
        log(f"  compiled part {name:40s} {1e6 * sec:8.1f} us")
    return rows


def _accuracy(box, shapes, quick, log) -> list[Row]:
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

    Xr, Wr, _ = traj(1 / 3000)
    rows = []
    diag = box.diagonal
    for dt in ([1 / 1000, 1 / 300, 1 / 100] if quick else [1 / 1000, 1 / 600, 1 / 300, 1 / 150, 1 / 100, 1 / 60, 1 / 30]):
        X, W, sps = traj(dt)
        err = float(np.abs(X - Xr).max() / diag)
        werr = float(np.abs(W[-1] - Wr[-1]).max())
        rows.append(Row("simulation", "dt", f"dt = 1/{round(1 / dt)}", dt=dt, steps_per_second=sps, seconds=1 / sps, sim_seconds_per_second=sps * dt,
                        trajectory_error=err, weight_error=werr, error=err))
        log(f"simulation dt 1/{round(1 / dt):4d}: {sps:8.0f} steps/s ({sps * dt:6.1f} x real time), trajectory error {100 * err:.2f}% of diagonal, weight error {werr:.3f}")
    for rings in (1, 2):
        X, W, sps = traj(1 / 300, rings=rings)
        err = float(np.abs(X - Xr).max() / diag)
        rows.append(Row("simulation", "cluster_rings", f"{rings}-ring clusters, dt 1/300", steps_per_second=sps, seconds=1 / sps, trajectory_error=err, error=err))
    Xn, Wn, sps = traj(1 / 300, fast=False)
    Xf, Wf, spf = traj(1 / 300, fast=True)
    rows.append(Row("simulation", "polar", "numpy step: SVD polar", variant="numpy", steps_per_second=sps, seconds=1 / sps, error=float(np.abs(Xn - Xr).max() / diag)))
    rows.append(Row("simulation", "polar", "compiled step: Newton polar on SO(3)", variant="compiled", steps_per_second=spf, seconds=1 / spf, error=float(np.abs(Xf - Xr).max() / diag),
                    difference_to_numpy=float(np.abs(Xf - Xn).max() / np.abs(Xn).max())))
    return rows


