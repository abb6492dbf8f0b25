import numpy as np
import pytest

from sketchex.example.shared.stroke import StrokeError, close_stroke
from sketchex.polygon import arc_lengths, point_at, polygon_area, self_crossings, turning_angles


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
    from sketchex.polygon import segments_cross

    def brute(S):
        B = np.roll(S, -1, 0) if closed else S[1:]
        A, s = S[: len(B)], len(B)
        return sum(bool(segments_cross(A[i], B[i], A[j], B[j])) for i in range(s) for j in range(i + 2, s) if not (closed and i == 0 and j == s - 1))

    rng = np.random.default_rng(0)
    for n in (2, 3, 4, 5, 7, 20):
        for _ in range(10):
            S = rng.random((n, 2))
            assert self_crossings(S, closed) == self_crossings(S, closed, chunk=3) == brute(S)


def test_a_shaky_hand_s_small_loops_resolve_to_the_outer_boundary():
    """A 400 px square drawn with a 10 px loop out of its bottom edge and its end drawn past
    its start: the outer boundary is kept, with a note, the square's area within 1%."""
    loop = [(290, 100), (310, 100), (310, 90), (300, 90), (300, 110), (320, 100)]  # back across the edge at (300, 100)
    S = np.array([(100, 100), *loop, (500, 100), (500, 500), (100, 500), (95, 110), (110, 95)], float)  # ... and on past the first point
    assert self_crossings(S) == 2
    notes = []
    R = close_stroke(S, notes)
    assert self_crossings(R) == 0 and len(notes) == 1 and "outer boundary is used" in notes[0] and "small loop" in notes[0]
    assert abs(abs(polygon_area(R)) / 400.0**2 - 1) < 1e-2  # (the last stretch runs 5 px outside the left edge)
    assert np.sign(polygon_area(R)) == np.sign(polygon_area(S))  # drawn the same way round


def test_a_figure_eight_is_refused():
    t = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    eight = np.column_stack([300 + 150 * np.sin(t), 300 + 80 * np.sin(2 * t)])
    with pytest.raises(StrokeError, match="2 separate regions"):
        close_stroke(eight)
