"""Recordings: every intermediate logged, readable back, reproducible, and viewable."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT, needs_system
from test_cli import sx

rerun = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from sketchex.experiment.load import load_mesh

RERUN = str(Path(sys.executable).parent / "rerun")
EXPERIMENTS = sorted(p.stem for p in (ROOT / "experiments").glob("*.toml"))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every shipped experiment run by the CLI's command, in this process (a process of its own
    per run is tested in test_cli)."""
    from typer.testing import CliRunner

    from sketchex.cli import app

    base = tmp_path_factory.mktemp("rec")
    out = {}
    for name in EXPERIMENTS:
        r = CliRunner().invoke(app, ["run", str(ROOT / "experiments" / f"{name}.toml"), "--out", str(base / name)])
        assert r.exit_code == 0, (name, r.output)
        out[name] = base / name
    return out


def entities(path):
    return set(RrdReader(str(path)).store().schema().entity_paths())


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_recording_holds_every_stage(runs, name):
    import json

    from sketchex.experiment.schema import load_experiment

    run = runs[name]
    rrd = run / "recording.rrd"
    assert subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    exp = load_experiment(ROOT / "experiments" / f"{name}.toml")
    ent = entities(rrd)
    assert {"/world/rest", "/summary"} <= ent
    for v in exp.views:
        assert f"/world/cameras/{v.name}" in ent
    for s in exp.strokes:
        b = f"/views/{s.view}"
        assert {f"{b}/rest/front", f"{b}/rest/back", f"{b}/contour/points", f"{b}/contour/normals"} <= ent
        stages = ("stroke", "line_hits", "fallbacks", "fitted", "relaxed") if exp.pipeline.method == "paper" else ("stroke", "fitted", "planar", "relaxed")
        assert exp.pipeline.method == "paper" or f"{b}/outline" in ent
        for stage in stages:
            assert f"{b}/strokes/{s.name}/{stage}" in ent
        assert {f"/world/examples/{s.name}/backprojected", f"/world/examples/{s.name}/relaxed"} <= ent
    for e in exp.examples:  # a multi-view example: in each of its views, in 3D, its residuals
        assert {f"/world/examples/{e.name}/combined", f"/examples/{e.name}/residuals"} <= ent
        views = {s.name: s.view for s in exp.strokes}
        for n in e.strokes:
            assert {f"/views/{views[n]}/examples/{e.name}/stroke", f"/views/{views[n]}/examples/{e.name}/surface"} <= ent
    if exp.simulation is not None:
        sim = np.load(run / "simulation.npz")
        assert {"/world/sim/mesh", "/metrics/energy/kinetic", "/metrics/volume/body"} <= ent
        for n in sim["examples"]:
            assert f"/metrics/weights/{n}" in ent
        spec = exp.simulation  # every collider is drawn: planes, the floor, the other colliders
        kinds = ["plane"] * (len(spec.planes) + sum(c.shape == "plane" for c in spec.colliders) + (spec.floor_height is not None)) + [c.shape for c in spec.colliders
                                                                                                                                       if c.shape != "plane"]
        assert {e for e in ent if e.startswith("/world/sim/colliders/")} == {f"/world/sim/colliders/{q}_{k}" for q, k in enumerate(kinds)}
        # the frame timeline has every recorded frame, and its positions are simulation.npz's
        frames = {}
        for ch in RrdReader(str(rrd)).stream().to_chunks():
            if ch.entity_path == "/world/sim/mesh" and not ch.is_static:
                b = ch.to_record_batch()
                for f, pos in zip(b.column("frame").to_pylist(), b.column("Mesh3D:vertex_positions").to_pylist()):
                    frames[f] = np.asarray(pos, float)
        assert sorted(frames) == list(range(len(sim["times"])))
        from sketchex import mesh as mesh_mod

        m = mesh_mod.load_mesh(ROOT / "experiments" / exp.mesh.path) if exp.mesh.path else load_mesh(exp)
        used = np.unique(m.F)
        for f in (0, len(frames) // 2, len(frames) - 1):
            np.testing.assert_allclose(frames[f], sim["positions"][f][used], rtol=1e-6, atol=1e-6)  # stored as float32
        metrics = json.loads((run / "metrics.json").read_text())
        assert metrics["simulation"]["frames"] == len(frames)


def test_two_runs_give_equal_recordings(runs, tmp_path):
    r = sx("run", ROOT / "experiments" / "paper_sphere_triangle.toml", "--out", tmp_path / "again")
    assert r.returncode == 0
    c = subprocess.run([RERUN, "rrd", "compare", str(runs["paper_sphere_triangle"] / "recording.rrd"), str(tmp_path / "again" / "recording.rrd")], capture_output=True, text=True)
    assert c.returncode == 0, c.stdout + c.stderr


def test_screenshot_of_the_real_viewer_is_not_blank(runs, tmp_path):
    from PIL import Image

    from logging_.viewer import vulkan_available

    needs_system("a Vulkan driver for the headless viewer", vulkan_available(), "mesa-vulkan-drivers libvulkan1")

    out = tmp_path / "shot.png"
    r = sx("view", runs["paper_sphere_triangle"], "--screenshot", out, "--size", "1280x720")
    assert r.returncode == 0, r.stderr
    img = np.asarray(Image.open(out).convert("RGB")).astype(float)
    assert img.shape[:2] == (720, 1280)  # the size asked for (the viewer renders at twice that)
    assert img.std() > 10  # not a blank frame
    assert len(np.unique((img[::4, ::4] // 16).reshape(-1, 3), axis=0)) > 20  # many colours: meshes, strokes, plots


def test_the_layout_scales_with_the_experiment(runs):
    """Eight strokes over two views: an overview tab (the summary of every stroke and the
    simulation), one tab per stroke with its full name (its 2D stages and its 3D example
    seen from its view's camera), one per view; the summary has a row for each stroke."""
    from logging_.recording import _summary, blueprint
    from sketchex.experiment.runner import compute
    from sketchex.experiment.schema import load_experiment

    exp = load_experiment(ROOT / "experiments" / "creature_eight_strokes.toml")
    res = compute(exp.model_copy(update={"simulation": exp.simulation.model_copy(update={"steps": 4})}))  # the layout: a short simulation
    tabs = blueprint(res).root_container
    names = [t.name for t in tabs.contents]
    strokes = [f"{s.name} ({s.view})" for s in exp.strokes]
    assert len(strokes) == 8 and names == ["overview", *strokes, "view front: projection, contour, outline", "view side: projection, contour, outline"]
    for tab, s in zip(tabs.contents[1:9], exp.strokes):
        two_d, three_d = tab.contents
        assert all(v.name.startswith(f"{s.name} ({s.view}): ") for v in (*two_d.contents, three_d))
    summary = _summary(res)
    assert all(f"| {s.name} | {s.view} |" in summary for s in exp.strokes)
    # its simulation (the shipped run, as the CLI made it) drops the creature onto its floor: it
    # lands without an inverted tet, no point faster than twice the impact speed, and the
    # weights leave the rest shape on impact
    import json

    from sketchex.mesh import load_mesh, signed_volumes

    run = runs["creature_eight_strokes"]
    sim = np.load(run / "simulation.npz")
    T = load_mesh(run / "mesh.vtu").T
    inverted = [int((signed_volumes(X, T) <= 0).sum()) for X in sim["positions"]]
    assert len(inverted) == exp.simulation.steps // exp.simulation.record_every + 1
    assert max(inverted) <= 1e-3 * len(T) and inverted[-1] == 0
    speed = json.loads((run / "metrics.json").read_text())["simulation"]["max_speed"]
    assert speed < 2 * np.sqrt(2 * 9.8 * 0.3) and sim["weights"][:, 0].min() < 0.9


def test_view_errors_are_one_line(tmp_path):
    r = sx("view", tmp_path / "missing")
    assert r.returncode != 0 and "no recording found" in r.stderr and "Traceback" not in r.stderr


def test_web_viewer_serves_on_localhost(runs):
    import socket
    import time
    import urllib.request

    from test_cli import EXE

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(EXE + ["view", str(runs["paper_sphere_triangle"]), "--web", "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        code = None
        for _ in range(60):
            try:
                code = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2).status
                break
            except OSError:
                time.sleep(0.5)
        assert code == 200
    finally:
        proc.terminate()
        proc.wait(timeout=30)
