"""sketchex run --live: the simulation streamed to a Rerun viewer as it runs, read back from a
Rerun server that saves what it receives (``rerun --port N --save FILE``); the run folder is
the one a run without it writes."""

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from rerun.chunk import RrdReader
from test_cli import one_line_error, sx

RERUN = str(Path(sys.executable).parent / "rerun")
PAPER = ROOT / "experiments" / "paper_sphere_triangle.toml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_the_paper_experiment_streams_its_frames_and_writes_the_same_run(tmp_path):
    port = free_port()
    saved = tmp_path / "live.rrd"
    server = subprocess.Popen([RERUN, "--port", str(port), "--save", str(saved)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for _ in range(100):  # until it listens
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        r = sx("run", PAPER, "--out", tmp_path / "live", "--no-record", "--live", f"rerun+http://127.0.0.1:{port}/proxy")
        assert r.returncode == 0, r.stderr
        plain = sx("run", PAPER, "--out", tmp_path / "plain", "--no-record")
        assert plain.returncode == 0, plain.stderr
        time.sleep(1.0)  # the server writes what it received
    finally:
        server.terminate()
        server.wait(timeout=30)
    a, b = np.load(tmp_path / "live" / "simulation.npz"), np.load(tmp_path / "plain" / "simulation.npz")
    assert set(a.keys()) == set(b.keys()) and all(np.array_equal(a[k], b[k]) for k in a.keys())  # the stream does not change the run
    ma, mb = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("live", "plain"))
    assert ma["strokes"].keys() == mb["strokes"].keys() and ma["simulation"]["steps"] == mb["simulation"]["steps"]
    # what the viewer received: the body's surface in every frame, falling, and the weights
    frames = len(a["times"])
    rows, heights, paths = 0, [], set()
    for ch in RrdReader(str(saved)).stream().to_chunks():  # the server, stopped, writes no footer: read as a stream
        paths.add(ch.entity_path)
        if ch.entity_path == "/world/sim/mesh" and not ch.is_static:
            batch = ch.to_record_batch()
            col = batch.column(batch.schema.get_field_index("Mesh3D:vertex_positions"))
            for k in range(batch.num_rows):
                P = np.asarray(col[k].as_py(), float)
                rows += 1
                heights.append(P[:, 1].mean())
    assert rows == frames
    assert heights[-1] < heights[0] - 0.5  # it fell
    assert {"/metrics/weights/rest", "/world/sim/colliders/0_plane"} <= paths


def test_bad_live_targets_are_one_line(tmp_path):
    one_line_error(sx("run", PAPER, "--out", tmp_path / "o", "--live", "somewhere"), "--live: expected viewer, web or a rerun+http:// URL")
    assert not (tmp_path / "o").exists()
    no_sim = tmp_path / "nosim.toml"
    no_sim.write_text(PAPER.read_text().split("[simulation]")[0])
    one_line_error(sx("run", no_sim, "--out", tmp_path / "o", "--live", "web"), "no [simulation] table")
