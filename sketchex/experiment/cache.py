"""Examples cached by a content hash of everything they depend on.

The key covers the mesh (vertex and tet bytes), the view's camera, the stroke's points, the
pipeline parameters and the package version, so changing any of them regenerates exactly
the examples it affects, while re-running an experiment or a sweep that changes only
simulation parameters reuses them. Entries are pickled :class:`example.results.Example` objects
(all intermediates included, so a recording can still show every stage).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np

from .. import __version__
from ..settings import cache_root

CACHE_VERSION = "7"  # bump when the pipeline's results change


def default_dir() -> Path:
    return cache_root() / "examples"


def mesh_digest(V: np.ndarray, T: np.ndarray) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(V, np.float64).tobytes())
    h.update(np.ascontiguousarray(T, np.int64).tobytes())
    return h.hexdigest()


def example_key(mesh_hash: str, view: dict, points, pipeline: dict) -> str:
    payload = json.dumps({"v": CACHE_VERSION, "pkg": __version__, "mesh": mesh_hash, "view": view, "points": np.asarray(points, float).tolist(), "pipeline": pipeline}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


class ExampleCache:
    def __init__(self, folder: Path | None = None):
        self.folder = Path(folder) if folder is not None else default_dir()

    def get(self, key: str):
        p = self.folder / f"{key}.pkl"
        if not p.exists():
            return None
        try:
            with open(p, "rb") as f:
                return pickle.load(f)
        except Exception:  # a corrupt or stale entry is a miss, never an error
            return None

    def put(self, key: str, example) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.folder, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            pickle.dump(example, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, self.folder / f"{key}.pkl")  # atomic: parallel sweep points may race
