"""The run folder: written whole or not at all, read back typed, and a missing or broken part
is one line naming its file (in the library and through ``sketchex export`` / ``view``)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sketchex.cli import app
from sketchex.example.results import CombineRound, ExampleStats, RepairStats, RoundStats, Stage, ViewFit
from sketchex.experiment import run_folder as rf
from sketchex.experiment.run_folder import (
    MeshFigures,
    MultiViewFigures,
    RunFolderError,
    RunMetrics,
    SimulationFigures,
    SimulationFrames,
    StrokeFigures,
    ViewFigures,
    read_run,
    write_run,
)
from sketchex.mesh import box
from sketchex.mesh.tetra import Tetrahedralized
from sketchex.sim.results import EarlyStop, SimStages, SimStats
from sketchex.sim.results import Stage as SimStage

MESH = box(cells=(1, 1, 1))  # 8 vertices, 6 tets


def metrics() -> RunMetrics:
    stats = ExampleStats(method="improved", notes=("a note",), folds=1, iou=0.97, hausdorff_rel=0.01, interior_stage=Stage.REUSED,
                         repair=RepairStats(tets_before=2, tets_after=0, sweeps=1), rounds=(RoundStats(0.96, 0.02, 1, 0), RoundStats(0.97, 0.01, 1, 0, "nudge")))
    sim = SimStats(steps=10, stopped_at_rest=False, frames=3, seconds=0.5, stepping_seconds=0.4, steps_per_second=25.0, setup_seconds=0.1, max_speed=1.5,
                   min_tet_volume_ratio=0.8, floor_penetration=None, floor_contacts=0, weights_clamped=2, speed_capped=0, turns_limited=0, step="compiled",
                   solver="fem", iterations=2.5, iterations_max=4, clusters=0, example_count=2, stages=SimStages(SimStage.RAN, SimStage.SKIPPED, EarlyStop.OFF))
    fit = ViewFit("front", "tri", 0.99, 0.01, 2.0, 0.001, 0, 0.995)
    multi = MultiViewFigures(("tri",), ("front",), 10.0, 0, 0, (), (), {"combine": 0.05}, (CombineRound(0.99, 0, 10.0), CombineRound(None, None, None, "view 'front': x")),
                             {"front": fit}, 1.0, 0.9, 0.9, 0.5, 1.1)
    tet = Tetrahedralized("s.obj", 0.05, False, 1.2, "/c/x.npz", 12, 0, ("closed",))
    return RunMetrics(experiment="t", status="ok", warnings=("w",), failed={}, method="improved", kernel_load_seconds=0.7,
                      mesh=MeshFigures("box", MESH.n, MESH.m, 8, 0, 12, 0, 0.01, None, False, tet),
                      views={"front": ViewFigures(True, ("tri",), ("tri",), {"project": 0.01}, (), 1, 4, outline_points=4), "side": ViewFigures(False, (), ())},
                      strokes={"tri": StrokeFigures("front", "miss", {"fit": Stage.RAN, "contours": Stage.REUSED}, {"total": 0.2}, stats)},
                      examples={"both": multi}, simulation=SimulationFigures(("tri", "both"), sim))


def frames() -> SimulationFrames:
    rng = np.random.default_rng(0)
    return SimulationFrames(np.arange(3) * 0.1, MESH.V + rng.normal(0, 0.01, (3, MESH.n, 3)), rng.random((3, 3)), rng.random(3), rng.random(3), rng.random(3),
                            ("rest", "tri", "both"))


def write(out, force=False):
    with write_run(out, force) as w:
        (w.path / rf.CONFIG).write_text(json.dumps({"name": "t", "strokes": []}))
        w.mesh(MESH.V, MESH.T)
        w.example("tri", MESH.V * 1.1, MESH.T)
        w.simulation(frames())
        w.metrics(metrics())
    return out


def test_metrics_round_trip_through_their_own_serialisation():
    m = metrics()
    d = json.loads(json.dumps(m.as_dict()))
    assert list(d)[0] == "schema_version" and d["schema_version"] == rf.SCHEMA_VERSION == 1
    assert RunMetrics.from_dict(d) == m
    assert d["strokes"]["tri"]["iou"] == 0.97 and d["strokes"]["tri"]["stages"]["contours"] == "reused" and d["strokes"]["tri"]["repair"]["tets_before"] == 2
    assert d["simulation"]["examples"] == ["tri", "both"] and d["simulation"]["stages"]["collisions"] == "skipped" and d["simulation"]["solver"] == "fem"
    assert d["views"]["side"] == {"prepared": False, "strokes": [], "strokes_generated": []}  # an unprepared view has no figures
    assert d["examples"]["both"]["rounds"] == [{"min_iou": 0.99, "inverted_tets": 0, "outline_weight": 10.0},
                                               {"min_iou": None, "inverted_tets": None, "outline_weight": None, "stopped": "view 'front': x"}]
    assert rf.plain({"x": float("nan"), "y": np.float32(2), "z": np.int64(3), "b": np.bool_(True)}) == {"x": None, "y": 2.0, "z": 3, "b": True}


def test_written_run_reads_back_typed(tmp_path):
    run = read_run(write(tmp_path / "run"))
    assert run.metrics == metrics()
    assert run.config["name"] == "t"
    np.testing.assert_array_equal(run.mesh.T, MESH.T)
    assert list(run.examples) == ["tri"]
    np.testing.assert_allclose(run.examples["tri"].V, MESH.V * 1.1)
    f, g = run.simulation, frames()
    assert f.examples == g.examples
    for k in rf.FRAME_ARRAYS:
        np.testing.assert_array_equal(getattr(f, k), getattr(g, k))
    assert run.recording is None and rf.recording_path(run.path) == tmp_path / "run" / rf.RECORDING
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no temporary folder left


def test_an_existing_run_is_replaced_only_with_force(tmp_path):
    out = write(tmp_path / "run")
    before = (out / rf.METRICS).read_text()
    with pytest.raises(RunFolderError, match="exists .*--force"):
        write(out)
    assert (out / rf.METRICS).read_text() == before
    with write_run(out, force=True) as w:
        (w.path / rf.METRICS).write_text("{}")
    assert (out / rf.METRICS).read_text() == "{}" and not (out / rf.MESH).exists()  # replaced whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_failed_write_leaves_nothing(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        with write_run(out) as w:
            w.mesh(MESH.V, MESH.T)
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
    write(out)
    with pytest.raises(RuntimeError):
        with write_run(out, force=True) as w:
            raise RuntimeError("half way")
    assert read_run(out).metrics == metrics()  # the old run, as it was
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def one_line(exc, *needles):
    msg = str(exc.value)
    assert "\n" not in msg
    for n in needles:
        assert n in msg, msg


@pytest.mark.parametrize("text, words", [("{not json", "not readable JSON"), ('{"schema_version": 1, "experiment": "t"}', "no 'status'"),
                                          ('{"experiment": "t"}', "no schema_version"), ('{"schema_version": 99}', "schema_version 99"), ("[1]", "a table")])
def test_broken_metrics_is_one_line_naming_the_file(tmp_path, text, words):
    out = write(tmp_path / "run")
    (out / rf.METRICS).write_text(text)
    with pytest.raises(RunFolderError) as exc:
        _ = read_run(out).metrics
    one_line(exc, str(out / rf.METRICS), words)


def test_missing_metrics_or_folder_is_one_line(tmp_path):
    out = write(tmp_path / "run")
    (out / rf.METRICS).unlink()
    for where in (out, tmp_path / "nowhere"):
        with pytest.raises(RunFolderError) as exc:
            read_run(where)
        one_line(exc, str(where), "not a run folder")


def test_broken_simulation_is_one_line_naming_the_file(tmp_path):
    out = write(tmp_path / "run")
    f = out / rf.SIMULATION
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    with pytest.raises(RunFolderError) as exc:
        _ = read_run(out).simulation
    one_line(exc, str(f), "cannot be read")
    np.savez(f, times=np.zeros(2))
    with pytest.raises(RunFolderError) as exc:
        _ = read_run(out).simulation
    one_line(exc, str(f), "no array 'positions'")


def cli_one_line(args, *needles):
    r = CliRunner().invoke(app, [str(a) for a in args])
    assert r.exit_code == 1 and "Traceback" not in r.output, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]


def test_export_and_view_say_a_bad_run_in_one_line(tmp_path):
    out = write(tmp_path / "run")
    cli_one_line(["export", tmp_path, "--format", "pvd"], str(tmp_path), "not a run folder")
    cli_one_line(["view", out, "--screenshot", tmp_path / "s.png"], str(out / rf.RECORDING), "no recording")
    (out / rf.SIMULATION).write_bytes(b"PK\x03\x04 broken")
    cli_one_line(["export", out, "--format", "pvd"], str(out / rf.SIMULATION), "cannot be read")
    (out / rf.SIMULATION).unlink()
    cli_one_line(["export", out, "--format", "gltf"], rf.SIMULATION, "no [simulation]")
    (out / rf.MESH).unlink()
    cli_one_line(["export", out, "--format", "vtu"], str(out / rf.MESH), "not found")
