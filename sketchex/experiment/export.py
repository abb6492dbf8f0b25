"""A run's results in other programs' formats (``sketchex export``).

- ``pvd``: the simulation as a VTK time series ParaView opens: ``simulation.pvd`` listing one
  ``.vtu`` per recorded frame (the tets at that frame's positions, each example's weight at
  that frame as cell data), its time as each frame's timestep; the examples beside it.
- ``gltf``: the simulation as a glTF 2.0 binary (``simulation.glb``) that Blender imports as an
  animation: the surface of the rest mesh, one morph target per frame (its displacement from
  rest), and an animation of the morph weights (one at a time, linear in between); written
  with pygltflib (maintained, the glTF 2.0 schema as dataclasses: the JSON, buffers and
  accessors a hand-written writer gets wrong first).
- ``vtu``, ``msh``, ``node``: the rest mesh and each example as a tet mesh (VTK, Gmsh, TetGen
  ``.node``/``.ele``), same point order and tets.

Everything is written into a temporary folder and renamed into place: an existing export is
only replaced with ``force``. A format is one entry of :data:`EXPORTERS` (its writer, whether it
needs the simulation, its help); ``sketchex export --format`` and its help are read from there.
The writers import numpy, meshio, pygltflib and the run folder's reader when they run: the
command line reads this table at its start, and those imports cost it 0.6 s.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from ..settings import plain_mode

if TYPE_CHECKING:
    from ..mesh import TetMesh
    from .run_folder import SimulationFrames

GLTF_MAX_FRAMES = 400  # more recorded frames are evenly thinned (each is a morph target of every surface point)


class ExportError(ValueError):
    """A run folder that cannot be exported as asked (one-line message)."""


def _read_run(run: Path) -> tuple[TetMesh, dict[str, TetMesh], SimulationFrames | None]:
    """The rest mesh, the examples' meshes and the simulation's frames of the run folder ``run``."""
    from .run_folder import RunFolderError, read_run

    try:
        folder = read_run(run)
        return folder.mesh, folder.examples, folder.simulation
    except RunFolderError as exc:
        raise ExportError(str(exc)) from None


def _pvd(folder: Path, rest: TetMesh, examples: dict, sim: SimulationFrames) -> None:
    """The simulation as a VTK time series, the rest mesh and the examples as VTU beside it."""
    import meshio
    import numpy as np

    (folder / "frames").mkdir()
    names = sim.examples
    entries = []
    for k, (t, X) in enumerate(zip(sim.times, sim.positions)):
        f = f"frames/frame_{k:05d}.vtu"
        # each example's weight at this frame, on every tet (VTU keeps no field data through meshio): ParaView colours by it
        weights = {f"weight_{n}": [np.full(len(rest.T), float(w))] for n, w in zip(names, sim.weights[k])} if sim.weights.shape[1] == len(names) else {}
        meshio.write(folder / f, meshio.Mesh(np.asarray(X, np.float64), [("tetra", rest.T)], cell_data=weights))
        entries.append(f'    <DataSet timestep="{float(t):.9g}" group="" part="0" file="{f}"/>')
    (folder / "simulation.pvd").write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n  <Collection>\n'
                                           + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    _meshes(folder, rest, examples, None, ext="vtu", file_format="vtu")


def _gltf(folder: Path, rest: TetMesh, examples: dict, sim: SimulationFrames) -> None:
    """The simulation as a glTF binary: the rest surface, a morph target per frame, their animation."""
    import numpy as np
    import pygltflib as g

    used = np.unique(rest.F)
    local = np.full(rest.n, -1)
    local[used] = np.arange(len(used))
    faces = local[rest.F].astype(np.uint32)
    base = rest.V[used].astype(np.float32)
    keep = np.unique(np.linspace(0, len(sim.times) - 1, min(len(sim.times), GLTF_MAX_FRAMES)).round().astype(int))
    times = sim.times[keep].astype(np.float32)
    times = times - times[0]
    deltas = [(sim.positions[k][used] - rest.V[used]).astype(np.float32) for k in keep]
    F = len(keep)
    weights = np.eye(F, dtype=np.float32)  # at frame k, target k alone

    blob = bytearray()
    views, accessors = [], []

    def add(arr: np.ndarray, kind: str, ctype: int, target=None, bounds=False):
        data = np.ascontiguousarray(arr).tobytes()
        while len(blob) % 4:
            blob.append(0)
        views.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(data), target=target))
        blob.extend(data)
        acc = g.Accessor(bufferView=len(views) - 1, componentType=ctype, count=len(arr), type=kind)
        if bounds:
            acc.min = np.atleast_1d(np.asarray(arr).min(axis=0)).astype(float).tolist()
            acc.max = np.atleast_1d(np.asarray(arr).max(axis=0)).astype(float).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    idx = add(faces.ravel(), g.SCALAR, g.UNSIGNED_INT, g.ELEMENT_ARRAY_BUFFER)
    pos = add(base, g.VEC3, g.FLOAT, g.ARRAY_BUFFER, bounds=True)
    targets = [{"POSITION": add(d, g.VEC3, g.FLOAT, g.ARRAY_BUFFER, bounds=True)} for d in deltas]
    t_in = add(times, g.SCALAR, g.FLOAT, bounds=True)
    w_out = add(weights.ravel(), g.SCALAR, g.FLOAT)
    prim = g.Primitive(attributes=g.Attributes(POSITION=pos), indices=idx, targets=targets, mode=g.TRIANGLES)
    doc = g.GLTF2(
        asset=g.Asset(generator="sketchex export", version="2.0"),
        scene=0, scenes=[g.Scene(nodes=[0])], nodes=[g.Node(mesh=0, name="sketchex")],
        meshes=[g.Mesh(primitives=[prim], weights=[1.0] + [0.0] * (F - 1), extras={"frame_times": times.astype(float).tolist()})],
        animations=[g.Animation(name="simulation", samplers=[g.AnimationSampler(input=t_in, output=w_out, interpolation="LINEAR")],
                                channels=[g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights"))])],
        accessors=accessors, bufferViews=views, buffers=[g.Buffer(byteLength=len(blob))])
    doc.set_binary_blob(bytes(blob))
    doc.save_binary(str(folder / "simulation.glb"))


def _meshes(folder: Path, rest: TetMesh, examples: dict, sim, ext: str, file_format: str) -> None:
    """The rest mesh and every example as a tet mesh file (meshio's ``file_format``)."""
    import meshio
    import numpy as np

    (folder / "examples").mkdir()

    def mesh(m):
        tags = {"gmsh:physical": [np.zeros(len(m.T), int)], "gmsh:geometrical": [np.zeros(len(m.T), int)]} if file_format.startswith("gmsh") else None
        return meshio.Mesh(m.V, [("tetra", m.T)], cell_data=tags)

    meshio.write(folder / f"rest.{ext}", mesh(rest), file_format=file_format)
    for n, m in examples.items():
        meshio.write(folder / "examples" / f"{n}.{ext}", mesh(m), file_format=file_format)


@dataclass(frozen=True)
class Exporter:
    """One format: ``write(folder, rest, examples, simulation)`` fills ``folder``."""

    help: str
    write: Callable[..., None]
    simulation: bool = False  # it needs the run's simulation


EXPORTERS: dict[str, Exporter] = {
    "pvd": Exporter("ParaView time series", _pvd, simulation=True),
    "gltf": Exporter("Blender: morph-target animation, .glb", _gltf, simulation=True),
    "vtu": Exporter("VTK: the rest mesh and the examples", partial(_meshes, ext="vtu", file_format="vtu")),
    "msh": Exporter("Gmsh 2.2: the rest mesh and the examples", partial(_meshes, ext="msh", file_format="gmsh22")),
    "node": Exporter("TetGen .node/.ele: the rest mesh and the examples", partial(_meshes, ext="node", file_format="tetgen")),
}
FORMATS = tuple(EXPORTERS)


def formats_help() -> str:
    """The formats, one phrase each (``sketchex export --help``)."""
    return "; ".join(f"{name} ({e.help})" for name, e in EXPORTERS.items())


def export(run, fmt: str, out=None, force: bool = False) -> Path:
    """Export the run folder ``run`` as ``fmt`` (:data:`EXPORTERS`) into ``out`` (default
    ``RUN/export/FMT``); the folder written."""
    from .run_folder import EXPORT, SIMULATION

    if fmt not in EXPORTERS:
        raise ExportError(f"unknown format {fmt!r} (one of {', '.join(FORMATS)})")
    exporter = EXPORTERS[fmt]
    run = Path(run)
    rest, examples, sim = _read_run(run)
    if exporter.simulation and sim is None:
        others = ", ".join(n for n, e in EXPORTERS.items() if not e.simulation)
        raise ExportError(f"{run}: no {SIMULATION} (the experiment has no [simulation]); export its examples as {others}")
    out = Path(out) if out is not None else run / EXPORT / fmt
    o, r = out.resolve(), run.resolve()
    if o == r or o in r.parents:
        raise ExportError(f"{out}: --out would replace the run folder itself; name a folder of its own")
    if out.exists():
        if not out.is_dir():
            raise ExportError(f"{out} is a file; --out names a folder")
        if not force:
            raise ExportError(f"{out} exists (use --force to replace it)")
        if not (out / "export.json").is_file():
            raise ExportError(f"{out} exists and is not an export (no export.json): not replaced, even with --force")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ExportError(f"{out}: {parent} is a file, not a folder")
            break
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    plain_mode(tmp, folder=True)
    try:
        exporter.write(tmp, rest, examples, sim)
        (tmp / "export.json").write_text(json.dumps({"run": str(run.resolve()), "format": fmt, "examples": list(examples),
                                                     "frames": None if sim is None else int(len(sim.times))}, indent=2))
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
