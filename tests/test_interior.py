import numpy as np
import pytest

from sketchex import mesh
from sketchex.example.improved.untangle import untangle
from sketchex.example.paper.interior import MassSpring
from sketchex.example.shared.contour import signed_areas_2d
from sketchex.sim.rotations import polar_rotations


def rot(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_rigid_surface_motion_moves_interior_rigidly():
    m = mesh.sphere(2)
    rng = np.random.default_rng(3)
    R, t = rot(rng), rng.normal(size=3)
    X = m.V @ R.T + t
    s = MassSpring(m.V, m.T, m.edges, m.surface_vertices)
    r = s.solve(X, tol=1e-10, max_iter=3000)
    assert r.converged and r.inverted == 0
    np.testing.assert_allclose(r.X, X, atol=1e-6)


def test_mass_spring_reaches_its_tolerance_and_reports():
    m = mesh.sphere(2)
    X = m.V * np.array([1.3, 0.8, 1.0])
    r = MassSpring(m.V, m.T, m.edges, m.surface_vertices).solve(X, tol=1e-7, max_iter=5000)
    assert r.converged and r.residual < 1e-7 and r.iterations > 1
    np.testing.assert_array_equal(r.X[m.surface_vertices], X[m.surface_vertices])
    assert np.isfinite(r.X).all()


def test_mass_spring_leaves_unused_vertices_alone():
    """A vertex no tet uses is held (it made the Laplacian singular: 'Factor is exactly singular')."""
    m = mesh.sphere(2)
    V = np.vstack([m.V, [[3.0, 3.0, 3.0]]])
    fixed = np.append(m.surface_vertices, m.n)
    r = MassSpring(V, m.T, m.edges, fixed).solve(np.vstack([m.V * 1.1, [[3.0, 3.0, 3.0]]]), tol=1e-8, max_iter=3000)
    assert r.converged
    np.testing.assert_array_equal(r.X[-1], [3.0, 3.0, 3.0])


def test_polar_rotations_proper_and_finite_on_degenerate_input():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(50, 3, 3))
    A[0] = 0  # collapsed
    A[1] = np.diag([1, 1, 0])  # flat
    A[2] = np.diag([1, 1, -1])  # reflection
    A[3] = np.nan
    R = polar_rotations(A)
    assert np.isfinite(R).all()
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(R), 1, atol=1e-10)
    Q = rot(rng)
    np.testing.assert_allclose(polar_rotations((Q @ np.diag([2, 3, 0.5]))[None])[0], Q, atol=1e-10)


def test_untangle_3d_fixes_a_pushed_vertex():
    m = mesh.sphere(2)
    X = m.V.copy()
    v = m.interior_vertices[0]
    X[v] += np.array([0.6, 0.0, 0.0])  # pushes it through its neighbours
    movable = np.zeros(m.n, bool)
    movable[m.interior_vertices] = True
    bad = (mesh.signed_volumes(X, m.T) <= 0).sum()
    assert bad > 0
    r = untangle(X, m.T, m.V, movable)
    assert r.before == bad and r.after == 0
    np.testing.assert_array_equal(r.X[~movable], X[~movable])


@pytest.mark.parametrize("compiled", [True, False])
def test_untangle_compiled_and_reference_minimisers_agree(compiled):
    """The compiled L-BFGS round reaches the minimum SciPy's L-BFGS-B reaches, and either
    untangles; one coordinate of one vertex is held, which both must respect."""
    from scipy.optimize import minimize

    from sketchex.example.improved import _untangle_kernels as kernels
    from sketchex.example.improved.untangle import Untangler, _energy

    m = mesh.sphere(2)
    X = m.V.copy()
    v = m.interior_vertices[:2]
    X[v] += np.array([0.6, 0.1, 0.0])
    dof = np.zeros((m.n, 3), bool)
    dof[m.interior_vertices] = True
    dof[m.interior_vertices[3], 1] = False
    r = Untangler(m.T, m.V).run(X, dof, compiled=compiled)
    assert r.before > 0 and r.after == 0
    np.testing.assert_array_equal(r.X[~dof], X[~dof])
    # one round at a fixed eps from the same start: the same minimum energy
    ut = Untangler(m.T, m.V)
    rows, cols = np.nonzero(dof)
    Y = X.copy()
    g = np.zeros_like(Y)

    def energy(z):
        Yz = X.copy()
        Yz[rows, cols] = z
        return _energy(Yz, ut.elements, 1e-2, 1 / 128, g), g[rows, cols]

    ref = minimize(energy, X[rows, cols], jac=True, method="L-BFGS-B", options={"maxiter": 2000, "gtol": 1e-10})
    E, its = kernels.untangle_lbfgs(Y, ut.elements, kernels.no_screen(), rows, cols, 1e-2, 1 / 128, kernels.Lbfgs(2000, 1e-15, 1e-10))
    assert its > 5
    np.testing.assert_allclose(E, ref.fun, rtol=1e-6)
    np.testing.assert_array_equal(Y[~dof], X[~dof])
    # with the screen term (surface triangles over P = offset + scale * Y[:, :2]), as untangle_with_screen
    tris = Untangler(m.F, m.V[:, :2], ignore=np.abs(signed_areas_2d(m.V[:, :2], m.F)) < 1e-9)
    rng = np.random.default_rng(5)
    scale, offset = rng.uniform(0.5, 2, (m.n, 2)), rng.normal(size=(m.n, 2))
    g2 = np.zeros((m.n, 2))

    def energy_screen(z):
        Yz = X.copy()
        Yz[rows, cols] = z
        E = _energy(Yz, ut.elements, 1e-2, 1 / 128, g) + _energy(offset + scale * Yz[:, :2], tris.elements, 1e-2, 1 / 128, g2)
        G = g.copy()
        G[:, :2] += scale * g2
        return E, G[rows, cols]

    ref = minimize(energy_screen, X[rows, cols], jac=True, method="L-BFGS-B", options={"maxiter": 2000, "gtol": 1e-10})
    Y = X.copy()
    E, its = kernels.untangle_lbfgs(Y, ut.elements, kernels.Screen(tris.elements, scale, offset), rows, cols, 1e-2, 1 / 128, kernels.Lbfgs(2000, 1e-15, 1e-10))
    assert its > 5
    np.testing.assert_allclose(E, ref.fun, rtol=1e-6)


def test_untangle_lbfgs_is_scale_free():
    """The same tangle in units a million times smaller (as a sliver's inverse rest edges
    make the gradient huge): the compiled L-BFGS reaches SciPy's minimum in as many
    iterations. Its curvature test once compared s.y with 1e-12 |y|^2, which such gradients
    never pass: every step was steepest descent, 300 iterations a round without converging
    (fandisk's front square stroke took 7.5 s, now under 0.1 s)."""
    from scipy.optimize import minimize

    from sketchex.example.improved import _untangle_kernels as kernels
    from sketchex.example.improved.untangle import Untangler, _energy

    m = mesh.sphere(2)
    its = {}
    for unit in (1.0, 1e-6):
        V = m.V * unit
        X = V.copy()
        X[m.interior_vertices[:2]] += np.array([0.6, 0.1, 0.0]) * unit
        dof = np.zeros((m.n, 3), bool)
        dof[m.interior_vertices] = True
        ut = Untangler(m.T, V)
        rows, cols = np.nonzero(dof)
        g = np.zeros_like(X)

        def energy(z):
            Yz = X.copy()
            Yz[rows, cols] = z
            return _energy(Yz, ut.elements, 1e-2, 1 / 128, g), g[rows, cols]

        ref = minimize(energy, X[rows, cols], jac=True, method="L-BFGS-B", options={"maxiter": 2000, "gtol": 1e-30, "ftol": 1e-15})
        Y = X.copy()
        E, its[unit] = kernels.untangle_lbfgs(Y, ut.elements, kernels.no_screen(), rows, cols, 1e-2, 1 / 128, kernels.Lbfgs(300, 1e-15, 0.0))
        np.testing.assert_allclose(E, ref.fun, rtol=1e-6)
    assert its[1e-6] <= its[1.0] + 5  # the old test: 68 iterations against 51 here, steepest descent throughout


@pytest.mark.parametrize("d", [2, 3])
def test_untangle_kernel_matches_numpy_reference(d):
    from sketchex.example.improved import _untangle_kernels as kernels
    from sketchex.example.improved.untangle import _energy

    rng = np.random.default_rng(d)
    n, m = 30, 60
    Y = rng.normal(size=(n, d))
    S = np.array([rng.choice(n, d + 1, replace=False) for _ in range(m)])
    Rinv = rng.normal(size=(m, d, d))
    vol = rng.uniform(0.5, 2, m)
    for eps in (1e-1, 1e-3):
        g1, g2 = np.zeros_like(Y), np.zeros_like(Y)
        k = kernels.untangle_energy_3d if d == 3 else kernels.untangle_energy_2d
        E1 = k(Y, kernels.Elements(S, Rinv, vol), eps, 1 / 128, g1)
        E2 = _energy(Y, kernels.Elements(S, Rinv, vol), eps, 1 / 128, g2)
        np.testing.assert_allclose(E1, E2, rtol=1e-10)
        np.testing.assert_allclose(g1, g2, rtol=1e-8, atol=1e-8 * np.abs(g2).max())
    # the gradient is the gradient: central differences
    g = np.zeros_like(Y)
    E0 = _energy(Y, kernels.Elements(S, Rinv, vol), 1e-1, 1 / 128, g)
    h = 1e-6
    for i, j in [(0, 0), (5, 1), (17, d - 1)]:
        Yp, Ym = Y.copy(), Y.copy()
        Yp[i, j] += h
        Ym[i, j] -= h
        num = (_energy(Yp, kernels.Elements(S, Rinv, vol), 1e-1, 1 / 128, np.zeros_like(Y)) - _energy(Ym, kernels.Elements(S, Rinv, vol), 1e-1, 1 / 128, np.zeros_like(Y))) / (2 * h)
        assert num == pytest.approx(g[i, j], rel=1e-4, abs=1e-6 * abs(E0))


def test_stuck_untangling_stops_early():
    """A tet that only a forbidden move could mend (its free vertex may slide along x only,
    and it is inverted through z): the run reports it still inverted after a few rounds
    instead of spending all of them."""
    from sketchex.example.improved.untangle import STALL_ROUNDS, Untangler

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 1.0]])
    T = np.array([[0, 1, 2, 3]])
    X = V.copy()
    X[3, 2] = -1.0  # through the base plane
    dof = np.zeros((4, 3), bool)
    dof[3, 0] = True
    r = Untangler(T, V).run(X, dof, max_rounds=30)
    assert r.before == 1 and r.after == 1
    assert r.rounds <= STALL_ROUNDS + 3
    np.testing.assert_array_equal(r.X[:, 1:], X[:, 1:])
