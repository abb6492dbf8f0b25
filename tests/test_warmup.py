"""The kernels' first compile says so (it takes minutes on a new machine); a warm cache is quiet;
a test that needs a missing system package skips, or fails where it must be there."""

from sketchex import warmup


def test_cold_kernels_are_those_without_a_disk_cache(tmp_path, monkeypatch):
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    for name in ("_hot_kernels", "_cold_kernels"):
        (pkg / f"{name}.py").write_text("")
    (pkg / "__pycache__" / "_hot_kernels.f-12.py311.nbi").write_bytes(b"")
    monkeypatch.setattr(warmup, "KERNEL_MODULES", ("pkg._hot_kernels", "pkg._cold_kernels"))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert warmup.cold_kernels() == ["cold_kernels"]
    elsewhere = tmp_path / "elsewhere" / "deep"
    elsewhere.mkdir(parents=True)
    (elsewhere / "_cold_kernels.g-3.py311.nbi").write_bytes(b"")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))  # the cache moved: looked for there
    assert warmup.cold_kernels() == ["hot_kernels"]


def test_warm_up_says_it_compiles_only_when_it_does(monkeypatch):
    """Cold: it says so, compiles the parts in processes of their own (then loads them here),
    and says how long it took; warm: quiet, nothing spawned."""
    said, apart, here = [], [], []
    monkeypatch.setattr(warmup, "_warm_up", lambda: here.append(1) or 0.0)
    monkeypatch.setattr(warmup, "_compile_apart", lambda names: apart.append(names) or True)
    monkeypatch.setattr(warmup.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(warmup, "cold_kernels", lambda: ["step_kernels"])
    warmup.warm_up(said.append)
    assert len(said) == 2 and "compiling the numba kernels (step_kernels)" in said[0] and "first run" in said[0] and said[1].startswith("kernels compiled in ")
    assert apart == [list(warmup.PARTS)] and here == [1]
    said.clear(), apart.clear()
    monkeypatch.setattr(warmup, "cold_kernels", lambda: [])
    warmup.warm_up(said.append)
    assert said == [] and apart == [] and here == [1, 1]


def test_a_missing_system_package_skips_or_fails_as_told(monkeypatch):
    """Without the package a test skips naming it and its apt line; where SKETCHEX_SYSTEM_TESTS
    says the packages must be there (.ci/run), it fails."""
    import pytest
    from conftest import SYSTEM_TESTS, needs_system

    monkeypatch.delenv(SYSTEM_TESTS, raising=False)
    needs_system("a thing", True, "thing")  # present: nothing happens
    with pytest.raises(pytest.skip.Exception, match="apt-get install thing"):
        needs_system("a thing", False, "thing")
    monkeypatch.setenv(SYSTEM_TESTS, "1")
    with pytest.raises(pytest.fail.Exception, match="must be installed"):
        needs_system("a thing", False, "thing")
