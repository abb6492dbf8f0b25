"""Parameter sweeps: one base experiment over a grid or a list of points.

A sweep file (TOML)::

    name = "alpha"
    base = "paper_sphere_triangle.toml"      # relative to the sweep file
    [grid]                                   # every combination ...
    "simulation.alpha" = [0.05, 0.1, 0.2]
    "mesh.resolution" = [1, 2]
    # ... or an explicit list:
    # [[points]]
    # "simulation.alpha" = 0.1

Each point runs into ``OUT/points/<id>`` (the id names the values). A finished point (its
folder exists: runs are written atomically) is not run again, so an interrupted sweep
resumes. A point that fails is reported in the table with its error; the others go on.
``OUT/summary.csv`` and ``summary.json`` hold one row per point (:class:`SweepRow`),
``summary.png`` a plot.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import hashlib
import itertools
import json
import multiprocessing
import socket
import tomllib
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable
from urllib.parse import urlparse

from .run_folder import RunFolderError, RunMetrics, is_run, read_metrics
from .runner import RunError, run
from .schema import ConfigError, experiment_from_dict, read_toml

POINTS = "points"  # OUT/points/<id>: each point's run folder
SUMMARY = "summary"  # OUT/summary.csv, .json, .png


@dataclass(frozen=True)
class Figures:
    """The summary figures of one run (None: the run has no such thing, as a simulation)."""

    iou_min: float | None = None
    hausdorff_rel_max: float | None = None
    inverted_tets: int | None = None
    folds: int | None = None
    example_seconds: float | None = None
    steps_per_second: float | None = None
    max_speed: float | None = None
    min_tet_volume_ratio: float | None = None
    weights_clamped: int | None = None


FIGURES = tuple(f.name for f in dataclasses.fields(Figures))


@dataclass(frozen=True)
class SweepRow:
    """One point of a sweep: its id, its values of the swept keys, how it went, its figures."""

    id: str
    values: dict[str, Any]
    status: str = "ok"  # or "failed"
    error: str = ""
    resumed: bool | None = None  # True: finished by an earlier sweep, not run again
    figures: Figures = field(default_factory=Figures)

    def as_dict(self) -> dict:
        """The row of summary.csv and summary.json."""
        return {"id": self.id, **self.values, "status": self.status, "error": self.error, "resumed": self.resumed, **dataclasses.asdict(self.figures)}


def summary_csv(out) -> Path:
    return Path(out) / f"{SUMMARY}.csv"


def load_sweep(path) -> dict:
    """Read a sweep file: ``{"name", "base", "base_dir", "points": [ {key: value} ]}``."""
    path = Path(path)
    data = read_toml(path, "sweep")
    unknown = set(data) - {"name", "base", "grid", "points"}
    if unknown:
        raise ConfigError(f"{path}: {sorted(unknown)[0]}: unknown key")
    if "base" not in data:
        raise ConfigError(f"{path}: base: the base experiment file is required")
    base = (path.parent / data["base"]).resolve()
    if not base.is_file():
        raise ConfigError(f"{path}: base: {data['base']} not found")
    if ("grid" in data) == ("points" in data):
        raise ConfigError(f"{path}: give exactly one of [grid] or [[points]]")
    if "grid" in data:
        grid = data["grid"]
        for k, v in grid.items():
            if not isinstance(v, list) or not v:
                raise ConfigError(f"{path}: grid.{k}: a non-empty list of values is needed")
        keys = list(grid)
        points = [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]
    else:
        points = data["points"]
    return {"name": data.get("name", path.stem), "base": base, "points": points}


def apply(data: dict, point: dict) -> dict:
    """The base experiment's data with dotted keys of ``point`` set (``simulation.alpha``,
    ``views.0.fov_y_deg``); missing tables are created, so validation names bad keys."""
    out = copy.deepcopy(data)
    for key, value in point.items():
        node: Any = out
        parts = key.split(".")
        for p in parts[:-1]:
            if isinstance(node, list):
                node = node[int(p)]
            else:
                node = node.setdefault(p, {})
        if isinstance(node, list):
            node[int(parts[-1])] = value
        else:
            node[parts[-1]] = value
    return out


def point_id(i: int, point: dict) -> str:
    text = json.dumps(point, sort_keys=True)
    return f"{i:03d}-" + hashlib.sha1(text.encode()).hexdigest()[:8]


def _error(exc: Exception) -> str:
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"


def run_point(base: str, point: dict, out: str, record: bool) -> SweepRow:
    """Run one point (in a worker process) into the folder ``out``; its row (never raises)."""

    row = SweepRow(Path(out).name, point)
    try:
        data = tomllib.loads(Path(base).read_text())
        exp = experiment_from_dict(apply(data, point), f"{Path(base).name} + {point}", Path(base).parent)
        res = run(exp, out, force=False, record=record)
        return dataclasses.replace(row, figures=figures(res.metrics))
    except Exception as exc:  # a failing point is a row of the table, not the end of the sweep
        return dataclasses.replace(row, status="failed", error=_error(exc))


def figures(metrics: RunMetrics) -> Figures:
    """The summary figures of one run's metrics."""
    st = [s.stats for s in metrics.strokes.values()]
    secs = [s.seconds["total"] for s in metrics.strokes.values()]
    sim = metrics.simulation.stats if metrics.simulation is not None else None
    return Figures(
        iou_min=min((s.iou for s in st), default=None),
        hausdorff_rel_max=max((s.hausdorff_rel for s in st), default=None),
        inverted_tets=sum(s.inverted_tets for s in st) if st else None,
        folds=sum(s.folds for s in st) if st else None,
        example_seconds=sum(secs) if st else None,
        **({k: getattr(sim, k) for k in ("steps_per_second", "max_speed", "min_tet_volume_ratio", "weights_clamped")} if sim is not None else {}),
    )


def _resumed(pid: str, point: dict, folder: Path) -> SweepRow:
    """The row of a point an earlier sweep finished, from its metrics."""
    try:
        return SweepRow(pid, point, resumed=True, figures=figures(read_metrics(folder)))
    except RunFolderError as exc:
        return SweepRow(pid, point, status="failed", error=_error(exc), resumed=True)


def _reachable(scheduler: str, timeout: float = 3.0) -> None:
    """Raise OSError when nothing listens at a ``tcp://host:port`` scheduler address (other
    addresses are left to dask)."""

    u = urlparse(scheduler)
    if u.scheme == "tcp" and u.hostname and u.port:
        with socket.create_connection((u.hostname, u.port), timeout=timeout):
            pass


def run_sweep(sweep: dict, out, jobs: int = 1, scheduler: str | None = None, record: bool = False, progress: Callable | None = None) -> list[SweepRow]:
    """Run every point not already finished; write the summary table and plot; return its rows."""
    out = Path(out)
    (out / POINTS).mkdir(parents=True, exist_ok=True)
    points = sweep["points"]
    ids = [point_id(i, p) for i, p in enumerate(points)]
    rows: dict[int, SweepRow] = {}
    todo = []
    for i, (pid, p) in enumerate(zip(ids, points)):
        folder = out / POINTS / pid
        if is_run(folder):
            rows[i] = _resumed(pid, p, folder)
        else:
            todo.append(i)
    done = len(rows)
    progress = progress or (lambda *a: None)
    progress("sweep points", done, len(points))
    args = [(str(sweep["base"]), points[i], str(out / POINTS / ids[i]), record) for i in todo]
    if scheduler:
        from dask.distributed import Client  # here: the 'dask' extra, optional
        from dask.distributed import as_completed as dask_completed

        try:
            _reachable(scheduler)  # a refused address answers at once (dask's Client retries for its whole timeout)
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError, ValueError) as exc:
            raise RunError(f"--scheduler {scheduler}: cannot connect ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
        with client:
            futures = {client.submit(run_point, *a, pure=False): i for i, a in zip(todo, args)}
            for fut in dask_completed(futures):
                rows[futures[fut]] = fut.result()
                done += 1
                progress("sweep points", done, len(points))
    elif jobs > 1 and len(todo) > 1:
        # spawn, not fork: a forked child would inherit numba's OpenMP threads mid-flight
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(run_point, *a): i for i, a in zip(todo, args)}
            for fut in as_completed(futures):
                rows[futures[fut]] = fut.result()
                done += 1
                progress("sweep points", done, len(points))
    else:
        for i, a in zip(todo, args):
            rows[i] = run_point(*a)
            done += 1
            progress("sweep points", done, len(points))
    keys = sorted({k for p in points for k in p})
    table = [dataclasses.replace(rows[i], values={k: p.get(k) for k in keys}) for i, p in enumerate(points)]
    write_summary(table, keys, out)
    return table


def write_summary(rows: list[SweepRow], keys: list[str], out: Path) -> None:
    out = Path(out)
    table = [r.as_dict() for r in rows]
    (out / f"{SUMMARY}.json").write_text(json.dumps(table, indent=2))
    cols = list(table[0]) if table else []
    with open(summary_csv(out), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(table)
    try:
        _plot(table, keys, out / f"{SUMMARY}.png")
    except ImportError:  # matplotlib is optional for sweeps
        pass


def _plot(table: list[dict], keys: list[str], path: Path) -> None:
    import matplotlib  # here: 0.1-0.25 s to import, and only the sweep's plot needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in table if r["status"] == "ok"]
    shown = [f for f in ("iou_min", "hausdorff_rel_max", "example_seconds", "steps_per_second", "max_speed", "min_tet_volume_ratio") if any(r.get(f) is not None for r in ok)]
    fig, axes = plt.subplots(1, max(1, len(shown)), figsize=(4 * max(1, len(shown)), 3.4), squeeze=False)
    key = keys[0] if keys else None
    for ax, f in zip(axes[0], shown):
        xs = [r[key] for r in ok] if key else list(range(len(ok)))
        numeric = all(isinstance(x, (int, float)) for x in xs)
        xv = xs if numeric else list(range(len(xs)))
        ax.plot(xv, [r[f] for r in ok], "o")
        ax.set_xlabel(key or "point")
        ax.set_title(f)
        if not numeric:
            ax.set_xticks(xv, [str(x) for x in xs], rotation=45)
    failed = [r for r in table if r["status"] != "ok"]
    fig.suptitle(f"{len(ok)} points ok, {len(failed)} failed")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
