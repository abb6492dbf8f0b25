"""Compile (or load from numba's disk cache) every kernel a run uses, before any timed stage.

The kernels live beside the stages they speed up (``example/_*_kernels.py``,
``sim/_step_kernels.py``, ``sim/_fem_kernels.py``, ``_sparse_kernels.py``); numba compiles one build per argument
types, so they are warmed up through the code that calls them, on tiny inputs, and get
exactly the builds a run needs. This module sits above the stages: it imports them, none
imports it (the runner and the benchmark call it).
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import importlib.util
import os
import pickle
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
from numba.core.dispatcher import Dispatcher

from .camera import Camera
from .example.improved.repair import Repair
from .example.improved.untangle import Untangler
from .example.shared.arap2d import Arap2D
from .example.shared.metrics import silhouette_fidelity
from .mesh import make_mesh
from .sim.fem_simulator import FemSimulator
from .sim.shape_matching import Params
from .sim.simulator import Simulator

KERNEL_MODULES = ("sketchex.example.improved._untangle_kernels", "sketchex.example.shared._arap2d_kernels", "sketchex.example.improved._repair_kernels", "sketchex.example.shared._metrics_kernels",
                  "sketchex.sim._step_kernels", "sketchex.sim._fem_kernels", "sketchex._sparse_kernels")


COLD_SECONDS = 110  # about what compiling every kernel takes on a 2-core machine, its parts at once (105 s measured; 157-169 s one part after another)


def cold_kernels() -> list[str]:
    """The kernel modules numba has no disk cache of yet (their first use compiles them): no
    index file of theirs in ``__pycache__`` beside them (or anywhere under ``NUMBA_CACHE_DIR``)."""
    elsewhere = os.environ.get("NUMBA_CACHE_DIR")
    cold = []
    for name in KERNEL_MODULES:
        origin = Path(importlib.util.find_spec(name).origin)
        found = Path(elsewhere).rglob(f"{origin.stem}.*.nbi") if elsewhere else (origin.parent / "__pycache__").glob(f"{origin.stem}.*.nbi")
        if not any(found):
            cold.append(name.rsplit(".", 1)[-1].strip("_"))
    return cold


def warm_up(say: Callable[[str], None] | None = None) -> float:
    """Compile or load every kernel; returns the seconds spent. On a machine's first run (no
    disk cache yet) the parts are compiled in processes of their own, at once, on the cores
    there are. ``say`` is told, once, when they are to be compiled (about ``COLD_SECONDS``) and
    how long it took. A disk cache another version of sketchex wrote that numba cannot read
    (:func:`_stale_cache`), or one built when a module the kernels take constants from read
    otherwise (:func:`stale_constants`), is removed and compiled again, saying so. One thread
    at a time (a sweep's points on a dask cluster's threads each warm up): the others wait,
    then find the kernels loaded."""
    with _WARMING:
        return _warm_up_once(say)


_WARMING = threading.Lock()


def _warm_up_once(say) -> float:
    t = time.perf_counter()
    stamps = _constants_stamps()  # the sources as they read at the start: what the builds below are made from
    changed = stale_constants(stamps)
    if changed:
        clear_cache(changed)
        if say is not None:
            say(f"a module the kernels {', '.join(n.rsplit('.', 1)[-1].strip('_') for n in changed)} take constants from has changed since they were compiled: compiling them again")
    cold = cold_kernels()
    if cold and say is not None:
        say(f"compiling the numba kernels ({', '.join(cold)}): first run on this machine only, about {COLD_SECONDS} s; then loaded from the disk cache")
    compiled = bool(cold)
    if compiled and (os.cpu_count() or 1) > 1:
        _compile_apart(list(PARTS))  # each part on a core of its own; what failed there is compiled here
    try:
        _warm_up()
    except Exception as e:
        if not _stale_cache(e):
            raise
        removed = clear_cache()
        if say is not None:
            say(f"the numba kernels' disk cache is from another version of sketchex ({type(e).__name__}: {e}); removed its {removed} files, compiling again (about {COLD_SECONDS} s)")
        compiled = True
        if (os.cpu_count() or 1) > 1:
            _compile_apart(list(PARTS))
        _warm_up()
    _write_stamps(stamps)
    took = time.perf_counter() - t
    if compiled and say is not None:
        say(f"kernels compiled in {took:.0f} s")
    return took


def _cache_folders(name: str) -> set[Path]:
    """The folders numba caches module ``name``'s kernels in (``__pycache__`` beside it, a
    folder of its own under ``NUMBA_CACHE_DIR``, or the user-wide cache when that is not
    writable): no other checkout's."""
    module = importlib.import_module(name)
    return {Path(d._cache._cache_path) for d in vars(module).values()
            if isinstance(d, Dispatcher) and d.py_func.__module__ == name and hasattr(d._cache, "_cache_path")}


def _kernel_cache_files(names=None) -> list[Path]:
    """The disk cache files (index ``.nbi``, builds ``.nbc``) of the kernel modules ``names``
    (all of :data:`KERNEL_MODULES` by default)."""
    files: list[Path] = []
    for name in KERNEL_MODULES if names is None else names:
        stem = Path(importlib.util.find_spec(name).origin).stem
        files += [f for folder in _cache_folders(name) for pattern in (f"{stem}.*.nbi", f"{stem}.*.nbc") for f in folder.glob(pattern)]
    return files


def clear_cache(names=None) -> int:
    """Remove the disk cache of the kernel modules ``names`` (all by default); returns how
    many files went."""
    files = _kernel_cache_files(names)
    for f in files:
        f.unlink(missing_ok=True)
    return len(files)


def _imported_sources(name: str) -> list[Path]:
    """The package's own modules kernel module ``name`` imports from (its ``from .x import``
    lines): numba bakes the constants it reads from them into its builds, but checks only the
    kernel module's own source before it loads a cached build."""
    origin = Path(importlib.util.find_spec(name).origin)
    package = name.rsplit(".", 1)[0]
    found = []
    for node in ast.walk(ast.parse(origin.read_text())):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("sketchex")):
            base = importlib.util.resolve_name("." * node.level + (node.module or ""), package) if node.level else node.module
            for target in [base] + [f"{base}.{a.name}" for a in node.names]:
                try:
                    spec = importlib.util.find_spec(target)
                except (ImportError, ValueError):
                    continue
                if spec is not None and spec.origin and spec.origin.endswith(".py") and Path(spec.origin) != origin:
                    found.append(Path(spec.origin))
    return sorted(set(found))


def _constants_stamp(name: str) -> str:
    h = hashlib.sha1()
    for f in _imported_sources(name):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


STAMP = "{stem}.sketchex-imports"  # beside a kernel module's cache: the digest of the modules it imports from, when it was built


def _stamp_files(name: str) -> list[Path]:
    stem = Path(importlib.util.find_spec(name).origin).stem
    return [folder / STAMP.format(stem=stem) for folder in _cache_folders(name)]


def _constants_stamps() -> dict[str, str]:
    """Each kernel module's :func:`_constants_stamp`, as its sources read now."""
    return {name: _constants_stamp(name) for name in KERNEL_MODULES}


def stale_constants(now: dict[str, str] | None = None) -> list[str]:
    """The kernel modules whose cache was built when a module they import from (constants
    like ``tolerances.py``'s) read otherwise, or before this was recorded: numba would load
    those builds as they were. ``now``: :func:`_constants_stamps` (made here if not given)."""
    now = _constants_stamps() if now is None else now
    stale = []
    for name in KERNEL_MODULES:
        stamps = _stamp_files(name)
        unknown = not any(f.exists() for f in stamps) and _kernel_cache_files([name])  # built before stamps were kept: not known to be current
        if unknown or any(f.exists() and f.read_text().strip() != now[name] for f in stamps):
            stale.append(name)
    return stale


def _write_stamps(now: dict[str, str] | None = None) -> None:
    now = _constants_stamps() if now is None else now
    for name in KERNEL_MODULES:
        for f in _stamp_files(name):
            try:
                f.write_text(now[name] + "\n")
            except OSError:  # a read-only cache: numba's own check is all there is
                pass


def _stale_cache(error: BaseException) -> bool:
    """Whether ``error`` is numba failing to read a disk cache index written by other code:
    the index pickles the argument types of every build it holds, and one whose class has
    since been renamed or removed cannot be unpickled (numba reads the index before it
    checks that the source it was built from is unchanged)."""
    tb = error.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.endswith(os.path.join("numba", "core", "caching.py")):
            return isinstance(error, (AttributeError, ImportError, EOFError, pickle.UnpicklingError, TypeError, OSError))  # OSError: a file another process removed
        tb = tb.tb_next
    return False


def _warm_up() -> None:
    """Every part of :data:`PARTS`, in this process."""
    for part in PARTS.values():
        part()


def _compile_apart(names: list[str]) -> None:
    """Compile the parts ``names`` in processes of their own, at once (numba compiles on one
    core; each process writes its kernels' disk cache, which this one then loads; what one of
    them failed to compile, this process compiles itself)."""

    procs = [subprocess.Popen([sys.executable, "-c", f"from sketchex.warmup import PARTS; PARTS[{n!r}]()"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for n in names]
    for p in procs:
        p.wait()


def _example_part() -> None:
    # 2D ARAP's flip-safe refine and the L-BFGS untangling rounds (2D, 3D, with the screen term)
    P = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], float)
    F = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    Arap2D(P, F, np.arange(4)).refine(P + [0.1, 0], P * 1.2, iterations=3)
    Arap2D(P, F, np.arange(4)).refine(P + [0.1, 0], P * 1.2, iterations=3, compiled=False)  # the numpy loop's kernels
    bent = P.copy()
    bent[4] = [1.5, 0.5]  # folds two triangles
    Untangler(F, P).run(bent, np.arange(5) == 4)
    V, T = _TETS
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


def _shape_matching_part() -> None:
    V, T = _TETS
    for parallel in (True, False):  # both builds of the shape-matching step
        s = Simulator(V, T, [V * 1.1], Params(floor_height=-1.0))
        s.use_threads(parallel)
        s.advance(2)


def _fem_part() -> None:
    V, T = _TETS
    FemSimulator(V, T, [V * 1.1], Params(floor_height=-1.0)).advance(2)  # both builds of its passes: one call


_TETS = (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]], float), np.array([[0, 1, 2, 3], [1, 2, 3, 4]]))
PARTS = {"example": _example_part, "shape_matching": _shape_matching_part, "fem": _fem_part}  # what warm_up compiles, in processes of their own when cold
