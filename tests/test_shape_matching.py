"""Example-based shape matching: the numpy reference step, the compiled step, and what the
simulation issue asks to be shown."""

import numpy as np
import pytest
from conftest import FRONT, TRIANGLE, example
from test_interior import rot

from sketchex import deform, mesh
from sketchex.sim import shape_matching as sm
from sketchex.sim.simulator import Simulator

BOX = ("bend", "twist", "shear", "shrink")


@pytest.fixture(scope="module")
def box():
    """Koyama's demo as the project builds it (his box's extent, 4 x 8 x 4 cells, his four
    examples analytic: the same on every machine; his own files are compared in
    ``test_his_files_are_equilibria_too`` and ``test_cli``)."""
    from sketchex.tools.bench_sim import KOYAMA_ANALYTIC, koyama_analytic

    assert tuple(k for k, _, _ in KOYAMA_ANALYTIC) == BOX
    return koyama_analytic()


@pytest.fixture(scope="module")
def his_box(shared):
    m = mesh.load_mesh(shared / "koyama-box" / "box.ele")
    shapes = [mesh.load_points(shared / "koyama-box" / f"box_{k}.node", m.n) for k in BOX]
    return m, shapes


@pytest.fixture(scope="module")
def sketched(paper_sphere):
    ex, _ = example(paper_sphere, FRONT, TRIANGLE)
    return paper_sphere, ex.X


@pytest.mark.parametrize("fast", [False, True])
def test_rest_without_forces_stays_exactly_at_rest(box, fast):
    m, shapes = box
    s = Simulator(m.V, m.T, shapes, sm.Params(gravity=0.0), fast=fast)
    for _ in range(200):
        s.step()
    np.testing.assert_allclose(s.state.X, m.V, rtol=0, atol=1e-12)  # exactly, to round-off
    assert np.abs(s.state.Vel).max() < 1e-10
    np.testing.assert_allclose(s.state.w, np.eye(5)[0] * 0.98 + 0.02 * np.eye(5)[0], atol=1e-9)


def test_rigidly_moved_rest_shape_goals_equal_positions(box):
    m, _ = box
    mass = sm.vertex_masses(m.V, m.T)
    cl = sm.build_clusters(m.V, m.T, mass)
    R = rot(np.random.default_rng(1))
    X = m.V @ R.T + [0.3, -1.0, 2.0]
    g = sm.goals(X, cl)
    np.testing.assert_allclose(g, X, atol=1e-12)


def test_recovers_a_known_rotation_of_a_cluster(box):
    m, _ = box
    mass = sm.vertex_masses(m.V, m.T)
    cl = sm.build_clusters(m.V, m.T, mass)
    from sketchex.sim.rotations import polar_rotations

    for seed in range(5):
        R = rot(np.random.default_rng(seed))
        _, F = sm.cluster_deformation(m.V @ R.T, cl)
        np.testing.assert_allclose(polar_rotations(F), np.broadcast_to(R, F.shape), atol=1e-10)


def test_weights_recognise_each_example(box):
    m, shapes = box
    mass = sm.vertex_masses(m.V, m.T)
    cl = sm.build_clusters(m.V, m.T, mass)
    ex = sm.prepare_examples(shapes, cl)
    for k, S in enumerate(shapes, 1):
        w, _ = sm.estimate_weights(sm.stretch_tensors(S, cl), ex)
        np.testing.assert_allclose(w, np.eye(ex.K)[k], atol=1e-4)
        w, _ = sm.estimate_weights(sm.stretch_tensors(S @ rot(np.random.default_rng(k)).T, cl), ex)
        np.testing.assert_allclose(w, np.eye(ex.K)[k], atol=1e-4)  # rotation invariant


@pytest.mark.parametrize("fast", [False, True])
def test_example_is_an_equilibrium_plain_matching_is_not(sketched, fast):
    m, X_ex = sketched
    diag = m.diagonal
    s = Simulator(m.V, m.T, [X_ex], sm.Params(gravity=0.0, beta=1.0), fast=fast)
    s.reset(X_ex)
    for _ in range(1000):
        s.step()
    assert np.abs(s.state.X - X_ex).max() < 0.01 * diag
    plain = Simulator(m.V, m.T, [], sm.Params(gravity=0.0), fast=fast)
    plain.reset(X_ex)
    for _ in range(1000):
        plain.step()
    # plain shape matching goes back to the rest shape (up to a rigid motion)
    from sketchex.sim.rotations import polar_rotations

    def to_rest(X):
        P, Q = X - X.mean(0), m.V - m.V.mean(0)
        R = polar_rotations((P.T @ Q)[None])[0]
        return np.abs(P - Q @ R.T).max()

    assert to_rest(plain.state.X) < 0.2 * to_rest(X_ex)


def test_single_koyama_examples_are_equilibria(box):
    _each_example_stays(*box)


def test_his_files_are_equilibria_too(his_box):
    """The same on Koyama's own box and example files (beside the checkout)."""
    _each_example_stays(*his_box)


def _each_example_stays(m, shapes):
    for S in shapes:
        s = Simulator(m.V, m.T, [S], sm.Params(gravity=0.0, beta=1.0))
        s.reset(S)
        for _ in range(1000):
            s.step()
        assert np.abs(s.state.X - S).max() < 0.01 * m.diagonal


def drop(m, shapes, steps=3000, **kw):
    p = sm.Params(floor_height=-1.5, **kw)
    s = Simulator(m.V, m.T, shapes, p)
    s.reset(m.V + [0, 0.8, 0])
    return s, s.run(steps, record_every=5)


def test_drop_on_floor_stays_above_bounded_and_comes_to_rest(sketched):
    m, X_ex = sketched
    s, r = drop(m, [X_ex])
    assert r.positions[:, :, 1].min() >= -1.5 - 1e-12
    total = r.kinetic + r.potential
    assert total.max() <= total[0] * 1.05  # energy never grows past what the drop put in
    # comes to rest: the kinetic energy of the last second is a small fraction of the impact's
    last = r.kinetic[r.times > r.times[-1] - 1.0]
    assert last.max() < 0.01 * r.kinetic.max()
    assert np.isfinite(r.positions).all()


def test_drop_deforms_toward_the_example_compared_with_plain(sketched):
    m, X_ex = sketched
    _, with_ex = drop(m, [X_ex], steps=900)
    _, plain = drop(m, [], steps=900)
    w = with_ex.weights[:, 1]
    assert w[0] == 0 and w.max() > 0.3  # the example weight rises on impact

    def dist(X):
        from sketchex.sim.rotations import polar_rotations

        P, Q = X - X.mean(0), X_ex - X_ex.mean(0)
        R = polar_rotations((P.T @ Q)[None])[0]
        return np.abs(P - Q @ R.T).max()

    d_ex = min(dist(X) for X in with_ex.positions)
    d_plain = min(dist(X) for X in plain.positions)
    assert d_ex < 0.7 * d_plain


@pytest.mark.parametrize("dt", [1 / 1000, 1 / 300, 1 / 30])
@pytest.mark.parametrize("alpha", [0.01, 0.5, 1.0])
def test_stability_sweep(sketched, dt, alpha):
    m, X_ex = sketched
    for beta in (0.9, 1.0):
        s = Simulator(m.V, m.T, [X_ex, X_ex.copy()], sm.Params(dt=dt, alpha=alpha, beta=beta, floor_height=-1.5))  # two identical examples
        inverted = m.V * [1, 1, -1]  # mirrored: every tet inside out
        s.reset(inverted)
        r = s.run(10_000 if dt != 1 / 1000 else 3_000, record_every=500)
        assert np.isfinite(r.positions).all() and np.isfinite(r.weights).all()
        # bounded: no step moves a point further than the body's size, nothing flies apart, and the
        # body hops along the floor no further than docs/limits.md's known limit (up to 22 diagonals)
        assert s.vmax * dt < 2 * m.diagonal
        assert np.linalg.norm(r.positions - r.positions.mean(1, keepdims=True), axis=2).max() < 10 * m.diagonal
        assert np.linalg.norm(r.positions.mean(1) - r.positions[0].mean(0), axis=1).max() < 25 * m.diagonal


def test_collapsed_start_recovers(sketched):
    m, X_ex = sketched
    s = Simulator(m.V, m.T, [X_ex], sm.Params(gravity=0.0))
    s.reset(np.zeros_like(m.V))  # every vertex at one point
    r = s.run(3000, record_every=100)
    assert np.isfinite(r.positions).all()
    final = r.positions[-1]
    assert np.abs(np.linalg.norm(final - final.mean(0), axis=1).max() - 1.0) < 0.3  # back to a ball


@pytest.mark.parametrize("count", [0, 1, 4, 7])
def test_compiled_step_matches_reference(box, count):
    """With no example, one, and more than the goals blend in one pass (``BLEND``: a second
    pass, padded)."""
    m, shapes = box
    more = [deform.bend(m.V, "y", "z", 60.0), deform.taper(m.V, "y", 0.4), deform.scale(m.V, (1.3, 1.0, 0.8))]
    shapes = (shapes + more)[:count]
    sims = []
    for fast in (False, True):
        s = Simulator(m.V, m.T, shapes, sm.Params(floor_height=-0.3), fast=fast)
        s.reset(m.V + [0, 0.5, 0], np.tile([0.5, 0.0, 0.3], (m.n, 1)))
        for _ in range(1000):
            s.step()
        sims.append(s)
    a, b = sims[0].state.X, sims[1].state.X
    assert np.abs(a - b).max() <= 1e-9 * np.abs(a).max()
    np.testing.assert_allclose(sims[0].state.w, sims[1].state.w, atol=1e-9)


def test_benchmark_parts_make_up_the_compiled_step(box):
    """The per-part costs time the step's own parts: run once each, in order, they advance the
    state exactly as one fused step does."""
    from sketchex.sim import _step_kernels as kernels

    m, shapes = box
    sims = []
    for _ in range(2):
        s = Simulator(m.V, m.T, shapes, sm.Params(floor_height=-0.3))
        s.reset(shapes[1] + [0, 0.5, 0], np.tile([0.5, -2.0, 0.3], (m.n, 1)))
        sims.append(s)
    sims[0].use_threads(False)
    for _ in range(20):
        sims[0].step()
        for k in range(len(kernels.PARTS)):
            kernels.sm_part(k, 1, sims[1].model, sims[1].kstate)
    assert not np.allclose(sims[0].state.X, shapes[1] + [0, 0.5, 0])  # it moved
    np.testing.assert_array_equal(sims[0].state.X, sims[1].state.X)
    np.testing.assert_array_equal(sims[0].state.w, sims[1].state.w)


@pytest.mark.parametrize("k", [2, 3, 4, 8])
def test_clamping_terminates_with_many_and_coinciding_examples(box, k):
    m, shapes = box
    exs = [shapes[i % 4] * (1 + 1e-300 * i) for i in range(k)]  # repeats coincide
    for fast in (False, True):
        s = Simulator(m.V, m.T, exs, sm.Params(floor_height=-0.3), fast=fast)
        s.reset(m.V + [0, 0.5, 0])
        for _ in range(50):
            s.step()
            assert np.isfinite(s.state.w).all() and abs(s.state.w.sum() - 1) < 1e-12 and (s.state.w >= 0).all()
    w, n = sm.clamp_weights(np.array([1.0, -5e-324, 5e-324, -1e-310, 2.0]))
    assert n == 2 and abs(w.sum() - 1) < 1e-15 and (w >= 0).all()


def test_per_cluster_weights_run(box):
    m, shapes = box
    s = Simulator(m.V, m.T, shapes, sm.Params(per_cluster_weights=True, floor_height=-0.3))
    s.reset(shapes[0])
    for _ in range(20):
        s.step()
    assert s.state.w.shape == (s.cl.C, 5) and np.isfinite(s.state.X).all()


@pytest.mark.parametrize("fast", [True, False], ids=["compiled", "reference"])
def test_collapsed_start_with_no_stiffness_stays_finite(paper_sphere, fast):
    """All vertices at one point, alpha of 1e-110: the clusters' best-fit maps are about
    1e-216 (they underflowed to NaN in the compiled polar iterations before)."""
    m = paper_sphere
    s = Simulator(m.V, m.T, [m.V * [1.4, 0.7, 1.0]] * 2, sm.Params(dt=1 / 32, alpha=3.3e-110, beta=1.0, floor_height=-1.5), fast=fast)
    s.reset(np.zeros_like(m.V))
    r = s.run(100, record_every=10)
    assert np.isfinite(r.positions).all() and np.isfinite(r.weights).all()
    assert r.positions[:, :, 1].min() >= -1.5 - 1e-9


def test_free_fall_stays_rigid_on_a_mesh_with_near_flat_clusters():
    """The creature's surface slivers make one-ring clusters nearly flat (moment condition
    numbers in the thousands); those grow by a ring, and 1,500 steps of free fall keep the
    shape rigid (before, it drifted from rigid by 60% of its size)."""
    from sketchex.sim.shape_matching import _moment_condition, build_clusters, vertex_masses

    m = mesh.creature(24)
    mass = vertex_masses(m.V, m.T)
    one = build_clusters(m.V, m.T, mass, max_condition=np.inf)
    grown = build_clusters(m.V, m.T, mass)
    import scipy.sparse as sp

    def members(cl):
        return sp.csr_matrix((np.ones(len(cl.members)), cl.members, cl.ptr), shape=(m.n, m.n))

    assert _moment_condition(m.V, members(one), mass).max() > 1000
    assert _moment_condition(m.V, members(grown), mass).max() < 1000
    assert (np.diff(grown.ptr) >= np.diff(one.ptr)).all()
    box = mesh.box(size=(0.5, 1.4, 0.5), cells=(4, 8, 4))  # well-conditioned clusters are untouched
    bm = vertex_masses(box.V, box.T)
    np.testing.assert_array_equal(build_clusters(box.V, box.T, bm).ptr, build_clusters(box.V, box.T, bm, max_condition=np.inf).ptr)
    s = Simulator(m.V, m.T, [], sm.Params())
    s.reset(m.V.copy())
    s.advance(1500)
    X = s.state.X
    assert np.abs((X - X.mean(0)) - (m.V - m.V.mean(0))).max() < 1e-9


def test_the_run_picks_the_faster_build_as_it_goes(monkeypatch):
    """From PARALLEL_FROM vertices a run times both builds of the compiled step and runs the
    faster, trying the other again every PROBE_EVERY steps: a busy core (threads slow) sends it
    serial, an idle one brings the threads back; and the builds give the same numbers, so the
    switching changes nothing in the result."""
    from sketchex.sim import _step_kernels as kernels
    from sketchex.sim import build
    from sketchex.sim import simulator as simmod
    from sketchex.tools.bench_sim import koyama_lattice

    m, shapes, _ = koyama_lattice((5, 12, 5), None)  # 468 vertices, his examples' analytic twins
    assert m.n >= simmod.PARALLEL_FROM
    runs = []
    for mode in (True, False, "auto"):
        s = Simulator(m.V, m.T, shapes, sm.Params(floor_height=-0.8))
        if mode != "auto":
            s.use_threads(mode)
        s.reset(m.V + [0, 0.3, 0], np.tile([0.5, 0.0, 0.0], (m.n, 1)))
        for _ in range(100):
            s.advance(5)
        runs.append(s.state.X.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])
    # a fake clock: each call costs what ``cost[build]`` says per step
    clock = [0.0]
    cost = {True: 10.0, False: 1.0}
    real = {True: kernels.sm_step, False: kernels.sm_step_serial}

    def timed(on):
        def f(n, model, state, rec):
            clock[0] += cost[on] * n
            return real[on](n, model, state, rec)
        return f

    import types

    monkeypatch.setattr(build, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))  # the build picker's clock only
    monkeypatch.setattr(kernels, "sm_step", timed(True))
    monkeypatch.setattr(kernels, "sm_step_serial", timed(False))
    s = Simulator(m.V, m.T, shapes, sm.Params(floor_height=-0.8))
    assert s.threaded  # starts threaded (468 vertices >= PARALLEL_FROM)
    for _ in range(2 * build.PACE_WARMUP + 2):  # each build's first calls (thread start-up, cold caches) are not timed; then one timed call each
        s.advance(5)
    assert not s.threaded  # the other core is busy: serial
    cost[True], cost[False] = 0.5, 1.0  # the core is free again
    for _ in range(2 * build.PROBE_EVERY // 5 + 2):  # the next try comes after twice PROBE_EVERY
        s.advance(5)
    assert s.threaded
    small, small_shapes = koyama_lattice((4, 8, 4), None)[:2]  # Koyama's box, 225 vertices: below PARALLEL_FROM, always serial, never timed
    s = Simulator(small.V, small.T, small_shapes, sm.Params())
    assert small.n < simmod.PARALLEL_FROM and not s.threaded


def _vector_rotations(F, q_last, q_before=None, max_turn=np.pi):
    """The step's rotations of maps ``F (C, 3, 3)`` from last step's quaternions and the
    step's before (default: no turn last step): Newton in blocks, taken, the rest the robust way. Returns (taken, rotations,
    quaternions now, quaternions moved to last step's rows, the blocks)."""
    from sketchex.sim import _step_kernels as kernels

    B = kernels.ROTATION_BLOCK
    C = len(F)
    blocks = -(-C // B)
    rin = np.zeros((blocks, 17, B))
    rin[:, [0, 4, 8, 9, 13]] = 1.0  # padding: F = I, unrotated
    for c in range(C):
        b, l = divmod(c, B)
        rin[b, 0:9, l] = F[c].ravel()
        rin[b, 9:13, l] = q_last[c]
        rin[b, 13:17, l] = q_last[c] if q_before is None else q_before[c]
    qout = np.zeros((blocks, 6, B))
    rot = np.zeros((C, 9))
    for b in range(blocks):
        kernels.rotations_newton(rin[b], qout[b], 1e-14)
    taken = np.array([kernels._take_rotation(c, rin, qout, rot, np.cos(0.5 * max_turn), np.sin(0.5 * max_turn)) for c in range(C)])
    limited = qout[:, 5].ravel()[:C] != 0  # held by _take_rotation
    for c in np.flatnonzero(~taken):
        limited[c] = kernels._robust_rotation(c, rin, rot, 30, 1e-14, max_turn)
    now = np.array([rin[c // B, 9:13, c % B] for c in range(C)])
    before = np.array([rin[c // B, 13:17, c % B] for c in range(C)])
    return taken, rot.reshape(C, 3, 3), now, before, rin, limited


@pytest.mark.parametrize("off, turning", [(0.03, False), (0.5, False), (0.5, True)])
def test_vector_newton_rotations_match_the_svd_polar_and_leave_the_hard_ones(off, turning):
    """The step's rotations: three branch-free Newton steps per cluster in blocks
    (``rotations_newton``, vector code), the rest the robust way, match the SVD polar factor
    (the numpy reference's) on well-conditioned maps (stretches 0.5 to 2) started ``off`` rad
    from it. From 0.03 rad (a spin of 9 rad/s at 300 steps/s) Newton takes every one; an
    inverted, a zero and a subnormal map it never takes, and the robust route gives them a
    proper rotation (the zero ones keep last step's). A partly filled last block's padding
    stays as it was."""
    from scipy.spatial.transform import Rotation

    from sketchex.sim._step_kernels import ROTATION_BLOCK as B
    from sketchex.sim.rotations import polar_rotations

    rng = np.random.default_rng(7)
    C = 2 * B + 5
    Q = Rotation.random(C, random_state=3)
    S = np.array([(lambda u: u @ np.diag(rng.uniform(0.5, 2.0, 3)) @ u.T)(Rotation.random(random_state=k).as_matrix()) for k in range(C)])
    F = Q.as_matrix() @ S
    F[3] = F[3] @ np.diag([1.0, 1.0, -1.0])  # inverted
    F[4] = 0.0
    F[5] = 1e-300 * np.eye(3)  # subnormal: says nothing
    axis = rng.normal(size=(C, 3))
    last = Q * Rotation.from_rotvec(axis / np.linalg.norm(axis, axis=1, keepdims=True) * off)
    q_last = np.roll(last.as_quat(), 1, axis=1)  # (w, x, y, z)
    # turning: the step before was as far the other way, so last step's turn leads on to Q
    q_before = np.roll((last * Q.inv() * last).as_quat(), 1, axis=1) if turning else None
    taken, R, now, before, rin, _ = _vector_rotations(F, q_last, q_before)
    good = np.r_[0:3, 6:C]
    assert not taken[[3, 4, 5]].any()
    if off < 0.1 or turning:
        assert taken[good].all()
    else:
        assert (~taken[good]).any()  # far off: some left to the robust route, which converges them
    np.testing.assert_allclose(R[good], polar_rotations(F[good]), atol=1e-10)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(R[[4, 5]], last.as_matrix()[[4, 5]], atol=1e-12)  # nothing to go on: last step's
    # the quaternions moved on a step: this step's (that of R) in rows 9-12, last step's in 13-16
    np.testing.assert_allclose(Rotation.from_quat(np.roll(now, -1, axis=1)).as_matrix(), R, atol=1e-12)
    np.testing.assert_array_equal(before, q_last)  # last step's moved on
    pad = slice(C % B, B)  # the last block's padding: F = I, unrotated, taken at once, left as it was
    np.testing.assert_array_equal(rin[-1, :, pad], np.tile(np.r_[np.eye(3).ravel(), 1, 0, 0, 0, 1, 0, 0, 0][:, None], (1, B - C % B)))


def test_newton_leaves_a_saddle_to_the_robust_route():
    """Started half a turn about y from a stretch's rotation (the identity), R^T F is diagonal
    with two negative entries: the gradient is 0 and the Hessian indefinite, a saddle of
    tr(R^T F). Its leading minors tell it (the trailing ones did not, and the saddle was
    taken); the robust route finds the identity."""
    F = np.diag([3.5, 3.0, 1.0])[None]
    taken, R, _, _, _, _ = _vector_rotations(F, np.array([[0.0, 0.0, 1.0, 0.0]]))
    assert not taken[0]
    np.testing.assert_allclose(R[0], np.eye(3), atol=1e-10)


def test_an_inverted_cluster_turns_at_most_max_turn_toward_its_nearest_rotation():
    """An inverted map whose nearest rotation is far (0.3 to 3 rad) from last step's: the step
    turns it ``max_turn`` toward the rotation it would take, no more (in the vector loop,
    toward Newton's third step, or else the robust way), by the numpy reference's rule
    (``rotations.limit_turns``); a proper map as far off, and an inverted one within
    ``max_turn``, keep their own rotation."""
    from scipy.spatial.transform import Rotation

    from sketchex.sim.rotations import limit_turns, polar_rotations

    rng = np.random.default_rng(11)
    C = 40
    last = Rotation.random(C, random_state=5)
    angle = np.r_[rng.uniform(0.3, 3.0, C - 4), 0.02, 0.03, 0.04, 0.04]  # the last four within the limit
    axis = rng.normal(size=(C, 3))
    near = last * Rotation.from_rotvec(axis / np.linalg.norm(axis, axis=1, keepdims=True) * angle[:, None])
    S = np.array([np.diag(np.r_[rng.uniform(0.6, 1.5, 2), rng.uniform(0.3, 0.55)]) for _ in range(C)])  # the third the smallest
    flip = np.ones(C, bool)
    flip[::3] = False  # every third proper
    S[flip, 2, 2] *= -1.0  # inverted, on the smallest: the nearest rotation is still ``near``
    F = near.as_matrix() @ S
    q_last = np.roll(last.as_quat(), 1, axis=1)
    max_turn = 0.05
    _, R_free, _, _, _, none = _vector_rotations(F, q_last)  # no limit (pi)
    taken, R, _, _, _, limited = _vector_rotations(F, q_last, max_turn=max_turn)
    assert not none.any()
    far = (last.inv() * Rotation.from_matrix(R_free)).magnitude() > max_turn
    assert (flip & far).sum() > 15 and (~flip & far).sum() > 5 and (flip & ~far).sum() == 2
    np.testing.assert_array_equal(limited, flip & far)
    turn = (last.inv() * Rotation.from_matrix(R)).magnitude()
    np.testing.assert_allclose(turn[limited], max_turn, atol=1e-12)
    np.testing.assert_array_equal(R[~limited], R_free[~limited])
    # toward the rotation it would take: near the great circle from last step's to it (the
    # vector loop turns toward Newton's third step, which far off is not yet the rotation)
    total = (last.inv() * Rotation.from_matrix(R_free)).magnitude()
    ahead = (Rotation.from_matrix(R).inv() * Rotation.from_matrix(R_free)).magnitude()
    np.testing.assert_allclose((ahead + turn)[limited], total[limited], atol=2e-3)
    R_ref, lim_ref = limit_turns(R_free, last.as_matrix(), F, max_turn)
    np.testing.assert_array_equal(lim_ref, limited)
    clear = total < 2.5  # near half a turn the way to turn is ill-posed
    np.testing.assert_allclose(R_ref[clear], R[clear], atol=1e-2)  # the direction within 0.2 rad (a turn of 0.05 the wrong way is 0.1 off)
    np.testing.assert_allclose(R_free[~flip], polar_rotations(F[~flip]), atol=1e-10)


def test_a_fine_box_dropped_on_a_floor_gains_no_energy():
    """A 2,025-vertex box (1-ring clusters) dropped on a floor inverts some clusters on impact.
    Their nearest rotations jumped up to half a turn a step, and the jumps kicked the points:
    the kinetic energy grew to ten times the impact's and never settled. With inverted clusters'
    turns held to ``max_turn`` it stays below the impact's, and the box comes to rest.
    (Without the limit, ``max_turn`` = pi, the same drop still blows up: the test can fail.)"""
    from sketchex.tools.bench_sim import koyama_lattice

    m, _, _ = koyama_lattice((8, 24, 8), None)
    out = {}
    for max_turn in (sm.Params().max_turn, np.pi):
        s = Simulator(m.V, m.T, [], sm.Params(floor_height=-0.6, max_turn=max_turn))
        s.reset(m.V + [0, 0.3, 0])
        r = s.run(1500, 25)
        fall = 0.5 * s.mass.sum() * 2 * 9.8 * (m.V[:, 1].min() + 0.3 + 0.6)  # the kinetic energy on reaching the floor, without drag
        out[max_turn] = (r.kinetic.max() / fall, r.kinetic[-1] / fall, r.stats.turns_limited)
    ratio, end, limited = out[sm.Params().max_turn]
    assert ratio < 1.2 and end < 1e-3 and limited > 0
    assert out[np.pi][0] > 3 and out[np.pi][2] == 0


def test_goals_cluster_by_cluster_equal_the_point_major_goals(monkeypatch):
    """Small meshes sum the goals cluster by cluster (``Model.scatter``), larger ones point by
    point over blocks: the same sums in the same order, so the same numbers, bit for bit."""
    from sketchex.sim import simulator as simmod
    from sketchex.tools.bench_sim import koyama_analytic

    m, shapes = koyama_analytic()
    runs = []
    for below in (simmod.SCATTER_BELOW, 0):
        monkeypatch.setattr(simmod, "SCATTER_BELOW", below)
        s = Simulator(m.V, m.T, shapes, sm.Params(floor_height=-0.3))
        s.use_threads(False)
        s.reset(shapes[1] + [0, 0.5, 0], np.tile([0.5, -2.0, 0.3], (m.n, 1)))
        s.advance(300)
        runs.append((s.model.scatter, s.state.X.copy(), s.state.w.copy()))
    assert runs[0][0] and not runs[1][0]
    assert not np.allclose(runs[0][1], shapes[1] + [0, 0.5, 0])  # it moved
    np.testing.assert_array_equal(runs[0][1], runs[1][1])
    np.testing.assert_array_equal(runs[0][2], runs[1][2])


@pytest.mark.parametrize("fast", [True, False], ids=["compiled", "reference"])
def test_a_run_records_inside_its_calls_the_frames_a_step_by_step_run_gives(fast):
    """A run records its frames inside the compiled calls (``CALL_STEPS`` steps a call): the
    same frames, bit for bit, as stepping 5 steps at a time and looking at the state, the
    end between frames included; ``stop_at_rest`` stops at the first frame after the tenth
    whose fastest point is slower."""
    from sketchex.tools.bench_sim import koyama_analytic

    m, shapes = koyama_analytic()
    p = sm.Params(floor_height=-0.8)
    start = m.V + [0, 0.3, 0], np.tile([0.6, 0.0, 0.0], (m.n, 1))
    steps = 537 if fast else 62
    a = Simulator(m.V, m.T, shapes, p, fast=fast)
    a.reset(*start)
    r = a.run(steps, record_every=5)
    b = Simulator(m.V, m.T, shapes, p, fast=fast)
    b.reset(*start)
    X, speed = [b.state.X.copy()], [0.0]
    for k in range(0, steps, 5):
        b.advance(min(5, steps - k))
        X.append(b.state.X.copy())
        speed.append(float(np.sqrt((b.state.Vel ** 2).sum(1)).max()))
    np.testing.assert_array_equal(r.positions, np.array(X))
    np.testing.assert_allclose(r.times, np.r_[np.arange(0, steps, 5), steps] * p.dt, rtol=1e-15)
    np.testing.assert_array_equal(r.kinetic[-1], b.energies()[0])
    np.testing.assert_array_equal(a.state.X, b.state.X)
    if fast:  # stop at rest: the first frame after the tenth (step 50) slower than the speed
        v = float(np.median(speed[11:-1]))
        first = 11 + next(i for i, s in enumerate(speed[11:-1]) if s < v)
        a.reset(*start)
        r = a.run(steps, record_every=5, stop_at_rest=v)
        assert r.stats.stopped_at_rest and r.stats.steps == 5 * first and len(r.positions) == first + 1
        np.testing.assert_array_equal(r.positions[-1], X[first])


def test_a_run_that_picks_its_build_tries_the_other_in_short_calls(monkeypatch):
    """When the run picks its build (from PARALLEL_FROM vertices), its first calls and each try
    of the other build make PROBE_STEPS steps (a stalled build costs little), the others
    about PACE_CALL seconds; every call whole frames, and all the steps made."""
    from sketchex.sim import _step_kernels as kernels
    from sketchex.sim import build
    from sketchex.tools.bench_sim import koyama_lattice

    m, shapes, _ = koyama_lattice((5, 12, 5), None)
    calls = []
    real = {True: kernels.sm_step, False: kernels.sm_step_serial}
    clock = [0.0]
    per_step = {True: 2e-4, False: 1e-4}  # the clock the pace reads: the serial build twice as fast, whatever else runs on the machine (the suite's other worker)

    def logged(on):
        def f(n, model, state, rec):
            calls.append((on, n))
            out = real[on](n, model, state, rec)
            clock[0] += out[0] * per_step[on]
            return out
        return f

    monkeypatch.setattr(kernels, "sm_step", logged(True))
    monkeypatch.setattr(kernels, "sm_step_serial", logged(False))
    import types

    monkeypatch.setattr(build, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))  # the build picker's clock only
    s = Simulator(m.V, m.T, shapes, sm.Params(floor_height=-0.8))
    r = s.run(1200, record_every=5)
    assert r.stats.steps == 1200 and len(r.positions) == 241
    assert all(n % 5 == 0 for _, n in calls) and sum(n for _, n in calls) == 1200
    builds = [on for on, _ in calls]
    assert set(builds) == {True, False}  # both tried
    first = calls[: 2 * build.PACE_WARMUP]
    assert all(n <= build.PROBE_STEPS for _, n in first)
    # a try: a call of the build the run is not on, between calls of the one it is on
    tries = [calls[i][1] for i in range(1, len(calls) - 1) if builds[i - 1] == builds[i + 1] != builds[i]]
    assert tries and all(n <= build.PROBE_STEPS for n in tries)
    assert max(n for _, n in calls) > build.PROBE_STEPS  # the others longer
