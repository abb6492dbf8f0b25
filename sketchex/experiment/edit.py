"""Writing strokes into an experiment file, keeping everything else of it as it was.

The file is edited with tomlkit (a style-preserving TOML library): comments, key order,
spacing and the other tables stay as they were; only the ``[[strokes]]`` table named is
replaced (or appended, or removed), or the ``[simulation]`` keys given set. The new text is validated as an experiment before it is
written, written to a temporary file beside the file (a symlink's target) and renamed onto
it (atomic), and the previous version is kept as a new ``<file>.<time>.bak`` beside it (the
newest ``BACKUPS`` kept; a backup is always a new file, so a symlink is never written through).
"""

from __future__ import annotations

import glob
import os
import re
import stat
import tempfile
from datetime import datetime, timedelta
from pathlib import Path

import tomlkit
from tomlkit.items import Comment, Whitespace

from .schema import ConfigError, experiment_from_dict


def _points_array(points):
    arr = tomlkit.array()
    for x, y in points:
        arr.append([float(x), float(y)])
    arr.multiline(len(points) > 6)
    return arr


def _trailing_trivia(table) -> list:
    """Pop the comments and blank lines that end ``table`` (they introduce what follows it)."""

    body = table.value.body
    out = []
    while body and body[-1][0] is None and isinstance(body[-1][1], (Comment, Whitespace)):
        out.insert(0, body.pop())
    return out


BACKUPS = 10  # the newest backups of an experiment file kept beside it
_STAMP = re.compile(r"\d{8}-\d{6}-\d{6}")


def backups(path) -> list[Path]:
    """The backups of experiment file ``path``, oldest first: ``<file>.<stamp>.bak`` beside
    the file ``path`` names (after symlinks), regular files only."""
    target = Path(path).resolve()
    n = len(target.name) + 1
    return sorted(p for p in target.parent.glob(glob.escape(target.name) + ".*.bak")
                  if _STAMP.fullmatch(p.name[n:-4]) and not p.is_symlink() and p.is_file())


def _new_backup(target: Path, data: bytes) -> Path:
    """``data`` into a new timestamped backup beside ``target`` (created, never opened: a
    symlink or file of that name is not followed nor overwritten); older ones beyond
    ``BACKUPS`` removed."""
    t = datetime.now()
    while True:
        backup = target.with_name(f"{target.name}.{t:%Y%m%d-%H%M%S-%f}.bak")
        try:
            fd = os.open(backup, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, stat.S_IMODE(os.stat(target).st_mode))
            break
        except FileExistsError:
            t += timedelta(microseconds=1)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    for old in backups(target)[:-BACKUPS]:
        old.unlink()
    return backup


def _replace(path: Path, text: str) -> Path:
    """Validate ``text`` as the experiment ``path``, back the old file up, write the file
    ``path`` names (a symlink's target) atomically; the backup's path."""

    try:
        data = tomlkit.parse(text).unwrap()
    except Exception as exc:  # tomlkit's parse errors
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    experiment_from_dict(data, str(path), path.parent.resolve())  # never write a broken experiment
    target = path.resolve()
    old = target.read_bytes()
    if b"\r\n" in old:  # the file's line endings kept
        text = text.replace("\r\n", "\n").replace("\n", "\r\n")
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, stat.S_IMODE(os.stat(target).st_mode))  # its permissions too
        with os.fdopen(fd, "w", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        backup = _new_backup(target, old)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return backup


def _write(path: Path, doc, tidy_end: bool = False) -> Path:
    """``doc`` into the file (:func:`_replace`). ``tidy_end``: the text ends in one newline
    (what a removed last table left is dropped)."""

    text = tomlkit.dumps(doc)
    if tidy_end:
        text = text.rstrip("\n") + "\n"
    return _replace(path, text)


def restore_backup(path, name: str) -> Path:
    """Experiment file ``path`` as its backup ``name`` (one of :func:`backups`, by file name)
    has it; what it was becomes a backup too (whose path is returned), so a restore is undone
    by restoring that."""
    path = Path(path)
    found = {b.name: b for b in backups(path)}
    if name not in found:
        raise NoSuchBackup(f"{path}: no backup named {name!r} (the newest {BACKUPS} are kept)")
    try:
        text = found[name].read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: backup {name!r} is not text ({exc})") from None
    return _replace(path, text)


def _load(path: Path):
    if not path.is_file():
        raise ConfigError(f"{path}: experiment file not found")
    try:
        doc = tomlkit.parse(path.read_text())
    except Exception as exc:  # tomlkit's parse errors
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    strokes = doc.get("strokes")
    if strokes is not None and not isinstance(strokes, tomlkit.items.AoT):
        raise ConfigError(f"{path}: strokes is written as an inline array; write them as [[strokes]] tables to draw into this file")
    return doc


def _child(parent, key: str, make):
    """``parent[key]`` (a table or an array of tables), appended as ``make()`` if it is not there."""
    child = parent.get(key)
    if child is None:
        child = make()
        parent.append(key, child)
    return child


def _filled(table, values: dict):
    """``table`` with the keys ``values`` set."""
    for k, v in values.items():
        table[k] = v
    return table


def save_stroke(path, name: str, view: str, points) -> Path:
    """Put stroke ``name`` (drawn in ``view``, ``points`` in pixels) into the experiment file
    ``path``: its table replaced if it has one (an svg source becomes these points), appended
    otherwise. Returns the backup's path."""

    path = Path(path)
    doc = _load(path)
    strokes = _child(doc, "strokes", tomlkit.aot)
    fresh = len(strokes) == 0
    for t in strokes:
        if t.get("name") == name:
            for k in ("svg", "element", "spacing_px"):
                if k in t:
                    del t[k]
            t["view"] = view
            t["points"] = _points_array(points)
            break
    else:
        t = tomlkit.table()
        t["name"] = name
        t["view"] = view
        t["points"] = _points_array(points)
        trailing = _trailing_trivia(strokes[-1]) if len(strokes) else []
        t.trivia.indent = "\n" if trailing or fresh else ""  # a blank line before it, as before what followed
        if not trailing:
            t.add(tomlkit.nl())
        for item in trailing:  # what introduced the next table still does
            t.value.body.append(item)
        strokes.append(t)
    return _write(path, doc)


def save_simulation(path, values: dict) -> Path:
    """Set the keys ``values`` of the file's ``[simulation]`` table (made if it has none),
    everything else of it as it was. Returns the backup's path."""

    path = Path(path)
    doc = _load(path)
    _filled(_child(doc, "simulation", tomlkit.table), values)
    return _write(path, doc)


def add_handle(path, handle: dict, defaults: dict | None = None) -> Path:
    """Append ``handle`` (a ``[[simulation.handles]]`` table: a selection and its keyframes)
    to the file's ``[simulation]`` table (made, with ``defaults``, if it has none). Returns
    the backup's path."""

    path = Path(path)
    doc = _load(path)
    table = _child(doc, "simulation", lambda: _filled(tomlkit.table(), defaults or {}))
    _child(table, "handles", tomlkit.aot).append(_filled(tomlkit.table(), handle))
    return _write(path, doc)


class NoSuchStroke(ConfigError):
    """The file has no stroke of that name."""


class NoSuchBackup(ConfigError):
    """The file has no backup of that name."""


def delete_stroke(path, name: str) -> Path:
    """Remove stroke ``name`` from the experiment file ``path``; the backup's path. A stroke the
    simulation names (``examples``, ``start``) is not removed: the name would be read as a file."""

    path = Path(path)
    doc = _load(path)
    strokes = doc.get("strokes")
    names = [t.get("name") for t in strokes] if strokes is not None else []
    if name not in names:
        raise NoSuchStroke(f"{path}: no stroke named {name!r}")
    sim = doc.get("simulation") or {}
    if name in [e for e in (sim.get("examples") or []) if isinstance(e, str)] or sim.get("start") == name:
        raise ConfigError(f"{path}: stroke {name!r} is used by [simulation] (examples or start); take it out there first")
    users = [str(e.get("name")) for e in (doc.get("examples") or []) if name in (e.get("strokes") or [])]
    if users:
        raise ConfigError(f"{path}: stroke {name!r} is used by the multi-view example {users[0]!r} ([[examples]]); take it out there first")
    i = names.index(name)
    trailing = _trailing_trivia(strokes[i]) if i == len(names) - 1 else []
    comments = [it for it in trailing if isinstance(it[1], Comment)]
    del strokes[i]
    tidy = False
    if len(strokes) == 0:
        body = doc.body
        at = next(k for k, (key, _) in enumerate(body) if key is not None and key.key == "strokes")
        tidy = at == len(body) - 1 and not comments  # it ended the file
        del doc["strokes"]
        for j, item in enumerate(comments):  # what introduced the next table still does
            body.insert(at + j, item)
    elif trailing:
        last = strokes[-1]
        kept = [it for it in _trailing_trivia(last) if isinstance(it[1], Comment)]  # its blank lines: the deleted one's
        for item in kept + trailing:  # what introduced the next table still does
            last.value.body.append(item)
    return _write(path, doc, tidy_end=tidy)
