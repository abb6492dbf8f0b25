"""The benchmark runs and writes its figures (timings are printed, never asserted)."""

import json

import numpy as np
from test_cli import sx


def test_bench_quick_writes_tables_plots_and_recording(tmp_path):
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "benchmarks.md").write_text("# old\n\nold tables\n\n## Measured by hand\n\n| a | b |\n")  # a hand-measured section is kept
    r = sx("bench", "--quick", "--out", tmp_path / "b", "--docs", tmp_path / "docs" / "benchmarks.md")
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "docs" / "benchmarks.md").read_text()  # the documentation page: the same tables, the plots beside it
    assert page.startswith("# Benchmarks") and (tmp_path / "b" / "bench.md").read_text().strip() in page
    assert "](bench_material.png)" in page and (tmp_path / "docs" / "bench_material.png").stat().st_size > 0
    assert "old tables" not in page and page.endswith("## Measured by hand\n\n| a | b |\n")
    for f in ("bench.csv", "bench.json", "bench.md", "bench_examples.png", "bench_simulation.png", "bench_speed.png", "bench_koyama.png", "bench.rrd"):
        assert (tmp_path / "b" / f).stat().st_size > 0, f
    rows = json.loads((tmp_path / "b" / "bench.json").read_text())
    knobs = {(r["section"], r["knob"]) for r in rows}
    assert {("examples", "resolution"), ("examples", "baseline"), ("examples", "growth"), ("examples", "spring_tol"), ("examples", "arap_iterations"),
            ("simulation", "speed"), ("simulation", "growth"), ("simulation", "growth_examples"), ("simulation", "peer"), ("simulation", "baseline"), ("simulation", "dt"), ("simulation", "part"), ("simulation", "polar"), ("simulation", "koyama"),
            ("cache", "views"), ("cache", "sweep")} <= knobs
    # accuracy figures are measured, and the default method keeps its structure on every resolution
    for row in rows:
        if row["knob"] == "resolution" and row["method"] == "improved":
            assert row["iou"] > 0.99 and row["inverted_tets"] == 0
    dt = sorted((r["dt"], r["trajectory_error"]) for r in rows if r["knob"] == "dt")
    assert dt[0][1] < dt[-1][1]  # a smaller step is closer to the reference run
    # Koyama's demo runs from analytic examples on a fresh clone (and beside his files when present)
    demo = {r["case"]: r for r in rows if r["knob"] == "koyama"}
    assert "analytic examples, project's box" in demo
    for r in demo.values():
        W = np.asarray(r["series"]["weights"])
        np.testing.assert_allclose(W.sum(1), 1.0, atol=1e-9)
        assert W.shape[1] == 5 and np.isfinite(r["series"]["kinetic"]).all()
    polar = next(r for r in rows if r["knob"] == "polar" and r["variant"] == "compiled")
    assert polar["difference_to_numpy"] < 1e-9
    # the tables, from the same rows: every measured speed is in them
    md = (tmp_path / "b" / "bench.md").read_text()
    for r in rows:
        if r["knob"] == "speed":
            assert f"{r['steps_per_second']:,.0f}" in md
    material = [r for r in rows if r["section"] == "material" and r["knob"] == "drop"]
    assert material and all(f"{100 * r['error']:.2f}%" in md for r in material)  # the drops' table
    assert {r["variant"] for r in rows if r["section"] == "material" and r["knob"] == "speed"} == {"fem", "shape_matching"}  # the new solver beside the classic
    assert (tmp_path / "b" / "bench_material.png").stat().st_size > 0
    compiled_parts = [r["setting"] for r in rows if r["knob"] == "part" and r["variant"] == "compiled"]
    from sketchex.sim._step_kernels import PARTS

    assert len(compiled_parts) == len(PARTS) and all(f"| {p} |" in md for p in compiled_parts)
