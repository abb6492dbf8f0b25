"""Analytic example shapes: each deformation does what its name says, and a simulation runs
on them with nothing beside the checkout."""

import numpy as np
import pytest

from sketchex import mesh
from sketchex.deform import bend, deform, scale, shear, taper, twist
from sketchex.experiment.load import load_mesh


@pytest.fixture(scope="module")
def bar():
    return mesh.box(size=(0.5, 1.4, 0.5), cells=(4, 8, 4))


def centre_line(V):
    return np.flatnonzero((np.abs(V[:, 0]) < 1e-9) & (np.abs(V[:, 2]) < 1e-9))


def test_bend_keeps_the_centre_line_on_an_arc_of_its_length(bar):
    V = bar.V
    X = bend(V, "y", "x", 90.0)
    line = centre_line(V)
    L = 1.4
    R = L / (np.pi / 2)
    # on a circle of radius R about the centre of curvature (R along +x from the middle)
    np.testing.assert_allclose(np.linalg.norm(X[line][:, [0, 1]] - [R, 0.0], axis=1), R, rtol=1e-12)
    # arc length kept: neighbouring centre-line points as far apart along the arc as at rest
    order = line[np.argsort(V[line, 1])]
    ang = np.arctan2(X[order, 1], R - X[order, 0])
    np.testing.assert_allclose(np.diff(ang) * R, np.diff(V[order, 1]), rtol=1e-12)
    # the ends' tangents turned by +-45 degrees: both ends curve toward +x
    assert X[order[0], 0] > 0.1 and X[order[-1], 0] > 0.1
    np.testing.assert_allclose(X[:, 2], V[:, 2])  # out of the bending plane: unchanged


def test_twist_turns_each_cross_section_rigidly(bar):
    V = bar.V
    X = twist(V, "y", 90.0)
    np.testing.assert_allclose(X[:, 1], V[:, 1])
    for y, turn in ((-0.7, -45.0), (0.0, 0.0), (0.7, 45.0)):
        s = np.abs(V[:, 1] - y) < 1e-9
        a0 = np.arctan2(V[s, 2], V[s, 0])
        a1 = np.arctan2(X[s, 2], X[s, 0])
        ok = np.linalg.norm(V[s][:, [0, 2]], axis=1) > 1e-9
        np.testing.assert_allclose(np.degrees(np.angle(np.exp(1j * (a1 - a0))))[ok], turn, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(X[s][:, [0, 2]], axis=1), np.linalg.norm(V[s][:, [0, 2]], axis=1), rtol=1e-12)


def test_shear_taper_and_scale(bar):
    V = bar.V
    np.testing.assert_allclose(shear(V, "y", "x", 0.5) - V, np.column_stack([0.5 * V[:, 1], 0 * V[:, 1], 0 * V[:, 1]]), atol=1e-15)
    X = taper(V, "y", 0.5)
    top, bottom = np.isclose(V[:, 1], 0.7), np.isclose(V[:, 1], -0.7)
    np.testing.assert_allclose(np.abs(X[top][:, [0, 2]]).max(), 0.25 * 1.5)
    np.testing.assert_allclose(np.abs(X[bottom][:, [0, 2]]).max(), 0.25 * 0.5)
    np.testing.assert_allclose(scale(V, (1.0, 0.5, 2.0)), V * [1.0, 0.5, 2.0], atol=1e-15)


@pytest.mark.parametrize("kind, kw", [("bend", dict(angle_deg=120.0)), ("twist", dict(angle_deg=120.0)), ("shear", dict(strain=0.8)),
                                      ("taper", dict(taper=0.6)), ("scale", dict(factor=(1.0, 0.5, 1.0)))])
def test_moderate_deformations_invert_no_tet(bar, kind, kw):
    X = deform(bar.V, kind, **kw)
    inverted, _ = mesh.tet_orientation(X, bar.T, bar.volumes)
    assert not inverted.any()
    assert np.abs(X - bar.V).max() > 0.05  # it did something


def test_unknown_deformation_is_refused(bar):
    with pytest.raises(ValueError, match="unknown deformation 'squish'"):
        deform(bar.V, "squish")


def test_the_shipped_koyama_experiment_is_the_benchmarks():
    """experiments/koyama_box.toml and the benchmark's analytic Koyama box are the same scene."""
    from pathlib import Path

    from sketchex.experiment.schema import load_experiment
    from sketchex.tools.bench_sim import KOYAMA_DROP, koyama_analytic

    exp = load_experiment(Path(__file__).resolve().parents[1] / "experiments" / "koyama_box.toml")
    m = load_mesh(exp)
    box, shapes = koyama_analytic()
    np.testing.assert_array_equal(m.V, box.V)
    np.testing.assert_array_equal(m.T, box.T)
    sources = exp.example_sources()
    assert [n for n, _ in sources] == ["bend", "twist", "shear", "shrink"]
    for (_, src), X in zip(sources, shapes):
        np.testing.assert_allclose(src.shape(m.V), X, atol=1e-15)
    sim = exp.simulation
    assert (sim.steps, sim.floor_height, tuple(sim.initial_velocity)) == (KOYAMA_DROP["steps"], KOYAMA_DROP["floor_height"], KOYAMA_DROP["velocity"])
    assert sim.offset == (0.0, 1.1, 0.0)
