"""Surface meshes in: a triangle surface becomes a tet mesh (fTetWild), cached, and an example
in one run; open, self-intersecting and multi-piece surfaces become solids with a note; what
encloses no volume or cannot be read is one line."""

import json

import numpy as np
import pytest
from test_cli import one_line_error, sx, write

from sketchex import mesh
from sketchex.mesh import tetra
from sketchex.mesh.tetra import clean_tets, read_surface

pytest.importorskip("pytetwild")


def write_obj(path, V, F):
    with open(path, "w") as f:
        f.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in V)
        f.writelines(f"f {a} {b} {c}\n" for a, b, c in F + 1)
    return path


def creature_surface(tmp_path, resolution=12):
    m = mesh.creature(resolution)
    used = np.unique(m.F)
    remap = np.full(m.n, -1)
    remap[used] = np.arange(len(used))
    return write_obj(tmp_path / "creature.obj", m.V[used], remap[m.F]), m


EXPERIMENT = """
name = "surface"
[mesh]
path = "creature.obj"
edge_length = 0.08
[[views]]
name = "front"
eye = [0.0, 0.0, 5.0]
fov_y_deg = 40.0
[[strokes]]
name = "box"
view = "front"
points = [[150.0, 200.0], [450.0, 200.0], [450.0, 420.0], [150.0, 420.0]]
"""


def test_a_closed_surface_becomes_tets_and_an_example_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("SKETCHEX_CACHE", str(tmp_path / "cache"))
    obj, _ = creature_surface(tmp_path)
    p = write(tmp_path, EXPERIMENT)
    runs = []
    work = tmp_path / "cwd"
    work.mkdir()
    for k in range(2):
        r = sx("run", p, "--no-record", "--out", tmp_path / f"o{k}", cwd=work)
        assert r.returncode == 0, r.stderr
        runs.append(json.loads((tmp_path / f"o{k}" / "metrics.json").read_text()))
    assert list(work.iterdir()) == []  # fTetWild's scratch file (__tracked_surface.stl) is not left where the user runs
    first, second = (m["mesh"]["tetrahedralized"] for m in runs)
    assert first["cached"] is False and second["cached"] is True and first["cache_file"] == second["cache_file"]
    assert second["surface_triangles"] == first["surface_triangles"]  # kept beside the cached tets, not read again
    assert first["surface_triangles"] > 400 and runs[0]["mesh"]["tets"] > 1000 and runs[0]["mesh"]["tets"] == runs[1]["mesh"]["tets"]
    tets = mesh.load_mesh(tmp_path / "o0" / "mesh.vtu")  # written into the run folder: the examples' tets
    ex = mesh.load_mesh(tmp_path / "o0" / "examples" / "box.vtu")
    np.testing.assert_array_equal(tets.T, ex.T)
    s = runs[0]["strokes"]["box"]
    assert s["iou"] > 0.97 and s["inverted_tets"] == 0 and s["folds"] == 0
    # the tet mesh fills the input surface: the same bounding box and enclosed volume
    V, F, _ = read_surface(obj)
    enclosed = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6
    assert tets.volumes.sum() == pytest.approx(abs(enclosed), rel=0.03)
    np.testing.assert_allclose(tets.V.min(0), V.min(0), atol=0.01 * np.linalg.norm(V.max(0) - V.min(0)))
    np.testing.assert_allclose(tets.V.max(0), V.max(0), atol=0.01 * np.linalg.norm(V.max(0) - V.min(0)))


def sphere_surface(centre=(0.0, 0.0, 0.0), radius=1.0, resolution=2):
    m = mesh.sphere(resolution)
    used = np.unique(m.F)
    remap = np.full(m.n, -1)
    remap[used] = np.arange(len(used))
    return m.V[used] * radius / np.abs(m.V).max() + np.asarray(centre), remap[m.F]


def _run_surface(tmp_path, V, F, name="s.obj"):
    from sketchex.mesh import tetra

    write_obj(tmp_path / name, V, F)
    return tetra.tetrahedralize(tmp_path / name, 0.1, cache=tmp_path / "cache")


def _enclosed(V, F):
    return abs(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6)


def test_surfaces_as_people_bring_them_become_solids_with_a_note(tmp_path):
    """fTetWild's winding number fills what a surface encloses: one with a hole, a soup of
    two overlapping closed pieces, two separate pieces (the larger kept); each with a note."""
    V, F = sphere_surface()
    full = _enclosed(V, F)
    m, info = _run_surface(tmp_path, V, F[3:], "holed.obj")  # three triangles missing
    assert any("open" in n and "filled" in n for n in info.notes)
    assert m.volumes.sum() == pytest.approx(full, rel=0.05)
    W, G = sphere_surface((0.8, 0.0, 0.0))
    m, info = _run_surface(tmp_path, np.vstack([V, W]), np.vstack([F, G + len(V)]), "soup.obj")
    assert any("intersects itself" in n for n in info.notes)
    assert full * 1.2 < m.volumes.sum() < full * 1.9  # the union: more than one ball, less than two
    assert mesh.non_manifold(m.T) == (0, 0, 0)
    W, G = sphere_surface((3.0, 0.0, 0.0), 0.5)
    m, info = _run_surface(tmp_path, np.vstack([V, W]), np.vstack([F, G + len(V)]), "two.obj")
    assert any("2 pieces" in n for n in info.notes) and any("largest solid is kept" in n for n in info.notes)
    assert m.V[:, 0].max() < 1.5 and m.volumes.sum() == pytest.approx(full, rel=0.05)


def test_what_encloses_no_volume_is_refused(tmp_path):
    sheet = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    with pytest.raises(mesh.MeshError, match="encloses no volume"):
        _run_surface(tmp_path, sheet, np.array([[0, 1, 2], [0, 2, 3]]), "sheet.obj")


def test_a_file_meshio_cannot_read_is_read_with_trimesh(tmp_path):
    """An OBJ whose normals are listed in another count than its vertices (meshio refuses it)."""
    pytest.importorskip("trimesh")
    from sketchex.mesh import tetra

    V, F = sphere_surface()
    p = tmp_path / "normals.obj"
    with open(p, "w") as f:
        f.writelines(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in V)
        f.writelines("vn 0 0 1\n" for _ in range(3))
        f.writelines(f"f {a}//1 {b}//2 {c}//3\n" for a, b, c in F + 1)
    with pytest.raises(mesh.MeshError):
        mesh.read_mesh_file(p)
    W, G, notes = tetra.read_surface(p)
    assert len(W) == len(V) and len(G) == len(F) and notes == []  # welded back to the closed ball


def test_unreadable_surfaces_are_one_line(tmp_path):
    (tmp_path / "creature.obj").write_text("v 0 0 0\nv 1 0 0\n")
    one_line_error(sx("validate", write(tmp_path, EXPERIMENT)), "creature.obj")
    (tmp_path / "creature.obj").write_bytes(b"\x00\xff garbage")
    one_line_error(sx("validate", write(tmp_path, EXPERIMENT)), "creature.obj")


def test_edge_length_is_for_surface_files_only(tmp_path):
    m = mesh.sphere(1)
    mesh.save_mesh(tmp_path / "ball.vtu", m.V, m.T)
    one_line_error(sx("validate", write(tmp_path, EXPERIMENT.replace("creature.obj", "ball.vtu"))), "edge_length is for surface files")


def test_pinched_tets_are_removed_to_a_manifold_solid():
    """Two cubes' tets touching at one edge, and a stray tet touching at a point: what is left
    is the larger manifold piece."""
    a = mesh.box(cells=(2, 2, 2))
    b = mesh.box(cells=(1, 1, 1))
    V = np.vstack([a.V, b.V + [1.0, 1.0, 0.0]])  # b's corner edge on a's (0.5, 0.5, z) edge
    V = np.round(V, 9)
    _, first, inv = np.unique(V, axis=0, return_index=True, return_inverse=True)
    T = first[inv.ravel()][np.vstack([a.T, b.T + a.n])]
    assert sum(mesh.non_manifold(T)[1:]) > 0  # pinched where they touch
    Tc, removed = clean_tets(T)
    assert mesh.non_manifold(Tc) == (0, 0, 0) and removed >= len(b.T) and len(Tc) >= len(a.T) - 4


def test_without_fTetWild_the_error_names_the_extra(tmp_path, monkeypatch):
    import sys

    from sketchex.mesh import tetra

    obj, _ = creature_surface(tmp_path)
    monkeypatch.setitem(sys.modules, "pytetwild", None)  # as if not installed
    with pytest.raises(mesh.MeshError, match=r'pip install "sketchex\[surface\]"'):
        tetra.tetrahedralize(obj, 0.08, cache=tmp_path / "cache")


def test_fTetWild_reports_its_stages_and_passes_as_it_goes(tmp_path):
    """The real log, read from fTetWild's process: every stage in order, the optimisation's
    line with its largest tet energy, and the mesh."""
    from sketchex.mesh import tetra

    V, F = sphere_surface()
    write_obj(tmp_path / "ball.obj", V, F)
    lines, stages = [], []
    m, _ = tetra.tetrahedralize(tmp_path / "ball.obj", 0.1, cache=tmp_path / "cache", say=lines.append, progress=lambda task, k, n: stages.append((task, k, n)))
    assert [k for _, k, _ in stages] == list(range(len(tetra.TETWILD_STAGES))) and {t for t, _, _ in stages} == {"tetrahedralizing ball.obj"}
    done = [line for line in lines if "fTetWild optimised in" in line]  # passes vary from run to run (threads): 0 to 3 here
    assert len(done) == 1 and "largest tet energy" in done[0] and f"under {tetra.STOP_ENERGY:g}" in done[0]
    assert lines[-1].startswith("tetrahedralized into") and m.m > 100


def test_the_log_reader_follows_fTetWild_s_format():
    """Stages from their marks, a pass's line when the next begins (with the pass's last
    energy), the optimisation's when the mesh is done, and lines it does not know change
    nothing."""
    from sketchex.mesh.tetra import STOP_ENERGY, _TetwildLog

    said, progress = [], []
    clock = iter(range(0, 100, 5)).__next__
    log = _TetwildLog("s.obj", said.append, lambda t, k, n: progress.append(k), clock=clock)
    for line in ["Starting tetrahedralization...", "collapsing 0.28", "Starting tetrahedralization...", "Tetrahedralization performed.", "#boundary_e1 = 0",
                 "initializing...", "max_energy = 527.5", "//////////////// pass 0 ////////////////", "max_energy = 651.9", "max_energy = 7.1",
                 "//////////////// pass 1 ////////////////", "something else = 3", "max_energy = 5.7", "Tetrahedralization completed. Extracting mesh data..."]:
        log.feed(line + "\n")
    assert progress == [0, 1, 2, 3, 4]
    stop = f"(it stops under {STOP_ENERGY:g})"
    assert said == [f"  fTetWild pass 1: largest tet energy 7.1 {stop}, 5 s", f"  fTetWild optimised in 2 passes: largest tet energy 5.7 {stop}, 10 s"]


DRAW_SURFACE = """
name = "surface-draw"
[mesh]
path = "ball.obj"
edge_length = 0.1
[[views]]
name = "front"
eye = [0.0, 0.0, 5.0]
fov_y_deg = 40.0
"""


def test_the_drawing_page_answers_before_a_surface_is_meshed(tmp_path, monkeypatch):
    """sketchex draw serves at once: a surface file is tetrahedralized by the session's
    preparation, behind the page, which says so meanwhile."""
    from sketchex.draw.session import DrawSession

    monkeypatch.setenv("SKETCHEX_CACHE", str(tmp_path / "cache"))
    V, F = sphere_surface()
    write_obj(tmp_path / "ball.obj", V, F)
    session = DrawSession(write(tmp_path, DRAW_SURFACE), prepare=False)
    assert session.mesh is None and session.describe()["ready"] is False  # answered, not meshed yet
    seen = []
    real = tetra.tetrahedralize

    def spy(*a, **kw):
        seen.append(session.describe()["preparing"])
        return real(*a, **kw)

    monkeypatch.setattr(tetra, "tetrahedralize", spy)
    session.prepare()
    assert seen and seen[0].startswith("tetrahedralizing ball.obj") and session.mesh.m > 100 and session.describe()["ready"] is True


def test_a_surface_that_cannot_be_meshed_ends_sketchex_draw_with_one_line(tmp_path):
    (tmp_path / "ball.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")  # a single triangle: no volume
    r = sx("draw", write(tmp_path, DRAW_SURFACE), "--no-browser", "--port", "0")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "encloses no volume" in r.stderr.strip().splitlines()[-1]
