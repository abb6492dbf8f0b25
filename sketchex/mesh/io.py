"""Mesh files: tet meshes read (meshio; TetGen's .node/.ele pairs among them) and checked,
point files read, tet meshes written."""

from __future__ import annotations

import contextlib
import io
import logging
from pathlib import Path

import meshio
import numpy as np

from .core import MeshError, TetMesh, make_mesh

log = logging.getLogger(__name__)


def _meshio_read(path: Path):
    """``meshio.read`` with its failures (exceptions, even ``sys.exit``, and console noise) as one MeshError."""


    try:
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            return meshio.read(path)
    except (Exception, SystemExit) as exc:  # meshio raises many types, and exits on unknown formats
        detail = str(exc).splitlines()[0] if str(exc) and not isinstance(exc, SystemExit) else "unknown or corrupt format"
        raise MeshError(f"{path}: cannot read mesh ({detail})") from None

def load_mesh(path, source: str | None = None) -> TetMesh:
    """Read any tetrahedral mesh meshio reads (``.msh``, ``.vtu``, ``.vtk``, ``.mesh``, ``.ele``...);
    ``source``: what to call it (default: the path)."""
    return tet_mesh_from(read_mesh_file(path), path, source)

def read_mesh_file(path):
    """The meshio mesh in ``path`` (any cells), or a one-line :class:`MeshError`."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    return _meshio_read(path)

def tet_mesh_from(raw, path, source: str | None = None) -> TetMesh:
    """The :class:`TetMesh` of the tetra cells of a meshio mesh ``raw`` read from ``path``."""
    tets = [c.data for c in raw.cells if c.type == "tetra"]
    if not tets:
        kinds = ", ".join(sorted({c.type for c in raw.cells})) or "none"
        raise MeshError(f"{path}: mesh has no tetra cells (found: {kinds})")
    V = np.asarray(raw.points, dtype=np.float64)
    if V.ndim == 2 and V.shape[1] == 2:
        raise MeshError(f"{path}: mesh is 2D, a 3D tetrahedral mesh is needed")
    return make_mesh(V[:, :3] if V.ndim == 2 else V, np.concatenate(tets), source=str(path) if source is None else source)

def load_points(path, n: int) -> np.ndarray:
    """Vertex positions ``(n, 3)`` from a mesh file or a tetgen ``.node`` file (same vertex order)."""
    path = Path(path)
    if not path.exists():
        raise MeshError(f"{path}: example file not found")
    if path.suffix == ".node":
        try:
            rows = [ln.split("#")[0].split() for ln in path.read_text().splitlines()]
            rows = [r for r in rows if r]
            count, dim = int(rows[0][0]), int(rows[0][1])
            data = np.array([[float(x) for x in r[1 : 1 + dim]] for r in rows[1 : 1 + count]])
        except (ValueError, IndexError):
            raise MeshError(f"{path}: not a readable tetgen .node file") from None
    else:
        data = np.asarray(_meshio_read(path).points, dtype=np.float64)
    if data.shape != (n, 3):
        raise MeshError(f"{path}: has {data.shape[0]} points, the mesh has {n}")
    if not np.isfinite(data).all():
        raise MeshError(f"{path}: non-finite coordinates")
    return data

def save_mesh(path, V: np.ndarray, T: np.ndarray) -> None:
    """Write ``V``, ``T`` with meshio, keeping point order and cells."""

    meshio.write(path, meshio.Mesh(np.asarray(V, np.float64), [("tetra", np.asarray(T, np.int64))]))


# ----------------------------------------------------------------------------- primitives
