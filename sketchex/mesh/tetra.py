"""Surface meshes in: a triangle surface as people bring it (.obj, .stl, .off, .ply, .glb, ...)
becomes a tetrahedral mesh with fTetWild (Hu et al. 2020, through ``pytetwild``), cached by
content.

fTetWild is the tetrahedralizer the real test meshes were made with: it meshes the space
around the surface, then keeps the tets inside by the surface's generalized winding number,
so an open surface (the Stanford bunny's holes), a non-manifold one, one that intersects
itself or a soup of overlapping pieces all become a solid, with no repair first. What the
surface was is noted (``Tetrahedralized.notes``: holes filled, pieces kept or dropped); only
a surface that encloses no volume (a flat sheet, a single open patch) is refused, saying so.
It is an optional dependency (``pip install "sketchex[surface]"``, a 3 MB wheel, with
trimesh); without it a surface file is a one-line error saying so. A file meshio cannot read
is read with trimesh (which also reads GLB, and OBJ files whose normals or texture
coordinates meshio trips on).

fTetWild's output can pinch at thin parts (two pieces of its surface touching at an edge or a
point), and a surface in several pieces gives several solids: the largest face-connected
solid is kept, without the few tets at pinches (:func:`clean_tets`). The result is cached
under ``<cache>/tetra/<hash>.vtu``, the hash covering the file's bytes, the settings and the
tetrahedralizer's version, so a second run reuses it.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Callable

import meshio
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..settings import cache_root
from .core import TET_FACES, MeshError, TetMesh, _non_manifold, crossing_triangles, make_mesh
from .io import load_mesh, read_mesh_file, save_mesh

SURFACE_SUFFIXES = (".obj", ".stl", ".off", ".ply", ".glb", ".gltf")
DEFAULT_EDGE_LENGTH = 0.05  # fTetWild's default: the ideal edge length over the bounding-box diagonal
TETWILD_PIN = "pytetwild>=0.2.3,<0.3"  # 0.3 and later import pyvista (VTK) unconditionally


@dataclass(frozen=True)
class Tetrahedralized:
    """What turning a surface into tets did: for metrics.json."""

    source: str
    edge_length: float
    cached: bool
    seconds: float
    cache_file: str
    surface_triangles: int | None  # None: a cache entry that did not record it
    removed_tets: int | None = 0  # other pieces, and at pinches fTetWild left (clean_tets)
    notes: tuple[str, ...] = ()  # what the surface was and what was done about it

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def cache_dir() -> Path:

    return cache_root() / "tetra"


def is_surface(path, raw=None) -> bool:
    """True for a surface file: one of :data:`SURFACE_SUFFIXES`, or a meshio mesh ``raw`` read
    from ``path`` whose cells are triangles only."""
    if Path(path).suffix.lower() in SURFACE_SUFFIXES:
        return True
    kinds = {c.type for c in raw.cells} if raw is not None else set()
    return bool(kinds) and kinds <= {"triangle"}


def _read_any(path: Path):
    """The surface in ``path`` as meshio reads it or, where meshio cannot, as trimesh does
    (as a meshio mesh)."""
    try:
        return read_mesh_file(path)
    except MeshError as first:
        try:
            import trimesh  # here: the 'surface' extra, optional
        except ImportError:
            raise first from None
        try:
            t = trimesh.load(path, force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types on a bad file
            raise MeshError(f"{path}: cannot read the surface (meshio: {str(first).split(': ', 1)[-1]}; trimesh: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None

        if not len(getattr(t, "faces", ())):
            raise MeshError(f"{path}: no triangles to tetrahedralize")
        return meshio.Mesh(np.asarray(t.vertices, float), [("triangle", np.asarray(t.faces, np.int64))])


def read_surface(path, raw=None) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """``(V, F)`` of a triangle surface file (``raw``: its meshio mesh, if already read),
    coincident points welded and degenerate triangles dropped, and notes of what it is where
    it is not a closed manifold (open, non-manifold, intersecting itself, in several pieces):
    fTetWild's winding number fills such surfaces, and the notes say so."""
    path = Path(path)
    m = raw if raw is not None else _read_any(path)
    tris = [c.data for c in m.cells if c.type == "triangle"]
    quads = [c.data for c in m.cells if c.type == "quad"]
    if quads:  # split quads: many .obj files have some
        tris += [q[:, [0, 1, 2]] for q in quads] + [q[:, [0, 2, 3]] for q in quads]
    if not tris:
        kinds = ", ".join(sorted({c.type for c in m.cells})) or "none"
        raise MeshError(f"{path}: no triangles to tetrahedralize (found: {kinds})")
    V = np.asarray(m.points, float)[:, :3]
    F = np.concatenate(tris).astype(np.int64)
    if not np.isfinite(V).all():
        raise MeshError(f"{path}: non-finite coordinates")
    # weld coincident points (STL repeats every corner), then drop degenerate triangles
    _, first, inv = np.unique(np.round(V, 12), axis=0, return_index=True, return_inverse=True)
    F = first[inv.ravel()][F]
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 2] != F[:, 0])]
    if len(F) == 0:
        raise MeshError(f"{path}: every triangle is degenerate: no surface to tetrahedralize")
    used = np.unique(F)
    remap = np.full(len(V), -1)
    remap[used] = np.arange(len(used))
    V, F = V[used], remap[F]
    notes = []
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, count = np.unique(E, axis=0, return_counts=True)
    if (count == 1).any():
        notes.append(f"the surface is open ({int((count == 1).sum())} edges on one triangle only): its holes are filled by winding number")
    if (count > 2).any():
        notes.append(f"the surface is not manifold ({int((count > 2).sum())} edges on more than two triangles)")
    pieces = _pieces(F, len(V))
    if pieces > 1:
        notes.append(f"the surface is in {pieces} pieces")
    crossing = len(crossing_triangles(V, F))
    if crossing:
        notes.append(f"the surface intersects itself ({crossing} pairs of triangles cross): what it encloses is filled by winding number")
    return V, F, notes


def _components(a: np.ndarray, b: np.ndarray, n: int) -> tuple[int, np.ndarray]:
    """Connected components of the graph on ``n`` nodes with edges ``a[k]-b[k]``: how many,
    and each node's."""

    count, comp = connected_components(sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)), directed=False)
    return int(count), comp


def _pieces(F: np.ndarray, n: int) -> int:
    """Connected pieces of the triangles ``F`` (through shared vertices)."""
    return _components(np.concatenate([F[:, 0], F[:, 1]]), np.concatenate([F[:, 1], F[:, 2]]), n)[0]


def _largest_face_connected(T: np.ndarray) -> np.ndarray:
    """The tets of ``T`` in its largest component, tets joined through shared faces."""

    key = np.sort(T[:, TET_FACES].reshape(-1, 3), axis=1)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    tet = np.repeat(np.arange(len(T)), 4)
    order = np.argsort(inv, kind="stable")
    same = inv[order][1:] == inv[order][:-1]
    a, b = tet[order][:-1][same], tet[order][1:][same]
    _, comp = _components(a, b, len(T))
    return T[comp == np.argmax(np.bincount(comp))]


def clean_tets(T: np.ndarray, rounds: int = 10) -> tuple[np.ndarray, int]:
    """``T`` made a manifold solid: the largest face-connected piece, without the few tets at
    pinches (where two parts of the surface touch at an edge or a point, as fTetWild's output
    can at thin parts). Returns the tets and how many were removed."""

    n0 = len(T)
    T = _largest_face_connected(T)
    for _ in range(rounds):
        faces, edges, verts = _non_manifold(T)
        if faces == 0 and len(edges) == 0 and len(verts) == 0:
            break
        bad = np.zeros(int(T.max()) + 1, bool)
        bad[edges.ravel()] = True
        bad[verts] = True
        # the tets at a pinch: those with two or more pinch vertices, else those with one
        hits = bad[T].sum(axis=1)
        drop = hits >= 2 if (hits >= 2).any() else hits >= 1
        T = _largest_face_connected(T[~drop])
    return T, n0 - len(T)


def _tetwild():
    try:
        from pytetwild import pytetwild  # here: the 'surface' extra, optional
    except ImportError:
        raise MeshError(f'surface meshes need fTetWild: pip install "sketchex[surface]" (installs {TETWILD_PIN})') from None
    return pytetwild


THREADS = 0  # fTetWild's threads: all cores (the result is cached by content, so that it differs from run to run with threads does not matter)
# fTetWild's envelope (how far its surface may stray from the input, over the bounding-box
# diagonal) and the quality its optimisation stops at, chosen by measurement on 2 cores
# (docs/experiments.md, Surface meshes): a 13,334-triangle surface took 193 s at fTetWild's
# defaults (1e-3, 10), 121 s at (2e-3, 20), 36 s at (5e-3, 20)
ENVELOPE = 5e-3
STOP_ENERGY = 20.0


# fTetWild's stages, as its log tells them (:class:`_TetwildLog`)
TETWILD_STAGES = ("simplifying the surface", "meshing its box (Delaunay)", "inserting the surface", "optimising the tets", "keeping the inside (winding number)")


class _TetwildLog:
    """fTetWild's log, line by line, as progress: the stage (:data:`TETWILD_STAGES`) it is in,
    a line for ``say`` at the end of each optimisation pass but the last (its largest tet
    energy, which fTetWild drives under :data:`STOP_ENERGY`), and one when the optimisation is
    done (how many passes, the energy; there may be none). A line it does not know changes nothing, so
    another fTetWild version's log at worst shows less."""

    MARKS = ((1, re.compile(r"^Starting tetrahedralization")), (2, re.compile(r"^Tetrahedralization performed")), (3, re.compile(r"^initializing")),
             (4, re.compile(r"^Tetrahedralization completed")))

    def __init__(self, name: str, say, progress, clock=time.perf_counter):
        self.task = f"tetrahedralizing {name}"
        self.say, self.progress, self.clock = say, progress, clock
        self.t0 = clock()
        self.stage, self.starts, self.passes, self.energy = 0, 0, 0, None
        self.tail: list[str] = []  # the last lines, for an error
        progress(self.task, 0, len(TETWILD_STAGES))

    def feed(self, line: str) -> None:
        line = line.strip()
        self.tail = (self.tail + [line])[-8:]
        if line.startswith("Starting tetrahedralization"):  # the wrapper's first line, then fTetWild's Delaunay
            self.starts += 1
            if self.starts < 2:
                return
        for stage, mark in self.MARKS:
            if mark.match(line) and stage > self.stage:
                if stage == 4:
                    self._optimised()
                self.stage = stage
                self.progress(self.task, stage, len(TETWILD_STAGES))
        m = re.match(r"^/+ pass (\d+) /+$", line)
        if m and self.stage >= 3:
            self._pass_done()
            self.passes = int(m.group(1)) + 1
        m = re.match(r"^max_energy = ([0-9.eE+-]+|inf|nan)$", line)
        if m:
            self.energy = float(m.group(1))

    def _pass_done(self) -> None:
        if self.passes and self.energy is not None:
            self.say(f"  fTetWild pass {self.passes}: largest tet energy {self.energy:,.1f} (it stops under {STOP_ENERGY:g}), {self.clock() - self.t0:.0f} s")

    def _optimised(self) -> None:
        if self.energy is not None:
            n = f"{self.passes} pass" + ("" if self.passes == 1 else "es")
            self.say(f"  fTetWild optimised in {n}: largest tet energy {self.energy:,.1f} (it stops under {STOP_ENERGY:g}), {self.clock() - self.t0:.0f} s")


def _run_tetwild(path: Path, V: np.ndarray, F: np.ndarray, edge: float, say, progress) -> tuple[np.ndarray, np.ndarray]:
    """fTetWild on ``(V, F)``, in a process of its own (:func:`_worker`) whose log is read as it
    goes (:class:`_TetwildLog`); in a scratch folder, as fTetWild writes
    ``__tracked_surface.stl`` where it runs."""
    log = _TetwildLog(path.name, say, progress)
    with tempfile.TemporaryDirectory() as work:
        np.savez(Path(work) / "surface.npz", V=V.astype(np.float64), F=F.astype(np.int32))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1])] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
        cmd = [sys.executable, "-m", "sketchex.mesh.tetra", work, repr(edge), repr(ENVELOPE), repr(STOP_ENERGY), str(THREADS)]
        with subprocess.Popen(cmd, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, errors="replace") as proc:
            try:
                for line in proc.stdout:
                    log.feed(line)
            except BaseException:  # interrupted: fTetWild stops too
                proc.kill()
                raise
        if proc.returncode != 0:
            raise MeshError(f"{path}: fTetWild failed (exit {proc.returncode}): {' / '.join(log.tail[-3:])}")
        with np.load(Path(work) / "tets.npz") as out:
            return out["V"], out["T"]


def _worker(work: str, edge: str, envelope: str, stop: str, threads: str) -> None:
    """The fTetWild process (:func:`_run_tetwild`): the surface from ``work``, its tets into it;
    the C library's output line-buffered so that the log arrives as it is written."""
    try:
        import ctypes  # here: only where a thread count must be set

        libc = ctypes.CDLL(None)
        libc.setvbuf(ctypes.c_void_p.in_dll(libc, "stdout"), None, 1, 0)  # _IOLBF (glibc); elsewhere the log arrives in blocks
    except (OSError, ValueError, AttributeError):
        pass
    tw = _tetwild()
    d = np.load(Path(work) / "surface.npz")
    Vt, Tt = tw.tetrahedralize(d["V"], d["F"], edge_length_fac=float(edge), epsilon=float(envelope), stop_energy=float(stop), quiet=False, num_threads=int(threads))
    np.savez(Path(work) / "tets.npz", V=np.asarray(Vt, float), T=np.asarray(Tt, np.int64))


def tetrahedralize(path, edge_length: float | None = None, cache: Path | None = None, raw=None, say: Callable[[str], None] | None = None,
                   progress: Callable[[str, int, int], None] | None = None) -> tuple[TetMesh, Tetrahedralized]:
    """The tet mesh of the surface in ``path`` (cached); ``edge_length``: the ideal edge length
    over the bounding-box diagonal (default 0.05); ``raw``: the file's meshio mesh, if already
    read; ``say`` is told what is being done (meshing takes seconds to minutes), each of
    fTetWild's optimisation passes and how long it took; ``progress`` (task, done, total) its
    stages (:data:`TETWILD_STAGES`). A cache hit is those bytes meshed before: it is loaded as
    it is, without reading the surface again."""
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"{path}: mesh file not found")
    edge = DEFAULT_EDGE_LENGTH if edge_length is None else float(edge_length)

    try:
        tw_version = version("pytetwild")
    except PackageNotFoundError:
        tw_version = None
    if tw_version is None:
        _tetwild()  # says which extra to install
    h = hashlib.sha256()
    h.update(path.read_bytes())
    h.update(f"edge={edge!r};envelope={ENVELOPE!r};stop={STOP_ENERGY!r};pytetwild={tw_version};filter=winding".encode())
    folder = Path(cache) if cache is not None else cache_dir()
    hit = folder / f"{h.hexdigest()[:32]}.vtu"
    t = time.perf_counter()
    if hit.exists():
        side = hit.with_suffix(".json")
        info = json.loads(side.read_text()) if side.exists() else {}
        m = load_mesh(hit, source=str(path))
        return m, Tetrahedralized(str(path), edge, True, time.perf_counter() - t, str(hit), info.get("surface_triangles"), info.get("removed_tets"), tuple(info.get("notes", ())))
    V, F, notes = read_surface(path, raw)
    _tetwild()  # here, before the process starts: a missing fTetWild is a line naming the extra
    say = say or (lambda line: None)
    say(f"tetrahedralizing {path.name} ({len(F):,} triangles, edge length {edge:g} of the diagonal) with fTetWild, on every core; cached afterwards")
    Vt, Tt = _run_tetwild(path, V, F, edge, say, progress or (lambda *a: None))
    Vt, Tt = np.asarray(Vt, float), np.asarray(Tt, np.int64)
    ext = V.max(0) - V.min(0)
    if len(Tt) == 0:
        raise MeshError(f"{path}: the surface encloses no volume (fTetWild kept no tets inside it)")
    Tt, removed = clean_tets(Tt)
    used = np.unique(Tt)
    remap = np.full(len(Vt), -1)
    remap[used] = np.arange(len(used))
    m = make_mesh(Vt[used], remap[Tt], source=str(path))
    if m.volumes.sum() <= 1e-6 * float(np.prod(np.maximum(ext, 1e-12 * ext.max()))):
        raise MeshError(f"{path}: the surface encloses no volume (its tets fill {m.volumes.sum():.3g}, its box {float(np.prod(ext)):.3g})")
    if removed:
        notes.append(f"{removed:,} of fTetWild's {removed + len(Tt):,} tets removed: the largest solid is kept (other pieces, and pinches where two parts touch)")
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".vtu", dir=folder)
    os.close(fd)
    save_mesh(tmp, m.V, m.T)
    hit.with_suffix(".json").write_text(json.dumps({"source": str(path), "edge_length": edge, "removed_tets": removed, "surface_triangles": len(F), "notes": notes}))
    os.replace(tmp, hit)  # atomic: a half-written file is never a hit
    took = time.perf_counter() - t
    say(f"tetrahedralized into {m.n:,} vertices and {m.m:,} tets in {took:.1f} s")
    return m, Tetrahedralized(str(path), edge, False, took, str(hit), len(F), removed, tuple(notes))


if __name__ == "__main__":
    _worker(*sys.argv[1:6])
