"""Runs the example-based shape-matching simulation: precompute once, step many times.

``Simulator(V, T, examples, params, fast=True)`` holds clusters, masses, example stretches
and the weight solver's normal matrix. ``step()`` advances one time step with the fused
compiled step (``kernels.sm_*``) or, with ``fast=False`` or per-cluster weights, the numpy
reference (``shape_matching.step_reference``); the two agree to round-off (tested).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from . import shape_matching as sm
from .mesh import signed_volumes

ROTATION_MAX_ITER = 30  # hard bound of every rotation iteration
ROTATION_TOL = 1e-14
PARALLEL_FROM = 64  # vertices; below this the serial build wins (thread start-up); measured: threads pay from the 225-vertex box up


@dataclass
class SimResult:
    """Recorded frames and figures of one run."""

    times: np.ndarray  # (F,)
    positions: np.ndarray  # (F, n, 3)
    weights: np.ndarray  # (F, K)
    kinetic: np.ndarray  # (F,)
    potential: np.ndarray  # (F,) gravity
    elastic: np.ndarray  # (F,) shape-matching energy 1/2 alpha/h^2 sum m |g - x|^2
    stats: dict = field(default_factory=dict)


class Simulator:
    def __init__(self, V, T, examples: list[np.ndarray], params: sm.Params = sm.Params(), rings: int = 1, density: float = 1.0, fast: bool = True):
        t0 = time.perf_counter()
        self.V = np.asarray(V, float)
        self.T = np.asarray(T, np.int64)
        self.p = params
        self.mass = sm.vertex_masses(self.V, self.T, density)
        self.cl = sm.build_clusters(self.V, self.T, self.mass, rings)
        self.ex = sm.prepare_examples(examples, self.cl) if examples else None
        self.K = self.ex.K if self.ex is not None else 1
        self.fast = fast and not params.per_cluster_weights
        self.rest_volumes = signed_volumes(self.V, self.T)
        cl = self.cl
        # vertex -> membership rows (CSR), for the compiled goal averaging
        order = np.argsort(cl.members, kind="stable")
        self.vrows = order.astype(np.int64)
        self.vptr = np.concatenate([[0], np.cumsum(np.bincount(cl.members, minlength=len(self.V)))]).astype(np.int64)
        Mc = np.add.reduceat(cl.mw, cl.ptr[:-1])
        self.wn = cl.mw / Mc[cl.cid]
        C = cl.C
        self.quat = np.tile([1.0, 0.0, 0.0, 0.0], (C, 1))
        self._rot = np.zeros((C, 3, 3))
        self._centre = np.zeros((C, 3))
        self._stretch = np.zeros((C, 3, 3))
        self._rhs = np.zeros((C, max(self.K - 1, 1)))
        self._gm = np.zeros((len(cl.members), 3))
        self._vy0 = np.zeros(len(self.V))
        self._U = self.ex.U if self.ex is not None else np.zeros((1, C, 3, 3))
        self._D = np.ascontiguousarray(self.ex.D) if self.ex is not None else np.zeros((C, 9, 1))  # contiguous: numba compiles a faster C-layout build
        # member-major (M, K, 3): the goal kernel reads all examples of one member together
        self._res = np.ascontiguousarray(np.swapaxes(self.ex.residual, 0, 1)) if self.ex is not None else np.zeros((len(cl.members), 1, 3))
        self.clamped_total = 0
        self.capped = 0
        # stability guard: no point moves more than max_step body diagonals in one step
        self.speed_cap = params.max_step * float(np.linalg.norm(self.V.max(0) - self.V.min(0))) / params.dt
        self.contacts = 0
        self.vmax = 0.0
        from . import kernels

        self._step_kernel = kernels.sm_step if len(self.V) >= PARALLEL_FROM else kernels.sm_step_serial
        self.mwq = cl.mw[:, None] * cl.q
        self.setup_seconds = time.perf_counter() - t0
        self.reset(self.V.copy())

    def reset(self, X: np.ndarray, Vel: np.ndarray | None = None) -> None:
        w = np.zeros(self.K)
        w[0] = 1.0
        self.state = sm.State(np.asarray(X, float).copy(), np.zeros_like(self.V) if Vel is None else np.asarray(Vel, float).copy(), w)
        self.quat[:] = [1.0, 0.0, 0.0, 0.0]

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        self.advance(1)

    def advance(self, n_steps: int) -> None:
        """``n_steps`` time steps (the compiled step runs them in one call)."""
        if not self.fast:
            for _ in range(n_steps):
                self.state = sm.step_reference(self.state, self.V, self.mass, self.cl, self.ex, self.p, self.speed_cap)
                self.clamped_total += self.state.clamped
                self.capped += self.state.extras.get("capped", 0)
                Vel = self.state.Vel
                self.vmax = max(self.vmax, float(np.sqrt((Vel**2).sum(1)).max()))
            return
        clamped, contacts, capped, vmax = self._step_kernel(n_steps, *self._kernel_args())
        self.capped += capped
        self.clamped_total += clamped
        self.contacts += contacts
        self.vmax = max(self.vmax, vmax)

    def _kernel_args(self) -> tuple:
        """The compiled step's arguments after the step count (``kernels.sm_step``)."""
        p, cl, st, ex = self.p, self.cl, self.state, self.ex
        floor = p.floor_height is not None
        return (
            st.X, st.Vel, self._vy0, self.mass, cl.ptr, cl.members, self.wn, self.mwq, cl.q, cl.Aqq, self.quat, self.vptr, self.vrows,
            self.K, self._U, self._D, ex.normal_inv if ex is not None else np.zeros((1, 1)), p.example_residuals, self._res,
            p.clamp_weights, p.beta, st.w, self._stretch, self._rot, self._centre, self._rhs, self._gm,
            p.alpha, p.dt, p.gravity, max(0.0, 1 - p.linear_damping * p.dt), 1 - np.exp(-p.damping * p.dt),
            floor, p.floor_height if floor else 0.0, p.friction, p.restitution, sm.resting_speed(p), self.speed_cap, ROTATION_MAX_ITER, ROTATION_TOL,
        )

    def part_costs(self, reps: int = 1000, repeat: int = 3) -> dict[str, float]:
        """Seconds per step of each part of the compiled step, run serially (best of
        ``repeat``); moves the state on, so call it on a simulator kept for measuring."""
        from . import kernels

        args = self._kernel_args()
        costs = {}
        for k, name in enumerate(kernels.PARTS):
            kernels.sm_part(k, 2, *args)
            best = np.inf
            for _ in range(repeat):
                t = time.perf_counter()
                kernels.sm_part(k, reps, *args)
                best = min(best, time.perf_counter() - t)
            costs[name] = best / reps
        return costs

    # ------------------------------------------------------------------ figures
    def energies(self) -> tuple[float, float, float]:
        """(kinetic, gravitational potential, shape-matching elastic) of the current state."""
        st = self.state
        kin = 0.5 * float(np.sum(self.mass * (st.Vel**2).sum(1)))
        floor = self.p.floor_height or 0.0
        pot = float(np.sum(self.mass * self.p.gravity * (st.X[:, 1] - floor)))
        g = sm.goals(st.X, self.cl, st.w, self.ex, self.p.example_residuals)  # the goals the step uses
        el = 0.5 * self.p.alpha / self.p.dt**2 * float(np.sum(self.mass * ((g - st.X) ** 2).sum(1)))
        return kin, pot, el

    def run(self, steps: int, record_every: int = 5, progress=None, stop_at_rest: float | None = None) -> SimResult:
        """Step ``steps`` times, recording every ``record_every`` steps (and the start)."""
        frames, times, weights, energies = [], [], [], []
        min_vol_ratio = 1.0
        max_pen = 0.0

        def record(k):
            nonlocal min_vol_ratio, max_pen
            st = self.state
            frames.append(st.X.copy())
            times.append(k * self.p.dt)
            weights.append(st.w.copy() if st.w.ndim == 1 else st.w.mean(0))
            energies.append(self.energies())
            min_vol_ratio = min(min_vol_ratio, float((signed_volumes(st.X, self.T) / self.rest_volumes).min()))

        t0 = time.perf_counter()
        record(0)
        done = steps
        stepping = 0.0
        k = 0
        while k < steps:
            chunk = min(record_every, steps - k)
            ts = time.perf_counter()
            self.advance(chunk)
            stepping += time.perf_counter() - ts
            k += chunk
            if not np.isfinite(self.state.X).all():
                raise FloatingPointError(f"simulation diverged before step {k}")
            if self.p.floor_height is not None:
                max_pen = max(max_pen, float(self.p.floor_height - self.state.X[:, 1].min()))
            record(k)
            if progress:
                progress("simulation", k, steps)
            if stop_at_rest is not None and k > 10 * record_every and float(np.sqrt((self.state.Vel**2).sum(1)).max()) < stop_at_rest:
                done = k
                break
        wall = time.perf_counter() - t0
        E = np.array(energies)
        stats = {
            "steps": done,
            "stopped_at_rest": done < steps,
            "frames": len(frames),
            "seconds": wall,
            "stepping_seconds": stepping,
            "steps_per_second": done / stepping if stepping > 0 else None,  # stepping only; recording frames is apart

            "setup_seconds": self.setup_seconds,
            "max_speed": self.vmax,
            "min_tet_volume_ratio": min_vol_ratio,
            "floor_penetration": max(0.0, max_pen) if self.p.floor_height is not None else None,
            "floor_contacts": self.contacts,
            "weights_clamped": self.clamped_total,
            "speed_capped": self.capped,
            "step": "compiled" if self.fast else "numpy reference",
            "clusters": self.cl.C,
            "example_count": self.K - 1,
            "stages": {
                "weights": "ran" if self.K > 1 else "skipped: no examples",
                "collisions": "ran" if self.p.floor_height is not None else "skipped: no floor",
                "early_stop": ("stopped at rest" if done < steps else "ran to the end") if stop_at_rest is not None else "off",
            },
        }
        return SimResult(np.array(times), np.array(frames), np.array(weights), E[:, 0], E[:, 1], E[:, 2], stats)
