"""``sketchex bench``'s ``material`` section: does the default solver (``fem``) give one material
at every resolution, on the meshes people bring, and how fast (see :mod:`sketchex.tools.bench`).

- ``drop``: a 1 m box meshed at 125, 729, 4,913 and 15,625 vertices, dropped 0.3 m onto a
  floor for 4 s, with a soft, the default and a stiff material of the table
  (:data:`MATERIALS`), and shape matching's default beside it: the largest shape error (RMS
  distance to the rest shape after the best rigid fit, over the diagonal), at the end, the
  inverted tets (most, at the end), the volume at the end, the fastest point over the impact speed.
- ``real``: the cow and Spot (normalised to length 2, when the data is there) and the
  creature, dropped 0.3 m onto a floor for 3 s, with the default material; the creature also
  with ``CREATURE_E``, in which its legs carry it.
- ``speed``: simulated seconds per wall-clock second, both cores: the 10,125-vertex lattice
  over Koyama's box's extent with his four examples, and his 225-vertex box with them, fem
  and shape matching (at its own dt); fem's cost of each part of a step on the lattice.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from .. import mesh as mesh_mod
from ..mesh import signed_volumes
from ..sim.fem_simulator import make_simulator
from ..sim.params import Params
from .bench_sim import LATTICES, koyama_files, koyama_lattice
from .rows import Row

DT = 1 / 30  # the largest time step measured to keep the drop's figures (the bench's 1/100 gives the same agreement, a firmer impact)
MATERIALS = {"soft": 1.5e5, "default": Params().youngs_modulus, "stiff": 1e6}  # Young's modulus, Pa; Poisson's ratio and density the defaults
DROP = 0.3
CREATURE_E = 3e6  # the creature's legs buckle under its weight below about 2.4e6 Pa (Euler's load of a 0.45 m leg of radius 0.11 m, one end free, against a quarter of 786 kg)
LATTICE_CELLS = (4, 8, 16, 24)  # 125, 729, 4,913 and 15,625 vertices


def shape_error(X: np.ndarray, V: np.ndarray) -> float:
    """RMS distance of ``X`` to the rest shape ``V`` after the best rigid fit (Kabsch), over
    ``V``'s bounding-box diagonal."""
    a, b = X - X.mean(0), V - V.mean(0)
    U, _, Wt = np.linalg.svd(b.T @ a)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Wt))]) @ Wt
    return float(np.sqrt(((a - b @ R) ** 2).sum(1).mean()) / np.linalg.norm(V.max(0) - V.min(0)))


def drop(m: mesh_mod.TetMesh, params: Params, seconds: float, examples=(), record_every: int = 1) -> dict:
    """Drop ``m`` ``DROP`` above a floor just under it for ``seconds``; the figures."""
    floor = float(m.V[:, 1].min()) - DROP
    p = Params(**{**params.__dict__, "floor_height": floor})
    s = make_simulator(m.V, m.T, list(examples), p)
    r = s.run(int(round(seconds / p.dt)), record_every)
    err = np.array([shape_error(X, m.V) for X in r.positions])
    rest = signed_volumes(m.V, m.T)
    inv = np.array([int((signed_volumes(X, m.T) <= 0).sum()) for X in r.positions])
    impact = float(np.sqrt(2 * Params().gravity * DROP))
    return {"max_error": float(err.max()), "end_error": float(err[-1]), "inverted_max": int(inv.max()), "inverted_end": int(inv[-1]),
            "volume_end": float(signed_volumes(r.positions[-1], m.T).sum() / rest.sum()), "speed_ratio": r.stats.max_speed / impact, "stats": r.stats,
            "times": r.times, "errors": err, "tets": len(m.T), "last": r.positions[-1]}


def _row(knob: str, case: str, variant: str, m, p: Params, f: dict) -> Row:
    st = f["stats"]
    return Row("material", knob, f"{case}, {variant}", case=case, variant=variant, vertices=m.n, tets=m.m, dt=p.dt, seconds=st.stepping_seconds / max(st.steps, 1),
               steps_per_second=st.steps_per_second, sim_seconds_per_second=(st.steps_per_second or 0.0) * p.dt, error=f["max_error"], inverted_tets=f["inverted_end"],
               volume_ratio=f["volume_end"],
               stages={"end_error": f["end_error"], "inverted_max": f["inverted_max"], "inverted_max_fraction": f["inverted_max"] / f["tets"], "speed_ratio": f["speed_ratio"],
                       "iterations": st.iterations or 0.0, "min_tet_volume_ratio": st.min_tet_volume_ratio},
               series={"times": f["times"].tolist(), "errors": f["errors"].tolist()})


def _normalised(m: mesh_mod.TetMesh, length: float = 2.0) -> mesh_mod.TetMesh:
    ext = m.V.max(0) - m.V.min(0)
    V = (m.V - (m.V.max(0) + m.V.min(0)) / 2) * (length / ext.max())
    return mesh_mod.TetMesh(V, m.T, m.reoriented, m.source)


def bench_material(quick: bool, log: Callable, data_dir: Path | None, box_dir: Path | None = None) -> list[Row]:
    rows = []
    cells = LATTICE_CELLS[:2] if quick else LATTICE_CELLS
    for name, E in ({"default": MATERIALS["default"]} if quick else MATERIALS).items():
        for c in cells:
            m = mesh_mod.box(size=(1.0, 1.0, 1.0), cells=(c, c, c))
            p = Params(dt=DT, youngs_modulus=E)
            f = drop(m, p, 2.0 if quick else 4.0)
            rows.append(_row("drop", f"box {m.n:,}", name, m, p, f))
            log(f"material drop {name:7s} E {E:.3g} Pa, box {m.n:6,d}: largest shape error {100 * f['max_error']:.2f}%, at the end {100 * f['end_error']:.2f}%, "
                f"inverted most {f['inverted_max']} / end {f['inverted_end']}, volume {f['volume_end']:.4f}, speed {f['speed_ratio']:.2f} x impact, "
                f"{f['stats'].iterations:.1f} iterations a step, {f['stats'].steps_per_second * DT:.2f} simulated s/s")
    if not quick:  # the classic solver on the same drops (its default alpha and dt)
        for c in cells:
            m = mesh_mod.box(size=(1.0, 1.0, 1.0), cells=(c, c, c))
            p = Params(solver="shape_matching")
            f = drop(m, p, 4.0, record_every=10)
            rows.append(_row("drop", f"box {m.n:,}", "shape_matching", m, p, f))
            log(f"material drop shape_matching alpha {p.alpha}, box {m.n:6,d}: largest shape error {100 * f['max_error']:.2f}%, at the end {100 * f['end_error']:.2f}%, "
                f"inverted most {f['inverted_max']} / end {f['inverted_end']}, volume {f['volume_end']:.4f}")
    meshes = {"creature": mesh_mod.creature(24)}
    if data_dir is not None and not quick:
        for name, rel in (("cow", "real/cow.vtu"), ("spot", "spot/spot.vtu")):
            if (Path(data_dir) / rel).exists():
                meshes[name] = _normalised(mesh_mod.load_mesh(Path(data_dir) / rel))
    runs = [(name, m, "default", Params(dt=DT)) for name, m in meshes.items()]
    runs.insert(1, ("creature", meshes["creature"], f"E {CREATURE_E:.0e} (its legs carry it)".replace("e+0", "e"), Params(dt=DT, youngs_modulus=CREATURE_E)))
    for name, m, variant, p in runs:
        f = drop(m, p, 1.5 if quick else 3.0)
        rows.append(_row("real", name, variant, m, p, f))
        log(f"material real {name:8s} {variant:10s} {m.n:6,d} vertices: speed {f['speed_ratio']:.2f} x impact, inverted most {f['inverted_max']} / end {f['inverted_end']}, "
            f"largest shape error {100 * f['max_error']:.2f}%, at the end {100 * f['end_error']:.2f}%, volume {f['volume_end']:.4f}, min tet volume ratio {f['stats'].min_tet_volume_ratio:.2f}")
    rows += _speed(quick, log, box_dir)
    return rows


def _seconds_per_step(box, shapes, p: Params, seconds: float):
    """The simulator of ``p`` on ``box`` dropped 0.3 m, warm, and its seconds per step over
    ``seconds`` of simulated time."""
    s = make_simulator(box.V, box.T, shapes, p)
    s.reset(box.V + [0, 0.3, 0])
    s.advance(2)  # loaded from the cache, warm
    steps = int(round(seconds / p.dt))
    t = time.perf_counter()
    s.advance(steps)
    return s, (time.perf_counter() - t) / steps


def _speed(quick: bool, log: Callable, box_dir: Path | None) -> list[Row]:
    files = koyama_files(box_dir)
    rows = []
    for cells in LATTICES[:1] if quick else (LATTICES[0], LATTICES[2]):
        box, shapes, which = koyama_lattice(cells, files)
        # fem at the bench's dt, then the classic solver beside it at its own
        for p, seconds in ((Params(dt=DT, floor_height=-0.5), 1.0 if quick else 3.0), (Params(solver="shape_matching", floor_height=-0.5), 0.5 if quick else 1.0)):
            s, sec = _seconds_per_step(box, shapes, p, seconds)
            iters = {"iterations": s.iterations_mean or 0.0} if p.solver == "fem" else {}
            rows.append(Row("material", "speed", f"box {box.n:,}, 4 examples ({which}), {p.solver}", case=f"box {box.n:,}", variant=p.solver, vertices=box.n, tets=box.m,
                            examples=4, dt=p.dt, seconds=sec, steps_per_second=1 / sec, sim_seconds_per_second=p.dt / sec, stages=iters))
            log(f"material speed box {box.n:6,d} with 4 examples ({which}), {p.solver}, dt 1/{round(1 / p.dt)}: {p.dt / sec:.2f} simulated s per s ({1 / sec:.0f} steps/s"
                + (f", {iters['iterations']:.1f} iterations a step)" if iters else ")"))
            if p.solver == "fem" and box.n > 1000:  # each part's cost per step (serially, on the falling box)
                for name, part in s.part_costs(30).items():
                    rows.append(Row("material", "part", name, case=f"box {box.n:,}", variant="fem", vertices=box.n, seconds=part))
                    log(f"  fem part {name:50s} {1e3 * part:8.2f} ms a step")
    return rows
