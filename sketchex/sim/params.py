"""The simulation's parameters, one source: each default, bound and description is written
here once; the experiment schema's ``[simulation]`` table is built from these fields, and the
compiled step reads them by name (``sim._step_kernels``), so a new parameter is one field
here plus its use."""

from __future__ import annotations

from dataclasses import dataclass

from ..settings import check_bounds, setting


@dataclass(frozen=True)
class Params:
    """Example-based shape matching (Koyama et al. 2012) and its scene."""

    dt: float = setting(1 / 300, "time step, seconds", gt=0, le=0.1)
    alpha: float = setting(0.2, "shape-matching stiffness", ge=0, le=1)
    beta: float = setting(0.98, "weight blend toward the rest shape (1: examples only)", ge=0, le=1)
    gravity: float | tuple[float, float, float] = setting(9.8, "acceleration: a number (along -y) or a vector [x, y, z]")
    damping: float = setting(3.0, "rigid-motion-preserving damping rate, 1/s (Mueller 2007)", ge=0)
    linear_damping: float = setting(0.5, "uniform velocity damping rate (air drag), 1/s; stops rolling", ge=0)
    floor_height: float | None = setting(None, "collision plane y = floor_height (omitted: no floor)")
    friction: float = setting(0.5, "fraction of tangential velocity lost on floor contact", ge=0, le=1)
    restitution: float = setting(0.2, "bounce: fraction of normal velocity kept", ge=0, le=1)
    per_cluster_weights: bool = setting(False, "one weight vector per cluster (numpy step)")
    clamp_weights: bool = setting(True, "negative weights clamped, the sum kept at 1")
    example_residuals: bool = setting(True, "goals reproduce each example exactly (false: Koyama's linear goals)")
    max_step: float = setting(0.25, "stability guard: a point moves at most this many rest diagonals per step (counted in metrics as speed_capped)", gt=0)
    max_turn: float = setting(0.05, "stability guard: an inverted cluster (det F <= 0, whose nearest rotation jumps) turns at most this many radians per step (counted in metrics as turns_limited)", gt=0, le=3.1416)
    cluster_rings: int = setting(1, "cluster = vertex and its n-ring", ge=1, le=3)
    density: float = setting(1.0, "mass per unit volume", gt=0)
    compiled: bool = setting(True, "fused numba step (false: the numpy reference step)")

    def __post_init__(self):
        check_bounds(self)

    @property
    def gravity_vector(self) -> tuple[float, float, float]:
        g = self.gravity
        return (0.0, -float(g), 0.0) if isinstance(g, (int, float)) else tuple(float(x) for x in g)
