"""The simulation's scene: gravity as a vector, collision planes at any orientation, pinned
vertices, kinematic handles on keyframed paths, an initial spin. Each is run for stability,
and the compiled step against the numpy reference with all of them at once."""

import numpy as np
import pytest

from sketchex import mesh
from sketchex.deform import deform
from sketchex.experiment.load import load_mesh
from sketchex.sim import shape_matching as sm
from sketchex.sim.scene import handle_offsets, make_scene, select
from sketchex.sim.simulator import Simulator


@pytest.fixture(scope="module")
def bar():
    return mesh.box(size=(0.2, 1.0, 0.2), cells=(2, 10, 2))


def ball():
    return mesh.sphere(2)


@pytest.mark.parametrize("cells", [(2, 10, 2), (4, 20, 4)], ids=["99 vertices", "525 vertices"])
def test_compiled_and_reference_agree_with_every_scene_element(cells):
    """With 525 vertices the compiled step's per-point parts run in five blocks, in parallel in
    the threaded build, which agrees with the serial one bit for bit."""
    m = mesh.box(size=(0.2, 1.0, 0.2), cells=cells)
    base = select(m.V, box=((-1, -0.51, -1), (1, -0.45, 1)))
    tip = select(m.V, box=((-1, 0.45, -1), (1, 0.51, 1)))
    scene = make_scene(m.n, (1.5, -9.8, 0.5), planes=[((0, -0.6, 0), (0.2, 1.0, 0.1), 0.4, 0.3), ((0.12, 0, 0), (-1, 0, 0), 0.1, 0.5)],
                       handles=[(base, [(0, (0, 0, 0))]), (tip, [(0.0, (0, 0, 0)), (0.5, (0.2, 0.1, 0)), (1.0, (0.1, 0.1, 0.1))])])
    bent = deform(m.V, "bend", axis="y", direction="x", angle_deg=60.0)
    sims = []
    for fast, threads in ((False, None), (True, True), (True, False)):
        s = Simulator(m.V, m.T, [bent], sm.Params(), fast=fast, scene=scene)
        if threads is not None:
            s.use_threads(threads)
        s.reset(m.V + [0.0, 0.05, 0.0], np.cross([0.0, 0.0, 2.0], m.V))
        for _ in range(300):
            s.step()
        sims.append(s)
    a, b = sims[0].state.X, sims[1].state.X
    assert np.abs(a - b).max() <= 1e-9 * np.abs(a).max()
    assert sims[0].contacts == sims[1].contacts > 0
    np.testing.assert_array_equal(sims[1].state.X, sims[2].state.X)
    assert sims[1].contacts == sims[2].contacts and sims[1].capped == sims[2].capped
    assert sims[0].time == pytest.approx(300 * sm.Params().dt)


def test_gravity_is_a_vector():
    m = ball()
    g = np.array([3.0, -4.0, 2.0])
    s = Simulator(m.V, m.T, [], sm.Params(gravity=tuple(g), linear_damping=0.0))
    s.reset(m.V)
    r = s.run(300, record_every=300)
    d = r.positions[-1].mean(0) - r.positions[0].mean(0)
    t = 300 * s.p.dt
    np.testing.assert_allclose(d, 0.5 * g * t * t, rtol=0.02)  # free fall along the vector
    assert r.stats.min_tet_volume_ratio > 0.99  # a rigid fall: no deformation


def test_a_tilted_plane_holds_the_body_and_it_slides_downhill():
    m = ball()
    normal = np.array([0.3, 1.0, 0.0]) / np.linalg.norm([0.3, 1.0, 0.0])
    scene = make_scene(m.n, planes=[((0.0, -1.5, 0.0), normal, 0.0, 0.2)])
    s = Simulator(m.V, m.T, [], sm.Params(), scene=scene)
    s.reset(m.V)
    r = s.run(900, record_every=10)
    c = normal @ np.array([0.0, -1.5, 0.0])
    assert (r.positions @ normal).min() >= c - 1e-9  # never through the plane
    x = r.positions.mean(1)[:, 0]
    assert x[-1] > x[0] + 0.3  # downhill is +x
    assert r.stats.max_speed < 20 and r.stats.min_tet_volume_ratio > 0.3 and np.isfinite(r.positions).all()  # squashed on impact, never turned over


def test_a_trough_of_two_planes_brings_the_body_to_rest_between_them():
    m = ball()
    planes = [((0.0, -1.0, 0.0), (1.0, 1.0, 0.0), 0.5, 0.2), ((0.0, -1.0, 0.0), (-1.0, 1.0, 0.0), 0.5, 0.2)]
    s = Simulator(m.V, m.T, [], sm.Params(), scene=make_scene(m.n, planes=planes))
    s.reset(m.V + [0.4, 1.0, 0.0])
    r = s.run(3000, record_every=20)
    for q in range(2):
        n = s.scene.normal[q]
        assert (r.positions @ n).min() >= s.scene.offset[q] - 1e-9
    last = r.kinetic[r.times > r.times[-1] - 1.0]
    assert last.max() < 0.01 * r.kinetic.max()  # comes to rest
    assert abs(r.positions[-1].mean(0)[0]) < 0.05  # at the bottom of the V


def test_a_pinned_bar_sags_but_holds(bar):
    m = bar
    base = select(m.V, box=((-1, -0.51, -1), (1, -0.45, 1)))
    s = Simulator(m.V, m.T, [], sm.Params(), scene=make_scene(m.n, (-2.0, 0.0, 0.0), handles=[(base, [(0, (0, 0, 0))])]))
    s.reset(m.V)
    r = s.run(3000, record_every=10)
    np.testing.assert_array_equal(r.positions[:, base], np.broadcast_to(m.V[base], r.positions[:, base].shape))  # exactly where they were
    tip = r.positions[:, m.V[:, 1] > 0.45].mean(1)[:, 0]
    assert tip.mean() < -0.05  # sags sideways under its sideways gravity
    first, last = tip[r.times < 2.0], tip[r.times > r.times[-1] - 2.0]
    assert np.ptp(last) < 0.7 * np.ptp(first)  # sways less and less
    assert r.stats.min_tet_volume_ratio > 0.2 and np.isfinite(r.positions).all()


def test_a_handle_drags_the_body_along_its_keyframes(bar):
    m = bar
    end = select(m.V, box=((-1, 0.45, -1), (1, 0.51, 1)))
    keys = [(0.0, (0, 0, 0)), (1.0, (1.0, 0.0, 0.0)), (2.0, (1.0, 0.0, 0.8))]
    scene = make_scene(m.n, handles=[(end, keys)])
    s = Simulator(m.V, m.T, [], sm.Params(gravity=0.0), scene=make_scene(m.n, (0, 0, 0), handles=[(end, keys)]))
    s.reset(m.V)
    r = s.run(600, record_every=30)
    for k, t in enumerate(r.times):
        np.testing.assert_allclose(r.positions[k, end], m.V[end] + handle_offsets(scene, t)[0], atol=1e-12)
    far = r.positions[:, m.V[:, 1] < -0.45].mean(1)
    assert far[-1, 0] > 0.5 and far[-1, 2] > 0.2  # the other end follows
    assert r.stats.min_tet_volume_ratio > 0.2 and np.isfinite(r.positions).all()


def test_an_initial_spin_turns_the_body_and_keeps_its_shape():

    from sketchex.experiment.runner import _simulate
    from sketchex.experiment.schema import experiment_from_dict, paper_experiment_data

    d = paper_experiment_data()
    d["strokes"] = []
    d["mesh"] = {"primitive": "box", "size": [1.0, 0.4, 0.4], "cells": [5, 2, 2]}
    d["simulation"] = {"steps": 300, "gravity": 0.0, "linear_damping": 0.0, "initial_angular_velocity": [0.0, 3.0, 0.0]}
    exp = experiment_from_dict(d)
    m = load_mesh(exp)
    r, _ = _simulate(exp, m, {}, lambda *a: None)
    X = r.positions[-1]
    long_axis = X[m.V[:, 0] > 0.45].mean(0) - X[m.V[:, 0] < -0.45].mean(0)
    angle = np.arctan2(-long_axis[2], long_axis[0])  # about +y: x turns toward -z
    assert 2.0 < angle < 3.2  # 3 rad/s for 1 s, a little damped
    assert r.stats.min_tet_volume_ratio > 0.9  # a spin, not a deformation


def test_scene_mistakes_are_one_line():

    from sketchex.experiment.runner import RunError, scene_of
    from sketchex.experiment.schema import ConfigError, experiment_from_dict, paper_experiment_data

    d = paper_experiment_data()
    d["simulation"]["pins"] = [{"box": [[5, 5, 5], [6, 6, 6]]}]
    exp = experiment_from_dict(d)
    with pytest.raises(RunError, match=r"simulation.pins\[0\]: selects no vertex"):
        scene_of(exp.simulation, load_mesh(exp))
    for bad, words in (({"planes": [{"point": [0, 0, 0], "normal": [0, 0, 0]}]}, "normal must not be zero"), ({"pins": [{}]}, "give box, plane or vertices"),
                       ({"pins": [{"plane": {"point": [0, 0, 0], "normal": [0, 0, 0]}}]}, "normal must not be zero"),
                       ({"handles": [{"vertices": [0], "keyframes": []}]}, "keyframes"),
                       ({"handles": [{"vertices": [0], "keyframes": [[0.5, [0, 0, 0]], [1.0, [1, 0, 0]]]}]}, "first keyframe must be"),
                       ({"handles": [{"vertices": [0], "keyframes": [[0.0, [0, 0, 0]], [1.0, [1, 0, 0]], [1.0, [2, 0, 0]]]}]}, "times must increase"),
                       ({"gravity": float("nan")}, "finite"), ({"planes": [{"point": [0, float("inf"), 0], "normal": [0, 1, 0]}]}, "finite")):
        d = paper_experiment_data()
        d["simulation"].update(bad)
        with pytest.raises(ConfigError, match=words) as e:
            experiment_from_dict(d)
        assert "\n" not in str(e.value)


def test_a_run_waits_for_its_handles_and_refuses_a_start_behind_a_plane():

    from sketchex.experiment.runner import RunError, _simulate
    from sketchex.experiment.schema import experiment_from_dict, paper_experiment_data

    d = paper_experiment_data()
    d["strokes"] = []
    d["simulation"] = {"steps": 900, "gravity": 0.0, "stop_at_rest": 0.01, "handles": [{"vertices": [0], "keyframes": [[0, [0, 0, 0]], [1.0, [0, 0, 0]], [2.0, [0.5, 0, 0]]]}]}
    exp = experiment_from_dict(d)
    m = load_mesh(exp)
    r, _ = _simulate(exp, m, {}, lambda *a: None)
    assert r.stats.steps == 900 or r.times[-1] > 2.0  # at rest at first, but the drag is still to come
    assert r.positions[-1][0][0] == pytest.approx(m.V[0][0] + 0.5)
    d["simulation"] = {"steps": 10, "planes": [{"point": [0, 0.5, 0], "normal": [0, 1, 0]}]}
    exp = experiment_from_dict(d)
    with pytest.raises(RunError, match=r"simulation.planes\[0\]: \d+ vertices of the start shape are behind it"):
        _simulate(exp, m, {}, lambda *a: None)


def test_validate_refuses_a_pin_that_selects_nothing(tmp_path):
    from conftest import ROOT
    from typer.testing import CliRunner

    from sketchex.cli import app

    exp = tmp_path / "e.toml"
    exp.write_text((ROOT / "experiments" / "paper_sphere_triangle.toml").read_text() + "\n[[simulation.pins]]\nvertices = [100000]\n")
    r = CliRunner().invoke(app, ["validate", str(exp)])
    assert r.exit_code == 1 and "simulation.pins[0]" in r.output and "e.toml" in r.output and "Traceback" not in r.output
