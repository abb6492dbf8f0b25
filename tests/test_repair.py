"""The local repair: max-min vertex moves (compiled) against their numpy/SciPy twins."""

import numpy as np
import pytest
from conftest import FRONT

from sketchex import mesh
from sketchex.example.improved._repair_kernels import MAX_ROWS, Problem, interior_point_lp, vertex_rows
from sketchex.example.improved.repair import Repair, solve_lp_reference, vertex_rows_reference
from sketchex.example.stop import NEVER
from sketchex.tolerances import REPAIR_MARGIN, REPAIR_SWEEPS, REPAIR_TARGET

STROKE = np.array([[0, 0], [600, 0], [600, 600], [0, 600]], float)


@pytest.fixture(scope="module")
def setup():
    m = mesh.sphere(3)
    P, d = FRONT.project(m.V)
    return m, P, d, Repair(m, FRONT, P, d)


def tangled(m, P, d, seed=0):
    """One interior vertex pushed through the surface's far side and a few surface vertices
    shoved sideways: inverted tets and folded triangles."""
    rng = np.random.default_rng(seed)
    U = P.copy()
    sv = m.surface_vertices
    front = sv[d[sv] < np.median(d[sv])]
    pick = rng.choice(front, 4, replace=False)
    U[pick] += rng.normal(scale=12.0, size=(4, 2))
    X = FRONT.unproject(U, d)
    X[m.interior_vertices[0]] = m.V[m.interior_vertices[0]] + [0.0, 0.0, 0.9]
    return FRONT.to_view(X), U


def args(rp, Xv, U, kind):
    home = np.where((kind == 2)[:, None], Xv, np.column_stack([U, np.zeros(len(U))]))
    return Xv, U, Problem(kind, rp.offset, rp.scale, rp.T, rp.wt, *rp.vt, rp.F, rp.wf, *rp.vf, home, rp.radius, STROKE, REPAIR_SWEEPS, REPAIR_MARGIN, REPAIR_TARGET, NEVER)


def test_vertex_programs_match_their_reference(setup):
    m, P, d, rp = setup
    Xv, U = tangled(m, P, d)
    A = np.zeros((MAX_ROWS, 13))
    b = np.zeros(MAX_ROWS)
    soft = np.zeros(MAX_ROWS, bool)
    checked = 0
    for v in np.concatenate([m.interior_vertices[:5], m.surface_vertices[:20]]):
        rows, k, worst = vertex_rows(v, *args(rp, Xv.copy(), U.copy(), rp.kind), A, b, soft)
        Ar, br, sr, kr, wr = vertex_rows_reference(v, *args(rp, Xv.copy(), U.copy(), rp.kind))
        assert k == kr and rows == len(br)
        np.testing.assert_allclose(A[:rows, : k + 1], Ar, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(b[:rows], br, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(soft[:rows], sr)
        assert worst == pytest.approx(wr)
        # the interior-point solver reaches HiGHS's optimum
        y0 = np.zeros(k + 1)
        y0[k] = wr - 1e-3 * (1 + abs(wr))
        y = interior_point_lp(Ar, br, y0)
        yr = solve_lp_reference(Ar, br)
        assert (Ar @ y <= br + 1e-12).all()
        assert y[k] == pytest.approx(yr[k], rel=1e-6, abs=1e-7)
        checked += 1
    assert checked == 25


def test_interior_point_lp_matches_highs_on_random_programs():
    """Programs shaped like a vertex's: box rows on the move, rows ``t <= a.y + c`` for its
    elements; the optimum is HiGHS's to m * 1e-9, every row strictly satisfied."""
    rng = np.random.default_rng(7)
    for trial in range(200):
        k = int(rng.integers(2, 5))
        n = int(rng.integers(4, 40))
        soft = np.column_stack([-rng.normal(size=(n, k)), np.ones(n)])  # t - a.y <= c
        box = np.zeros((2 * k, k + 1))
        box[:k, :k], box[k:, :k] = np.eye(k), -np.eye(k)
        A = np.vstack([soft, box])
        b = np.concatenate([rng.normal(size=n), rng.uniform(0.1, 2.0, 2 * k)])
        y0 = np.zeros(k + 1)
        y0[k] = b[:n].min() - 1e-3 * (1 + abs(b[:n].min()))
        y = interior_point_lp(A, b, y0)
        yr = solve_lp_reference(A, b)
        assert (A @ y < b).all(), trial
        assert yr[k] - len(b) * 1e-9 <= y[k] <= yr[k] + 1e-12, trial


def test_interior_point_lp_ends_inside_a_flat_optimal_face():
    """``max t`` with ``t <= 1`` and a free move in a box: every point of the box is optimal;
    the solver ends off its bounds (a vertex solution, HiGHS's, sits on two of them)."""
    A = np.array([[0, 0, 1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float)
    b = np.array([1.0, 1.0, 3.0, 2.0, 0.5])
    y = interior_point_lp(A, b, np.array([0.0, 0.0, 0.0]))
    assert y[2] == pytest.approx(1.0, abs=1e-8)
    assert (b[1:] - A[1:] @ y).min() > 0.25
    yr = solve_lp_reference(A, b)
    assert (b[1:] - A[1:] @ yr).min() < 1e-9  # the vertex solution this guards against


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "reference"])
def test_repair_mends_a_tangle_and_keeps_depth(setup, compiled):
    m, P, d, rp = setup
    Xv, U = tangled(m, P, d, seed=3)
    outline = np.zeros(m.n, bool)
    outline[m.surface_vertices[np.argsort(-np.linalg.norm(P[m.surface_vertices] - P.mean(0), axis=1))[:10]]] = True
    r = rp.run(Xv, U, STROKE, outline, outline_reach=0.5, compiled=compiled)
    assert r.tets_before > 0 and r.triangles_before > 0
    assert r.tets_after == 0 and r.triangles_after == 0
    tets, tris = rp.bad(r.Xv, r.U)
    assert not tets.any() and not tris.any()
    sv = m.surface_vertices
    np.testing.assert_allclose(r.Xv[sv, 2], Xv[sv, 2], rtol=1e-15)  # surface vertices keep their depth
    np.testing.assert_allclose(rp.offset[sv] + rp.scale[sv] * r.Xv[sv, :2], r.U[sv], atol=1e-9)  # screen and view agree
    assert np.abs(r.U[outline] - U[outline]).max() <= 0.5 + 1e-9  # outline vertices stay within their reach


def test_compiled_and_reference_sweeps_agree(setup):
    """One interior vertex pushed out of its star: both sweeps make the same single move
    (after that the paths of a larger tangle part by round-off and are compared above by
    what they reach)."""
    m, P, d, rp = setup
    Xv = FRONT.to_view(m.V)
    v = m.interior_vertices[len(m.interior_vertices) // 2]
    star = np.unique(m.T[rp.vt[1][rp.vt[0][v] : rp.vt[0][v + 1]]])
    Xv[v] += 0.5 * (Xv[star].max(0) - Xv[star].min(0)) * np.array([1.0, 0.5, 0.3])
    none = np.zeros(m.n, bool)
    a = rp.run(Xv, P, STROKE, none, compiled=True)
    b = rp.run(Xv, P, STROKE, none, compiled=False)
    assert a.tets_before > 0 and (a.tets_after, a.triangles_after) == (b.tets_after, b.triangles_after) == (0, 0)
    assert (a.tets_before, a.triangles_before, a.sweeps, a.moves) == (b.tets_before, b.triangles_before, b.sweeps, b.moves)
    moved = np.flatnonzero(np.abs(a.Xv - Xv).max(1) > 0)
    np.testing.assert_array_equal(moved, np.flatnonzero(np.abs(b.Xv - Xv).max(1) > 0))
    np.testing.assert_allclose(a.Xv, b.Xv, atol=1e-6 * m.diagonal)


def test_nothing_to_repair_moves_nothing(setup):
    m, P, d, rp = setup
    Xv = FRONT.to_view(m.V)
    r = rp.run(Xv, P, STROKE, np.zeros(m.n, bool))
    assert r.moves == 0 and r.sweeps == 0
    np.testing.assert_array_equal(r.Xv, Xv)


def comb(teeth=4, width=100.0, height=80.0, slit=3.0, base=20.0):
    """A comb: a bar ``base`` high with ``teeth`` teeth up to ``height``, slits ``slit``
    pixels wide between them (reflex corners, narrow gaps); positive shoelace area."""
    step = (width + slit) / teeth
    top = []
    for i in range(teeth):
        x0, x1 = i * step, i * step + step - slit
        top += [[x0, base], [x0, height], [x1, height], [x1, base]]
    top[0], top[-1] = [0.0, height], [width, height]  # the outer teeth rise from the bar's ends
    top = [top[0]] + top[2:-2] + [top[-1]]
    return np.array([[0.0, 0.0], [width, 0.0]] + top[::-1], float)


@pytest.mark.parametrize("kind", [1, 3])
def test_stroke_rows_keep_every_allowed_move_inside_the_stroke(kind):
    """Whatever move a vertex's stroke rows allow (within its box) keeps it inside the stroke:
    next to reflex corners and across narrow slits too. The compiled rows equal the reference."""
    import shapely

    from sketchex.example.improved._repair_kernels import stroke_rows
    from sketchex.example.improved.repair import stroke_rows_reference

    S = np.ascontiguousarray(comb())
    poly = shapely.Polygon(S)
    rng = np.random.default_rng(11)
    constrained, rejected = 0, 0
    for trial in range(300):
        h = float(rng.uniform(1.0, 8.0))
        if kind == 3:  # on the stroke
            j = rng.integers(len(S))
            x0 = S[j] + rng.uniform(0, 1) * (np.roll(S, -1, axis=0)[j] - S[j])
        else:  # inside, near the boundary
            x0 = np.array(shapely.get_coordinates(poly.exterior.interpolate(rng.uniform(0, poly.exterior.length))))[0]
            x0 = x0 + rng.normal(scale=h, size=2)
            if not poly.contains(shapely.Point(x0)):
                continue
        A = np.zeros((64, 3))
        b = np.zeros(64)
        soft = np.zeros(64, bool)
        m = stroke_rows(x0, kind, h, S, A, b, soft, 0, 0, 3)
        ref = stroke_rows_reference(x0, kind, h, S)
        assert m == len(ref)
        for i, (n, r) in enumerate(ref):
            np.testing.assert_allclose(A[i, :2], n, atol=1e-12)
            assert b[i] == pytest.approx(r, rel=1e-12, abs=1e-15)
        constrained += m > 0
        d = rng.uniform(-h, h, size=(400, 2))
        ok = (d @ A[:m, :2].T <= b[:m]).all(axis=1)
        rejected += int((~ok).sum())
        moved = x0 + d[ok]
        assert shapely.covers(poly.buffer(1e-9 * h), shapely.points(moved)).all(), trial
    assert constrained > 100 and rejected > 1000  # the test exercises the rows


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "reference"])
def test_a_set_stop_ends_the_sweeps_before_any_move(setup, compiled):
    """The sweeps read their problem's stop flag between sweeps and joint-move rounds: set,
    they make no sweep and no move (``Repair.run`` then raises ``Stopped``)."""
    from sketchex.example.improved.repair import _compiled_sweeps, repair_sweeps_reference
    from sketchex.example.stop import Stop, Stopped

    m, P, d, rp = setup
    Xv, U = tangled(m, P, d)
    X0, U0, p = args(rp, Xv.copy(), U.copy(), rp.kind)
    bad_tets, bad_tris = rp.bad(Xv, U)
    queue = np.unique(np.concatenate([rp.T[bad_tets].ravel(), rp.F[bad_tris].ravel()])).astype(np.int64)
    flagged = p._replace(stop=np.ones(1, np.int64))
    assert (_compiled_sweeps if compiled else repair_sweeps_reference)(X0, U0, flagged, queue) == (0, 0)
    np.testing.assert_array_equal(X0, Xv)
    stop = Stop()
    stop.cancel()
    with pytest.raises(Stopped):
        rp.run(Xv, U, STROKE, np.zeros(m.n, bool), compiled=compiled, stop=stop)


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "reference"])
def test_sweeps_that_mend_nothing_give_up_before_the_joint_moves(setup, compiled):
    """With ``give_up``, sweeps that leave as many bad elements as they found (here: none
    queued, so none moves) end there, the positions as they were; without it the joint
    moves of the bad elements' vertices mend some; sweeps that mend, either way alike."""
    from sketchex.example.improved.repair import _compiled_sweeps, repair_sweeps_reference

    m, P, d, rp = setup
    sweep = _compiled_sweeps if compiled else repair_sweeps_reference
    Xv, U = tangled(m, P, d)
    before = int(sum(mask.sum() for mask in rp.bad(Xv, U)))
    none = np.zeros(0, np.int64)
    X0, U0, p = args(rp, Xv.copy(), U.copy(), rp.kind)
    assert sweep(X0, U0, p, none, True) == (0, 0)
    np.testing.assert_array_equal(X0, Xv)
    np.testing.assert_array_equal(U0, U)
    X1, U1, p = args(rp, Xv.copy(), U.copy(), rp.kind)
    sweeps, moves = sweep(X1, U1, p, none, False)
    assert moves > 0 and sum(mask.sum() for mask in rp.bad(X1, U1)) < before
    # sweeps that mend: give_up changes nothing
    bad_tets, bad_tris = rp.bad(Xv, U)
    queue = np.unique(np.concatenate([rp.T[bad_tets].ravel(), rp.F[bad_tris].ravel()])).astype(np.int64)
    X2, U2, p = args(rp, Xv.copy(), U.copy(), rp.kind)
    X3, U3, _ = args(rp, Xv.copy(), U.copy(), rp.kind)
    assert sweep(X2, U2, p, queue, True) == sweep(X3, U3, p, queue, False)
    np.testing.assert_array_equal(X2, X3)

