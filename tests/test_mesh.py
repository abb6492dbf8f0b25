import meshio
import numpy as np
import pytest

from sketchex import mesh
from sketchex.mesh import MeshError, primitives


def one_tet():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    return V, np.array([[0, 1, 2, 3]])


def test_one_tet_volume_and_outward_faces():
    V, T = one_tet()
    m = mesh.make_mesh(V, T)
    assert mesh.signed_volumes(m.V, m.T)[0] == pytest.approx(1 / 6)
    F = m.F
    assert len(F) == 4
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    c = V[F].mean(1) - V.mean(0)
    assert (np.einsum("ij,ij->i", n, c) > 0).all()  # every face normal points away from the centroid
    assert len(m.interior_vertices) == 0 and len(m.edges) == 6


def test_negative_tets_are_reoriented_and_reported():
    V, T = one_tet()
    m = mesh.make_mesh(V, T[:, [1, 0, 2, 3]])
    assert m.reoriented == 1
    assert mesh.signed_volumes(m.V, m.T)[0] > 0


@pytest.mark.parametrize(
    "V, T, msg",
    [
        (np.zeros((4, 3)), np.zeros((0, 4), int), "no tetra cells"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, np.nan]]), np.array([[0, 1, 2, 3]]), "non-finite"),
        (np.eye(4, 3), np.array([[0, 1, 2, 7]]), "out of range"),
        (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2, 3]]), "degenerate"),
        (np.eye(4, 3), np.array([[0, 1, 1, 2]]), "repeat a vertex"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float), np.array([[0, 1, 2, 3], [1, 0, 2, 3]]), "listed more than once"),
        # two tets touching along an edge only, and at a vertex only
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, -1, 0], [0, 0, -1]], float), np.array([[0, 1, 2, 3], [0, 1, 4, 5]]), "not manifold"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [-1, 0, 0], [0, -1, 0], [0, 0, -1]], float), np.array([[0, 1, 2, 3], [0, 4, 5, 6]]), "pieces touch at a point"),
        # three tets on one face
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, 1], [0.2, 0.2, -1], [0.3, 0.3, 2]], float), np.array([[0, 1, 2, 3], [0, 1, 2, 4], [0, 1, 2, 5]]), "shared by more than two tets"),
    ],
)
def test_bad_meshes_are_rejected(V, T, msg):
    with pytest.raises(MeshError, match=msg):
        mesh.make_mesh(V, T)


def _check_closed_outward(m):
    F = m.F
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert (counts == 2).all()  # closed, manifold surface
    # divergence theorem: outward faces enclose the tets' total volume
    a, b, c = (m.V[F[:, i]] for i in range(3))
    enclosed = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    np.testing.assert_allclose(enclosed, mesh.signed_volumes(m.V, m.T).sum(), rtol=1e-10)


@pytest.mark.parametrize("make", [lambda: mesh.sphere(1), lambda: mesh.sphere(3), lambda: mesh.box(cells=(3, 2, 4)), lambda: mesh.torus(), lambda: mesh.peanut(2), lambda: mesh.creature(16)])
def test_primitives_are_valid_closed_meshes(make):
    m = make()
    assert (mesh.signed_volumes(m.V, m.T) > 0).all()
    _check_closed_outward(m)


def test_paper_sphere_size():
    m = mesh.sphere(1)
    assert 180 <= m.m <= 260 and len(m.interior_vertices) > 0


@pytest.mark.parametrize("ext", ["vtu", "vtk", "msh", "mesh"])
def test_write_read_keeps_order_and_cells(tmp_path, ext):
    m = mesh.sphere(2)
    p = tmp_path / f"s.{ext}"
    mesh.save_mesh(p, m.V, m.T)
    r = mesh.load_mesh(p)
    np.testing.assert_allclose(r.V, m.V, rtol=1e-6, atol=1e-6)  # .mesh/.msh may store fewer digits
    np.testing.assert_array_equal(r.T, m.T)


def test_reads_tetgen_node_ele(shared):
    m = mesh.load_mesh(shared / "koyama-box" / "box.ele")
    assert (m.n, m.m) == (225, 640)
    X = mesh.load_points(shared / "koyama-box" / "box_bend.node", m.n)
    assert X.shape == (225, 3) and not np.allclose(X, m.V)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(MeshError, match="not found"):
        mesh.load_mesh(tmp_path / "nope.vtu")
    tri = tmp_path / "tri.vtu"
    meshio.write(tri, meshio.Mesh(np.eye(3), [("triangle", np.array([[0, 1, 2]]))]))
    with pytest.raises(MeshError, match=r"tri\.vtu: mesh has no tetra cells \(found: triangle\)"):
        mesh.load_mesh(tri)
    junk = tmp_path / "junk.vtu"
    junk.write_text("not a mesh")
    with pytest.raises(MeshError, match="junk.vtu: cannot read mesh"):
        mesh.load_mesh(junk)
    with pytest.raises(MeshError, match="has 3 points, the mesh has 225"):
        node = tmp_path / "x.node"
        node.write_text("3 3 0 0\n0 0 0 0\n1 1 0 0\n2 0 1 0\n")
        mesh.load_points(node, 225)


def test_spot_meshes(shared):
    m = mesh.load_mesh(shared / "spot" / "spot.vtu")
    assert m.n == 7392 and len(m.interior_vertices) > 0
    c = mesh.load_mesh(shared / "spot" / "spot_coarse.vtu")
    assert len(c.interior_vertices) == 0


def test_crossing_triangles():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -0.5], [0.3, 0.2, 0.5], [0.2, 0.4, 0.5]], float)
    F = np.array([[0, 1, 2], [3, 4, 5]])
    np.testing.assert_array_equal(mesh.crossing_triangles(V, F), [[0, 1]])
    V[3:, 2] += 2.0  # lifted clear
    assert len(mesh.crossing_triangles(V, F)) == 0
    s = mesh.sphere(4)
    assert len(mesh.crossing_triangles(s.V, s.F)) == 0  # a closed surface: neighbours share vertices, none cross


def test_creature_is_a_valid_creature():
    m = mesh.creature(24)
    assert len(mesh.crossing_triangles(m.V, m.F)) == 0  # its surface never passes through itself (it did where parts meet)
    assert mesh.non_manifold(m.T) == (0, 0, 0)
    assert len(m.interior_vertices) > 100 and m.reoriented == 0
    # its surface lies on the fused ellipsoids (to the lattice's resolution)
    f, _ = primitives._creature_field(m.V[m.surface_vertices])
    h = 2.3 / 24  # the lattice spacing
    assert np.quantile(np.abs(f), 0.9) < 0.05 * h and np.abs(f).max() < 1.5 * h
    # parts stick out: legs below the body, a head in front of it, ears above the head
    assert m.V[:, 1].min() < -0.7 and m.V[:, 2].max() > 0.85 and m.V[:, 1].max() > 0.7


def test_unused_vertices_are_kept():
    V, T = one_tet()
    m = mesh.make_mesh(np.vstack([V, [[9.0, 9.0, 9.0]]]), T)
    assert m.n == 5 and len(m.interior_vertices) == 0 and 4 not in m.surface_vertices


def test_unique_edges_of_tets_and_of_triangles():
    from sketchex.mesh import unique_edges

    assert unique_edges(np.array([[0, 1, 2, 3]])).tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert unique_edges(np.array([[0, 1, 2], [2, 1, 3]])).tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]]  # the shared edge once
