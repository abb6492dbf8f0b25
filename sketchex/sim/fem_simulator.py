"""Runs the default solver, ``fem`` (:mod:`sim.fem`): set up once (elements, examples, the
initial Hessian's factor), step many times, record as :class:`simulator.Simulator` does.

``make_simulator`` picks the solver from ``params.solver``.
"""

from __future__ import annotations

import time

import numpy as np

from . import _fem_kernels as kernels
from . import fem
from .params import Params
from .scene import Scene, scene_for
from .shape_matching import resting_speed
from .simulator import Simulator


def make_simulator(V, T, examples: list[np.ndarray], params: Params = Params(), scene: Scene | None = None, fast: bool | None = None) -> Simulator:
    """The simulator of ``params.solver``: :class:`FemSimulator` or shape matching's
    :class:`simulator.Simulator`."""
    if params.shape_matching:
        return Simulator(V, T, examples, params, fast=fast, scene=scene)
    return FemSimulator(V, T, examples, params, fast=fast, scene=scene)


class FemSimulator(Simulator):
    """Backward Euler on the tets, solved by projected L-BFGS (:mod:`sim.fem`); the compiled
    step (``_fem_kernels.fem_step``) or, with ``fast=False``, the numpy reference
    (``fem.step_reference``); the two agree to round-off (tested)."""

    solver = "fem"

    def __init__(self, V, T, examples: list[np.ndarray], params: Params = Params(), fast: bool | None = None, scene: Scene | None = None):
        t0 = time.perf_counter()
        self.V = np.asarray(V, float)
        self.T = np.asarray(T, np.int64)
        self.p = params
        self.fast = params.compiled if fast is None else fast
        self.scene = scene_for(len(self.V), params, scene)
        self.material = fem.Material(params.youngs_modulus, params.poisson_ratio, params.density, params.viscosity)
        self.el = fem.build_elements(self.V, self.T, params.density)
        self.mass = self.el.mass
        self.cl = None
        self.ex = fem.prepare_examples(examples, self.el) if examples else None
        self.K = self.ex.K if self.ex is not None else 1
        self.rest_volumes = self.el.vol
        self.diagonal = float(np.linalg.norm(self.V.max(0) - self.V.min(0)))
        self.speed_cap = params.max_step * self.diagonal / params.dt
        self.free = self.scene.handle < 0
        self.factor = fem.initial_hessian(self.el, params.dt, self.material.hessian_scale, self.free)
        self._base = self.V.copy()
        self._t = np.zeros(1)
        self.model = kernels.build_model(self.el, self.ex, self.material, params, self.scene, self.factor, self.free, self.diagonal, self.speed_cap,
                                         resting_speed(self.scene.gravity, params.dt))
        self._no_frames = self._recording(0, 0)
        self.setup_seconds = time.perf_counter() - t0
        self.reset(self.V.copy())

    def reset(self, X: np.ndarray, Vel: np.ndarray | None = None) -> None:
        self.release()  # a live handle (the mouse's) lets go
        w = np.zeros(self.K)
        w[0] = 1.0
        self.state = fem.State(np.asarray(X, float).copy(), np.zeros_like(self.V) if Vel is None else np.asarray(Vel, float).copy(), w)
        self.state.Vel[~self.free] = 0.0
        self._base[:] = self.state.X
        self._t[0] = 0.0
        self.clamped_total = self.capped = self.turns_limited = self.contacts = 0
        self.vmax = 0.0
        self._iters = 0
        self._steps = 0
        self.evaluations = 0  # energy evaluations of the compiled step (the line search's trials)
        self.iterations_max = 0
        st = self.state
        self.kstate = kernels.make_state(self.model, st.X, st.Vel, st.w, self._base, self._t)

    def _set_scene(self, scene: Scene) -> None:
        """Step in ``scene`` from now on (its handles only differ): the free points' factor
        and the compiled step's bundles made again for them."""
        self.scene = scene
        self.free = scene.handle < 0
        self.factor = fem.initial_hessian(self.el, self.p.dt, self.material.hessian_scale, self.free)
        self.model = kernels.build_model(self.el, self.ex, self.material, self.p, scene, self.factor, self.free, self.diagonal, self.speed_cap,
                                         resting_speed(scene.gravity, self.p.dt))._replace(threads=self.model.threads)
        st = self.state
        self.kstate = kernels.make_state(self.model, st.X, st.Vel, st.w, self._base, self._t)

    @property
    def iterations_mean(self) -> float | None:
        return self._iters / self._steps if self._steps else None

    def use_threads(self, on: bool) -> None:
        """The compiled step's build: threaded (both cores) or serial."""
        self.model = self.model._replace(threads=bool(on))

    @property
    def threaded(self) -> bool:
        return bool(self.model.threads)

    def _advance(self, n_steps: int, rec) -> tuple[int, bool]:
        if not self.fast:
            for _ in range(n_steps):
                self.state = fem.step_reference(self.state, self.el, self.ex, self.material, self.p, self.factor, self.scene, self._base, self._t[0], self.diagonal,
                                                self.speed_cap)
                self._t[0] += self.p.dt
                self._count(self.state.clamped, self.state.extras["contacts"], self.state.extras["capped"], self.state.extras["iterations"],
                            float(np.sqrt((self.state.Vel**2).sum(1)).max()))
            return n_steps, False
        done, rested, clamped, contacts, capped, iters, iters_max, evals, vmax = kernels.fem_steps(n_steps, self.model, self.kstate, rec)
        self.evaluations += evals
        self._count(clamped, contacts, capped, iters, vmax, done, iters_max)
        return done, rested

    def _count(self, clamped, contacts, capped, iters, vmax, steps=1, iters_max=None):
        self.clamped_total += clamped
        self.contacts += contacts
        self.capped += capped
        self._iters += iters
        self._steps += steps
        self.iterations_max = max(self.iterations_max, iters if iters_max is None else iters_max)
        self.vmax = max(self.vmax, vmax)

    def _potential_elastic(self, X: np.ndarray, w: np.ndarray) -> tuple[float, float]:
        floor = np.array([0.0, self.p.floor_height or 0.0, 0.0])
        pot = -float(np.sum(self.mass * ((X - floor) @ self.scene.gravity)))
        return pot, fem.elastic_energy(X, self.el, fem.rest_matrices(self.el, self.ex, w), self.material.snh)

    def part_costs(self, steps: int = 100) -> dict[str, float]:
        """Seconds per step of each part of the compiled step (``_fem_kernels.PARTS``): ``steps``
        steps count how often a step calls each part, then each part is timed alone
        (``_fem_kernels.part_times``); the state is put back."""
        tot = kernels.part_times(steps, self.model, self.kstate)
        return {name: tot[k] / steps for k, name in enumerate(kernels.PARTS)}
