"""One source for every setting: the algorithms' parameter dataclasses declare each default,
bound and description once (``setting``); the experiment schema is built from them.

Plain dataclasses, no Pydantic here: the algorithm modules stay free of the schema's
dependencies, and ``sketchex.experiment.schema`` turns these fields into validated ones.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

CONSTRAINTS = ("gt", "ge", "lt", "le")


def setting(default, description: str = "", **bounds):
    """A dataclass field with its ``default``, a ``description`` and bounds (``gt``, ``ge``,
    ``lt``, ``le``) for the schema."""
    unknown = set(bounds) - set(CONSTRAINTS)
    if unknown:
        raise TypeError(f"setting: unknown bounds {sorted(unknown)}")
    return dataclasses.field(default=default, metadata={"description": description, **bounds})


def check_bounds(obj) -> None:
    """Raise ``ValueError`` naming the field if a value of the dataclass ``obj`` is out of its bounds."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        m = f.metadata
        for key, ok in (("gt", v > m.get("gt", -float("inf"))), ("ge", v >= m.get("ge", -float("inf"))), ("lt", v < m.get("lt", float("inf"))), ("le", v <= m.get("le", float("inf")))):
            if key in m and not ok:
                raise ValueError(f"{f.name} must be {'>' if key == 'gt' else '>=' if key == 'ge' else '<' if key == 'lt' else '<='} {m[key]}, got {v}")


def cache_root() -> Path:
    """Where the user's caches live: ``$SKETCHEX_CACHE``, else ``$XDG_CACHE_HOME/sketchex``, else
    ``~/.cache/sketchex`` (examples under ``examples/``, tet meshes under ``tetra/``)."""
    return Path(os.environ.get("SKETCHEX_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "sketchex"))


def plain_mode(path, folder: bool = False) -> None:
    """Give ``path`` (a temporary file or folder, made private by ``tempfile``) the permissions
    a plain new file or folder gets under the process's umask, before it is renamed into place."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, (0o777 if folder else 0o666) & ~umask)
