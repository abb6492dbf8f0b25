"""Tetrahedral meshes:

    core.py        the type (TetMesh) and the checks every mesh passes (make_mesh), volumes,
                   edges, the surface
    io.py          tet mesh files read and checked, point files, tet meshes written
    primitives.py  the built-in meshes ([mesh] primitive)
    tetra.py       a closed triangle surface made tets (fTetWild in a process of its own, cached)
    load.py        an experiment's rest mesh, from whichever of these it names

The names most code needs are here; the rest are in their modules.
"""

from .core import (
           TET_EDGES,
           TET_FACES,
           MeshError,
           TetMesh,
           boundary_faces,
           crossing_triangles,
           make_mesh,
           non_manifold,
           signed_volumes,
           tet_orientation,
           triple_products,
           unique_edges,
)
from .io import load_mesh, load_points, read_mesh_file, save_mesh, tet_mesh_from
from .primitives import PRIMITIVES, box, creature, peanut, sphere, torus

__all__ = ["PRIMITIVES", "TET_EDGES", "TET_FACES", "MeshError", "TetMesh", "boundary_faces", "box", "creature", "crossing_triangles", "load_mesh", "load_points", "make_mesh",
           "non_manifold", "peanut", "read_mesh_file", "save_mesh", "signed_volumes", "sphere", "tet_mesh_from", "tet_orientation", "torus", "triple_products", "unique_edges"]
