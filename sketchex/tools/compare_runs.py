"""Are two run folders the same run? For checking that a change of the code's house leaves
behaviour alone: run the shipped experiments before and after, then

    python -m sketchex.tools.compare_runs BEFORE AFTER [--ignore KEY ...]

with BEFORE and AFTER either two run folders or two folders of run folders (compared by
name). Equal means: the same files; ``config.json`` equal; ``metrics.json`` equal but for
the wall-clock figures (keys naming seconds or a pace) and the keys given to ``--ignore``
(new on purpose: ``schema_version``, or a path as ``simulation/solver``); every array of
``simulation.npz`` and every mesh file bit for bit; ``recording.rrd`` the same rows of every
entity. Prints a line per run and exits 1 if any differs.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import meshio
import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from ..experiment.run_folder import METRICS, is_run

CLOCK = re.compile(r"seconds|per_second")  # keys of wall-clock figures, which differ run to run


def _without_clock(x):
    if isinstance(x, dict):
        return {k: _without_clock(v) for k, v in x.items() if not CLOCK.search(k)}
    if isinstance(x, list):
        return [_without_clock(v) for v in x]
    return x


def _without(x, keys: tuple[str, ...]):
    """The metrics ``x`` without the keys ``keys`` (each a path of keys, ``a/b``, from the top)."""
    if not isinstance(x, dict):
        return x
    here = {k for k in keys if "/" not in k}
    deeper = {}
    for k in keys:
        if "/" in k:
            head, rest = k.split("/", 1)
            deeper.setdefault(head, []).append(rest)
    return {k: _without(v, tuple(deeper.get(k, ()))) for k, v in x.items() if k not in here}


def _json_diff(a, b, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{where}/{k}: only in {'the first' if k in a else 'the second'}" for k in sorted(set(a) ^ set(b))]
        for k in a.keys() & b.keys():
            out += _json_diff(a[k], b[k], f"{where}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (u, v) in enumerate(zip(a, b)) for d in _json_diff(u, v, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {a!r:.60} != {b!r:.60}"]


def _npz_diff(a: Path, b: Path) -> list[str]:
    with np.load(a, allow_pickle=False) as A, np.load(b, allow_pickle=False) as B:
        out = [f"{a.name}: array {k!r} only in one" for k in sorted(set(A.files) ^ set(B.files))]
        for k in sorted(set(A.files) & set(B.files)):
            x, y = A[k], B[k]
            if x.shape != y.shape:
                out.append(f"{a.name}[{k}]: shape {x.shape} != {y.shape}")
            elif not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                gap = float(np.nanmax(np.abs(x.astype(float) - y.astype(float)))) if x.dtype.kind in "fiub" else float("nan")
                out.append(f"{a.name}[{k}]: differs (largest gap {gap:.3g})")
        return out


def _mesh_diff(a: Path, b: Path) -> list[str]:
    A, B = meshio.read(a), meshio.read(b)
    if not np.array_equal(A.points, B.points):
        return [f"{a.name}: points differ (largest gap {float(np.abs(A.points - B.points).max()) if A.points.shape == B.points.shape else float('nan'):.3g})"]
    ca, cb = [(c.type, c.data) for c in A.cells], [(c.type, c.data) for c in B.cells]
    if len(ca) != len(cb) or any(t != u or not np.array_equal(x, y) for (t, x), (u, y) in zip(ca, cb)):
        return [f"{a.name}: cells differ"]
    return []


def _entities(path: Path) -> dict:
    """Every entity's rows of a recording, without the row ids, in the order of its timelines
    (the stream cuts its chunks by wall-clock time, so two equal runs can batch them apart)."""
    parts: dict = {}
    for ch in RrdReader(path).stream().to_chunks():
        t = pa.Table.from_batches([ch.to_record_batch()])
        t = t.drop_columns([c for c in t.column_names if c.startswith("rerun.controls") or c == "RecordingInfo:start_time"])  # row ids; the wall clock
        parts.setdefault((ch.entity_path, ch.is_static), []).append(t)
    out = {}
    for key, tables in parts.items():
        t = pa.concat_tables(tables, promote_options="permissive")
        if not key[1]:
            timelines = [c for c in t.column_names if ":" not in c]
            t = t.sort_by([(c, "ascending") for c in timelines]) if timelines else t
        out[key] = t
    return out


def _rrd_diff(a: Path, b: Path) -> list[str]:
    A, B = _entities(a), _entities(b)
    out = [f"{a.name}: entity {k[0]} ({'static' if k[1] else 'temporal'}) only in one" for k in sorted(set(A) ^ set(B))]
    for k in sorted(set(A) & set(B)):
        x, y = A[k], B[k]
        if x.column_names != y.column_names or x.num_rows != y.num_rows:
            out.append(f"{a.name}: {k[0]}: {x.num_rows} rows, columns {x.column_names} != {y.num_rows} rows, {y.column_names}")
        elif not x.equals(y):
            bad = [c for c in x.column_names if not x[c].equals(y[c])]
            out.append(f"{a.name}: {k[0]}: {', '.join(bad)} differ")
    return out


def compare_runs(a: Path, b: Path, ignore: tuple[str, ...] = ()) -> list[str]:
    """What differs between run folders ``a`` and ``b`` (empty: the same run); ``ignore``:
    metrics keys left out (paths ``a/b`` from the top of ``metrics.json``)."""
    fa = {p.relative_to(a) for p in a.rglob("*") if p.is_file()}
    fb = {p.relative_to(b) for p in b.rglob("*") if p.is_file()}
    out = [f"{p}: only in {a if p in fa else b}" for p in sorted(fa ^ fb)]
    for p in sorted(fa & fb):
        x, y = a / p, b / p
        if p.name == METRICS:
            ma, mb = (_without_clock(_without(json.loads(f.read_text()), ignore)) for f in (x, y))
            out += [f"{METRICS}{d}" for d in _json_diff(ma, mb)]
        elif p.suffix == ".json":
            out += [f"{p}{d}" for d in _json_diff(json.loads(x.read_text()), json.loads(y.read_text()))]
        elif p.suffix == ".npz":
            out += _npz_diff(x, y)
        elif p.suffix in (".vtu", ".msh", ".vtk"):
            out += _mesh_diff(x, y)
        elif p.suffix == ".rrd":
            out += _rrd_diff(x, y)
        elif x.read_bytes() != y.read_bytes():
            out.append(f"{p}: bytes differ")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--ignore", action="append", default=[], metavar="KEY", help="a metrics.json key new on purpose (a/b for a nested one); repeatable")
    args = ap.parse_args(argv)
    for p in (args.before, args.after):
        if not p.is_dir():
            print(f"{p}: not a folder", file=sys.stderr)
            return 2
    single = is_run(args.before)
    names = [""] if single else sorted({p.name for p in args.before.iterdir() if p.is_dir()} | {p.name for p in args.after.iterdir() if p.is_dir()})
    differ = 0
    for name in names:
        a, b = args.before / name, args.after / name
        diffs = compare_runs(a, b, tuple(args.ignore)) if a.is_dir() and b.is_dir() else [f"only in {a if a.is_dir() else b}"]
        differ += bool(diffs)
        print(f"{name or a}: " + ("equal" if not diffs else f"{len(diffs)} differences"))
        for d in diffs[:20]:
            print(f"    {d}")
    print(f"{len(names) - differ} of {len(names)} runs equal")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
