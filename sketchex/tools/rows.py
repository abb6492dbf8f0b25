"""The benchmark's row: one measured figure with named fields (:mod:`sketchex.tools.bench`
measures, :mod:`sketchex.tools.report` and :func:`logging_.bench.record_bench` read)."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Callable


@dataclass(frozen=True)
class Row:
    """One measured figure. ``section`` and ``knob`` say what was measured, ``setting`` is a
    label for people; every other field is None where it does not apply."""

    section: str  # setup, examples, methods, real, volume, multiview, simulation, cache
    knob: str  # which series in the section (resolution, speed, part, dt, ...)
    setting: str
    seconds: float | None = None  # per stroke, per step, or in all
    error: float | None = None  # the accuracy figure plotted against seconds
    method: str | None = None  # improved, paper
    variant: str | None = None  # simulation: compiled, numpy, peer, loop
    case: str | None = None
    mesh: str | None = None
    view: str | None = None
    stroke: str | None = None
    vertices: int | None = None
    tets: int | None = None
    examples: int | None = None
    iou: float | None = None
    hausdorff_rel: float | None = None
    folds: int | None = None
    inverted_tets: int | None = None
    interior_residual: float | None = None
    interior_iterations: int | None = None
    prepare_seconds: float | None = None
    evaluate_seconds: float | None = None
    rounds: int | None = None
    failed: str | None = None
    stages: dict = field(default_factory=dict)  # stage -> seconds
    steps_per_second: float | None = None
    peer_steps_per_second: float | None = None
    parallel_from: int | None = None  # simulation speed rows: the vertices from which a run paces its two builds
    dt: float | None = None
    sim_seconds_per_second: float | None = None
    trajectory_error: float | None = None
    weight_error: float | None = None
    difference_to_numpy: float | None = None
    exponent: float | None = None
    seconds_per_example: float | None = None
    seconds_at_zero: float | None = None
    volume_ratio: float | None = None  # example volume over rest volume
    tet_volume_ratio_min: float | None = None
    series: dict = field(default_factory=dict)  # time series for plots (not in the CSV)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def best_of(f: Callable, repeat: int) -> tuple[float, object]:
    """The fastest of ``repeat`` calls of ``f`` in seconds, and its result."""
    best, out = math.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out
