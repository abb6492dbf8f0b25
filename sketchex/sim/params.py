"""The simulation's parameters, one source: each default, bound and description is written
here once; the experiment schema's ``[simulation]`` table is built from these fields, and the
compiled step reads them by name (``sim._step_kernels``), so a new parameter is one field
here plus its use."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from ..settings import check_bounds, setting

VISCOSITY = 1000.0  # Pa s: see docs/simulation.md, Damping


@dataclass(frozen=True)
class Params:
    """The example-based simulation (Koyama et al. 2012's examples) and its scene: the
    default solver, ``fem`` (an implicit, mesh-independent elastic solid: ``sim.fem``), or
    Koyama's shape matching (``sim.shape_matching``). ``SOLVER_ONLY`` says which settings belong
    to one solver only."""

    solver: Literal["fem", "shape_matching"] = setting("fem", "fem: implicit finite elements, the material in physical units (the same at every resolution); shape_matching: Koyama's clusters (alpha)")
    youngs_modulus: float = setting(3e5, "fem: Young's modulus, Pa (stiffness per area: the same material at every resolution)", gt=0)
    poisson_ratio: float = setting(0.3, "fem: Poisson's ratio (0: no lateral bulge; toward 0.5: incompressible)", ge=0, lt=0.5)
    tolerance: float = setting(1e-2, "fem: the solve stops once no point's velocity changes by more than this many body diagonals per second", gt=0)
    max_iterations: int = setting(50, "fem: quasi-Newton iterations per step at most", ge=1)
    dt: float = setting(1 / 300, "time step, seconds", gt=0, le=0.1)
    alpha: float = setting(0.2, "shape_matching: stiffness", ge=0, le=1)
    beta: float = setting(0.98, "weight blend toward the rest shape (1: examples only)", ge=0, le=1)
    gravity: float | tuple[float, float, float] = setting(9.8, "acceleration: a number (along -y) or a vector [x, y, z]")
    viscosity: float = setting(VISCOSITY, "fem: the material's viscosity, Pa s (damps deformation, not rigid motion; the same at every resolution and time step)", ge=0)
    damping: float = setting(3.0, "shape_matching: rigid-motion-preserving damping rate, 1/s (Mueller 2007)", ge=0)
    linear_damping: float = setting(0.5, "uniform velocity damping rate (air drag), 1/s; stops rolling", ge=0)
    floor_height: float | None = setting(None, "collision plane y = floor_height (omitted: no floor)")
    friction: float = setting(0.5, "floor friction: fem, the Coulomb coefficient; shape_matching, the fraction of tangential velocity lost on contact", ge=0, le=1)
    restitution: float = setting(0.2, "bounce: fraction of normal velocity kept", ge=0, le=1)
    per_cluster_weights: bool = setting(False, "shape_matching: one weight vector per cluster (numpy step)")
    clamp_weights: bool = setting(True, "negative weights clamped, the sum kept at 1")
    example_residuals: bool = setting(True, "shape_matching: goals reproduce each example exactly (false: Koyama's linear goals)")
    max_step: float = setting(0.25, "stability guard: a point moves at most this many rest diagonals per step (counted in metrics as speed_capped)", gt=0)
    max_turn: float = setting(0.05, "shape_matching: stability guard: an inverted cluster (det F <= 0, whose nearest rotation jumps) turns at most this many radians per step (counted in metrics as turns_limited)", gt=0, le=3.1416)
    cluster_rings: int = setting(1, "shape_matching: cluster = vertex and its n-ring", ge=1, le=3)
    density: float = setting(1000.0, "mass per unit volume, kg/m^3", gt=0)
    compiled: bool = setting(True, "fused numba step (false: the numpy reference step)")

    def __post_init__(self):
        check_bounds(self)

    @property
    def shape_matching(self) -> bool:
        return self.solver == "shape_matching"

    @property
    def gravity_vector(self) -> tuple[float, float, float]:
        g = self.gravity
        return (0.0, -float(g), 0.0) if isinstance(g, (int, float)) else tuple(float(x) for x in g)


# the settings that belong to one solver only (the others are shared)
SOLVER_ONLY = {
    "fem": ("youngs_modulus", "poisson_ratio", "viscosity", "tolerance", "max_iterations"),
    "shape_matching": ("alpha", "cluster_rings", "max_turn", "example_residuals", "per_cluster_weights", "damping"),
}
