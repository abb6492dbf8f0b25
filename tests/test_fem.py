"""The default solver (``sim.fem``, ``sim._fem_kernels``): the material, the compiled step
against the numpy reference, examples as equilibria, one material at two resolutions, colliders."""

from __future__ import annotations

import numpy as np
import pytest

from sketchex import mesh as mesh_mod
from sketchex.sim import _fem_kernels as K
from sketchex.sim import fem
from sketchex.sim.colliders import BOX, PLANE, SPHERE, make_colliders, signed_distance
from sketchex.sim.fem_simulator import FemSimulator, make_simulator
from sketchex.sim.params import Params
from sketchex.sim.scene import make_scene
from sketchex.sim.simulator import Simulator
from sketchex.tools.bench_material import drop, shape_error


def test_small_strains_are_linear_elasticity():
    """The stable Neo-Hookean constants give linear elasticity's energy mu |e|^2 + lam/2 tr(e)^2
    for a small symmetric strain, and no energy or stress at a rotation."""
    mat = fem.Material(2e5, 0.35, 1000.0)
    mu, lam = mat.lame
    e = 1e-4 * np.array([[1.0, 0.3, -0.2], [0.3, -0.5, 0.4], [-0.2, 0.4, 0.8]])
    psi = fem.energy_density((np.eye(3) + e)[None], mat.snh)[0]
    np.testing.assert_allclose(psi, mu * (e**2).sum() + 0.5 * lam * np.trace(e) ** 2, rtol=1e-3)
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_matrix()[None]
    assert abs(fem.energy_density(R, mat.snh)[0]) < 1e-9 * mu
    np.testing.assert_allclose(fem.stress(R, mat.snh), 0.0, atol=1e-9 * mu)


def test_gradient_is_the_energy_derivative():
    m = mesh_mod.box(cells=(2, 2, 2))
    el = fem.build_elements(m.V, m.T, 1000.0)
    snh = fem.Material(1e5, 0.3, 1000.0).snh
    rng = np.random.default_rng(1)
    X = m.V + 0.1 * rng.standard_normal(m.V.shape)
    _, g = fem.elastic_gradient(X, el, el.Dm_inv, snh)
    d = rng.standard_normal(X.shape)
    eps = 1e-6
    fd = (fem.elastic_energy(X + eps * d, el, el.Dm_inv, snh) - fem.elastic_energy(X - eps * d, el, el.Dm_inv, snh)) / (2 * eps)
    np.testing.assert_allclose((g * d).sum(), fd, rtol=1e-6)


def _rotations(n, seed):
    q = np.random.default_rng(seed).standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


def test_right_stretches_from_invariants():
    """``fem.right_stretches`` (and the kernel's, through ``stretches``) against a known stretch
    ``R diag(s) R^T`` (of ``F = Q R diag(s) R^T``, any rotation ``Q``) where the ``s`` coincide
    (rest, uniaxial), differ, or nearly vanish (squashed 1e4-fold along one or two axes,
    flattened, onto a segment), and against ``eigh`` on random maps."""
    R, Q = _rotations(800, 3), _rotations(800, 6)
    s = np.concatenate([np.ones((100, 3)), np.stack([np.geomspace(0.01, 10, 100), np.ones(100), np.ones(100)], 1),
                        np.random.default_rng(4).uniform(0.3, 3.0, (200, 3)), np.tile([1.0, 1.0, 1e-4], (100, 1)), np.tile([1.0, 1e-4, 1e-4], (100, 1)),
                        np.tile([1.0, 1.0, 0.0], (100, 1)), np.tile([2.0, 0.0, 0.0], (100, 1))])
    U_true = np.einsum("mij,mj,mkj->mik", R, s, R)
    F = Q @ U_true
    np.testing.assert_allclose(fem.right_stretches(F), U_true, atol=1e-13)
    assert np.array_equal(fem.right_stretches(np.eye(3)[None]), np.eye(3)[None])
    F = np.eye(3) + 0.3 * np.random.default_rng(5).standard_normal((500, 3, 3))
    lam, V = np.linalg.eigh(np.swapaxes(F, 1, 2) @ F)
    np.testing.assert_allclose(fem.right_stretches(F), np.einsum("mij,mj,mkj->mik", V, np.sqrt(lam), V), atol=1e-13)
    # the kernel: unit tets mapped by U_true (its own stretch)
    n = len(U_true)
    X = np.einsum("mij,kj->mki", U_true, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]).reshape(-1, 3)
    out = np.zeros((n, 6))
    K.stretches(X, np.arange(4 * n).reshape(n, 4), np.tile(np.eye(3), (n, 1, 1)), out)
    np.testing.assert_allclose(out, U_true[:, [0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]], atol=1e-13)


def test_best_step_is_the_parabola_minimum_when_short():
    E0, slope = 5.0, -4.0
    for c, best in ((8.0, 0.25), (3.0, 1.0)):  # E(a) = E0 + slope a + c a^2: minimum at 1/4 (short: taken), at 2/3 (not short: 1)
        for step in (0.25, 0.5, 1.0):
            Et = E0 + slope * step + c * step * step
            assert fem.best_step(fem.parabola_min(step, E0, Et, slope * step)) == pytest.approx(best)
            assert K._best_step(K._parabola_min(step, E0, Et, slope * step)) == pytest.approx(best)
    assert fem.best_step(fem.parabola_min(0.5, E0, E0 + slope * 0.5 - 1.0, slope * 0.5)) == 1.0  # concave: no minimum


def test_spot_dropped_on_the_default_material_gets_its_shape_back(shared):
    """Spot (31,407 tets) dropped 0.3 m at the default 3e5 Pa: squashed 5-6% on landing, it
    stands up again (0.7-0.9% off its rest shape after 3 s, as with a 5x tighter tolerance).
    When a step the line search cut short ended the solve, it stayed 5-6% off."""
    from sketchex.tools.bench_material import DT, _normalised
    m = _normalised(mesh_mod.load_mesh(shared / "spot" / "spot.vtu"))
    f = drop(m, Params(dt=DT), 3.0, record_every=10)
    assert f["max_error"] > 0.04 and f["inverted_end"] == 0
    assert f["end_error"] < 0.015


def test_compiled_parts_match_numpy():
    m = mesh_mod.box(cells=(3, 3, 3))
    s = FemSimulator(m.V, m.T, [m.V * [1.3, 0.8, 1.0]], Params(floor_height=-1.0))
    rng = np.random.default_rng(2)
    X = m.V + 0.1 * rng.standard_normal(m.V.shape)
    out = np.zeros((len(m.T), 6))
    K.stretches(X, m.T, s.el.Dm_inv, out)
    U = fem.tet_stretches(X, s.el)
    np.testing.assert_allclose(out, np.stack([U[:, 0, 0], U[:, 1, 1], U[:, 2, 2], U[:, 0, 1], U[:, 0, 2], U[:, 1, 2]], 1), atol=1e-12)
    mirrored = X * [-1, 1, 1]  # every tet inverted: still the stretch of its mirror image
    K.stretches(mirrored, m.T, s.el.Dm_inv, out)
    np.testing.assert_allclose(out[:, :3], np.stack([U[:, 0, 0], U[:, 1, 1], U[:, 2, 2]], 1), atol=1e-12)
    col = make_colliders([("plane", ((0, -0.2, 0), (0.3, 1, 0.1)), 0.5, 0.2), ("sphere", ((0.1, 0.2, 0), 0.4), 0.5, 0.2), ("box", ((0, 0, 0.3), (0.2, 0.3, 0.1)), 0.5, 0.2)])
    P = rng.uniform(-1, 1, (500, 3))
    phi, nrm = np.zeros(len(P)), np.zeros((len(P), 3))
    for q in range(len(col)):
        K.signed_distances(col.kind[q], col.data[q], P, phi, nrm)
        ref_phi, ref_nrm = signed_distance(col.kind[q], col.data[q], P)
        np.testing.assert_allclose(phi, ref_phi, atol=1e-14)
        np.testing.assert_allclose(nrm, ref_nrm, atol=1e-14)


def test_signed_distances_by_hand():
    col = make_colliders([("plane", ((0, 1, 0), (0, 2, 0)), 0, 0), ("sphere", ((1, 0, 0), 0.5), 0, 0), ("box", ((0, 0, 0), (1, 2, 3)), 0, 0)])
    assert list(col.kind) == [PLANE, SPHERE, BOX]
    phi, n = signed_distance(PLANE, col.data[0], np.array([[5.0, 3.0, 1.0]]))
    assert phi[0] == pytest.approx(2.0) and n[0].tolist() == [0, 1, 0]
    phi, n = signed_distance(SPHERE, col.data[1], np.array([[1.0, 2.0, 0.0], [1.2, 0.0, 0.0]]))
    np.testing.assert_allclose(phi, [1.5, -0.3])
    phi, n = signed_distance(BOX, col.data[2], np.array([[4.0, 6.0, 3.0], [0.5, 0.0, 0.0]]))
    np.testing.assert_allclose(phi, [5.0, -0.5])  # outside: to the corner (3, 4, 0 away); inside: to the nearest face
    np.testing.assert_allclose(n[1], [1, 0, 0])


def _scene_sims(fast_params, m, shapes, scene):
    return [FemSimulator(m.V, m.T, shapes, fast_params, fast=f, scene=scene) for f in (False, True)]


@pytest.mark.parametrize("case", ["plane, box, pin, example", "friction", "sphere"])
def test_compiled_step_matches_numpy_through_impacts(case):
    """A box with an example, a tilted floor, a box obstacle and a moving pin; the same with
    friction; and a box rolling onto a sphere: the compiled step and the numpy reference agree
    (a fixed number of iterations: the stopping test would otherwise turn round-off into
    another iteration count). Where a solve this short is far from converged (friction's
    stiff slide) or a point's contact is decided within round-off (the sphere once the body
    rolls), round-off grows tenfold a step (chaos, not a bug): compared until then."""
    m = mesh_mod.box(cells=(3, 3, 3))
    pin = [(np.flatnonzero(m.V[:, 0] < -0.49)[:1], [(0.0, (0, 0, 0)), (0.3, (0.1, 0, 0))])]
    fr = 0.5 if case == "friction" else 0.0
    if case == "sphere":
        scene, shapes, steps = make_scene(m.n, (0.0, -9.8, 0.0), obstacles=[("sphere", ((0.4, -0.9, 0.0), 0.3), 0.0, 0.1)]), [], 27
    else:
        scene = make_scene(m.n, (0.0, -9.8, 0.0), planes=[((0, -0.6, 0), (0.2, 1, 0), fr, 0.2)], handles=pin, obstacles=[("box", ((-0.4, -0.75, 0.0), (0.2, 0.1, 0.5)), fr, 0.0)])
        shapes, steps = [m.V * [1.2, 0.8, 1.0]], (60 if case != "friction" else 7)
    p = Params(dt=1 / 100, tolerance=1e-12, max_iterations=6)
    ref, comp = _scene_sims(p, m, shapes, scene)
    for _ in range(steps):
        ref.step()
        comp.step()
    assert comp.contacts > 0 and ref.contacts == comp.contacts
    np.testing.assert_allclose(comp.state.X, ref.state.X, atol=1e-9)
    np.testing.assert_allclose(comp.state.Vel, ref.state.Vel, atol=1e-7)
    np.testing.assert_allclose(comp.state.w, ref.state.w, atol=1e-9)


def test_threaded_and_serial_builds_agree_bit_for_bit():
    m = mesh_mod.box(cells=(6, 6, 6))
    p = Params(dt=1 / 100, floor_height=-0.7)
    a, b = (FemSimulator(m.V, m.T, [m.V * [1.2, 0.8, 1.0]], p) for _ in range(2))
    a.use_threads(True)
    b.use_threads(False)
    a.advance(40)
    b.advance(40)
    np.testing.assert_array_equal(a.state.X, b.state.X)


def test_an_example_is_an_equilibrium():
    """Started at its example with no gravity and beta = 1 (examples only), the body stays
    there: a linear tet reproduces the example exactly."""
    m = mesh_mod.box(cells=(3, 3, 3))
    from sketchex.deform import deform

    bent = deform(m.V, "bend", axis="y", direction="x", angle_deg=60.0)
    s = FemSimulator(m.V, m.T, [bent], Params(gravity=0.0, beta=1.0, dt=1 / 100))
    s.reset(bent)
    s.advance(200)
    assert shape_error(s.state.X, bent) < 1e-6
    assert s.state.w[1] == pytest.approx(1.0, abs=1e-6)


def test_viscosity_gradient_and_rigid_motion():
    """The viscosity's gradient is its energy's derivative; a translation costs nothing, a
    small turn next to nothing (second order), a stretch its rate squared."""
    m = mesh_mod.box(cells=(2, 2, 2))
    el = fem.build_elements(m.V, m.T, 1000.0)
    rng = np.random.default_rng(2)
    Xs = m.V + 0.05 * rng.standard_normal(m.V.shape)
    frames = fem.viscous_frames(Xs, el)
    assert frames[1].all()
    X = Xs + 0.01 * rng.standard_normal(m.V.shape)
    E, g = fem.viscous_energy(X, Xs, el, frames, 300.0, 0.01)
    d = rng.standard_normal(X.shape)
    eps = 1e-7
    fd = (fem.viscous_energy(X + eps * d, Xs, el, frames, 300.0, 0.01)[0] - fem.viscous_energy(X - eps * d, Xs, el, frames, 300.0, 0.01)[0]) / (2 * eps)
    np.testing.assert_allclose((g * d).sum(), fd, rtol=1e-6)
    assert fem.viscous_energy(Xs + [0.3, -0.1, 0.2], Xs, el, frames, 300.0, 0.01)[0] < 1e-20
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec([0.0, 1e-3, 0.0]).as_matrix()
    turn = fem.viscous_energy(Xs @ R.T, Xs, el, frames, 300.0, 0.01)[0]
    stretch = fem.viscous_energy(Xs * [1.001, 1, 1], Xs, el, frames, 300.0, 0.01)[0]
    assert turn < 1e-5 * stretch


def test_viscosity_damps_deformation_and_leaves_a_spin():
    """In space, a spinning box keeps its spin with the viscosity (Mueller's rigid damping
    did too, but in contact it turned the settling of a body's legs into a slow tip); a
    squashed box's ringing dies faster with it."""
    m = mesh_mod.box(cells=(3, 3, 3))
    spin = np.cross([0.0, 2.0, 0.0], m.V)
    kept = []
    for eta in (0.0, Params().viscosity):  # backward Euler itself loses some of the spin (3.7% in 1 s at dt 1/100)
        s = FemSimulator(m.V, m.T, [], Params(gravity=0.0, dt=1 / 100, linear_damping=0.0, viscosity=eta))
        s.reset(m.V.copy(), spin)
        s.advance(100)
        kept.append((s.mass * np.cross(s.state.X - s.state.X.mean(0), s.state.Vel)[:, 1]).sum())
    assert kept[1] > 0.995 * kept[0]
    left = []
    for eta in (0.0, 3000.0):
        s = FemSimulator(m.V, m.T, [], Params(gravity=0.0, dt=1 / 300, linear_damping=0.0, viscosity=eta))
        s.reset(m.V * [1.1, 0.9, 1.0])
        s.advance(60)
        left.append(shape_error(s.state.X, m.V))
    assert left[1] < 0.5 * left[0]


def test_the_creature_stands_on_its_legs():
    """Dropped 0.3 m with a material whose legs carry it (E = 3e6: Euler's load of a leg is
    above its share of the weight), the creature lands and stands: it does not tip over (it
    ends 3.7 degrees off upright at 5x and 10x tighter tolerances; at the default one, 0.6 to
    7.7 degrees as the solver's stopping rule changed; tipped over it lies at about 90), no
    point is faster than twice the impact speed, no tet ends inverted."""
    m = mesh_mod.creature(24)
    f = drop(m, Params(dt=1 / 30, youngs_modulus=3e6), 3.0)
    a, b = f["last"] - f["last"].mean(0), m.V - m.V.mean(0)
    U, _, Wt = np.linalg.svd(b.T @ a)
    tilt = np.degrees(np.arccos(np.clip((np.trace(U @ Wt) - 1) / 2, -1, 1)))
    assert tilt < 15 and f["speed_ratio"] < 2 and f["inverted_end"] == 0


def test_pulled_and_let_go_returns_to_rest():
    m = mesh_mod.box(cells=(4, 4, 4))
    end, base = np.flatnonzero(m.V[:, 0] > 0.49), np.flatnonzero(m.V[:, 0] < -0.49)
    scene = make_scene(m.n, (0.0, 0.0, 0.0), handles=[(base, [(0.0, (0, 0, 0))]), (end, [(0.0, (0, 0, 0)), (0.3, (0.3, 0.2, 0))])])
    pulled = FemSimulator(m.V, m.T, [], Params(gravity=0.0, dt=1 / 100), scene=scene)
    pulled.advance(30)
    assert shape_error(pulled.state.X, m.V) > 0.02  # pulled out of shape
    free = FemSimulator(m.V, m.T, [], Params(gravity=0.0, dt=1 / 100))
    free.reset(pulled.state.X, pulled.state.Vel)  # let go
    free.advance(200)
    assert shape_error(free.state.X, m.V) < 0.01


def test_pulled_with_examples_and_let_go_returns_to_rest():
    """With an example and beta < 1 the weights fall back toward the rest shape once the pull
    stops, and the body with them: within 1% of rest."""
    m = mesh_mod.box(cells=(4, 4, 4))
    end, base = np.flatnonzero(m.V[:, 0] > 0.49), np.flatnonzero(m.V[:, 0] < -0.49)
    shapes = [m.V * [1.3, 0.8, 1.0]]
    scene = make_scene(m.n, (0.0, 0.0, 0.0), handles=[(base, [(0.0, (0, 0, 0))]), (end, [(0.0, (0, 0, 0)), (0.3, (0.3, 0.0, 0))])])
    p = Params(gravity=0.0, dt=1 / 100, beta=0.95)
    pulled = FemSimulator(m.V, m.T, shapes, p, scene=scene)
    pulled.advance(30)
    assert shape_error(pulled.state.X, m.V) > 0.02 and pulled.state.w[1] > 0.2  # pulled toward the example
    free = FemSimulator(m.V, m.T, shapes, p)
    free.reset(pulled.state.X, pulled.state.Vel)
    free.state.w[:] = pulled.state.w
    free.advance(300)
    assert shape_error(free.state.X, m.V) < 0.01 and free.state.w[0] > 0.95


def test_weights_rise_on_impact():
    """Koyama's demo with the default solver: his box (the project's, with the four analytic
    examples) dropped onto a floor: the rest shape's weight falls on the impact, and every
    frame's weights sum to 1."""
    from sketchex.tools.bench_sim import koyama_analytic

    box, shapes = koyama_analytic()
    p = Params(dt=1 / 100, floor_height=float(box.V[:, 1].min()) - 0.3)
    r = FemSimulator(box.V, box.T, shapes, p).run(150, 1)
    np.testing.assert_allclose(r.weights.sum(1), 1.0, atol=1e-9)
    assert r.weights[:20, 0].min() > 0.99 and r.weights[:, 0].min() < 0.9


def test_one_material_at_two_resolutions():
    """The same material meshed with 125 and 729 vertices, dropped on a floor: the largest shape
    errors agree within 1.5x, it gives (1-5% of the diagonal), it is back at rest within 1%
    (shape matching's alpha is a different material at each resolution)."""
    out = [drop(mesh_mod.box(cells=(c, c, c)), Params(dt=1 / 30), 3.0) for c in (4, 8)]
    a, b = (f["max_error"] for f in out)
    assert max(a, b) / min(a, b) < 1.5
    for f in out:
        assert 0.01 < f["max_error"] < 0.05 and f["end_error"] < 0.01 and f["inverted_end"] == 0
        assert abs(f["volume_end"] - 1) < 0.02 and f["speed_ratio"] < 2


@pytest.mark.parametrize("shape", ["sphere", "box"])
def test_obstacles_hold_the_body(shape):
    m = mesh_mod.box(size=(0.6, 0.6, 0.6), cells=(3, 3, 3))
    row = ("sphere", ((0.1, -1.0, 0.0), 0.5), 0.5, 0.0) if shape == "sphere" else ("box", ((0.1, -1.0, 0.0), (0.5, 0.4, 0.5)), 0.5, 0.0)  # under the body's corner
    s = FemSimulator(m.V, m.T, [], Params(dt=1 / 100), scene=make_scene(m.n, obstacles=[row]))
    r = s.run(150, 1)
    col = s.scene.colliders
    worst = min(signed_distance(col.kind[0], col.data[0], X)[0].min() for X in r.positions)
    assert worst > -1e-9 and r.stats.floor_contacts > 0  # it lands on the obstacle (and may roll off it), never through it


@pytest.mark.parametrize("friction, slides", [(1.0, False), (0.0, True)])
def test_friction_on_a_slope(friction, slides):
    """Coulomb friction: a body on a 20-degree slope stays with mu = 1 > tan 20 and slides
    with mu = 0."""
    m = mesh_mod.box(size=(0.4, 0.4, 0.4), cells=(2, 2, 2))
    ang = np.radians(20.0)
    c, s_ = np.cos(ang), np.sin(ang)
    V = m.V @ np.array([[c, s_, 0], [-s_, c, 0], [0, 0, 1]])  # turned with the slope, resting on it
    normal = np.array([-s_, c, 0.0])
    V -= (V @ normal).min() * normal
    scene = make_scene(m.n, planes=[((0.0, 0.0, 0.0), normal, friction, 0.0)])
    s = FemSimulator(V, m.T, [], Params(dt=1 / 100, viscosity=0.0, linear_damping=0.0), scene=scene)
    s.advance(100)
    moved = float(np.linalg.norm(s.state.X.mean(0) - V.mean(0)))
    assert (moved > 0.5) if slides else (moved < 0.01)


def test_make_simulator_picks_the_solver():
    m = mesh_mod.box(cells=(2, 2, 2))
    assert isinstance(make_simulator(m.V, m.T, [], Params()), FemSimulator)
    s = make_simulator(m.V, m.T, [], Params(solver="shape_matching"))
    assert type(s) is Simulator


@pytest.mark.parametrize("start", ["mirrored", "flat", "scrambled"])
@pytest.mark.parametrize("dt", [1 / 1000, 1 / 30])
def test_bad_starts_stay_finite(start, dt):
    m = mesh_mod.box(cells=(3, 3, 3))
    rng = np.random.default_rng(3)
    X = {"mirrored": m.V * [-1, 1, 1], "flat": m.V * [1, 0, 1], "scrambled": m.V[rng.permutation(m.n)]}[start]
    s = FemSimulator(m.V, m.T, [], Params(dt=dt, floor_height=-2.0))
    s.reset(X)
    s.advance(min(300, int(1 / dt)))
    assert np.isfinite(s.state.X).all()
    assert np.abs(s.state.X).max() < 10 * s.diagonal


def test_an_obstacle_inside_the_body_is_refused():
    """A sphere inside the body that holds no vertex of it is still refused, naming its key."""
    from sketchex.experiment.runner import RunError, check_start
    from sketchex.experiment.schema import experiment_from_dict, paper_experiment_data

    m = mesh_mod.box(cells=(2, 2, 2))
    exp = experiment_from_dict({**paper_experiment_data(), "simulation": {"colliders": [{"shape": "sphere", "centre": [0.25, 0.25, 0.25], "radius": 0.1}]}})
    scene = make_scene(m.n, obstacles=[c.row() for c in exp.simulation.colliders])
    with pytest.raises(RunError, match=r"simulation.colliders\[0\]: the sphere starts inside the body"):
        check_start(m.V, m, scene, exp.simulation, "e.toml")
    check_start(m.V + [0, 2, 0], m, scene, exp.simulation, "e.toml")  # moved away: fine


def test_the_barrier_holds_a_squeezed_tet():
    """The barrier is 0 above BARRIER_FROM of a tet's volume, its gradient is its derivative,
    it grows without bound toward a flat tet, and only guarded tets have it."""
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    T = np.array([[0, 1, 2, 3]])
    el = fem.build_elements(V, T, 1000.0)
    guard = np.array([True])
    assert fem.barrier(V, el, el.Dm_inv, guard, 1.0) == (0.0, pytest.approx(np.zeros((4, 3))))
    X = V.copy()
    X[3, 2] = 0.05  # squeezed to 5% of its volume
    E, g = fem.barrier(X, el, el.Dm_inv, guard, 1.0)
    assert E > 0 and fem.barrier(X, el, el.Dm_inv, ~guard, 1.0)[0] == 0.0
    d = np.random.default_rng(4).standard_normal(X.shape)
    eps = 1e-7
    fd = (fem.barrier(X + eps * d, el, el.Dm_inv, guard, 1.0)[0] - fem.barrier(X - eps * d, el, el.Dm_inv, guard, 1.0)[0]) / (2 * eps)
    np.testing.assert_allclose((g * d).sum(), fd, rtol=1e-5)
    np.testing.assert_allclose(E, el.vol[0] * -((0.05 - fem.BARRIER_FROM) ** 2) * np.log(0.05 / fem.BARRIER_FROM))
    values = []
    for J in (1e-3, 1e-6, 1e-12):
        X[3, 2] = J
        values.append(fem.barrier(X, el, el.Dm_inv, guard, 1.0)[0])
    assert E < values[0] < values[1] < values[2]  # log growth toward a flat tet
    X[3, 2] = -0.1
    assert fem.barrier(X, el, el.Dm_inv, guard, 1.0)[0] == np.inf


def test_part_costs_cover_the_step_and_leave_the_state():
    m = mesh_mod.box(cells=(3, 3, 3))
    s = FemSimulator(m.V, m.T, [m.V * [1.2, 0.8, 1.0]], Params(dt=1 / 100, floor_height=-0.6))
    s.advance(20)
    X = s.state.X.copy()
    costs = s.part_costs(10)
    assert list(costs) == list(K.PARTS) and all(c > 0 for c in costs.values())
    np.testing.assert_array_equal(s.state.X, X)
