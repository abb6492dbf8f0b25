"""Compile (or load from numba's disk cache) every kernel a run uses, before any timed stage.

The kernels live beside the stages they speed up (``example/_*_kernels.py``,
``sim/_step_kernels.py``, ``sim/_fem_kernels.py``, ``_sparse_kernels.py``); numba compiles one build per argument
types, so they are warmed up through the code that calls them, on tiny inputs, and get
exactly the builds a run needs. This module sits above the stages: it imports them, none
imports it (the runner and the benchmark call it).
"""

from __future__ import annotations

import importlib.util
import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

KERNEL_MODULES = ("sketchex.example._untangle_kernels", "sketchex.example._arap2d_kernels", "sketchex.example._repair_kernels", "sketchex.example._metrics_kernels",
                  "sketchex.sim._step_kernels", "sketchex.sim._fem_kernels", "sketchex._sparse_kernels")


COLD_SECONDS = 150  # about what compiling every kernel takes on a 2-core machine (sketchex bench: "cold compile")


def cold_kernels() -> list[str]:
    """The kernel modules numba has no disk cache of yet (their first use compiles them), as
    far as can be told: none when ``NUMBA_CACHE_DIR`` moves the cache elsewhere."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return []
    cold = []
    for name in KERNEL_MODULES:
        origin = Path(importlib.util.find_spec(name).origin)
        if not any((origin.parent / "__pycache__").glob(f"{origin.stem}.*.nbi")):
            cold.append(name.rsplit(".", 1)[-1].strip("_"))
    return cold


def warm_up(say: Callable[[str], None] | None = None) -> float:
    """Compile or load every kernel; returns the seconds spent. ``say`` is told, once, when
    they are to be compiled (the first run on a machine: about ``COLD_SECONDS``) and how long
    it took."""
    cold = cold_kernels() if say is not None else []
    if cold:
        say(f"compiling the numba kernels ({', '.join(cold)}): first run on this machine only, about {COLD_SECONDS} s; then loaded from the disk cache")
    took = _warm_up()
    if cold:
        say(f"kernels compiled in {took:.0f} s")
    return took


def _warm_up() -> float:
    from .camera import Camera
    from .example.arap2d import Arap2D
    from .example.metrics import silhouette_fidelity
    from .example.repair import Repair
    from .example.untangle import Untangler
    from .mesh import make_mesh
    from .sim.fem_simulator import FemSimulator
    from .sim.shape_matching import Params
    from .sim.simulator import Simulator

    t = time.perf_counter()
    # 2D ARAP's flip-safe refine and the L-BFGS untangling rounds (2D, 3D, with the screen term)
    P = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    F = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    Arap2D(P, F, np.arange(4)).refine(P + [0.1, 0], P * 1.2, iterations=3)
    Arap2D(P, F, np.arange(4)).refine(P + [0.1, 0], P * 1.2, iterations=3, compiled=False)  # the numpy loop's kernels
    bent = P.copy()
    bent[4] = [1.5, 0.5]  # folds two triangles
    Untangler(F, P).run(bent, np.arange(5) == 4)
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float)
    T = np.array([[0, 1, 2, 3], [1, 2, 3, 4]])
    pushed = V.copy()
    pushed[4] = [-1, -1, -1]  # inverts the second tet
    Untangler(T, V).run(pushed, np.arange(5) == 4)
    # the repair's sweeps (and its untangling fallback with the screen term)
    m = make_mesh(V, T)
    cam = Camera(eye=(0.5, 0.5, 5.0), target=(0.5, 0.5, 0.0))
    P3, d = cam.project(V)
    moved = P3.copy()
    moved[4] = P3[0]  # squeezes the second tet and its triangles
    Repair(m, cam, P3, d).run(cam.to_view(cam.unproject(moved, d)), moved, np.array([[0, 0], [600, 0], [600, 600], [0, 600]], float), np.arange(5) == 0, 1.0)
    # the silhouette's rasteriser
    silhouette_fidelity(P3, m.F, np.array([[0, 0], [600, 0], [600, 600], [0, 600]], float), samples=20)
    # both builds of the shape-matching step, and the fem step (both builds of its passes: one call)
    for parallel in (True, False):
        s = Simulator(V, T, [V * 1.1], Params(floor_height=-1.0))
        s.use_threads(parallel)
        s.advance(2)
    FemSimulator(V, T, [V * 1.1], Params(floor_height=-1.0)).advance(2)
    return time.perf_counter() - t
