"""The ``sketchex`` command line (Typer). Thin: parse, call the runner, report.

Each command imports the library it calls when it runs (the imports inside the commands):
``sketchex --help``, ``validate`` and a user's one-line error start in 0.06 s, where the
library at the top (numba, scipy, Rerun, the pipeline) would cost every command 1.4 s."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path
from typing import Optional

import typer

from .experiment.export import formats_help  # the formats' table alone: its writers import what they need when they run

app = typer.Typer(add_completion=False, no_args_is_help=False, help="Sketch a 2D outline over a tet mesh, get a 3D example shape, simulate with it.", pretty_exceptions_enable=False)

DEFAULT_OUT = Path("runs")


def _fail(msg: str, code: int = 1):
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(code)


def _user_errors():
    from .camera import CameraError
    from .example.shared.stroke import StrokeError
    from .experiment.run_folder import RunFolderError
    from .experiment.runner import RunError
    from .experiment.schema import ConfigError
    from .mesh import MeshError

    return (ConfigError, MeshError, CameraError, StrokeError, RunError, RunFolderError)


def _load(path: Optional[Path]):
    from .experiment.schema import PAPER_EXPERIMENT_FILE, load_experiment

    if path is None:
        return load_experiment(PAPER_EXPERIMENT_FILE)
    return load_experiment(path)


class _Bar:
    """A rich progress bar fed by the runner's (task, done, total) callback."""

    def __init__(self):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), transient=True, disable=not sys.stderr.isatty())
        self.tasks = {}

    def __enter__(self):
        self.p.__enter__()
        return self

    def __exit__(self, *a):
        self.p.__exit__(*a)

    def say(self, line: str) -> None:
        """A line about a long first step (compiling the kernels), above the bar."""
        self.p.console.print(line, highlight=False) if not self.p.disable else typer.echo(line, err=True)

    def __call__(self, task: str, done: int, total: int):
        if task not in self.tasks:
            self.tasks[task] = self.p.add_task(task, total=total)
        self.p.update(self.tasks[task], completed=done, total=total)


@app.callback()
def main(verbose: bool = typer.Option(False, "--verbose", "-v", help="log what the library does")):
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")


@app.command()
def run(
    experiment: Optional[Path] = typer.Argument(None, help="experiment TOML; omitted: the paper's experiment (sphere, front view, triangle)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="output folder (default: runs/<experiment name>)"),
    force: bool = typer.Option(False, "--force", help="replace an existing output folder"),
    record: bool = typer.Option(True, "--record/--no-record", help="write recording.rrd (Rerun)"),
    cache: bool = typer.Option(True, "--cache/--no-cache", help="reuse examples cached by content hash (mesh, view, stroke, pipeline)"),
    cache_dir: Optional[Path] = typer.Option(None, "--cache-dir", help="example cache folder (default: $SKETCHEX_CACHE or ~/.cache/sketchex)"),
    keep_failed: bool = typer.Option(False, "--keep-failed", help="write examples that fail their checks (marked failed in metrics.json and a FAILED file) instead of writing nothing; still exits 1"),
    live: Optional[str] = typer.Option(None, "--live", metavar="viewer|web|URL",
                                       help="stream the simulation to a Rerun viewer as it runs: a spawned one (--live viewer), a web viewer on localhost (--live web, served until Ctrl-C), or a rerun+http:// URL; the run folder is written as without it"),
):
    """Generate the examples of an experiment (and its simulation) into a run folder.

    Every example is checked (finite, no inverted tet, no folded triangle, IoU at least
    pipeline.min_iou; an example from several views: IoU in each of them, no inverted tet);
    one that fails ends the run with one line per stroke or example, exit 1.
    """
    from .experiment.cache import ExampleCache
    from .experiment.runner import CheckError
    from .experiment.runner import run as run_experiment

    stream = None
    try:
        exp = _load(experiment)
        out = out or DEFAULT_OUT / exp.name
        if live is not None:
            from logging_.live import LiveStream

            if exp.simulation is None:
                _fail(f"--live: {exp.source} has no [simulation] table to stream")
            if out.exists() and not force:  # before a viewer opens
                _fail(f"{out}: output folder exists (use --force to replace it)")
            try:
                stream = LiveStream(live, exp.name, say=lambda line: typer.echo(line, err=True))  # a target it does not know: ValueError
            except (ValueError, RuntimeError) as exc:
                _fail(str(exc))
        with _Bar() as bar:
            res = run_experiment(exp, out, force=force, progress=bar, record=record, cache=ExampleCache(cache_dir) if cache else None, keep_failed=keep_failed,
                                 say=bar.say, live=stream)
    except CheckError as exc:
        if stream is not None:
            stream.close(wait=False)
        _report_examples(exc.examples, exc.multiview)  # what was made, the failed ones too
        for line in exc.lines:
            typer.echo(f"error: {line}", err=True)
        if exc.kept is not None:
            typer.echo(f"wrote {exc.kept} (failed examples kept for inspection)", err=True)
        else:
            typer.echo("error: nothing written (--keep-failed writes the failed examples for inspection)", err=True)
        raise typer.Exit(1)
    except _user_errors() as exc:
        if stream is not None:
            stream.close(wait=False)
        _fail(str(exc))
    for w in res.metrics.warnings:
        typer.echo(f"warning: {w}", err=True)
    _report_examples(res.examples, res.multiview, res.cached)
    if res.simulation is not None:
        s = res.simulation.stats
        typer.echo(f"simulation: {s.steps} steps ({s.frames} frames) at {s.steps_per_second:.0f} steps/s with {_count(len(res.simulation_examples), 'example')}, "
                   f"max speed {s.max_speed:.2f} m/s, min tet volume ratio {s.min_tet_volume_ratio:.2f}, {s.weights_clamped} weights clamped")
    typer.echo(f"wrote {out}")
    if stream is not None:
        stream.close()  # a web viewer is served until Ctrl-C


def _count(k: int, what: str) -> str:
    return f"{k} {what}" + ("" if k == 1 else "s")


def _report_examples(examples: dict, multiview: dict, cached=frozenset()) -> None:
    """One line per example made: its figures and time (a failed one says FAILED)."""
    for name, ex in examples.items():
        s = ex.stats
        tag = (" (cached)" if name in cached else "") + (" FAILED" if ex.failures else "")
        typer.echo(f"{name}{tag}: IoU {s.iou:.4f}, Hausdorff {100 * s.hausdorff_rel:.2f}% of stroke diagonal, "
                   f"{s.folds} folded triangles, {s.inverted_tets} inverted tets, {1000 * ex.seconds['total']:.1f} ms")
    for name, mv in multiview.items():
        fits = ", ".join(f"{f.view} IoU {f.iou:.4f} Hausdorff {100 * f.hausdorff_rel:.2f}%" for f in mv.fits)
        typer.echo(f"{name} (from {_count(len(mv.views), 'view')}){' FAILED' if mv.failures else ''}: {fits}; {mv.inverted_tets} inverted tets, "
                   f"{_count(mv.combinations, 'combination')}, {1000 * mv.seconds['combine']:.1f} ms to combine")


@app.command()
def validate(experiment: Path = typer.Argument(..., help="experiment TOML to check")):
    """Check an experiment file (schema, views, strokes, mesh) without running it."""
    from .experiment.load import rest_mesh
    from .experiment.runner import preflight

    try:
        exp = _load(experiment)
        rest = rest_mesh(exp, say=lambda line: typer.echo(line, err=True))
        mesh = rest.mesh
        warnings = rest.notes + preflight(exp, mesh)
    except _user_errors() as exc:
        _fail(str(exc))
    for w in warnings:
        typer.echo(f"warning: {w}", err=True)
    multi = f", {_count(len(exp.examples), 'example')} from several views" if exp.examples else ""
    typer.echo(f"{experiment}: ok ({mesh.n} vertices, {mesh.m} tets, {_count(len(exp.views), 'view')}, {_count(len(exp.strokes), 'stroke')}{multi})")


@app.command()
def view(
    target: Path = typer.Argument(..., help="a run folder or a .rrd recording"),
    web: bool = typer.Option(False, "--web", help="serve the web viewer on localhost instead of opening a window"),
    port: int = typer.Option(9090, "--port", help="web viewer port (with --web)"),
    screenshot: Optional[Path] = typer.Option(None, "--screenshot", help="render the real viewer headless into this PNG and exit"),
    frame: Optional[int] = typer.Option(None, "--frame", help="with --screenshot: the simulation frame to show (default: the last)"),
    size: str = typer.Option("1920x1080", "--size", help="with --screenshot: window size WxH"),
):
    """Open a recording in the Rerun viewer (native, --web, or a headless --screenshot)."""
    from logging_.viewer import ViewerError, open_native, resolve, serve_web
    from logging_.viewer import screenshot as shoot

    try:
        path = resolve(target)
        if screenshot is not None:
            typer.echo(f"wrote {shoot(path, screenshot, size=size, frame=frame)}")
            return
        code = serve_web(path, port) if web else open_native(path)
    except (ViewerError, ValueError) as exc:
        _fail(str(exc))
    raise typer.Exit(code)


@app.command()
def draw(
    experiment: Path = typer.Argument(..., help="experiment TOML whose views to draw in; strokes are saved into it"),
    port: int = typer.Option(8765, "--port", min=0, max=65535, help="port on 127.0.0.1 (0: any free one)"),
    no_browser: bool = typer.Option(False, "--no-browser", help="print the address only, do not open a browser"),
):
    """Draw strokes over the experiment's views in a browser page (127.0.0.1 only): each
    stroke's example at once, saved into the experiment file (the previous versions kept as
    <file>.<time>.bak, the newest ten). Ctrl-C stops."""
    import threading
    import time
    import webbrowser

    from .draw.server import DrawServer
    from .draw.session import DrawSession

    say = lambda line: typer.echo(line, err=True)  # noqa: E731
    try:
        session = DrawSession(experiment, say=say, prepare=False)  # the page answers at once; the kernels and the mesh are prepared behind it
        server = DrawServer(session, port)
    except _user_errors() as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"cannot serve on 127.0.0.1:{port} ({exc.strerror or exc}); pick another --port")
    server.start()
    typer.echo(f"drawing {experiment} at {server.url} (Ctrl-C stops)")

    bad_input = threading.Event()

    def prepare():
        t = time.perf_counter()
        try:
            session.prepare()
        except _user_errors() as exc:  # a surface file that cannot be meshed: the user's to fix, one line and exit 1
            say(f"error: {exc}")
            bad_input.set()
            return
        except Exception as exc:  # the page and every request say so; the server keeps answering
            say(f"error: {session.failed or exc}")
            return
        say(f"ready to draw ({time.perf_counter() - t:.1f} s)")

    threading.Thread(target=prepare, daemon=True).start()
    if not no_browser:
        webbrowser.open(server.url)
    try:
        while not bad_input.wait(timeout=1.0):  # a timeout, so that Ctrl-C is seen
            pass
        server.stop()
        raise typer.Exit(1)
    except KeyboardInterrupt:
        server.stop()


@app.command()
def snapshot(
    experiment: Path = typer.Argument(..., help="experiment TOML"),
    view_name: str = typer.Option(..., "--view", help="the view to picture"),
    out: Path = typer.Option(..., "--out", "-o", help="a .png (the picture), or an .svg (the picture as background, the silhouette and the strokes as paths)"),
    force: bool = typer.Option(False, "--force", help="replace an existing file"),
):
    """Write the picture of a view to draw over, at the view's pixel size: PNG, or SVG for a
    drawing program (a path drawn over it is a stroke in the view's pixels: strokes.svg)."""
    import os
    import tempfile

    from .draw.picture import render_png, render_svg
    from .example import pipeline
    from .experiment.load import load_mesh
    from .settings import plain_mode

    if out.suffix.lower() not in (".png", ".svg"):
        _fail(f"{out}: --out must end in .png or .svg")
    if out.is_dir():
        _fail(f"{out} is a folder; --out names the picture file")
    if out.exists() and not force:
        _fail(f"{out} exists (use --force to replace it)")
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        _fail(f"{out}: folder {folder} does not exist")
    try:
        exp = _load(experiment)
        names = [v.name for v in exp.views]
        if view_name not in names:
            _fail(f"{experiment}: no view named {view_name!r} (views: {names})")
        mesh = load_mesh(exp)
        vp = pipeline.prepare_view(mesh, exp.view(view_name).camera(), view_name, exp.pipeline.options())
    except _user_errors() as exc:
        _fail(str(exc))
    except ValueError as exc:
        _fail(f"{experiment}: {exc}")
    strokes = {s.name: s.points for s in exp.strokes if s.view == view_name}
    data = render_png(mesh, vp) if out.suffix.lower() == ".png" else render_svg(mesh, vp, strokes).encode()
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{out.name}.")
    plain_mode(tmp)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, out)
    cam = exp.view(view_name).camera()
    typer.echo(f"wrote {out} ({cam.width} x {cam.height} px, view {view_name!r})")


@app.command()
def export(
    run_dir: Path = typer.Argument(..., help="a run folder (sketchex run's output)"),
    fmt: str = typer.Option("pvd", "--format", "-f", help=formats_help()),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="folder to write (default: RUN/export/FORMAT)"),
    force: bool = typer.Option(False, "--force", help="replace an existing export"),
):
    """Write a run's simulation and examples in other programs' formats."""
    from .experiment.export import ExportError
    from .experiment.export import export as do_export

    try:
        folder = do_export(run_dir, fmt, out, force)
    except ExportError as exc:
        _fail(str(exc))
    typer.echo(f"wrote {folder}")


@app.command()
def sweep(
    sweep_file: Path = typer.Argument(..., help="sweep TOML: a base experiment and a [grid] or [[points]] of dotted keys"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="sweep folder (default: runs/sweeps/<name>); an existing one is resumed"),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="parallel local processes"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="address of a Dask distributed scheduler to send the points to (needs the [dask] extra)"),
    record: bool = typer.Option(False, "--record/--no-record", help="write a recording per point"),
):
    """Run a base experiment over a grid or list of parameter values; write summary.csv/json/png."""
    from .experiment.sweep import load_sweep, run_sweep, summary_csv

    try:
        sw = load_sweep(sweep_file)
        out = out or DEFAULT_OUT / "sweeps" / sw["name"]
        with _Bar() as bar:
            table = run_sweep(sw, out, jobs=jobs, scheduler=scheduler, record=record, progress=bar)
    except _user_errors() as exc:
        _fail(str(exc))
    except ImportError as exc:
        _fail(f"--scheduler needs dask.distributed (pip install -e '.[dask]'): {exc}")
    ok = sum(r.status == "ok" for r in table)
    typer.echo(f"{ok} of {len(table)} points ok, {sum(bool(r.resumed) for r in table)} resumed; wrote {summary_csv(out)}")
    for r in table:
        if r.status != "ok":
            typer.echo(f"  {r.id}: {r.error}")


@app.command()
def bench(
    out: Path = typer.Option(DEFAULT_OUT / "bench", "--out", "-o", help="folder for bench.csv, bench.json, bench.md (the tables), PNG plots and bench.rrd"),
    quick: bool = typer.Option(False, "--quick", help="about half a minute: smaller meshes, fewer settings, no cold-compile measurement"),
    koyama_box: Path = typer.Option(Path(__file__).resolve().parents[2] / "shared" / "data" / "koyama-box", "--koyama-box", help="folder with Koyama's box (box.ele, box_*.node)"),
    data: Path = typer.Option(Path(__file__).resolve().parents[2] / "shared" / "data", "--data", help="folder with the real meshes (real/cow.vtu, real/fandisk.vtu, spot/spot.vtu); absent: the project's creature only"),
    section: Optional[list[str]] = typer.Option(None, "--section", help="only these sections (repeat): examples, methods, real, volume, multiview, simulation, material, cache"),
    docs: Optional[Path] = typer.Option(None, "--docs", help="also write the tables as this markdown page, the plots beside it (docs/benchmarks.md)"),
    method: Optional[list[str]] = typer.Option(None, "--method", help="the real meshes' section: only these methods (repeat): improved, paper"),
):
    """Measure run time against error (examples, real meshes, simulation, the material, caching) on this machine (a few minutes)."""
    from .example.options import METHOD_NAMES
    from .tools.bench import SECTIONS, run_bench
    from .tools.report import write_bench

    unknown = sorted(set(section or ()) - set(SECTIONS))
    if unknown:
        typer.echo(f"error: --section {unknown[0]!r}: not one of {', '.join(SECTIONS)}", err=True)
        raise typer.Exit(1)
    unknown = sorted(set(method or ()) - set(METHOD_NAMES))
    if unknown:
        typer.echo(f"error: --method {unknown[0]!r}: not one of {', '.join(METHOD_NAMES)}", err=True)
        raise typer.Exit(1)
    rows = run_bench(quick=quick, log=typer.echo, box_dir=koyama_box if koyama_box.exists() else None, data_dir=data if data.exists() else None, sections=tuple(section or SECTIONS),
                     methods=tuple(method or METHOD_NAMES))
    files = write_bench(rows, out)
    if docs is not None:
        from .tools.report import write_docs

        files += write_docs(rows, files, docs)
    try:
        from logging_.bench import record_bench
    except ImportError:  # the recording needs rerun-sdk
        pass
    else:
        record_bench(rows, out / "bench.rrd")
        files.append(out / "bench.rrd")
    typer.echo("wrote " + ", ".join(str(f) for f in files))


@app.command()
def stress(
    cases: int = typer.Option(200, "--cases", help="random example-generation cases"),
    seed: int = typer.Option(0, "--seed"),
    quick: bool = typer.Option(False, "--quick", help="fewer meshes and shorter simulations (for CI)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="write the counts as JSON here"),
):
    """Random and adversarial inputs: counts of valid, rejected and crashed cases (exit 1 on any crash or broken invariant)."""
    from .tools.stress import run_stress

    report = run_stress(cases=cases, seed=seed, quick=quick, log=typer.echo)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2, default=float))
    parts = ("examples", "multiview", "simulation")
    bad = report["crashes"] + sum(report[k]["invariant_broken"] for k in parts)
    for f in (f for k in parts for f in report[k]["failures"]):
        typer.echo(f"  {f}", err=True)
    raise typer.Exit(1 if bad else 0)


@app.command()
def schema():
    """Print the experiment file's JSON schema (for editor completion)."""
    from .experiment.schema import Experiment

    typer.echo(json.dumps(Experiment.model_json_schema(), indent=2))


if __name__ == "__main__":  # pragma: no cover
    app()
