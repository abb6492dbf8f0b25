import numpy as np
import pytest

from sketchex.example.improved.fitting import fit_contour_along_stroke
from sketchex.example.paper.fitting import normal_line_hits
from sketchex.example.shared.stroke import close_stroke
from sketchex.polygon import nearest_on_polygon, self_crossings


def circle(r, k, c=(0.0, 0.0)):
    t = 2 * np.pi * np.arange(k) / k
    return np.column_stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)])


def test_normal_lines_hand_case():
    C = np.array([[0.0, 0.0], [0.0, 0.0]])
    N = np.array([[1.0, 0.0], [0.0, 1.0]])
    S = close_stroke([[-2, -3], [4, -3], [4, 5], [-2, 5]])
    r = normal_line_hits(C, N, S)
    np.testing.assert_allclose(r.hits, [[-2, 0], [0, -3]])  # nearest crossing, either direction
    assert r.fallbacks == 0 and r.hit.all()


def test_normal_lines_hit_points_lie_on_stroke_and_misses_fall_back():
    C = circle(1.0, 30)
    N = C.copy()
    S = close_stroke([[-1.5, -1.2], [1.4, -1.5], [1.2, 1.3], [-1.3, 1.1]])
    r = normal_line_hits(C, N, S)
    assert nearest_on_polygon(r.hits, S)[1].max() < 1e-9
    far = close_stroke([[10, 10], [11, 10], [11, 11]])
    r = normal_line_hits(C[:3], np.array([[1.0, 0], [0, 1], [0, -1]]), far)
    assert r.fallbacks == 3 and nearest_on_polygon(r.hits, far)[1].max() < 1e-9


L_SHAPE = [[0, 0], [60, 0], [60, 25], [25, 25], [25, 60], [0, 60]]


@pytest.mark.parametrize("stroke", [L_SHAPE, [[30, -10], [70, 30], [30, 70], [-10, 30]], circle(40, 50, (30, 30)).tolist()])
def test_along_stroke_on_stroke_in_order_no_crossings(stroke):
    C = circle(35, 60, (30, 30))
    S = close_stroke(stroke)
    r = fit_contour_along_stroke(C, S)
    assert nearest_on_polygon(r.targets, S)[1].max() < 1e-9
    assert self_crossings(r.targets) == 0
    # order: targets advance monotonically along the stroke (cyclically)
    steps = (np.diff(np.concatenate([r.params, r.params[:1]])) % 1.0)
    assert steps.sum() == pytest.approx(1.0)


def test_every_corner_is_reached():
    C = circle(35, 60, (30, 30))
    S = close_stroke(L_SHAPE)
    r = fit_contour_along_stroke(C, S)
    assert len(r.corners) == 6
    d = np.linalg.norm(S[r.corners][:, None] - r.targets[None], axis=2).min(1)
    assert d.max() < 1e-9


def test_paper_normal_lines_fail_on_an_l_shape():
    """The failure the order-preserving fit repairs: normal lines cross and skip corners."""
    C = circle(35, 16, (30, 30))
    S = close_stroke(L_SHAPE)
    r = normal_line_hits(C, (C - [30, 30]) / 35, S)
    d = np.linalg.norm(S[:, None] - r.hits[None], axis=2).min(1)
    assert d.max() > 5  # some corner is not reached
    assert fit_contour_along_stroke(C, S).targets.shape == (16, 2)
