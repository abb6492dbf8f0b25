"""The kernels' first compile says so (it takes minutes on a new machine); a warm cache is quiet;
a test that needs a missing system package skips, or fails where it must be there."""

import pytest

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


STALE_MODULE = """
from typing import NamedTuple
from numba import njit

class {name}(NamedTuple):
    a: float

@njit(cache=True)
def twice(p):
    return 2.0 * p.a

def call():
    return twice({name}(1.5))
"""


def test_a_cache_index_naming_a_class_that_is_gone_is_found_cleared_and_rebuilt(tmp_path, monkeypatch):
    """numba reads a kernel's cache index, which pickles its builds' argument types, before
    it checks the source: after an upgrade that renamed a parameter bundle it raises. That
    error is told from others, the cache removed, and the kernels compiled again."""
    import subprocess
    import sys

    pkg = tmp_path / "stalepkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    run = [sys.executable, "-c", "import stalepkg._k_kernels as k; print(k.call())"]
    env = {**__import__("os").environ, "PYTHONPATH": str(tmp_path)}
    env.pop("NUMBA_CACHE_DIR", None)
    (pkg / "_k_kernels.py").write_text(STALE_MODULE.format(name="Old"))
    assert subprocess.run(run, env=env, capture_output=True, text=True, check=True).stdout.strip() == "3.0"
    (pkg / "_k_kernels.py").write_text(STALE_MODULE.format(name="New"))  # the bundle renamed; the index still names Old
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    import stalepkg._k_kernels as k

    try:
        k.call()
        raised = None
    except Exception as e:  # what numba raises, whatever it is, must be recognised
        raised = e
    assert raised is not None and warmup._stale_cache(raised)
    assert not warmup._stale_cache(AttributeError("not from numba's cache"))
    monkeypatch.setattr(warmup, "KERNEL_MODULES", ("stalepkg._k_kernels",))
    assert warmup.clear_cache() >= 2 and warmup.clear_cache() == 0 and warmup.cold_kernels() == ["k_kernels"]
    assert k.call() == 3.0


CONSTANT_KERNELS = """
from numba import njit

from .consts import C


@njit(cache=True)
def f():
    return C
"""


def test_a_kernel_built_before_a_constant_it_imports_changed_is_found_and_rebuilt(tmp_path):
    """numba checks only a kernel module's own source before it loads a cached build, and a
    constant imported from another module is baked in: changed there, the old value would
    run on. The modules a kernel imports from are stamped when it is built; a stamp that no
    longer matches sends that kernel's cache away."""
    import os
    import subprocess
    import sys

    pkg = tmp_path / "constpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "_c_kernels.py").write_text(CONSTANT_KERNELS)
    (pkg / "consts.py").write_text("C = 1.0\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    env.pop("NUMBA_CACHE_DIR", None)

    def run(code: str) -> str:
        head = "from sketchex import warmup; warmup.KERNEL_MODULES = ('constpkg._c_kernels',); import constpkg._c_kernels as k\n"
        return subprocess.run([sys.executable, "-c", head + code], env=env, capture_output=True, text=True, check=True).stdout.strip()

    assert run("print(k.f()); warmup._write_stamps(); print(warmup.stale_constants())") == "1.0\n[]"
    (pkg / "consts.py").write_text("C = 2.0\n")
    assert run("print(k.f())") == "1.0"  # numba's cache: the old constant (what the stamp is for)
    assert run("print(warmup.stale_constants()); warmup.clear_cache(warmup.stale_constants())") == "['constpkg._c_kernels']"
    assert run("print(k.f()); warmup._write_stamps(); print(warmup.stale_constants())") == "2.0\n[]"


def test_warm_up_rebuilds_a_stale_cache_and_says_so(monkeypatch):
    said, cleared, calls = [], [], []

    def warm():
        calls.append(1)
        if len(calls) == 1:
            raise AttributeError("Can't get attribute 'Stop'")
    monkeypatch.setattr(warmup, "_warm_up", warm)
    monkeypatch.setattr(warmup, "_stale_cache", lambda e: isinstance(e, AttributeError))
    monkeypatch.setattr(warmup, "clear_cache", lambda: cleared.append(1) or 5)
    monkeypatch.setattr(warmup, "_compile_apart", lambda names: None)
    monkeypatch.setattr(warmup, "cold_kernels", lambda: [])
    warmup.warm_up(said.append)
    assert calls == [1, 1] and cleared == [1]
    assert "from another version of sketchex" in said[0] and "removed its 5 files" in said[0] and said[1].startswith("kernels compiled in ")
    monkeypatch.setattr(warmup, "_warm_up", lambda: (_ for _ in ()).throw(ValueError("a real bug")))
    with pytest.raises(ValueError, match="a real bug"):  # not a stale cache: raised
        warmup.warm_up(said.append)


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
