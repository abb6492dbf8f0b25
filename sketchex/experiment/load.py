"""An experiment's rest mesh, loaded from what its ``[mesh]`` table names: a primitive, a tet
mesh file, or a closed surface file tetrahedralized (cached by content). The schema stays
data; this is where it meets the files."""

from __future__ import annotations

from dataclasses import dataclass

from ..mesh import PRIMITIVES, MeshError, TetMesh, read_mesh_file, tet_mesh_from, tetra
from .schema import Experiment


@dataclass(frozen=True)
class RestMesh:
    """The rest mesh and, for a surface file, what tetrahedralizing it did."""

    mesh: TetMesh
    tetrahedralized: tetra.Tetrahedralized | None = None
    path: str | None = None  # the experiment's mesh.path, as written

    @property
    def notes(self) -> list[str]:
        """What tetrahedralizing the surface file noted (holes filled, pieces dropped), one line
        each naming the file; none for a tet mesh or a primitive."""
        info = self.tetrahedralized
        return [] if info is None else [f"{self.path}: {note}" for note in info.notes]


def rest_mesh(exp: Experiment, say=None, progress=None) -> RestMesh:
    """The experiment's rest mesh (``say`` is told of the meshing of a surface file,
    ``progress(task, done, total)`` of its stages)."""
    spec = exp.mesh
    if spec.path is None:
        return RestMesh(PRIMITIVES[spec.primitive](**spec.primitive_kwargs()))
    path = exp.resolve(spec.path)
    raw = None if tetra.is_surface(path) else read_mesh_file(path)  # the file is read once
    if tetra.is_surface(path, raw):
        m, info = tetra.tetrahedralize(path, spec.edge_length, raw=raw, say=say, progress=progress)
        return RestMesh(m, info, spec.path)
    if spec.edge_length is not None:
        raise MeshError(f"{path}: mesh.edge_length is for surface files (this is a tet mesh)")
    return RestMesh(tet_mesh_from(raw, path), None, spec.path)


def load_mesh(exp: Experiment, say=None, progress=None) -> TetMesh:
    """The experiment's rest mesh alone (:func:`rest_mesh`)."""
    return rest_mesh(exp, say, progress).mesh
