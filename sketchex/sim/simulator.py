"""Runs the example-based shape-matching simulation: precompute once, step many times.

``Simulator(V, T, examples, params, fast=True)`` holds clusters, masses, example stretches
and the weight solver's normal matrix. ``step()`` advances one time step with the fused
compiled step (``_step_kernels.sm_*``) or, with ``fast=False`` or per-cluster weights, the numpy
reference (``shape_matching.step_reference``); the two agree to round-off (tested).
"""

from __future__ import annotations

import time

import numpy as np

from ..mesh import signed_volumes
from . import _step_kernels as kernels
from . import shape_matching as sm
from .build import BuildPicker
from .colliders import min_distance
from .results import EarlyStop, SimResult, SimStages, SimStats, Stage
from .scene import Scene, scene_for, with_live_handle

HOLD_KEEP = 0.25  # a tet touching the live handle keeps this much of its volume at a step's start (fem.GUARD_MIN: every upright one is then kept upright)
HOLD_FLOOR = 0.05  # ... or this much of its rest volume, the smaller of the two
HOLD_HALVINGS = 8  # the handle's move tried at most this often, halved each time (1 down to 2^-7; then it waits a step where it is)

ROTATION_MAX_ITER = 30  # hard bound of every rotation iteration
ROTATION_TOL = 1e-14
INDEX = np.uint32  # the compiled step's index arrays: unsigned, so that no index is checked for wrapping round in the maps' and goals' loops
PARALLEL_FROM = 320  # vertices; below this the serial build wins: starting the threads costs more than they save (docs/simulation.md has the figures)
SCATTER_BELOW = PARALLEL_FROM  # vertices; below this the goals go cluster by cluster, serially (Model.scatter: fewer passes over memory on a small mesh, the same numbers)
CALL_STEPS = 100  # steps a run's compiled call makes at most, its frames recorded inside it (a call costs about 13 us: 2.6 us a step at 5 steps a call on Koyama's box)


class Simulator:
    def __init__(self, V, T, examples: list[np.ndarray], params: sm.Params = sm.Params(), rings: int | None = None, density: float | None = None, fast: bool | None = None,
                 scene: Scene | None = None):
        """``rings``, ``density``, ``fast`` override ``params.cluster_rings``, ``density``, ``compiled``.
        ``scene`` (:mod:`sim.scene`): gravity, planes, pins and handles; None: gravity
        ``params.gravity`` along -y. The floor of ``params.floor_height`` is one more plane."""
        rings = params.cluster_rings if rings is None else rings
        density = params.density if density is None else density
        fast = params.compiled if fast is None else fast
        t0 = time.perf_counter()
        self.V = np.asarray(V, float)
        self.T = np.asarray(T, np.int64)
        self.p = params
        self.scene = scene_for(len(self.V), params, scene)
        self.mass = sm.vertex_masses(self.V, self.T, density)
        self.cl = sm.build_clusters(self.V, self.T, self.mass, rings)
        self.ex = sm.prepare_examples(examples, self.cl) if examples else None
        self.K = self.ex.K if self.ex is not None else 1
        self.fast = fast and not params.per_cluster_weights
        self.rest_volumes = signed_volumes(self.V, self.T)
        cl = self.cl
        # point -> its memberships (CSR, point-major), for the compiled goals and velocity update
        order = np.argsort(cl.members, kind="stable")
        self.vrows = order.astype(np.int64)
        self.vptr = np.concatenate([[0], np.cumsum(np.bincount(cl.members, minlength=len(self.V)))]).astype(np.int64)
        Mc = np.add.reduceat(cl.mw, cl.ptr[:-1])
        self.wn = cl.mw / Mc[cl.cid]
        C = cl.C
        blocks = -(-C // kernels.ROTATION_BLOCK)
        self._rin = np.zeros((blocks, 17, kernels.ROTATION_BLOCK))  # maps and the last two steps' rotations, in blocks (_step_kernels.rotations_newton)
        self._qout = np.zeros((blocks, 6, kernels.ROTATION_BLOCK))
        self._taken = np.zeros(C, np.bool_)
        self._rot = np.zeros((C, 9))
        self._centre = np.zeros((C, 3))
        self._ustretch = np.zeros((blocks, 6, kernels.ROTATION_BLOCK))
        self._rhs = np.zeros((blocks, max(self.K - 1, 1), kernels.ROTATION_BLOCK))
        self._vel0 = np.zeros_like(self.V)
        self._base = self.V.copy()
        self._t = np.zeros(1)
        self._D = kernels.stretch_projection(self.ex.D if self.ex is not None else np.zeros((C, 9, 1)), C)
        # each member's offset in each example (M, K, 3), U_ck q_r plus its residual from the
        # linear fit, point-major (the goal kernel reads a point's memberships in turn) or, where
        # the goals go cluster by cluster (small meshes), cluster-major
        if self.ex is not None:
            off = np.einsum("kmij,mj->mki", self.ex.U[:, cl.cid], cl.q)
            if params.example_residuals:
                off = off + np.swapaxes(self.ex.residual, 0, 1)
        else:
            off = cl.q[:, None, :]
        scatter = len(self.V) < SCATTER_BELOW
        self._offsets = np.ascontiguousarray(np.swapaxes(off if scatter else off[self.vrows], 0, 1).reshape(off.shape[1], -1))  # (K, 3M), flat per example
        self.clamped_total = 0
        self.capped = 0
        self.turns_limited = 0
        # stability guard: no point moves more than max_step body diagonals in one step
        self.speed_cap = params.max_step * float(np.linalg.norm(self.V.max(0) - self.V.min(0))) / params.dt
        self.contacts = 0
        self.vmax = 0.0
        ex = self.ex
        sc = self.scene
        # the compiled step's read-only bundle, built once: a new parameter is a field of
        # Params (read by name in the kernel as m.p.<name>), nothing here
        if len(cl.members) >= np.iinfo(INDEX).max // 3:
            raise ValueError(f"{len(cl.members):,} cluster memberships: more than the compiled step's {INDEX.__name__} indices hold")
        self.model = kernels.Model(
            p=kernels.typed_params(params), mass=self.mass, ptr=cl.ptr.astype(INDEX), members=cl.members.astype(INDEX), wn=self.wn,
            mwqb=np.ascontiguousarray(np.einsum("mji,mj->mi", cl.Aqq[cl.cid], cl.mw[:, None] * cl.q)), vptr=self.vptr.astype(INDEX), vcid=cl.cid[self.vrows].astype(INDEX),
            scatter=scatter,
            offsets=self._offsets, K=self.K, D=self._D, normal_inv=ex.normal_inv if ex is not None else np.zeros((1, 1)), lin_damp=max(0.0, 1 - params.linear_damping * params.dt), k_damp=1 - np.exp(-params.damping * params.dt),
            gravity=sc.gravity, pn=sc.normal, pc=sc.offset, pf=sc.friction, pr=sc.restitution, handle=sc.handle, key_ptr=sc.key_ptr, key_t=sc.key_t,
            key_off=sc.key_offset, resting=sm.resting_speed(sc.gravity, params.dt), vcap=self.speed_cap,
            max_iter=ROTATION_MAX_ITER, tol=ROTATION_TOL)
        self._build = BuildPicker(kernels, "sm_step", "sm_step_serial", auto=len(self.V) >= PARALLEL_FROM)  # from this size the build is picked as the run goes
        self._no_frames = self._recording(0, 0)  # advance(): no frames, no stop
        self.setup_seconds = time.perf_counter() - t0
        self.reset(self.V.copy())

    def reset(self, X: np.ndarray, Vel: np.ndarray | None = None) -> None:
        """Start again from positions ``X`` (the handles' offsets are from these) at time 0."""
        self.release()  # a live handle (the mouse's) lets go
        w = np.zeros(self.K)
        w[0] = 1.0
        self.state = sm.State(np.asarray(X, float).copy(), np.zeros_like(self.V) if Vel is None else np.asarray(Vel, float).copy(), w)
        held = self.scene.handle >= 0
        self.state.Vel[held] = 0.0  # pinned and handled points start still
        self._rin[:] = 0.0
        self._rin[:, [0, 4, 8, 9, 13]] = 1.0  # the clusters start unrotated (and the last block's padding is F = I)
        self._base[:] = self.state.X
        self._t[0] = 0.0
        self.clamped_total = self.capped = self.turns_limited = self.contacts = 0  # the figures are this run's
        self.vmax = 0.0
        st = self.state  # the compiled step's moving bundle: the same arrays
        self.kstate = kernels.State(st.X, st.Vel, self._vel0, self._base, self._t, st.w, self._rin, self._qout, self._taken, self._rot, self._centre, self._ustretch, self._rhs)

    solver = "shape_matching"
    iterations_mean = None  # fem's figures (fem_simulator.FemSimulator)
    iterations_max = None

    @property
    def time(self) -> float:
        return float(self._t[0])

    def use_threads(self, on: bool) -> None:
        """Always the threaded build of the compiled step (both cores), or always the serial one.
        By default the serial one below ``PARALLEL_FROM`` vertices and from there on whichever
        is faster as the run goes (:mod:`sim.build`). Both builds give the same numbers."""
        self._build.use(on)

    @property
    def threaded(self) -> bool:
        """Whether the next call runs the threaded build."""
        return self._build.threads

    # ------------------------------------------------------------------ the mouse's handle
    _held = None  # the vertices a live handle holds (None: none)
    _scene0 = None  # the scene without it
    _hold_target = None  # where the live handle is to take them
    _hold_tets = None  # the tets that touch them and have a free vertex

    def hold(self, vertices, targets) -> None:
        """A live kinematic handle (the mouse's drag): ``vertices (k,) int`` go to ``targets
        (k, 3) float``, and move with the velocity that takes them there, until
        :meth:`release`; call again each frame with new targets. Vertices a pin or keyframed
        handle of the scene holds stay with it.

        They get there in the next step unless that would squash a tet between them and the
        body (:meth:`_approach`): held vertices are placed, not solved for, and a tet they
        cross over at a step's start is one the solve may not keep upright; they then go as
        far as keeps every such tet upright, and on at each step after."""
        verts = np.asarray(vertices, np.int64).reshape(-1)
        X = np.asarray(targets, float)
        if X.shape != (len(verts), 3):
            raise ValueError(f"targets must be ({len(verts)}, 3), got {X.shape}")
        if len(verts) == 0 or verts.min() < 0 or verts.max() >= len(self.V):
            raise ValueError(f"vertices must be some of 0..{len(self.V) - 1}")
        if not np.isfinite(X).all():
            raise ValueError("targets must be finite")
        free = (self._scene0 if self._scene0 is not None else self.scene).handle[verts] < 0  # a pin's or a keyframed handle's stay with it
        verts, X = verts[free], X[free]
        if len(verts) == 0:
            self.release()
            return
        if self._held is None or not np.array_equal(self._held, verts):
            if self._scene0 is None:
                self._scene0 = self.scene
            self._set_scene(with_live_handle(self._scene0, verts))
            self._held = verts
            held = np.zeros(len(self.V), bool)
            held[verts] = True
            self._hold_tets = np.flatnonzero(held[self.T].any(1) & ~held[self.T].all(1))
        self._hold_target = X.copy()
        self._approach()

    def _approach(self) -> bool:
        """The live handle's place for the next step (``_base``, where the step puts them):
        the target, or the largest ``2^-k`` of the way there from where they are that keeps
        every upright tet touching them above the smaller of ``HOLD_KEEP`` of its volume now
        and ``HOLD_FLOOR`` of its rest volume; whether the target is reached."""
        verts, target = self._held, self._hold_target
        X = self.state.X
        cur = X[verts]
        T = self.T[self._hold_tets]
        rest = self.rest_volumes[self._hold_tets]
        now = signed_volumes(X, T) / rest
        keep = np.minimum(HOLD_KEEP * now, HOLD_FLOOR)
        upright = now > 0
        Y = X.copy()
        a = 1.0
        for _ in range(HOLD_HALVINGS):
            Y[verts] = cur + a * (target - cur)
            if np.all((signed_volumes(Y, T) / rest)[upright] >= keep[upright]):
                self._base[verts] = Y[verts]
                return a == 1.0
            a *= 0.5
        self._base[verts] = cur
        return False

    def release(self) -> None:
        """Let go of the vertices :meth:`hold` holds (they keep the velocity the drag gave them)."""
        if self._held is not None:
            self._set_scene(self._scene0)
            self._held = self._hold_target = self._hold_tets = None

    def _set_scene(self, scene: Scene) -> None:
        """Step in ``scene`` from now on (its handles only differ)."""
        self.scene = scene
        self.model = self.model._replace(handle=scene.handle, key_ptr=scene.key_ptr, key_t=scene.key_t, key_off=scene.key_offset)

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        self.advance(1)

    def advance(self, n_steps: int) -> None:
        """``n_steps`` time steps (the compiled step in one call, or a few where the pace tries
        the other build)."""
        while n_steps > 0:  # a call makes fewer when the pace tries the other build
            if self._held is not None and not self._approach():  # the live handle on its way: a step at a time
                n_steps -= self._advance(1, self._no_frames)[0]
                continue
            n_steps -= self._advance(n_steps, self._no_frames)[0]

    def _recording(self, frames: int, every: int, rest_speed: float = -np.inf, rest_after: int = 0, rest_from: float = -np.inf):
        """Buffers for ``frames`` frames every ``every`` steps, and when to stop at rest
        (:class:`_step_kernels.Recording`)."""
        n = len(self.V)
        return kernels.Recording(every, rest_speed, rest_after, rest_from, np.empty((frames, n, 3)), np.empty((frames, n, 3)), np.empty((frames, self.K)))

    def _advance(self, n_steps: int, rec) -> tuple[int, bool]:
        """At most ``n_steps`` time steps, the compiled step recording into ``rec``
        (:meth:`_recording`) as it goes; the steps made and whether it stopped at a frame at
        rest. The numpy step records nothing (a run takes its frames a call at a time)."""
        if not self.fast:
            for _ in range(n_steps):
                self.state = sm.step_reference(self.state, self.V, self.mass, self.cl, self.ex, self.p, self.speed_cap, self.scene, self._base, self._t[0])
                self._t[0] += self.p.dt
                self.clamped_total += self.state.clamped
                self.capped += self.state.extras.get("capped", 0)
                self.turns_limited += self.state.extras.get("turns_limited", 0)
                self.contacts += self.state.extras.get("contacts", 0)
                Vel = self.state.Vel
                self.vmax = max(self.vmax, float(np.sqrt((Vel**2).sum(1)).max()))
            return n_steps, False
        done, rested, clamped, contacts, capped, limited, vmax = self._build.call(n_steps, self.model, self.kstate, rec)
        self.capped += capped
        self.turns_limited += limited
        self.clamped_total += clamped
        self.contacts += contacts
        self.vmax = max(self.vmax, vmax)
        return done, rested

    def part_costs(self, steps: int = 300) -> dict[str, float]:
        """Seconds per step of each part of the compiled step, run serially on the moving state:
        ``steps`` steps made part by part, in the step's order, each part timed (the rotations
        take as many Newton steps as in a run), the cost of a call itself (an empty part)
        taken off. Moves the state on, so call it on a simulator kept for measuring."""
        parts = len(kernels.PARTS)
        kernels.sm_part(parts, 1, self.model, self.kstate)  # compiled before timing
        tot = np.zeros(parts)
        empty = 0.0
        for _ in range(steps):
            for k in range(parts):
                t = time.perf_counter()
                kernels.sm_part(k, 1, self.model, self.kstate)
                tot[k] += time.perf_counter() - t
            t = time.perf_counter()
            kernels.sm_part(parts, 1, self.model, self.kstate)
            empty += time.perf_counter() - t
        return {name: max(0.0, (tot[k] - empty) / steps) for k, name in enumerate(kernels.PARTS)}

    # ------------------------------------------------------------------ figures
    def energies(self) -> tuple[float, float, float]:
        """(kinetic, gravitational potential, shape-matching elastic) of the current state."""
        st = self.state
        return (0.5 * float(np.sum(self.mass * (st.Vel**2).sum(1))),) + self._potential_elastic(st.X, st.w)

    def _potential_elastic(self, X: np.ndarray, w: np.ndarray) -> tuple[float, float]:
        """(gravitational potential, shape-matching elastic energy) at positions ``X``, weights ``w``."""
        floor = np.array([0.0, self.p.floor_height or 0.0, 0.0])  # heights above the floor, when there is one
        pot = -float(np.sum(self.mass * ((X - floor) @ self.scene.gravity)))
        g = sm.goals(X, self.cl, w, self.ex, self.p.example_residuals)  # the goals the step uses
        el = 0.5 * self.p.alpha / self.p.dt**2 * float(np.sum(self.mass * ((g - X) ** 2).sum(1)))
        return pot, el

    def run(self, steps: int, record_every: int = 5, progress=None, stop_at_rest: float | None = None, on_frame=None) -> SimResult:
        """Step ``steps`` times, recording every ``record_every`` steps (and the start and the
        end). The compiled step records inside its calls, ``CALL_STEPS`` steps a call at most;
        ``stop_at_rest``: stop at the first frame after the tenth whose fastest point is slower
        (once no handle has a move still to make). The frames' energies and volumes are
        worked out after the stepping, so that the calls run back to back. ``on_frame(t, X,
        w)`` is given each frame as it is recorded (``sketchex run --live``)."""
        frames, times, weights, kinetic = [], [], [], []

        def record(k, X, Vel, w):
            if not np.isfinite(X).all():
                raise FloatingPointError(f"simulation diverged before step {k}")
            frames.append(X.copy())
            times.append(k * self.p.dt)
            weights.append(w.copy())
            kinetic.append(0.5 * float(np.sum(self.mass * (Vel**2).sum(1))))
            if on_frame is not None:
                on_frame(times[-1], frames[-1], weights[-1])

        t0 = time.perf_counter()
        sc = self.scene
        st = self.state
        record(0, st.X, st.Vel, st.w)
        rest_speed = -np.inf if stop_at_rest is None else stop_at_rest
        rest_from = float(sc.key_t.max()) if sc.handles > 0 else -np.inf  # no stop before the handles' last move
        # the compiled step records inside its calls; the numpy step runs a frame a call
        per_call = max(1, CALL_STEPS // record_every) if self.fast else 1
        rec = self._recording(per_call, record_every, rest_speed, 0, rest_from) if self.fast else self._no_frames
        stepping = 0.0
        k = 0
        while k < steps:
            chunk = min(per_call * record_every, steps - k)
            rec = rec._replace(rest_after=10 * record_every - k)
            ts = time.perf_counter()
            made, rested = self._advance(chunk, rec)
            stepping += time.perf_counter() - ts
            for f in range(made // record_every if rec.every else 0):
                record(k + (f + 1) * record_every, rec.X[f], rec.Vel[f], rec.w[f])
            k += made
            st = self.state
            if not rec.every or made % record_every:  # a frame a call, or the end between frames
                record(k, st.X, st.Vel, st.w)
                rested = rested or (k > 10 * record_every and self.time >= rest_from and float(np.sqrt((st.Vel**2).sum(1)).max()) < rest_speed)
            if progress:
                progress("simulation", k, steps)
            if rested:
                break
        done = k
        E = np.array([(kin,) + self._potential_elastic(X, w) for kin, X, w in zip(kinetic, frames, weights)])
        weights = [w if w.ndim == 1 else w.mean(0) for w in weights]  # per-cluster weights (numpy step): their mean
        min_vol_ratio = min(1.0, min(float((signed_volumes(X, self.T) / self.rest_volumes).min()) for X in frames))
        free = sc.handle < 0
        max_pen = max((float(-min_distance(X[free], sc.colliders).min()) for X in frames[1:]), default=0.0) if len(sc.colliders) and free.any() else 0.0
        wall = time.perf_counter() - t0
        floor = len(self.scene.colliders) > 0
        stages = SimStages(weights=Stage.RAN if self.K > 1 else Stage.SKIPPED, collisions=Stage.RAN if floor else Stage.SKIPPED,
                           early_stop=(EarlyStop.STOPPED if done < steps else EarlyStop.RAN_TO_END) if stop_at_rest is not None else EarlyStop.OFF)
        stats = SimStats(steps=done, stopped_at_rest=done < steps, frames=len(frames), seconds=wall, stepping_seconds=stepping,
                         steps_per_second=done / stepping if stepping > 0 else None, setup_seconds=self.setup_seconds, max_speed=self.vmax,
                         min_tet_volume_ratio=min_vol_ratio, floor_penetration=max(0.0, max_pen) if floor else None, floor_contacts=self.contacts,
                         weights_clamped=self.clamped_total, speed_capped=self.capped, turns_limited=self.turns_limited, step="compiled" if self.fast else "numpy reference",
                         solver=self.solver, iterations=self.iterations_mean, iterations_max=self.iterations_max,
                         clusters=self.cl.C if self.cl is not None else 0, example_count=self.K - 1, stages=stages)
        return SimResult(np.array(times), np.array(frames), np.array(weights), E[:, 0], E[:, 1], E[:, 2], stats, sc.colliders)
