"""One example from strokes in several views (``example.post.multiview``, ``[[examples]]``)."""

import numpy as np
import pytest
from conftest import ROOT

from sketchex import mesh
from sketchex.example import pipeline
from sketchex.example.post.multiview import combine_views, nearest_to_rays, view_rays
from sketchex.experiment.schema import ConfigError, Source, experiment_from_dict
from sketchex.tools.bench_future import STROKE_SETS, VIEW_SETS, looking_at_origin

cam = looking_at_origin
# the benchmark's views (two from different directions, an oblique pair, three) and strokes:
# each view's outline scaled (horizontally, vertically) about its centroid
SQUASH_STRETCH = STROKE_SETS["narrower in front, longer from the side"]
CONTRADICT = STROKE_SETS["contradicting: the side 20% lower"]  # the side says lower than the front
MESHES = {"sphere": lambda: mesh.sphere(4), "box": lambda: mesh.box(cells=(6, 6, 6)), "creature": lambda: mesh.creature(16)}


def _parts(m, views, scales):
    mp = pipeline.prepare_mesh(m)
    parts = []
    for name, c in views.items():
        vp = pipeline.prepare_view(m, c, name)
        O = vp.outline.points
        S = O.mean(0) + (O - O.mean(0)) * np.asarray(scales[name])
        ex = pipeline.make_example(mp, vp, S, f"{name}_stroke")
        assert ex.failures == [], (name, ex.failures)
        parts.append((vp, ex))
    return parts


@pytest.fixture(scope="module", params=list(MESHES))
def body(request):
    return request.param, MESHES[request.param]()


@pytest.mark.parametrize("views", list(VIEW_SETS))
def test_every_view_matches_its_stroke(body, views):
    name, m = body
    parts = _parts(m, VIEW_SETS[views], SQUASH_STRETCH)
    mv = combine_views("e", m, parts, min_iou=0.97)
    assert mv.failures == [] and mv.inverted_tets == 0 and np.isfinite(mv.X).all()
    assert [f.view for f in mv.fits] == list(VIEW_SETS[views])
    for f in mv.fits:
        assert f.iou >= 0.97 and f.hausdorff_rel <= 0.03, (name, views, f)
    # depth is not kept: each view's depth comes from the others (the side stroke widens the body along the front's rays)
    front = next(ex for vp, ex in parts if vp.name == "front")
    d_front = VIEW_SETS[views]["front"].project(mv.X)[1] - VIEW_SETS[views]["front"].project(front.X)[1]
    assert np.abs(d_front).max() > 0.05 * m.diagonal


def test_contradicting_strokes_give_a_bounded_compromise_with_residuals(body):
    """Front and side disagree on the height: finite, between the two, each view's residual in a
    note, and below min_iou it fails its checks naming the view (never a blow-up)."""
    name, m = body
    views = VIEW_SETS["front perspective + side orthographic"]
    parts = _parts(m, views, CONTRADICT)
    mv = combine_views("e", m, parts, min_iou=0.95)
    assert np.isfinite(mv.X).all() and mv.inverted_tets == 0
    h_rest = np.ptp(m.V[:, 1])
    h = np.ptp(mv.X[:, 1])
    assert 0.8 * h_rest < h < h_rest  # between the side's height and the front's
    assert len(mv.notes) == 2 and all("IoU" in n and "Hausdorff" in n for n in mv.notes)
    assert all(0.8 < f.iou < 0.97 for f in mv.fits)
    assert any("below pipeline.min_iou" in w and "'side'" in w for w in mv.failures)
    assert np.abs(mv.X).max() < 2 * np.abs(m.V).max()


def test_one_view_is_that_views_example():
    m = mesh.sphere(3)
    parts = _parts(m, {"front": cam("perspective", (0, 0, 1))}, SQUASH_STRETCH)
    mv = combine_views("e", m, parts, min_iou=0.95)
    np.testing.assert_array_equal(mv.X, parts[0][1].X)
    assert mv.fits[0].iou == pytest.approx(parts[0][1].stats.iou, abs=1e-9)


def test_nearest_to_rays_intersects_consistent_rays():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(50, 3))
    Q = np.linalg.qr(rng.normal(size=(50, 3, 3)))[0]  # three perpendicular rays per point
    dirs = [Q[:, :, k] for k in range(3)]
    points = [X + rng.normal(size=(50, 1)) * d for d in dirs]  # somewhere on each ray through X
    w = [rng.uniform(0.5, 5, 50) for _ in range(3)]
    np.testing.assert_allclose(nearest_to_rays(points, dirs, w, np.zeros((50, 3))), X, atol=1e-12)
    # two rays 2 degrees apart hardly fix the depth they share: it is the reference's
    tilt = np.cos(np.radians(2)) * dirs[0] + np.sin(np.radians(2)) * dirs[1]
    ref = X + 0.3 * dirs[0]
    Y = nearest_to_rays([points[0], X + 0.7 * tilt], [dirs[0], tilt], w[:2], ref)
    np.testing.assert_allclose(np.einsum("ij,ij->i", Y - X, dirs[0]), 0.3, atol=1e-3)  # (the weak direction lies between the two rays)
    np.testing.assert_allclose(np.einsum("ij,ij->i", Y - X, dirs[2]), 0.0, atol=1e-12)  # the direction both fix: exact
    c = cam("perspective", (0, 0, 1))
    d = view_rays(c, X)
    np.testing.assert_allclose(np.cross(d, X - np.asarray(c.eye)), 0, atol=1e-12)  # through the eye
    assert np.allclose(view_rays(cam("orthographic", (1, 0, 0)), X), [-1, 0, 0])


def test_an_untangling_that_squashes_the_body_is_not_kept():
    """Where every outline weight leaves tets inverted, the untangling is kept only if it
    mends some and flattens none: views that disagree wildly could drive it to squash the
    body to a point (no tet inverted, every one flat: found by ``sketchex stress``, which
    then saw IoU 0 and an infinite Hausdorff distance)."""
    from types import SimpleNamespace

    from sketchex.example.post.multiview import _combine

    m = mesh.sphere(1)
    mirrored = m.V * [-1.0, 1.0, 1.0]  # every tet inverted; both views' rays meet there
    square = np.array([[200.0, 200.0], [400.0, 200.0], [400.0, 400.0], [200.0, 400.0]])
    targets = [(cam("perspective", (0, 0, 1)), mirrored, square), (cam("orthographic", (1, 0, 0)), mirrored, square)]
    active = np.ones(m.n, bool)

    def untangler(Y):
        return lambda: SimpleNamespace(run=lambda X, active, rings: SimpleNamespace(X=Y))

    X, _, inv, untangled = _combine(m, targets, active, untangler(np.zeros_like(m.V)))  # squashed to a point
    assert inv == m.m and untangled == 0
    np.testing.assert_allclose(X, mirrored, atol=1e-9)
    X, _, inv, untangled = _combine(m, targets, active, untangler(m.V.copy()))  # a real mend is kept
    assert inv == 0 and untangled == m.m
    np.testing.assert_array_equal(X, m.V)


BASE = {"mesh": {"primitive": "sphere", "resolution": 2},
        "views": [{"name": "front", "eye": [0, 0, 5]}, {"name": "side", "eye": [5, 0, 0]}],
        "strokes": [{"name": "a", "view": "front", "points": [[200, 200], [400, 200], [400, 400], [200, 400]]},
                    {"name": "b", "view": "side", "points": [[200, 200], [400, 200], [400, 400], [200, 400]]},
                    {"name": "c", "view": "front", "points": [[250, 250], [350, 250], [350, 350]]}]}


@pytest.mark.parametrize("examples, message", [
    ([{"name": "e", "strokes": ["a", "zz"]}], "examples[0] ('e'): no stroke named 'zz'"),
    ([{"name": "e", "strokes": ["a", "c"]}], "strokes 'a' and 'c' are both in view 'front'; give one stroke per view"),
    ([{"name": "a", "strokes": ["a", "b"]}], "examples[0] ('a'): the name is already a stroke's"),
    ([{"name": "e", "strokes": ["a", "b"]}, {"name": "e", "strokes": ["b", "c"]}], "the name is already another example's"),
    ([{"name": "e", "strokes": []}], "examples[0].strokes: name at least one stroke (one per view)"),
    ([{"name": "e", "strokes": ["a", "a"]}], "examples[0] ('e'): a stroke is listed twice ('a')"),
    ([{"name": "e/1", "strokes": ["a", "b"]}], "example name 'e/1' must be letters, digits"),
    ([{"name": "e", "strokes": ["a", "b"], "stroke": "a"}], "examples[0].stroke: unknown key"),
])
def test_bad_examples_tables_are_one_line(examples, message):
    with pytest.raises(ConfigError) as e:
        experiment_from_dict({**BASE, "examples": examples}, "exp.toml")
    assert message in str(e.value) and "\n" not in str(e.value) and str(e.value).startswith("exp.toml: ")


def test_the_simulation_uses_the_multiview_example_and_the_strokes_it_leaves():
    exp = experiment_from_dict({**BASE, "examples": [{"name": "e", "strokes": ["a", "b"]}], "simulation": {"steps": 5}})
    assert exp.example_sources() == [("e", Source.VIEWS), ("c", Source.STROKE)]
    exp = experiment_from_dict({**BASE, "examples": [{"name": "e", "strokes": ["a", "b"]}], "simulation": {"steps": 5, "examples": ["a", "e"], "start": "e"}})
    assert exp.example_sources() == [("a", Source.STROKE), ("e", Source.VIEWS)]
    # words the sources are called by are file names like any other
    exp = experiment_from_dict({**BASE, "examples": [{"name": "e", "strokes": ["a", "b"]}], "simulation": {"steps": 5, "examples": ["views", "stroke"]}})
    assert exp.example_sources() == [("views", "views"), ("stroke", "stroke")]


def test_the_shipped_two_view_experiment(tmp_path):
    """Runs as a user runs it: the combined example in metrics.json and examples/, the
    simulation deforming toward it, every view's residual reported."""
    import json

    from sketchex.experiment.load import load_mesh as experiment_mesh
    from sketchex.experiment.runner import run
    from sketchex.experiment.schema import load_experiment
    from sketchex.mesh import load_mesh

    exp = load_experiment(ROOT / "experiments" / "two_view_example.toml")
    res = run(exp, tmp_path / "r", record=False)
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    e = metrics["examples"]["flat_pebble"]
    assert e["views"] == ["front", "side"] and e["failed"] == [] and e["inverted_tets"] == 0
    assert all(f["iou"] >= 0.97 for f in e["fits"].values())
    assert metrics["simulation"]["examples"] == ["flat_pebble"]
    X = load_mesh(tmp_path / "r" / "examples" / "flat_pebble.vtu").V
    np.testing.assert_allclose(X, res.multiview["flat_pebble"].X, atol=1e-9)
    # the body settles into it: the example's weight ends at beta (0.98), and the body's shape
    # (up to a rigid motion) is far nearer the example than the rest shape
    sim = res.simulation
    assert sim.weights[-1, 1] == pytest.approx(0.98, abs=0.01) and np.ptp(sim.weights[-60:, 1]) < 0.01

    def shape_gap(A, B):  # RMS distance after the best rigid motion (the ball rolls)
        A, B = A - A.mean(0), B - B.mean(0)
        U, _, Vt = np.linalg.svd(A.T @ B)
        R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        return np.linalg.norm(A @ R - B) / np.sqrt(len(A))

    assert shape_gap(sim.positions[-1], X) < 0.25 * shape_gap(sim.positions[-1], experiment_mesh(exp).V)


def test_a_failing_multiview_example_is_one_line_and_exit_1(tmp_path):
    from test_cli import sx

    text = (ROOT / "experiments" / "two_view_example.toml").read_text().replace('name = "two-view-example"', 'name = "two-view-example"\n\n[pipeline]\nmin_iou = 0.999')
    p = tmp_path / "e.toml"
    p.write_text(text)
    r = sx("run", p, "--out", tmp_path / "out", "--no-record")
    assert r.returncode == 1 and not (tmp_path / "out").exists() and "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "examples[0] ('flat_pebble')" in ln]
    assert len(lines) == 2  # one per view that fails
    assert all(ln.startswith(f"error: {p}: examples[0] ('flat_pebble'): view '") and "below pipeline.min_iou = 0.999" in ln for ln in lines)
    # what was made is reported on stdout all the same, the failed ones marked
    assert "flat_pebble (from 2 views) FAILED: front IoU" in r.stdout and "low_wide FAILED: IoU" in r.stdout


def test_a_view_whose_own_example_fails_is_named(tmp_path):
    """The literal method inverts tets in the views' own examples: the multi-view example
    fails saying so, not blaming the strokes."""
    from test_cli import sx

    text = (ROOT / "experiments" / "two_view_example.toml").read_text().replace('name = "two-view-example"', 'name = "two-view-example"\n\n[pipeline]\nmethod = "paper"')
    p = tmp_path / "e.toml"
    p.write_text(text)
    r = sx("run", p, "--out", tmp_path / "out", "--no-record")
    assert r.returncode == 1
    assert any("examples[0] ('flat_pebble'): view 'front': its own example (stroke 'low_wide') fails its checks" in ln for ln in r.stderr.splitlines())
    assert "the views' strokes disagree" not in r.stderr


def test_an_example_file_that_is_not_there_is_refused_before_any_work(tmp_path):
    from test_cli import sx

    text = (ROOT / "experiments" / "two_view_example.toml").read_text().replace("[simulation]\n", '[simulation]\nexamples = ["flat_pebble", "flat_pebbel"]\n')
    p = tmp_path / "e.toml"
    p.write_text(text)
    for cmd in ("validate", "run"):
        r = sx(cmd, p, *(["--out", tmp_path / "o", "--no-record"] if cmd == "run" else []))
        err = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 1 and len(err) == 1 and "Traceback" not in r.stderr
        assert err[0].startswith(f"error: {p}: simulation.examples[1]: 'flat_pebbel' is not a stroke, a multi-view example")


def test_rounds_remake_each_view_from_the_combination():
    """Three perspective views of the 5,628-tet creature: the views' own examples (from the
    rest shape) disagree where another view moves a vertex along a ray; remade from the
    combination they agree better (the first combination is below 0.97 in some view, the
    kept one above it in every view)."""
    m = mesh.creature(24)
    parts = _parts(m, VIEW_SETS["front, side, top, perspective"], SQUASH_STRETCH)
    once = combine_views("e", m, parts, min_iou=0.97, max_rounds=1)
    mv = combine_views("e", m, parts, min_iou=0.97)
    assert len(once.rounds) == 1 and once.min_iou < 0.97
    assert len(mv.rounds) >= 2 and mv.rounds[0].min_iou == pytest.approx(once.min_iou)
    assert mv.min_iou >= 0.97 and mv.inverted_tets == 0 and mv.failures == []
    assert mv.min_iou == pytest.approx(max(r.min_iou for r in mv.rounds if r.inverted_tets == 0))  # the best round is kept


@pytest.mark.parametrize("projection", ["orthographic", "perspective"])
@pytest.mark.parametrize("angle", [0.0, 0.5, 2.0, 8.0])
def test_nearly_parallel_views_that_disagree_stay_between_their_strokes(projection, angle):
    """Two views a fraction of a degree to a few degrees apart fix their shared depth hardly at
    all: it is taken from the views' own examples, so strokes that disagree (the second 20%
    lower) give a body between them -- not one thrown along the depth or collapsed."""
    m = mesh.sphere(3)
    a = np.radians(angle)
    views = {"front": cam(projection, (0, 0, 1)), "side": cam(projection, (np.sin(a), 0, np.cos(a)))}
    parts = _parts(m, views, {"front": (1.0, 1.0), "side": (1.0, 0.8)})
    mv = combine_views("e", m, parts, min_iou=0.5)
    assert np.isfinite(mv.X).all() and mv.inverted_tets == 0
    ext, rest = np.ptp(mv.X, axis=0), np.ptp(m.V, axis=0)
    assert 0.75 * rest[1] < ext[1] < 1.02 * rest[1]  # the height: between the strokes'
    assert np.all(ext[[0, 2]] < 1.1 * rest[[0, 2]]) and np.all(ext[[0, 2]] > 0.7 * rest[[0, 2]])  # not thrown, not collapsed
    assert all(f.iou > 0.8 for f in mv.fits)


def test_unused_vertices_are_carried_and_a_bad_untangling_is_not_kept(monkeypatch):
    """A vertex no tet uses keeps its input position; an untangling that mends nothing (here:
    one that makes things worse) is thrown away, so the combination is never worse for it."""
    from meshes import with_unused_vertex

    from sketchex.example.improved.untangle import Untangler, UntangleResult
    from sketchex.example.post import multiview as mvm

    m, k = with_unused_vertex(mesh.sphere(2))
    parts = _parts(m, VIEW_SETS["front perspective + side orthographic"], SQUASH_STRETCH)
    mv = combine_views("e", m, parts, min_iou=0.9)
    assert np.array_equal(mv.X[k], m.V[k]) and mv.inverted_tets == 0
    # every weight turns a tet over (forced), and the untangling collapses the mesh: not kept
    monkeypatch.setattr(mvm, "tet_orientation", lambda X, T, v: (np.arange(len(T)) < 3, np.zeros(len(T), bool)))
    monkeypatch.setattr(Untangler, "run", lambda self, X, movable, **kw: UntangleResult(np.zeros_like(X), 3, 0, 1, len(X)))
    X, W, inv, untangled = mvm._combine(m, [(vp.camera, ex.X, ex.stroke) for vp, ex in parts], np.ones(m.n, bool), lambda: Untangler(m.T, m.V))
    assert W == 0.0 and inv == 3 and untangled == 0 and np.ptp(X, axis=0).min() > 0.5  # the combination, not the collapse
