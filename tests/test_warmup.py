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
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))  # a cache elsewhere: cannot tell, quiet
    assert warmup.cold_kernels() == []


def test_warm_up_says_it_compiles_only_when_it_does(monkeypatch):
    said = []
    monkeypatch.setattr(warmup, "_warm_up", lambda: 42.0)
    monkeypatch.setattr(warmup, "cold_kernels", lambda: ["step_kernels"])
    assert warmup.warm_up(said.append) == 42.0
    assert len(said) == 2 and "compiling the numba kernels (step_kernels)" in said[0] and "first run" in said[0] and said[1] == "kernels compiled in 42 s"
    said.clear()
    monkeypatch.setattr(warmup, "cold_kernels", lambda: [])
    warmup.warm_up(said.append)
    assert said == []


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
