"""The command line end to end, as a user runs it (subprocesses: real exit codes, real stderr)."""

import json
import subprocess
import sys

import meshio
import numpy as np
import pytest
from conftest import ROOT

EXE = [sys.executable, "-m", "sketchex.cli"]


def sx(*args, cwd=None):
    return subprocess.run(EXE + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=600)


def one_line_error(r, *needles):
    assert r.returncode != 0
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("cwd")
    r = sx("run", "--no-record", cwd=cwd)
    assert r.returncode == 0, r.stderr
    return cwd / "runs" / "paper-sphere-triangle", r


def test_run_without_arguments_runs_the_paper_experiment(default_run):
    out, r = default_run
    assert "triangle: IoU" in r.stdout or "triangle (cached): IoU" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    st = m["strokes"]["triangle"]
    assert m["method"] == "improved" and st["method"] == "improved"
    assert st["iou"] >= 0.95 and st["inverted_tets"] == 0 and st["folds"] == 0
    assert {"fit", "arap", "unproject", "repair", "total"} <= set(st["seconds"])
    assert st["outline_points"] > 10 and st["repair"]["tets_after"] == 0 and st["rounds"][0]["iou"] >= 0.95
    assert st["failed"] == [] and m["status"] == "ok"
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["pipeline"]["method"] == "improved" and cfg["mesh"]["resolution"] == 1


def test_the_run_folder_has_a_new_folders_permissions(default_run):
    import os
    import stat

    out, _ = default_run
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~umask  # not mkdtemp's 0700


def test_example_file_keeps_order_and_cells(default_run):
    out, _ = default_run
    from sketchex import mesh

    ex = meshio.read(out / "examples" / "triangle.vtu")
    rest = mesh.sphere(1)
    np.testing.assert_array_equal(ex.cells_dict["tetra"], rest.T)
    assert ex.points.shape == rest.V.shape and not np.allclose(ex.points, rest.V)


def test_refuses_to_overwrite_then_force(default_run):
    out, _ = default_run
    before = (out / "metrics.json").stat().st_mtime_ns
    r = sx("run", "--no-record", "--out", out)
    one_line_error(r, "exists", "--force")
    assert (out / "metrics.json").stat().st_mtime_ns == before
    r = sx("run", "--no-record", "--out", out, "--force")
    assert r.returncode == 0, r.stderr
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temp folders left


def test_shipped_experiments_validate():
    from typer.testing import CliRunner

    from sketchex.cli import app

    for p in sorted((ROOT / "experiments").glob("*.toml")):  # in this process: the command's own process start is tested elsewhere
        r = CliRunner().invoke(app, ["validate", str(p)])
        assert r.exit_code == 0 and ": ok (" in r.output, (p, r.output)


def test_the_built_in_experiment_is_the_shipped_paper_file():
    from sketchex.experiment.schema import PAPER_EXPERIMENT_FILE

    assert PAPER_EXPERIMENT_FILE.read_bytes() == (ROOT / "experiments" / "paper_sphere_triangle.toml").read_bytes()


def write(tmp_path, text, name="e.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BASE = """
name = "t"
[mesh]
primitive = "sphere"
resolution = 1
[[views]]
name = "front"
eye = [0.0, 0.0, 5.0]
fov_y_deg = 40.0
[[strokes]]
name = "tri"
view = "front"
points = [[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]]
"""


@pytest.mark.parametrize(
    "text, needles",
    [
        (BASE + "\ncolour = 3\n", ["e.toml", "colour", "unknown key"]),
        (BASE.replace("fov_y_deg = 40.0", "fov_y_deg = 40.0\nzoom = 2"), ["views[0].zoom", "unknown key"]),
        (BASE.replace('primitive = "sphere"\nresolution = 1', 'path = "missing.vtu"'), ["missing.vtu", "not found"]),
        (BASE.replace("[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]", "[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]"), ["tri", "zero area"]),
        (BASE.replace("[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]", "[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]"), ["tri", "crosses itself"]),
        (BASE.replace('eye = [0.0, 0.0, 5.0]', 'eye = [0.0, 0.0, 0.0]'), ["views[0]", "coincide"]),
        (BASE.replace('eye = [0.0, 0.0, 5.0]', 'eye = [0.0, 0.0, 0.5]'), ["e.toml", "views[0] ('front')", "behind"]),  # a camera inside the mesh
        (BASE.replace("[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]", "[300.0, 300.0], [301.0, 300.0], [300.5, 301.0]"), ["e.toml", "strokes[0] ('tri')", "spans only", "5 px"]),
        (BASE.replace("[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]", "[900.0, 120.0], [1070.0, 420.0], [730.0, 420.0]"), ["e.toml", "strokes[0] ('tri')", "wholly outside", "600 x 600"]),
        (BASE.replace('eye = [0.0, 0.0, 5.0]', 'eye = [20.0, 0.0, 5.0]\ntarget = [20.0, 0.0, 0.0]'), ["e.toml", "views[0] ('front')", "entirely outside the 600 x 600 image"]),
        (BASE.replace('view = "front"', 'view = "side"'), ["side", "front"]),
        (BASE.replace("fov_y_deg = 40.0", "fov_y_deg = 40.0\northo_height = 2.0"), ["ortho_height"]),
        ("name = [", ["not valid TOML"]),
        (BASE.replace('primitive = "sphere"\nresolution = 1', 'primitive = "box"\ncells = 4'), ["mesh.cells: expected three integers, like [4, 4, 4]"]),
        (BASE.replace('primitive = "sphere"\nresolution = 1', 'primitive = "box"\ncells = [4, 4]'), ["mesh.cells: expected three integers"]),
        (BASE.replace('eye = [0.0, 0.0, 5.0]', 'eye = [0.0, 5.0]'), ["views[0].eye: expected three numbers"]),
        (BASE.replace('name = "tri"', f'name = "{"s" * 300}"'), ["e.toml", "strokes[0].name", "at most 64 characters"]),  # a file name too long for the run
        (BASE.replace('name = "tri"', 'name = "my stroke"'), ["e.toml", "strokes[0].name", "'my stroke' must be letters, digits"]),
        (BASE.replace('name = "front"', 'name = "<img src=x onerror=alert(1)>"'), ["e.toml", "views[0].name", "must be letters, digits"]),
        (BASE.replace('name = "t"', 'name = "../t"'), ["e.toml", "name: experiment name '../t'"]),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path, text, needles):
    p = write(tmp_path, text)
    r = sx("run", p, "--no-record", "--out", tmp_path / "out")
    one_line_error(r, *needles)
    assert not (tmp_path / "out").exists()  # nothing half-written
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".out")]


def test_partly_off_screen_is_a_warning_recorded_in_metrics(tmp_path):
    text = BASE.replace('eye = [0.0, 0.0, 5.0]', 'eye = [0.9, 0.0, 5.0]\ntarget = [0.9, 0.0, 0.0]')  # the ball runs off the left edge
    text = text.replace("[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]", "[200.0, 120.0], [370.0, 420.0], [-30.0, 420.0]")
    p = write(tmp_path, text)
    r = sx("validate", p)
    assert r.returncode == 0, r.stderr
    assert "warning: " in r.stderr and "views[0] ('front')" in r.stderr and "outside the image" in r.stderr
    assert "strokes[0] ('tri')" in r.stderr and "1 of its 3 points are outside the image of view 'front'" in r.stderr
    r = sx("run", p, "--no-record", "--out", tmp_path / "o", "--keep-failed")
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert len(m["warnings"]) == 2 and any("mesh's vertices are outside the image" in w for w in m["warnings"])


def test_examples_that_fail_their_checks_stop_the_run(tmp_path):
    p = write(tmp_path, BASE + '\n[pipeline]\nmethod = "paper"\n')  # the literal method inverts tets here
    r = sx("run", p, "--no-record", "--out", tmp_path / "o")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert "strokes[0] ('tri')" in lines[0] and "inverted tets" in lines[0] and "IoU" in lines[0]
    assert "--keep-failed" in lines[-1]
    assert not (tmp_path / "o").exists()
    r = sx("run", p, "--no-record", "--out", tmp_path / "o", "--keep-failed")
    assert r.returncode == 1 and "kept for inspection" in r.stderr
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["status"] == "failed" and "tri" in m["failed"] and (tmp_path / "o" / "FAILED").exists()
    assert (tmp_path / "o" / "examples" / "tri.vtu").exists()


def test_min_iou_is_configurable(tmp_path):
    p = write(tmp_path, BASE + "\n[pipeline]\nmin_iou = 0.99999\n")
    r = sx("run", p, "--no-record", "--out", tmp_path / "o")
    assert r.returncode == 1 and "below pipeline.min_iou = 0.99999" in r.stderr


def test_duplicate_tets_are_one_clear_line(tmp_path):
    from sketchex import mesh

    m = mesh.sphere(1)
    meshio.write(tmp_path / "twice.vtu", meshio.Mesh(m.V, [("tetra", np.vstack([m.T, m.T[:1]]))]))
    p = write(tmp_path, BASE.replace('primitive = "sphere"\nresolution = 1', 'path = "twice.vtu"'))
    one_line_error(sx("validate", p), "twice.vtu", "listed more than once")


def test_broken_mesh_file(tmp_path):
    bad = tmp_path / "flat.vtu"
    meshio.write(bad, meshio.Mesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], float), [("tetra", np.array([[0, 1, 2, 3]]))]))
    p = write(tmp_path, BASE.replace('primitive = "sphere"\nresolution = 1', 'path = "flat.vtu"'))
    one_line_error(sx("validate", p), "flat.vtu", "degenerate")


def test_mesh_from_file_relative_to_experiment(tmp_path):
    from sketchex import mesh

    m = mesh.sphere(2)
    (tmp_path / "sub").mkdir()
    mesh.save_mesh(tmp_path / "sub" / "ball.msh", m.V, m.T)
    p = write(tmp_path / "sub", BASE.replace('primitive = "sphere"\nresolution = 1', 'path = "ball.msh"'))
    r = sx("run", p, "--no-record", "--out", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    assert meshio.read(tmp_path / "o" / "examples" / "tri.vtu").points.shape == (m.n, 3)


def test_schema_and_help():
    r = sx("schema")
    assert r.returncode == 0
    schema = json.loads(r.stdout)
    assert "mesh" in schema["properties"] and "strokes" in schema["properties"]
    for cmd in ([], ["run"], ["validate"], ["schema"]):
        h = sx(*cmd, "--help")
        assert h.returncode == 0 and "Usage" in h.stdout


def test_simulation_outputs(default_run):
    out, r = default_run
    assert "simulation:" in r.stdout
    d = np.load(out / "simulation.npz")
    F = len(d["times"])
    assert d["positions"].shape == (F, 73, 3) and d["weights"].shape == (F, 2)
    assert {"kinetic", "potential", "elastic"} <= set(d.files)
    np.testing.assert_allclose(d["weights"].sum(1), 1)
    assert d["positions"][:, :, 1].min() >= -1.5 - 1e-12
    sim = json.loads((out / "metrics.json").read_text())["simulation"]
    assert sim["examples"] == ["triangle"] and sim["steps"] == 1500
    assert {"max_speed", "min_tet_volume_ratio", "floor_penetration", "weights_clamped", "steps_per_second"} <= set(sim)


def test_koyama_box_with_analytic_examples(tmp_path):
    r = sx("run", ROOT / "experiments" / "koyama_box.toml", "--no-record", "--out", tmp_path / "k")
    assert r.returncode == 0, r.stderr
    sim = json.loads((tmp_path / "k" / "metrics.json").read_text())["simulation"]
    assert sim["examples"] == ["bend", "twist", "shear", "shrink"]
    d = np.load(tmp_path / "k" / "simulation.npz")
    assert np.isfinite(d["positions"]).all() and d["weights"].shape[1] == 5
    assert d["weights"][:, 1:].max() > 0.5  # the examples take over during the bounce


def test_koyama_box_with_his_files(tmp_path, shared):
    box = shared / "koyama-box"
    exp = (ROOT / "experiments" / "koyama_box.toml").read_text()
    head = exp[: exp.index("[mesh]")]
    text = head + f"""[mesh]
path = "{box / 'box.ele'}"

[[views]]
name = "front"
eye = [0.0, 0.4, 3.0]

[simulation]
steps = 300
floor_height = -0.5
offset = [0.0, 0.3, 0.0]
examples = [{', '.join(f'"{box / f"box_{k}.node"}"' for k in ("bend", "twist", "shear", "shrink"))}]
"""
    p = write(tmp_path, text)
    r = sx("run", p, "--no-record", "--out", tmp_path / "k")
    assert r.returncode == 0, r.stderr
    sim = json.loads((tmp_path / "k" / "metrics.json").read_text())["simulation"]
    assert sim["examples"] == ["box_bend", "box_twist", "box_shear", "box_shrink"]
    assert np.isfinite(np.load(tmp_path / "k" / "simulation.npz")["positions"]).all()


def test_analytic_example_errors_name_the_key(tmp_path):
    base = (ROOT / "experiments" / "koyama_box.toml").read_text()
    for bad, msg in (('{ name = "b", deformation = "bend", axis = "y", direction = "y", angle_deg = 30.0 }', "direction must differ from axis"),
                     ('{ name = "b", deformation = "twist", axis = "y" }', "needs 'angle_deg'"),
                     ('{ name = "b", deformation = "scale", factor = [1.0, 0.5, 1.0], strain = 0.1 }', "strain not a parameter of deformation 'scale'"),
                     ('{ name = "b", deformation = "squash", factor = [1.0, 0.5, 1.0] }', "deformation")):
        text = base[: base.index("examples = [")] + f"examples = [{bad}]\n"
        p = write(tmp_path, text, "bad.toml")
        r = sx("validate", p)
        assert r.returncode != 0 and "Traceback" not in r.stderr
        assert "simulation.examples" in r.stderr and msg in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_no_simulation_table_no_simulation(tmp_path):
    p = write(tmp_path, BASE)
    r = sx("run", p, "--no-record", "--out", tmp_path / "o")
    assert r.returncode == 0 and not (tmp_path / "o" / "simulation.npz").exists()
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["simulation"] is None


def test_bad_simulation_keys(tmp_path):
    p = write(tmp_path, BASE + '\n[simulation]\nstart = "square"\n')
    one_line_error(sx("run", p, "--no-record", "--out", tmp_path / "o"), "simulation.start", "square")
    p = write(tmp_path, BASE + '\n[simulation]\nexamples = ["nope.node"]\n')
    one_line_error(sx("run", p, "--no-record", "--out", tmp_path / "o2"), "nope.node", "not found")
    p = write(tmp_path, BASE + '\n[simulation]\nalpha = 3\n')
    one_line_error(sx("run", p, "--no-record", "--out", tmp_path / "o3"), "simulation.alpha")


@pytest.mark.parametrize(
    "table, needles",
    [
        ('solver = "verlet"', ["simulation.solver", "fem", "shape_matching"]),
        ("youngs_modulus = -1.0", ["simulation.youngs_modulus", "greater than 0"]),
        ("poisson_ratio = 0.5", ["simulation.poisson_ratio", "less than 0.5"]),
        ("density = 0.0", ["simulation.density", "greater than 0"]),
        ("stiffness = 3.0", ["simulation.stiffness", "unknown key"]),
        ('solver = "fem"\nalpha = 0.3', ["alpha is a shape_matching setting", "solver"]),
        ('solver = "shape_matching"\nyoungs_modulus = 1e5', ["youngs_modulus is a fem setting"]),
        ('solver = "shape_matching"\n[[simulation.colliders]]\nshape = "sphere"\ncentre = [0.0, -3.0, 0.0]\nradius = 0.5', ["colliders[0]", "fem solver"]),
        ('[[simulation.colliders]]\nshape = "sphere"\ncentre = [0.0, 0.0, 0.0]\nradius = 0.2', ["simulation.colliders[0]", "inside"]),
        ('[[simulation.colliders]]\nshape = "box"\ncentre = [0.0, 1.0, 0.0]\nsize = [1.0, 1.0, 1.0]', ["simulation.colliders[0]", "vertices of the start shape are inside it"]),
        ('[[simulation.colliders]]\nshape = "sphere"\ncentre = [0.0, -3.0, 0.0]', ["simulation.colliders[0]", "radius"]),
    ],
)
def test_bad_solver_and_collider_input(tmp_path, table, needles):
    p = write(tmp_path, BASE + "\n[simulation]\nsteps = 5\n" + table + "\n")
    r = sx("run", p, "--no-record", "--out", tmp_path / "out")
    one_line_error(r, *needles)
    assert not (tmp_path / "out").exists()


def test_a_file_written_for_shape_matching_keeps_running_it(tmp_path):
    p = write(tmp_path, BASE + "\n[simulation]\nsteps = 20\nalpha = 0.3\n")
    r = sx("run", p, "--no-record", "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert "alpha is a shape_matching setting" in r.stderr and "running shape_matching" in r.stderr
    assert json.loads((tmp_path / "out" / "metrics.json").read_text())["simulation"]["solver"] == "shape_matching"


def test_a_simulation_only_experiment_needs_no_view(tmp_path):
    """A mesh and a [simulation] table: no [[views]], no strokes; it runs and records, and the
    drawing page says it needs a view."""
    p = write(tmp_path, 'name = "drop"\n[mesh]\nprimitive = "box"\ncells = [2, 2, 2]\n[simulation]\nsteps = 5\ndt = 0.02\nfloor_height = -1.0\n')
    r = sx("run", p, "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out" / "simulation.npz").exists() and (tmp_path / "out" / "recording.rrd").exists()
    from sketchex.draw.session import DrawSession
    from sketchex.experiment.schema import ConfigError

    with pytest.raises(ConfigError, match="no \\[\\[views\\]\\] table"):
        DrawSession(p)


@pytest.mark.parametrize("args, needle", [(["--section", "nope"], "--section 'nope': not one of examples,"), (["--method", "nope"], "--method 'nope': not one of improved, paper")])
def test_bench_refuses_an_unknown_section_or_method_in_one_line(tmp_path, args, needle):
    from typer.testing import CliRunner

    from sketchex.cli import app

    r = CliRunner().invoke(app, ["bench", "--out", str(tmp_path / "b"), *args])
    assert r.exit_code == 1 and needle in r.output and "Traceback" not in r.output and not (tmp_path / "b").exists()
