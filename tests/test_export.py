"""``sketchex export``: a run's simulation as a ParaView time series and a Blender (glTF)
animation, its examples as tet meshes; every file read back with the positions it holds."""

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import ROOT
from typer.testing import CliRunner

from sketchex.cli import app


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("export")
    exp = folder / "exp.toml"
    exp.write_text((ROOT / "experiments" / "paper_sphere_triangle.toml").read_text().replace("steps = 1500", "steps = 90"))
    r = CliRunner().invoke(app, ["run", str(exp), "--out", str(folder / "run"), "--no-record", "--no-cache"])
    assert r.exit_code == 0, r.output
    return folder / "run"


def sim(run_dir):
    with np.load(run_dir / "simulation.npz") as z:
        return {k: z[k] for k in z.files}


def export(run_dir, fmt, *extra):
    r = CliRunner().invoke(app, ["export", str(run_dir), "--format", fmt, *extra])
    assert r.exit_code == 0, r.output
    return run_dir / "export" / fmt


def test_pvd_is_a_time_series_of_the_frames(run_dir):
    import meshio

    out = export(run_dir, "pvd")
    s = sim(run_dir)
    sets = ET.parse(out / "simulation.pvd").getroot().find("Collection").findall("DataSet")
    assert len(sets) == len(s["times"]) > 5
    for k in (0, len(sets) // 2, len(sets) - 1):
        assert float(sets[k].get("timestep")) == pytest.approx(s["times"][k])
        m = meshio.read(out / sets[k].get("file"))
        np.testing.assert_allclose(m.points, s["positions"][k], atol=1e-12)
        assert m.cells_dict["tetra"].shape[0] == meshio.read(run_dir / "mesh.vtu").cells_dict["tetra"].shape[0]
        assert np.all(m.cell_data_dict["weight_triangle"]["tetra"] == pytest.approx(s["weights"][k][1]))
        assert np.all(m.cell_data_dict["weight_rest"]["tetra"] == pytest.approx(s["weights"][k][0]))
    assert (out / "examples" / "triangle.vtu").is_file() and (out / "rest.vtu").is_file()


def test_gltf_animates_the_surface_through_the_frames(run_dir):
    import pygltflib

    from sketchex.mesh import load_mesh

    out = export(run_dir, "gltf")
    s = sim(run_dir)
    rest = load_mesh(run_dir / "mesh.vtu")
    used = np.unique(rest.F)
    doc = pygltflib.GLTF2().load_binary(str(out / "simulation.glb"))
    blob = doc.binary_blob()

    def read(i, width):
        a = doc.accessors[i]
        v = doc.bufferViews[a.bufferView]
        dtype = np.float32 if a.componentType == pygltflib.FLOAT else np.uint32
        return np.frombuffer(blob, dtype, count=a.count * width, offset=v.byteOffset + (a.byteOffset or 0)).reshape(a.count, width)

    prim = doc.meshes[0].primitives[0]
    base = read(prim.attributes.POSITION, 3)
    np.testing.assert_allclose(base, rest.V[used], atol=1e-6)
    assert len(prim.targets) == len(s["times"])  # every frame (fewer than the cap)
    for k in (0, 7, len(prim.targets) - 1):
        np.testing.assert_allclose(base + read(prim.targets[k]["POSITION"], 3), s["positions"][k][used], atol=1e-5)
    faces = read(prim.indices, 1).reshape(-1, 3)
    assert faces.max() < len(base) and len(faces) == len(rest.F)
    anim = doc.animations[0]
    assert anim.channels[0].target.path == "weights"
    t = read(anim.samplers[0].input, 1).ravel()
    np.testing.assert_allclose(t, s["times"] - s["times"][0], atol=1e-5)
    w = read(anim.samplers[0].output, 1).reshape(len(t), len(t))
    np.testing.assert_array_equal(w, np.eye(len(t)))  # at each frame's time its target alone


@pytest.mark.parametrize("fmt, ext", [("vtu", "vtu"), ("msh", "msh"), ("node", "node")])
def test_examples_as_tet_meshes(run_dir, fmt, ext):
    import meshio

    out = export(run_dir, fmt)
    ex = meshio.read(run_dir / "examples" / "triangle.vtu")
    m = meshio.read(out / "examples" / f"triangle.{ext}")
    np.testing.assert_allclose(m.points, ex.points, atol=1e-9)
    np.testing.assert_array_equal(m.cells_dict["tetra"], ex.cells_dict["tetra"])
    assert json.loads((out / "export.json").read_text())["examples"] == ["triangle"]


def test_export_errors_are_one_line(run_dir, tmp_path):
    for args, words in (([str(tmp_path), "--format", "pvd"], "not a run folder"), ([str(run_dir), "--format", "obj"], "unknown format 'obj'")):
        r = CliRunner().invoke(app, ["export", *args])
        assert r.exit_code == 1 and words in r.output and "Traceback" not in r.output
    export(run_dir, "vtu", "--force")
    r = CliRunner().invoke(app, ["export", str(run_dir), "--format", "vtu"])
    assert r.exit_code == 1 and "exists" in r.output
    (tmp_path / "afile").write_text("x")
    for out, words in ((run_dir, "run folder itself"), (run_dir.parent, "run folder itself"), (run_dir / "export", "not an export"),
                       (tmp_path / "afile", "is a file"), (tmp_path / "afile" / "sub", "is a file")):
        r = CliRunner().invoke(app, ["export", str(run_dir), "--format", "vtu", "--out", str(out), "--force"])
        assert r.exit_code == 1 and words in r.output and "Traceback" not in r.output, r.output
    assert (run_dir / "simulation.npz").is_file() and (run_dir / "export" / "pvd").is_dir()  # nothing replaced
    assert not [p for p in (run_dir / "export").iterdir() if p.name.startswith(".")]  # no temp folder left
