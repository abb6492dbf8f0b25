"""Work a scene does not need is skipped, and metrics.json says so."""

import json

from test_cli import BASE, sx, write

TWO = BASE + """
[[strokes]]
name = "box"
view = "front"
points = [[180.0, 180.0], [420.0, 180.0], [420.0, 420.0], [180.0, 420.0]]
"""


def metrics(folder):
    return json.loads((folder / "metrics.json").read_text())


def test_cache_hits_and_only_changed_strokes_regenerate(tmp_path):
    cache = tmp_path / "cache"
    p = write(tmp_path, TWO + "\n[simulation]\nsteps = 50\n")
    a = tmp_path / "a"
    assert sx("run", p, "--no-record", "--cache-dir", cache, "--out", a).returncode == 0
    m = metrics(a)
    assert [m["strokes"][s]["cache"] for s in ("tri", "box")] == ["miss", "miss"]
    st = m["strokes"]
    assert st["tri"]["stages"]["projection"] == "ran" and st["box"]["stages"]["projection"] == "reused"
    assert st["box"]["stages"]["arap_factorization"] == "reused" and st["box"]["stages"]["fit"] == "ran"
    # only simulation parameters change: every example comes from the cache, no view is prepared
    p2 = write(tmp_path, TWO + "\n[simulation]\nsteps = 60\nalpha = 0.3\n", "e2.toml")
    b = tmp_path / "b"
    assert sx("run", p2, "--no-record", "--cache-dir", cache, "--out", b).returncode == 0
    m = metrics(b)
    assert [m["strokes"][s]["cache"] for s in ("tri", "box")] == ["hit", "hit"]
    assert m["strokes"]["tri"]["stages"]["fit"] == "cached"
    assert not m["views"]["front"]["prepared"] and not m["mesh"]["prepared"]
    assert m["simulation"]["steps"] == 60
    # one stroke changes: only it is regenerated
    p3 = write(tmp_path, TWO.replace("[420.0, 420.0], [180.0, 420.0]", "[420.0, 400.0], [180.0, 420.0]"), "e3.toml")
    c = tmp_path / "c"
    assert sx("run", p3, "--no-record", "--cache-dir", cache, "--out", c).returncode == 0
    m = metrics(c)
    assert m["strokes"]["tri"]["cache"] == "hit" and m["strokes"]["box"]["cache"] == "miss"
    assert m["views"]["front"]["strokes_generated"] == ["box"]
    # a pipeline parameter changes: everything regenerates
    p4 = write(tmp_path, TWO + '\n[pipeline]\ncorner_deg = 40.0\n', "e4.toml")
    d = tmp_path / "d"
    assert sx("run", p4, "--no-record", "--cache-dir", cache, "--out", d).returncode == 0
    assert [metrics(d)["strokes"][s]["cache"] for s in ("tri", "box")] == ["miss", "miss"]


def test_no_cache_and_skipped_work(tmp_path):
    p = write(tmp_path, BASE)
    out = tmp_path / "o"
    assert sx("run", p, "--no-record", "--no-cache", "--out", out).returncode == 0
    m = metrics(out)
    assert m["strokes"]["tri"]["cache"] == "off"
    assert m["simulation"] is None  # no [simulation]: no simulation
    # a view nobody draws in is not prepared
    p = write(tmp_path, BASE + '\n[[views]]\nname = "side"\neye = [5.0, 0.0, 0.0]\n', "v.toml")
    out = tmp_path / "v"
    assert sx("run", p, "--no-record", "--no-cache", "--out", out).returncode == 0
    assert metrics(out)["views"]["side"]["prepared"] is False


def test_simulation_skips_weights_without_examples_and_collisions_without_floor(tmp_path):
    p = write(tmp_path, BASE + "\n[simulation]\nsteps = 30\nexamples = []\n")
    out = tmp_path / "o"
    assert sx("run", p, "--no-record", "--out", out).returncode == 0
    st = metrics(out)["simulation"]["stages"]
    assert st["weights"].startswith("skipped") and st["collisions"].startswith("skipped")


def test_interior_solve_skipped_without_interior_vertices(tmp_path):
    # a box of one cell: six tets, every vertex on the surface
    p = write(tmp_path, BASE.replace('primitive = "sphere"\nresolution = 1', 'primitive = "box"\ncells = [1, 1, 1]').replace("eye = [0.0, 0.0, 5.0]", "eye = [2.0, 1.5, 3.0]"))
    out = tmp_path / "o"
    r = sx("run", p, "--no-record", "--out", out)
    assert r.returncode == 0, r.stderr
    st = metrics(out)["strokes"]["tri"]["stages"]
    assert st["interior"] == "skipped" and st["repair"] in ("ran", "skipped")
    p2 = write(tmp_path, p.read_text() + '\n[pipeline]\nmethod = "paper"\n', "paper.toml")
    r = sx("run", p2, "--no-record", "--out", tmp_path / "p2", "--keep-failed")
    st = metrics(tmp_path / "p2")["strokes"]["tri"]["stages"]
    assert st["interior"] == "skipped" and st["interior_factorization"] == "skipped"


def test_stop_at_rest_is_recorded(tmp_path):
    p = write(tmp_path, BASE + "\n[simulation]\nsteps = 3000\ngravity = 0.0\nstop_at_rest = 0.01\n")
    out = tmp_path / "o"
    assert sx("run", p, "--no-record", "--out", out).returncode == 0
    sim = metrics(out)["simulation"]
    assert sim["stopped_at_rest"] and sim["steps"] < 3000 and sim["stages"]["early_stop"] == "stopped at rest"
