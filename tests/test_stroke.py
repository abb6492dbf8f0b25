import numpy as np
import pytest

from sketchex.stroke import StrokeError, arc_lengths, close_stroke, point_at, polygon_area, self_crossings, turning_angles


def test_closing_drops_repeats_and_collinear_points():
    S = close_stroke([[0, 0], [0, 0], [10, 0], [20, 0], [20, 10], [0, 10], [0, 0]])
    np.testing.assert_array_equal(S, [[0, 0], [20, 0], [20, 10], [0, 10]])
    assert polygon_area(S) == pytest.approx(200)


@pytest.mark.parametrize(
    "pts, msg",
    [
        ([[0, 0], [1, 1]], "at least 3 distinct"),
        ([[0, 0], [1, 1], [1, 1], [0, 0]], "at least 3 distinct"),
        ([[0, 0], [1, np.nan], [2, 0]], "non-finite"),
        ([[0, 0], [1, 1], [2, 2]], "zero area"),
        ([[0, 0], [10, 10], [10, 0], [0, 10]], "crosses itself"),
        ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], "pairs"),
    ],
)
def test_bad_strokes(pts, msg):
    with pytest.raises(StrokeError, match=msg):
        close_stroke(pts)


def test_self_crossings_counts():
    assert self_crossings(np.array([[0, 0], [10, 10], [10, 0], [0, 10]], float)) == 1
    assert self_crossings(np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)) == 0


def test_arc_length_parametrisation():
    S = np.array([[0, 0], [4, 0], [4, 4], [0, 4]], float)
    cum = arc_lengths(S)
    np.testing.assert_allclose(cum, [0, 4, 8, 12, 16])
    np.testing.assert_allclose(point_at(S, cum, np.array([0.125, 0.5, 1.25])), [[2, 0], [4, 4], [4, 0]])
    np.testing.assert_allclose(turning_angles(S), 90)
