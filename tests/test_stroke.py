import numpy as np
import pytest

from sketchex.example.stroke import StrokeError, arc_lengths, close_stroke, point_at, polygon_area, self_crossings, turning_angles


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


@pytest.mark.parametrize("closed", [True, False])
def test_self_crossings_count_every_non_adjacent_pair_once(closed):
    from sketchex.example.stroke import segments_cross

    def brute(S):
        B = np.roll(S, -1, 0) if closed else S[1:]
        A, s = S[: len(B)], len(B)
        return sum(bool(segments_cross(A[i], B[i], A[j], B[j])) for i in range(s) for j in range(i + 2, s) if not (closed and i == 0 and j == s - 1))

    rng = np.random.default_rng(0)
    for n in (2, 3, 4, 5, 7, 20):
        for _ in range(10):
            S = rng.random((n, 2))
            assert self_crossings(S, closed) == self_crossings(S, closed, chunk=3) == brute(S)
