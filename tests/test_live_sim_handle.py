"""The mouse's live kinematic handle on both solvers (``Simulator.hold`` / ``release``)."""

from __future__ import annotations

import numpy as np
import pytest

from sketchex import mesh as mesh_mod
from sketchex.sim.fem_simulator import make_simulator
from sketchex.sim.params import Params
from sketchex.sim.scene import make_scene


@pytest.mark.parametrize("solver", ["fem", "shape_matching"])
def test_held_vertices_are_where_the_handle_puts_them_and_release_frees_them(solver):
    m = mesh_mod.box(cells=(3, 3, 3))
    end = np.flatnonzero(m.V[:, 0] > 0.49)
    pin = np.flatnonzero(m.V[:, 0] < -0.49)
    sim = make_simulator(m.V, m.T, [], Params(solver=solver, gravity=9.8, dt=1 / 100), scene=make_scene(m.n, (0.0, -9.8, 0.0), handles=[(pin, [(0.0, (0, 0, 0))])]))
    sim.advance(3)
    for k in range(1, 6):  # dragged up and along, a new target each frame
        target = m.V[end] + [0.05 * k, 0.04 * k, 0.0]
        sim.hold(end, target)
        sim.advance(1)
        np.testing.assert_allclose(sim.state.X[end], target, atol=1e-12)
        if k > 1:  # with the velocity that took them there (0.05, 0.04, 0) m in 0.01 s
            np.testing.assert_allclose(sim.state.Vel[end], np.tile([5.0, 4.0, 0.0], (len(end), 1)), atol=1e-9)
    np.testing.assert_allclose(sim.state.X[pin], m.V[pin], atol=1e-12)  # the scene's pin still holds
    sim.release()
    held_at = sim.state.X[end].copy()
    sim.advance(20)
    moved = np.linalg.norm(sim.state.X[end] - held_at, axis=1)
    assert moved.min() > 1e-3  # let go: they fall and spring back
    np.testing.assert_allclose(sim.state.X[pin], m.V[pin], atol=1e-12)
    assert (sim.scene.handle >= 0).sum() == len(pin)


def test_holding_changes_nothing_until_the_first_hold():
    """A simulator that was never held steps as it did (the live handle is not on any path)."""
    m = mesh_mod.box(cells=(3, 3, 3))
    a = make_simulator(m.V, m.T, [], Params(dt=1 / 100))
    b = make_simulator(m.V, m.T, [], Params(dt=1 / 100))
    b.hold([0], m.V[[0]])
    b.release()
    a.advance(5)
    b.advance(5)
    np.testing.assert_array_equal(a.state.X, b.state.X)


def test_hold_refuses_bad_input():
    m = mesh_mod.box(cells=(2, 2, 2))
    sim = make_simulator(m.V, m.T, [], Params())
    with pytest.raises(ValueError, match="targets"):
        sim.hold([0, 1], np.zeros((1, 3)))
    with pytest.raises(ValueError, match="vertices"):
        sim.hold([m.n], np.zeros((1, 3)))


@pytest.mark.parametrize("solver", ["fem", "shape_matching"])
def test_a_fast_drag_squashes_no_tet_between_the_handle_and_the_body(solver):
    """A handle pulled into the body faster than it can follow (held vertices are placed, not
    solved for) goes only as far as keeps the tets it touches upright, and on at the next
    steps: no tet turns over, and it gets to the target once the body makes room."""
    m = mesh_mod.box(cells=(4, 4, 4))
    top = np.flatnonzero(m.V[:, 1] > 0.49)
    sim = make_simulator(m.V, m.T, [], Params(solver=solver, gravity=0.0, dt=1 / 60))
    target = m.V[top] - [0.0, 0.6, 0.0]  # the top face pushed 60% of the way down in one frame
    sim.hold(top, target)
    sim.advance(1)
    ratio = lambda: (mesh_mod.signed_volumes(sim.state.X, m.T) / mesh_mod.signed_volumes(m.V, m.T)).min()  # noqa: E731
    assert ratio() > 0.0 and np.linalg.norm(sim.state.X[top] - target, axis=1).max() > 0.05  # not all the way: a layer of tets would have turned over
    worst = ratio()
    for _ in range(120):
        sim.advance(1)
        worst = min(worst, ratio())
    assert worst > 0.0
    np.testing.assert_allclose(sim.state.X[top], target, atol=1e-9)


@pytest.mark.parametrize("solver", ["fem", "shape_matching"])
def test_vertices_the_scene_pins_stay_pinned_when_held(solver):
    m = mesh_mod.box(cells=(3, 3, 3))
    pin = np.flatnonzero(m.V[:, 0] < -0.49)
    sim = make_simulator(m.V, m.T, [], Params(solver=solver, gravity=0.0, dt=1 / 100), scene=make_scene(m.n, (0.0, 0.0, 0.0), handles=[(pin, [(0.0, (0, 0, 0))])]))
    other = np.flatnonzero(m.V[:, 0] > 0.49)[:1]
    sim.hold(np.concatenate([pin[:2], other]), np.concatenate([m.V[pin[:2]], m.V[other]]) + [0.0, 0.05, 0.0])
    sim.advance(3)
    np.testing.assert_allclose(sim.state.X[pin], m.V[pin], atol=1e-12)
    np.testing.assert_allclose(sim.state.X[other], m.V[other] + [0.0, 0.05, 0.0], atol=1e-12)
