"""What a stroke produces: the example and its figures, as frozen dataclasses with named
fields (the runner, the CLI and the recording read these; nothing parses strings)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum

import numpy as np


class Stage(str, Enum):
    """What a stage did for one stroke."""

    RAN = "ran"
    REUSED = "reused"  # computed once per view or mesh and shared
    CACHED = "cached"  # the whole example came from the cache
    SKIPPED = "skipped"  # nothing for it to do (e.g. no interior vertex)


@dataclass(frozen=True)
class RepairStats:
    """Elements below the repair margin before and after, sweeps and vertex moves (improved method)."""

    tets_before: int = 0
    triangles_before: int = 0
    tets_after: int = 0
    triangles_after: int = 0
    sweeps: int = 0
    moves: int = 0

    def plus(self, other: "RepairStats") -> "RepairStats":
        """This round's and ``other``'s: counts before and work added, counts after ``other``'s."""
        return RepairStats(self.tets_before + other.tets_before, self.triangles_before + other.triangles_before, other.tets_after,
                           other.triangles_after, self.sweeps + other.sweeps, self.moves + other.moves)


@dataclass(frozen=True)
class RoundStats:
    """The silhouette and structure after one fit round (improved method)."""

    iou: float
    hausdorff_rel: float
    folds: int
    inverted_tets: int
    kind: str = "fit"  # "fit", "nudge" or "retrace" (see improved.method.Round)


@dataclass(frozen=True)
class ExampleStats:
    """The figures of one example. Evaluation figures are None when it was not evaluated;
    method-specific ones are None for the other method."""

    method: str
    notes: tuple[str, ...] = ()
    contour_points: int = 0
    # structure (METHOD.md section 7)
    folds: int = 0
    folds_front: int = 0
    folds_back: int = 0
    inverted_tets: int = 0
    flat_tets: int = 0
    # silhouette fidelity and depth
    iou: float | None = None
    hausdorff_px: float | None = None
    hausdorff_rel: float | None = None
    depth_error_rel: float | None = None
    outside_stroke_rel: float | None = None
    failed: tuple[str, ...] = ()  # what the example's own checks found wrong
    # fit and 2D stage
    corners: int = 0
    fitted_contour_crossings: int = 0
    arap_iterations: int = 0
    # interior
    interior: str = ""  # how interior vertices were placed
    interior_stage: Stage = Stage.RAN
    interior_iterations: int = 0
    interior_residual: float = 0.0
    interior_converged: bool = True
    # the paper's method
    line_fallbacks: int | None = None
    normal_line_crossings: int | None = None
    folds_step1: int | None = None
    # the improved method
    outline_points: int | None = None
    outline_junctions: int | None = None
    outline_pieces: int | None = None
    planar_nodes: int | None = None
    corners_pinned: int | None = None
    flattened_contour_triangles: int | None = None
    planar_folds: int | None = None
    planar_untangled: int | None = None
    repair: RepairStats | None = None
    rounds: tuple[RoundStats, ...] = ()
    round_kept: int | None = None
    # volume (example.post.volume): for either setting of pipeline.volume
    volume: str = "keep_depth"
    rest_volume: float | None = None
    example_volume: float | None = None
    volume_ratio: float | None = None  # example over rest
    tet_volume_ratio_min: float | None = None
    tet_volume_ratio_max: float | None = None
    depth_scale: float | None = None  # preserve: the scale of the depths about their mean

    def replace(self, **changes) -> "ExampleStats":
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict:
        """Plain values (enums as their values), for ``metrics.json``."""
        return _plain(dataclasses.asdict(self))


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, Enum):
        return x.value
    return x


@dataclass(frozen=True)
class Example:
    """Everything one stroke produced, intermediates included, so nothing is recomputed to log it."""

    stroke_name: str
    view: str
    method: str
    stroke: np.ndarray  # (s, 2) closed polygon, as validated
    contour_vertices: np.ndarray  # (c,) contour vertices (paper: of both sides, whose normal lines are used; improved: the front's)
    contour_points: np.ndarray  # (c, 2)
    contour_normals: np.ndarray  # (c, 2) the paper's contour normals
    line_hits: np.ndarray  # (c, 2) paper: the normal-line positions (fallbacks included); improved: none
    line_hit: np.ndarray  # (c,) bool, False where the fallback was used
    handles: np.ndarray  # (k,) vertices fixed in the 2D deformation (improved: on the outline)
    fitted: np.ndarray  # (b, 2) the fitted contour (improved: the outline's nodes on the stroke, in order)
    U2d: np.ndarray  # (n, 2) final 2D positions (surface rows meaningful)
    U2d_step1: np.ndarray  # (n, 2) paper: after Igarashi step 1; improved: as the map carried them, before repair
    X_surface: np.ndarray  # (n, 3) back-projected surface (improved: every vertex as the map carried it)
    X_interior_init: np.ndarray  # (n, 3) start of the interior relaxation
    X: np.ndarray  # (n, 3) the example
    stats: ExampleStats
    seconds: dict  # stage name -> seconds
    outline: np.ndarray | None = None  # improved: (b, 2) the rest outline's nodes, in order
    planar_T: np.ndarray | None = None  # improved: (t, 3) the outline region's triangles
    planar_rest: np.ndarray | None = None  # improved: (p, 2) their rest nodes
    planar: np.ndarray | None = None  # improved: (p, 2) the nodes on the stroke's region

    @property
    def failures(self) -> list[str]:
        """What the example's own checks found wrong (empty: it passed)."""
        return list(self.stats.failed)


# ----------------------------------------------------------------------------- one example from several views (post/multiview.py)


@dataclass(frozen=True)
class ViewFit:
    """How the example looks in one of its views, against that view's stroke."""

    view: str
    stroke: str
    iou: float
    hausdorff_rel: float
    hausdorff_px: float
    outside_stroke_rel: float
    folds: int  # surface triangles turned over in this view's picture (reported, not a failure: depth changes turn some)
    single_view_iou: float  # the view's own example, before combining


@dataclass(frozen=True)
class CombineRound:
    """One combination of the views' examples: its smallest IoU, inverted tets and outline
    weight; a remake that could not be made has none of them and says why it ``stopped``."""

    min_iou: float | None
    inverted_tets: int | None
    outline_weight: float | None
    stopped: str | None = None

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        if self.stopped is None:
            del d["stopped"]
        return d


@dataclass(frozen=True)
class MultiViewExample:
    """An example made from strokes in several views."""

    name: str
    strokes: tuple[str, ...]
    views: tuple[str, ...]
    X: np.ndarray  # (n, 3)
    fits: tuple[ViewFit, ...]
    outline_weight: float  # the W used
    inverted_tets: int
    untangled: int  # tets untangled after combining (0 when a weight kept every tet)
    failed: tuple[str, ...]
    notes: tuple[str, ...]
    seconds: dict
    volume: dict  # volume.volume_figures
    rounds: tuple[CombineRound, ...] = ()  # per combination

    @property
    def failures(self) -> list[str]:
        return list(self.failed)

    @property
    def combinations(self) -> int:
        """How many combinations ran (a remake that could not be made is in ``rounds``, not counted)."""
        return sum(r.min_iou is not None for r in self.rounds)

    @property
    def min_iou(self) -> float:
        return min(f.iou for f in self.fits)

    def as_dict(self) -> dict:
        return {"strokes": list(self.strokes), "views": list(self.views), "outline_weight": self.outline_weight, "inverted_tets": self.inverted_tets,
                "untangled": self.untangled, "failed": list(self.failed), "notes": list(self.notes), "seconds": self.seconds, "rounds": [r.as_dict() for r in self.rounds],
                "fits": {f.view: dataclasses.asdict(f) for f in self.fits}, **self.volume}
