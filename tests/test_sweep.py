"""Sweeps: a grid or list of points, in parallel, resumable, with failing points reported."""

import json
import signal
import subprocess
import time

import pytest
from conftest import ROOT
from test_cli import EXE, sx

from sketchex.experiment.sweep import apply, load_sweep

POINTS = """
name = "t"
base = "{base}"
[[points]]
"simulation.alpha" = 0.05
[[points]]
"simulation.alpha" = 0.1
[[points]]
"simulation.alpha" = 0.2
[[points]]
"simulation.alpha" = 7.0        # out of range: this point fails
[[points]]
"simulation.alpha" = 0.3
"simulation.beta" = 0.95
[[points]]
"mesh.resolution" = 2
"""


def sweep_file(tmp_path):
    base = tmp_path / "base.toml"
    text = (ROOT / "experiments" / "paper_sphere_triangle.toml").read_text().replace("steps = 1500", "steps = 300")
    base.write_text(text)
    p = tmp_path / "sweep.toml"
    p.write_text(POINTS.format(base="base.toml"))
    return p


def test_apply_dotted_keys():
    d = {"mesh": {"primitive": "sphere"}, "views": [{"name": "a", "fov_y_deg": 40}]}
    out = apply(d, {"mesh.resolution": 3, "views.0.fov_y_deg": 30, "simulation.alpha": 0.1})
    assert out["mesh"]["resolution"] == 3 and out["views"][0]["fov_y_deg"] == 30 and out["simulation"]["alpha"] == 0.1
    assert "resolution" not in d["mesh"]  # the base is not modified


def test_grid_expands(tmp_path):
    p = tmp_path / "g.toml"
    (tmp_path / "b.toml").write_text("x = 1")
    p.write_text('base = "b.toml"\n[grid]\n"a.b" = [1, 2, 3]\n"c" = [true, false]\n')
    assert len(load_sweep(p)["points"]) == 6


def test_parallel_sweep_with_a_failing_point_resumes_after_interruption(tmp_path):
    sw = sweep_file(tmp_path)
    out = tmp_path / "out"
    proc = subprocess.Popen(EXE + ["sweep", str(sw), "--jobs", "2", "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        done = [p for p in (out / "points").glob("*") if (p / "metrics.json").exists()] if (out / "points").exists() else []
        if len(done) >= 2:
            proc.send_signal(signal.SIGINT)  # interrupt mid-sweep
            break
        time.sleep(0.2)
    proc.wait(timeout=120)
    finished_before = {p.name for p in (out / "points").glob("*") if (p / "metrics.json").exists()}
    assert len(finished_before) >= 2
    r = sx("sweep", sw, "--jobs", "2", "--out", out)
    assert r.returncode == 0, r.stderr
    table = json.loads((out / "summary.json").read_text())
    assert len(table) == 6
    failed = [t for t in table if t["status"] == "failed"]
    assert len(failed) == 1 and failed[0]["simulation.alpha"] == 7.0 and "alpha" in failed[0]["error"]
    ok = [t for t in table if t["status"] == "ok"]
    assert len(ok) == 5 and all(t["iou_min"] > 0.95 and t["steps_per_second"] > 0 for t in ok)
    resumed = {t["id"] for t in table if t["resumed"]}
    assert finished_before <= resumed  # finished points were not run again
    assert (out / "summary.csv").read_text().count("\n") == 7
    assert (out / "summary.png").stat().st_size > 1000


def test_sweep_on_a_dask_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    sw = sweep_file(tmp_path)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp://", host="127.0.0.1", dashboard_address=None) as cluster:
        r = sx("sweep", sw, "--out", tmp_path / "d", "--scheduler", cluster.scheduler_address)
    assert r.returncode == 0, r.stderr
    table = json.loads((tmp_path / "d" / "summary.json").read_text())
    assert [t["status"] for t in table].count("ok") == 5


def test_bad_sweep_files(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('base = "nope.toml"\n[grid]\n"a" = [1]\n')
    r = sx("sweep", p, "--out", tmp_path / "o")
    assert r.returncode != 0 and "nope.toml" in r.stderr and "Traceback" not in r.stderr


def test_unreachable_scheduler_is_one_line(tmp_path):
    pytest.importorskip("distributed")
    r = sx("sweep", sweep_file(tmp_path), "--out", tmp_path / "o", "--scheduler", "tcp://127.0.0.1:9")
    assert r.returncode != 0 and "cannot connect" in r.stderr and "Traceback" not in r.stderr
