"""A simulation run's results: its frames (:class:`SimResult`) and its figures
(:class:`SimStats`, with each stage's status). Plain data, importable without numba."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum

import numpy as np

from .colliders import Colliders


class Stage(str, Enum):
    """What a part of the simulation did."""

    RAN = "ran"
    SKIPPED = "skipped"  # nothing for it to do (no examples, no floor)


class EarlyStop(str, Enum):
    OFF = "off"
    RAN_TO_END = "ran to the end"
    STOPPED = "stopped at rest"


@dataclass(frozen=True)
class SimStages:
    weights: Stage  # skipped without examples
    collisions: Stage  # skipped without a floor
    early_stop: EarlyStop


@dataclass(frozen=True)
class SimStats:
    """The figures of one simulation run."""

    steps: int
    stopped_at_rest: bool
    frames: int
    seconds: float
    stepping_seconds: float
    steps_per_second: float | None  # stepping only; recording frames is apart
    setup_seconds: float
    max_speed: float
    min_tet_volume_ratio: float
    floor_penetration: float | None
    floor_contacts: int
    weights_clamped: int
    speed_capped: int
    turns_limited: int  # rotation updates of inverted clusters held to max_turn (Params)
    step: str  # "compiled" or "numpy reference"
    solver: str  # "fem" or "shape_matching" (sim.params.Params.solver)
    iterations: float | None  # fem: quasi-Newton iterations per step, the mean
    iterations_max: int | None  # ... and the most in one step
    clusters: int  # shape_matching's (0 for fem)
    example_count: int
    stages: SimStages

    def as_dict(self) -> dict:
        """Plain values (enums as their values), for ``metrics.json``."""
        d = dataclasses.asdict(self)
        d["stages"] = {k: v.value for k, v in d["stages"].items()}
        return d


@dataclass
class SimResult:
    """Recorded frames and figures of one run."""

    times: np.ndarray  # (F,)
    positions: np.ndarray  # (F, n, 3)
    weights: np.ndarray  # (F, K)
    kinetic: np.ndarray  # (F,)
    potential: np.ndarray  # (F,) gravity
    elastic: np.ndarray  # (F,) elastic energy: shape matching's 1/2 alpha/h^2 sum m |g - x|^2, fem's sum V Psi
    stats: SimStats
    colliders: Colliders | None = None  # the scene's (sim.colliders), for the recording
