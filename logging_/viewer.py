"""Opening a recording in the real Rerun viewer: native window, web viewer, or a headless
screenshot rendered in software (Mesa's lavapipe Vulkan driver)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sketchex.experiment.run_folder import recording_path

LAVAPIPE = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")


class ViewerError(RuntimeError):
    """The viewer cannot be started here, with a one-line reason."""


def _env() -> dict:
    env = dict(os.environ)
    bindir = str(Path(sys.executable).parent)  # the venv's `rerun` binary
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    env.setdefault("RUST_LOG", "error")  # the viewer's info logs are noise here
    if not env.get("XDG_RUNTIME_DIR"):
        d = Path(tempfile.gettempdir()) / f"sketchex-xdg-{os.getuid()}"
        d.mkdir(mode=0o700, exist_ok=True)
        env["XDG_RUNTIME_DIR"] = str(d)
    return env


def _rerun() -> str:
    exe = shutil.which("rerun", path=_env()["PATH"])
    if exe is None:
        raise ViewerError("the `rerun` viewer binary is not installed (pip install rerun-sdk)")
    return exe


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _quiet_analytics() -> None:
    subprocess.run([_rerun(), "analytics", "disable"], capture_output=True, env=_env(), timeout=30)


def resolve(target) -> Path:
    """A run folder or an .rrd file -> the recording's path."""
    p = Path(target)
    if p.is_dir():
        p = recording_path(p)
    if not p.is_file():
        raise ViewerError(f"{p}: no recording found (run `sketchex run` first, with recording on)")
    return p


def _call(cmd: list[str], env: dict) -> int:
    """Run the viewer and wait; if we are stopped (Ctrl+C or SIGTERM) the viewer stops too."""
    proc = subprocess.Popen(cmd, env=env, start_new_session=True)  # its own group: the wrapper's child too

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        return proc.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)
        try:
            os.killpg(proc.pid, signal.SIGTERM)  # `rerun` is a wrapper that starts the real viewer
            proc.wait(timeout=10)
        except ProcessLookupError:
            pass
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def open_native(path: Path) -> int:
    _quiet_analytics()
    return _call([_rerun(), str(path)], _env())


def serve_web(path: Path, port: int = 9090) -> int:
    _quiet_analytics()
    print(f"web viewer: http://127.0.0.1:{port} (Ctrl+C to stop)", flush=True)
    return _call([_rerun(), str(path), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(port), "--port", str(_free_port())], _env())


ICD_DIRS = (Path("/usr/share/vulkan/icd.d"), Path("/etc/vulkan/icd.d"))


def vulkan_available() -> bool:
    """Whether the headless viewer can render here: the Vulkan loader (libvulkan) and a driver
    (an ICD file, e.g. Mesa's lavapipe from mesa-vulkan-drivers, or ``VK_ICD_FILENAMES``)."""
    import ctypes.util  # here: only where the viewer's libraries are looked for

    if ctypes.util.find_library("vulkan") is None:
        return False
    named = [Path(f) for f in os.environ.get("VK_ICD_FILENAMES", "").split(os.pathsep) if f]
    return any(f.exists() for f in named) or any(d.is_dir() and any(d.glob("*.json")) for d in ICD_DIRS)


def screenshot(path: Path, out: Path, size: str = "1920x1080", frame: int | None = None, timeout: float = 120.0) -> Path:
    """Render the recording's layout with the real viewer, headless, into ``out`` (PNG) of
    exactly ``size`` pixels.

    ``frame`` pauses the ``frame`` timeline there first (default: the last frame). The
    viewer lays the window out at ``size`` logical points and renders at its own scale
    factor (2 headless); the picture is resampled to the pixels asked for.
    """
    env = _env()
    if "VK_ICD_FILENAMES" not in env and LAVAPIPE.exists():
        env["VK_ICD_FILENAMES"] = str(LAVAPIPE)
    _quiet_analytics()
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        w, h = (int(x) for x in size.lower().split("x"))
        if w < 64 or h < 64:
            raise ValueError
    except ValueError:
        raise ViewerError(f"--size {size!r}: give WIDTHxHEIGHT in pixels, at least 64x64") from None
    if frame is None:
        frame = _last_frame(path)
    port = _free_port()
    proc = subprocess.Popen([_rerun(), "--headless", "--window-size", f"{w}x{h}", "--port", str(port), "--hide-welcome-screen"], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    from rerun.experimental import ViewerClient  # here: rerun's SDK takes about a second to import; the viewer itself is a program

    try:
        v = None
        t0 = time.perf_counter()
        while v is None:
            if proc.poll() is not None:
                raise ViewerError(_why(proc.returncode, proc.stderr.read() if proc.stderr else ""))
            try:
                v = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
            except Exception:  # not listening yet
                if time.perf_counter() - t0 > timeout:
                    raise ViewerError("the headless viewer did not start; on Linux without a GPU install mesa-vulkan-drivers") from None
                time.sleep(0.3)
        try:
            v.open(str(Path(path).resolve()))
            time.sleep(1.0)  # let the file load before moving the time cursor
            if frame is not None:
                v.set_time("frame", sequence=int(frame), play_state="paused")
                time.sleep(1.0)
            v.save_screenshot(str(out))
        except ConnectionError as exc:  # the viewer quit: usually no Vulkan driver to render with
            try:
                code = proc.wait(timeout=3)
            except subprocess.TimeoutExpired:
                code = None
            why = _why(code, proc.stderr.read() if proc.stderr else "") if code is not None else f"the headless viewer stopped answering ({exc})"
            raise ViewerError(why if "install" in why else f"{why}; on Linux without a GPU install mesa-vulkan-drivers libvulkan1") from None
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=10)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    if not out.exists():
        raise ViewerError("the viewer wrote no screenshot")
    from PIL import Image  # here: the 'test' extra, optional

    with Image.open(out) as im:
        if im.size != (w, h):
            im.convert("RGB").resize((w, h), Image.LANCZOS).save(out)
    return out


def _last_frame(path: Path) -> int | None:
    from rerun.chunk import RrdReader  # here: rerun's SDK takes about a second to import; the viewer itself is a program

    last = None
    for ch in RrdReader(str(path)).stream().to_chunks():
        if "frame" in ch.timeline_names:
            col = ch.to_record_batch().column("frame").to_pylist()
            m = max(col)
            last = m if last is None else max(last, m)
    return last


def _why(code: int, stderr: str) -> str:
    if code == 102 or "render context" in (stderr or ""):
        return "no Vulkan driver for the headless viewer (install mesa-vulkan-drivers libvulkan1)"
    tail = [ln for ln in (stderr or "").strip().splitlines() if ln.strip()]
    return f"the viewer failed (exit {code}): {tail[-1] if tail else 'no output'}"
