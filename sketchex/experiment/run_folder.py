"""The run folder: its layout, writing it whole, and reading it back typed.

What ``sketchex run`` writes, the one place these names are spelled::

    RUN/
      config.json          the experiment as validated (``Experiment.model_dump``)
      metrics.json         :class:`RunMetrics` (``schema_version`` first): the figures of the
                           mesh, the views, the strokes, the multi-view examples, the simulation
      mesh.vtu             the rest mesh (the examples' and frames' tets)
      examples/NAME.vtu    each example: the rest mesh's points moved, the same tets
      simulation.npz       :class:`SimulationFrames` (with a ``[simulation]`` table)
      recording.rrd        the Rerun recording (unless ``--no-record``)
      FAILED               what failed its checks (with ``--keep-failed``)
      export/FORMAT/       what ``sketchex export`` wrote (not written by the run)

Writing (:func:`write_run`) goes to a temporary folder beside the run that is renamed into
place at the end: a failed run leaves nothing half-written, and an existing run is only
replaced with ``force``. Reading (:func:`read_run`) gives typed objects; a missing or broken
file is a :class:`RunFolderError` whose one line names the file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
import types
import typing
import zipfile
from contextlib import contextmanager
from dataclasses import dataclass
from enum import Enum
from functools import cached_property
from pathlib import Path
from typing import Iterator

import numpy as np

from ..example.results import CombineRound, ExampleStats, Stage, ViewFit
from ..mesh import MeshError, TetMesh, load_mesh, save_mesh
from ..mesh.tetra import Tetrahedralized
from ..settings import plain_mode
from ..sim.results import SimStats
from .schema import Experiment

SCHEMA_VERSION = 1  # of metrics.json: raised when a key changes meaning or goes away

CONFIG = "config.json"
METRICS = "metrics.json"
MESH = "mesh.vtu"
EXAMPLES = "examples"  # a folder: NAME.vtu per example
EXAMPLE_SUFFIX = ".vtu"
SIMULATION = "simulation.npz"
RECORDING = "recording.rrd"
FAILED = "FAILED"
EXPORT = "export"  # sketchex export's default: RUN/export/FORMAT

FRAME_ARRAYS = ("times", "positions", "weights", "kinetic", "potential", "elastic")  # simulation.npz, with "examples"


class RunFolderError(ValueError):
    """A run folder that cannot be written or read as asked, with a one-line reason naming the file."""


# ----------------------------------------------------------------------------- plain values <-> typed


def plain(x):
    """``x`` as JSON values: a result's own ``as_dict()`` where it has one, dataclasses field
    by field, enums as their values, numpy scalars as Python's, non-finite floats as None."""
    if hasattr(x, "as_dict"):
        return plain(x.as_dict())
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: plain(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, Enum):
        return x.value
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    return x


def typed(tp, x):
    """The JSON value ``x`` as the annotation ``tp`` says: dataclasses (every key one of its
    fields), enums, tuples, dicts and optionals, recursively. A ``TypeError`` or
    ``ValueError`` for a value that does not fit."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if x is None:
            return None
        return typed(next(a for a in args if a is not type(None)), x)
    if x is None:
        return None
    if dataclasses.is_dataclass(tp):
        if not isinstance(x, dict):
            raise TypeError(f"{tp.__name__}: a table is needed, not {x!r:.40}")
        hints = typing.get_type_hints(tp)
        names = {f.name for f in dataclasses.fields(tp) if f.init}
        unknown = sorted(set(x) - names)
        if unknown:
            raise TypeError(f"{tp.__name__}: unknown key {unknown[0]!r}")
        missing = _missing(tp, x)
        if missing:
            raise TypeError(f"{tp.__name__}: no {missing[0]!r}")
        return tp(**{k: typed(hints[k], v) for k, v in x.items()})
    if isinstance(tp, type) and issubclass(tp, Enum):
        return tp(x)
    if origin is tuple:
        return tuple(typed(args[0], v) for v in x)
    if origin is list:
        return [typed(args[0], v) for v in x]
    if origin is dict:
        return {k: typed(args[1], v) for k, v in x.items()}
    return x


def _missing(cls, d: dict) -> list[str]:
    """The fields of the dataclass ``cls`` without a default that ``d`` does not give."""
    return [f.name for f in dataclasses.fields(cls) if f.init and f.name not in d and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]


# ----------------------------------------------------------------------------- metrics.json


@dataclass(frozen=True)
class MeshFigures:
    """The rest mesh: its size, where it came from, what loading and preparing it took."""

    source: str
    vertices: int
    tets: int
    surface_vertices: int
    interior_vertices: int
    surface_triangles: int
    reoriented_tets: int
    load_seconds: float
    prepare_seconds: float | None  # None: not prepared (every stroke's example came from the cache)
    prepared: bool
    tetrahedralized: Tetrahedralized | None  # a surface file made tets; None: read as tets or made


@dataclass(frozen=True)
class ViewFigures:
    """A view: its strokes, and when it was prepared its figures (absent from the file otherwise)."""

    prepared: bool
    strokes: tuple[str, ...]
    strokes_generated: tuple[str, ...]
    seconds: dict[str, float] | None = None
    notes: tuple[str, ...] | None = None
    contour_loops: int | None = None
    handles: int | None = None
    outline_points: int | None = None  # the improved method's outline ...
    outline_junctions: int | None = None
    outline_pieces: int | None = None
    planar_nodes: int | None = None
    planar_triangles: int | None = None

    def as_dict(self) -> dict:
        return {k: v for k, v in plain(dataclasses.asdict(self)).items() if v is not None}


@dataclass(frozen=True)
class StrokeFigures:
    """A stroke's example: its view, the cache, each stage's status, the time and its
    :class:`ExampleStats` (in the file, one table: the stats' keys beside the others)."""

    view: str
    cache: str  # "hit", "miss" or "off"
    stages: dict[str, Stage]
    seconds: dict[str, float]
    stats: ExampleStats

    def as_dict(self) -> dict:
        return {"view": self.view, "cache": self.cache, "stages": plain(self.stages), "seconds": plain(self.seconds), **plain(self.stats)}

    @classmethod
    def from_dict(cls, d: dict) -> StrokeFigures:
        d = dict(d)
        head = {k: d.pop(k) for k in ("view", "cache", "stages", "seconds")}
        return cls(head["view"], head["cache"], typed(dict[str, Stage], head["stages"]), head["seconds"], typed(ExampleStats, d))


@dataclass(frozen=True)
class MultiViewFigures:
    """A multi-view example's figures (``MultiViewExample.as_dict()``: all but its positions)."""

    strokes: tuple[str, ...]
    views: tuple[str, ...]
    outline_weight: float
    inverted_tets: int
    untangled: int
    failed: tuple[str, ...]
    notes: tuple[str, ...]
    seconds: dict[str, float]
    rounds: tuple[CombineRound, ...]
    fits: dict[str, ViewFit]
    rest_volume: float
    example_volume: float
    volume_ratio: float
    tet_volume_ratio_min: float
    tet_volume_ratio_max: float


@dataclass(frozen=True)
class SimulationFigures:
    """The simulation: the examples it ran with and its :class:`SimStats` (one table in the file)."""

    examples: tuple[str, ...]
    stats: SimStats

    def as_dict(self) -> dict:
        return {"examples": list(self.examples), **plain(self.stats)}

    @classmethod
    def from_dict(cls, d: dict) -> SimulationFigures:
        d = dict(d)
        return cls(tuple(d.pop("examples")), typed(SimStats, d))


@dataclass(frozen=True)
class RunMetrics:
    """Everything ``metrics.json`` says, typed; the file is :meth:`as_dict` and
    :meth:`from_dict` reads it back (``RunMetrics.from_dict(m.as_dict()) == m``)."""

    experiment: str
    status: str  # "ok", or "failed" (kept with --keep-failed)
    warnings: tuple[str, ...]
    failed: dict[str, tuple[str, ...]]  # stroke or multi-view example -> what failed its checks
    method: str
    kernel_load_seconds: float | None  # None: nothing compiled was needed
    mesh: MeshFigures
    views: dict[str, ViewFigures]
    strokes: dict[str, StrokeFigures]
    examples: dict[str, MultiViewFigures]
    simulation: SimulationFigures | None
    schema_version: int = SCHEMA_VERSION

    def as_dict(self) -> dict:
        d = {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)}
        return {"schema_version": d.pop("schema_version"), **d}

    @classmethod
    def from_dict(cls, d: dict) -> RunMetrics:
        """The metrics of a ``metrics.json`` of :data:`SCHEMA_VERSION`; ``ValueError``
        (or ``TypeError``, ``KeyError``) saying what does not fit."""
        if not isinstance(d, dict):
            raise TypeError("a table is needed")
        version = d.get("schema_version")
        if version != SCHEMA_VERSION:
            raise ValueError(f"schema_version {version!r}, this sketchex reads {SCHEMA_VERSION}" if version is not None else
                             "no schema_version (written by an older sketchex); run the experiment again")
        missing = _missing(cls, d)
        if missing:
            raise KeyError(missing[0])
        d = dict(d)
        d.pop("schema_version")
        strokes = {n: StrokeFigures.from_dict(s) for n, s in d.pop("strokes").items()}
        sim = d.pop("simulation")
        hints = typing.get_type_hints(cls)
        rest = {k: typed(hints[k], v) for k, v in d.items() if k in hints}
        unknown = sorted(set(d) - set(hints))
        if unknown:
            raise TypeError(f"unknown key {unknown[0]!r}")
        return cls(**rest, strokes=strokes, simulation=SimulationFigures.from_dict(sim) if sim is not None else None)


# ----------------------------------------------------------------------------- simulation.npz


@dataclass(frozen=True)
class SimulationFrames:
    """The recorded frames of a simulation: ``F`` frames of ``n`` vertices, ``K`` weights."""

    times: np.ndarray  # (F,) float
    positions: np.ndarray  # (F, n, 3) float
    weights: np.ndarray  # (F, K) float: the rest shape's, then each example's
    kinetic: np.ndarray  # (F,) float
    potential: np.ndarray  # (F,) gravity
    elastic: np.ndarray  # (F,)
    examples: tuple[str, ...]  # (K,) the weights' names: "rest", then the examples

    @classmethod
    def of(cls, sim, names) -> SimulationFrames:
        """The frames of a ``sim.results.SimResult`` run with the examples ``names``."""
        return cls(*(getattr(sim, k) for k in FRAME_ARRAYS), ("rest", *names))


def write_simulation(path, frames: SimulationFrames) -> None:
    np.savez_compressed(path, **{k: getattr(frames, k) for k in FRAME_ARRAYS}, examples=np.array(frames.examples))


def read_simulation(path) -> SimulationFrames:
    """The frames in ``path`` (a ``simulation.npz``), or a one-line :class:`RunFolderError`."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in (*FRAME_ARRAYS, "examples") if k not in z.files]
            if missing:
                raise RunFolderError(f"{path}: no array {missing[0]!r}: not a {SIMULATION} that sketchex run wrote")
            arrays = {k: z[k] for k in FRAME_ARRAYS}
            names = tuple(str(n) for n in z["examples"])
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        if isinstance(exc, RunFolderError):
            raise
        raise RunFolderError(f"{path}: cannot be read ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    return SimulationFrames(**arrays, examples=names)


# ----------------------------------------------------------------------------- reading


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"{path}: not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{path}: not readable JSON ({str(exc).splitlines()[0]})") from None


def read_metrics(path) -> RunMetrics:
    """The metrics of the run folder ``path``, or a one-line :class:`RunFolderError` naming ``metrics.json``."""
    f = Path(path) / METRICS
    data = _read_json(f)
    try:
        return RunMetrics.from_dict(data)
    except KeyError as exc:
        raise RunFolderError(f"{f}: not the metrics of a run (no {exc.args[0]!r})") from None
    except (TypeError, ValueError) as exc:
        raise RunFolderError(f"{f}: not the metrics of a run ({exc})") from None


def is_run(path) -> bool:
    """Whether ``path`` holds a finished run (runs are renamed into place whole: its metrics are its last file)."""
    return (Path(path) / METRICS).is_file()


def recording_path(path) -> Path:
    """Where the run folder ``path`` keeps its recording (it may have none: ``--no-record``)."""
    return Path(path) / RECORDING


class RunFolder:
    """A run folder read back: each part typed, read when first asked for (:func:`read_run`)."""

    def __init__(self, path):
        self.path = Path(path)

    @cached_property
    def metrics(self) -> RunMetrics:
        return read_metrics(self.path)

    @cached_property
    def config(self) -> dict:
        """The experiment the run ran, every setting with its value (``Experiment.model_dump``:
        defaults included, so not validated again: the schema's checks of which keys a file
        gives cannot be replayed on it)."""
        f = self.path / CONFIG
        data = _read_json(f)
        if not isinstance(data, dict) or "name" not in data:
            raise RunFolderError(f"{f}: not the settings of an experiment (no name)")
        return data

    @cached_property
    def mesh(self) -> TetMesh:
        f = self.path / MESH
        if not f.is_file():
            raise RunFolderError(f"{f}: not found (runs before sketchex 0.1 wrote it only for surface files); run the experiment again")
        return _mesh(f)

    @cached_property
    def examples(self) -> dict[str, TetMesh]:
        """Each example's mesh by name, in name order."""
        d = self.path / EXAMPLES
        return {f.stem: _mesh(f) for f in sorted(d.glob(f"*{EXAMPLE_SUFFIX}"))} if d.is_dir() else {}

    @cached_property
    def simulation(self) -> SimulationFrames | None:
        """The simulation's frames; None for an experiment without one."""
        f = self.path / SIMULATION
        return read_simulation(f) if f.is_file() else None

    @property
    def recording(self) -> Path | None:
        f = recording_path(self.path)
        return f if f.is_file() else None


def _mesh(f: Path) -> TetMesh:
    try:
        return load_mesh(f)
    except MeshError as exc:
        raise RunFolderError(str(exc)) from None


def read_run(path) -> RunFolder:
    """The run folder ``path``, each part read when first asked for (so a run whose metrics an
    older sketchex wrote still exports); a one-line :class:`RunFolderError` for a folder that
    is not a run, or for a part that is missing or broken when it is read."""
    path = Path(path)
    if not path.is_dir():
        raise RunFolderError(f"{path}: not a run folder (no such folder); give the folder `sketchex run` wrote")
    if not is_run(path):
        raise RunFolderError(f"{path}: not a run folder (no {METRICS}); give the folder `sketchex run` wrote")
    return RunFolder(path)


# ----------------------------------------------------------------------------- writing


def check_target(out, force: bool) -> Path:
    """``out`` as a path, if a run may be written there: a RunFolderError for an existing one without ``force``."""
    out = Path(out)
    if out.exists() and not force:
        raise RunFolderError(f"{out}: output folder exists (use --force to replace it)")
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"{out}: exists and is not a folder")
    return out


@dataclass(frozen=True)
class RunWriter:
    """Writes the parts of a run into the folder ``path`` (the temporary one of :func:`write_run`)."""

    path: Path

    def config(self, exp: Experiment) -> None:
        (self.path / CONFIG).write_text(json.dumps(exp.model_dump(mode="json"), indent=2))

    def mesh(self, V: np.ndarray, T: np.ndarray) -> None:
        save_mesh(self.path / MESH, V, T)

    def example(self, name: str, X: np.ndarray, T: np.ndarray) -> None:
        save_mesh(self.path / EXAMPLES / f"{name}{EXAMPLE_SUFFIX}", X, T)

    def simulation(self, frames: SimulationFrames) -> None:
        write_simulation(self.path / SIMULATION, frames)

    def metrics(self, metrics: RunMetrics) -> None:
        (self.path / METRICS).write_text(json.dumps(metrics.as_dict(), indent=2))

    def failed(self, lines: list[str]) -> None:
        (self.path / FAILED).write_text("these examples fail their own checks; written for inspection\n" + "\n".join(lines) + "\n")

    @property
    def recording(self) -> Path:
        """Where the recording goes (written by ``logging_.record_run``)."""
        return recording_path(self.path)


@contextmanager
def write_run(out, force: bool = False) -> Iterator[RunWriter]:
    """A :class:`RunWriter` into a temporary folder beside ``out``, renamed to ``out`` when the
    block ends without an exception (an existing ``out`` replaced only with ``force``);
    removed otherwise, leaving ``out`` as it was."""
    out = check_target(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    plain_mode(tmp, folder=True)  # renamed into the run folder: a folder's usual permissions, not mkdtemp's private ones
    try:
        (tmp / EXAMPLES).mkdir()  # also when there is none to write
        yield RunWriter(tmp)
        _commit(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _commit(tmp: Path, out: Path) -> None:
    if out.exists():
        trash = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, trash / "run")
        os.replace(tmp, out)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(tmp, out)
