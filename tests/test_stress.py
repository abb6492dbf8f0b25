"""Property-based tests (hypothesis) and the stress command: no input crashes the pipeline."""

import numpy as np
import pytest
from conftest import FRONT
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from test_cli import sx

from sketchex.camera import Camera, CameraError
from sketchex.example import pipeline
from sketchex.example.shared.stroke import StrokeError, close_stroke
from sketchex.polygon import nearest_on_polygon, polygon_area, self_crossings
from sketchex.sim import shape_matching as sm
from sketchex.sim.simulator import Simulator

SETTINGS = settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
# the random strokes: the same twenty every run (a few random ones take seconds, and a suite's
# time should not be a draw); `sketchex stress` draws new ones
STROKE_SETTINGS = settings(SETTINGS, derandomize=True)
coord = st.floats(-1e4, 1e4) | st.sampled_from([float("nan"), float("inf"), 0.0, 1e-7])


@SETTINGS
@given(st.lists(st.tuples(coord, coord), min_size=0, max_size=30))
def test_any_point_list_is_a_valid_stroke_or_a_stroke_error(pts):
    try:
        S = close_stroke(pts if pts else np.zeros((0, 2)))
    except StrokeError:
        return
    assert len(S) >= 3 and np.isfinite(S).all()
    assert abs(polygon_area(S)) > 0 and self_crossings(S) == 0


@st.composite
def star_strokes(draw):
    k = draw(st.integers(3, 40))
    radii = np.array(draw(st.lists(st.floats(0.2, 1.6), min_size=k, max_size=k)))
    phase = draw(st.floats(0, 2 * np.pi))
    scale = draw(st.sampled_from([3.0, 60.0, 170.0, 900.0]))
    dx, dy = draw(st.floats(-400, 400)), draw(st.floats(-400, 400))
    t = phase + 2 * np.pi * np.arange(k) / k
    P = np.column_stack([300 + dx + scale * radii * np.cos(t), 300 + dy + scale * radii * np.sin(t)])
    return P[::-1] if draw(st.booleans()) else P


@pytest.fixture(scope="module")
def prepared(paper_sphere):
    opt = pipeline.Options()
    return pipeline.prepare_mesh(paper_sphere, opt), pipeline.prepare_view(paper_sphere, FRONT, "front", opt)


@STROKE_SETTINGS
@given(star_strokes())
def test_random_strokes_give_valid_examples(prepared, S):
    mp, vp = prepared
    try:
        ex = pipeline.make_example(mp, vp, S, "s")
    except StrokeError:
        return
    m = mp.mesh
    assert np.isfinite(ex.X).all() and ex.X.shape == m.V.shape
    _, d = vp.camera.project(ex.X, check=False)
    sv = m.surface_vertices
    np.testing.assert_allclose(d[sv], vp.depth[sv], rtol=1e-9)
    # fitted points lie on the stroke; those flattened onto a chord (concave stretches) lie on
    # the chord joining the nearest points before and after them that are on the stroke
    tol = 1e-6 * max(1.0, np.abs(ex.stroke).max())
    off = nearest_on_polygon(ex.fitted, ex.stroke)[1] > tol
    assert not off.any() or ex.stats.flattened_contour_triangles
    on = np.flatnonzero(~off)
    for i in np.flatnonzero(off):
        a = ex.fitted[on[on < i][-1] if (on < i).any() else on[-1]]
        b = ex.fitted[on[on > i][0] if (on > i).any() else on[0]]
        d = b - a
        t = np.clip((ex.fitted[i] - a) @ d / max(d @ d, 1e-300), 0, 1)
        assert np.linalg.norm(a + t * d - ex.fitted[i]) <= tol
    assert ex.stats.fitted_contour_crossings == 0


@SETTINGS
@given(st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.1), st.floats(0.05, 40), st.floats(1, 170))
@example(direction=(0.0, 0.0, 1.0), distance=0.9921875, fov=1.0)  # found by hypothesis: inside the sphere, but no vertex in the cap behind the eye
def test_random_cameras_prepare_or_refuse(paper_sphere, direction, distance, fov):
    """A camera outside the unit sphere, looking at it from any side, any distance and any
    field of view, prepares a view; one with surface vertices behind its eye (inside the
    sphere, all but in a cap too small to hold a vertex) is refused with a CameraError saying
    so, and nothing else is ever refused."""
    d = np.asarray(direction) / np.linalg.norm(direction)
    up = (0.0, 1.0, 0.0) if abs(d[1]) < 0.99 else (1.0, 0.0, 0.0)
    cam = Camera(eye=tuple(distance * d), target=(0.0, 0.0, 0.0), up=up, fov_y_deg=fov)
    S = paper_sphere.V[paper_sphere.surface_vertices]
    reach = np.linalg.norm(S, axis=1)
    ahead = (S - distance * d) @ -d  # each surface vertex's depth in front of the eye
    if ahead.min() < -1e-6:  # some of the body behind the eye
        with pytest.raises(CameraError, match="at or behind the perspective camera's eye"):
            pipeline.prepare_view(paper_sphere, cam, "v")
        return
    if distance <= 1.05 * reach.max():  # touching the body: refused or prepared, never a crash
        try:
            pipeline.prepare_view(paper_sphere, cam, "v")
        except CameraError as exc:
            assert "behind the perspective camera's eye" in str(exc)
        return
    vp = pipeline.prepare_view(paper_sphere, cam, "v")
    assert len(vp.handles) >= 3 and np.isfinite(vp.P).all()


@SETTINGS
@given(st.floats(1 / 1000, 1 / 20), st.floats(0.0, 1.0), st.floats(0.9, 1.0), st.sampled_from(["rest", "inverted", "collapsed"]))
@example(dt=0.03125, alpha=1.1125369292536007e-308, beta=1.0, start="collapsed")  # found by hypothesis: a subnormal F's inverse overflowed in the compiled polar
def test_random_simulation_parameters_stay_finite(paper_sphere, dt, alpha, beta, start):
    m = paper_sphere
    X0 = {"rest": m.V, "inverted": m.V * [1, 1, -1], "collapsed": np.zeros_like(m.V)}[start]
    s = Simulator(m.V, m.T, [m.V * [1.4, 0.7, 1.0], m.V * [1.4, 0.7, 1.0]], sm.Params(dt=dt, alpha=alpha, beta=beta, floor_height=-1.5))
    s.reset(X0)
    r = s.run(400, record_every=100)
    assert np.isfinite(r.positions).all() and np.isfinite(r.weights).all()
    assert (r.weights >= -1e-12).all() and np.abs(r.weights.sum(1) - 1).max() < 1e-9
    assert r.positions[:, :, 1].min() >= -1.5 - 1e-9
    assert s.vmax * dt < 2 * m.diagonal


def test_stress_command_reports_no_crash(tmp_path):
    import json

    r = sx("stress", "--quick", "--cases", "6", "--out", tmp_path / "s.json")  # the command's plumbing (test_random_strokes_give_valid_examples is the random strokes' test)
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads((tmp_path / "s.json").read_text())
    assert rep["crashes"] == 0 and rep["examples"]["tried"] == 6
    assert rep["examples"]["valid"] + rep["examples"]["rejected"] == 6
    assert rep["simulation"]["valid"] == rep["simulation"]["tried"]
    mv = rep["multiview"]  # random strokes in two or three random views: finite and bounded, whatever they say
    assert mv["tried"] >= 4 and mv["invariant_broken"] == 0 and mv["valid"] + mv["rejected"] == mv["tried"]
