import math
import os
from pathlib import Path

import numpy as np
import pytest

from sketchex import mesh
from sketchex.camera import Camera
from sketchex.example import pipeline

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"

FRONT = Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), fov_y_deg=40.0, width=600, height=600)
FRONT_ORTHO = Camera(eye=(0.0, 0.0, 5.0), target=(0.0, 0.0, 0.0), projection="orthographic", ortho_height=3.0)
TRIANGLE = [[300.0, 120.0], [470.0, 420.0], [130.0, 420.0]]
SQUARE = [[180.0, 180.0], [420.0, 180.0], [420.0, 420.0], [180.0, 420.0]]


def ellipse(cx=300.0, cy=300.0, rx=150.0, ry=95.0, k=40):
    t = 2 * math.pi * np.arange(k) / k
    return np.column_stack([cx + rx * np.cos(t), cy + ry * np.sin(t)]).tolist()


def circle(r, k=40, cx=300.0, cy=300.0):
    return ellipse(cx, cy, r, r, k)


def example(m, cam, stroke, method="improved", **kw):
    opt = pipeline.Options(method=method, **kw)
    mp = pipeline.prepare_mesh(m, opt)
    vp = pipeline.prepare_view(m, cam, "v", opt)
    return pipeline.make_example(mp, vp, stroke, "s", opt), vp


def pytest_configure(config):
    """The kernels compiled (or loaded) once, before the workers start: on a clean clone they
    are compiled in processes of their own at once, and every worker then loads them."""
    if hasattr(config, "workerinput"):  # a pytest-xdist worker: the controller has done it
        return
    from sketchex.warmup import warm_up

    warm_up(lambda line: print(line, flush=True))


@pytest.fixture(autouse=True, scope="session")
def _private_cache(tmp_path_factory):
    """Tests never read or fill the user's example cache."""
    import os

    os.environ["SKETCHEX_CACHE"] = str(tmp_path_factory.mktemp("cache"))
    yield


@pytest.fixture(scope="session")
def paper_sphere():
    return mesh.sphere(1)


@pytest.fixture(scope="session")
def sphere_1k():
    return mesh.sphere(5)


SYSTEM_TESTS = "SKETCHEX_SYSTEM_TESTS"  # set (to 1) by .ci/run, which installs the system packages: then a missing one fails its tests


def needs_system(what: str, present: bool, apt: str) -> None:
    """Skip a test that needs a system package which is not installed (saying which, and the
    apt line), or fail it where ``SKETCHEX_SYSTEM_TESTS`` says the packages must be there."""
    if present:
        return
    why = f"needs {what}: apt-get install {apt} (.ci/run installs it)"
    if os.environ.get(SYSTEM_TESTS):
        pytest.fail(f"{why}; {SYSTEM_TESTS} is set, so it must be installed")
    pytest.skip(why)


@pytest.fixture(scope="session")
def shared():
    """Peer and real data beside the checkout (CI has it; a user's clone does not)."""
    if not SHARED.exists():
        pytest.skip(f"peer data not beside the checkout ({SHARED} absent)")
    return SHARED


SIDE_ORTHO = Camera(eye=(5.0, 0.0, 0.0), target=(0.0, 0.0, 0.0), projection="orthographic", ortho_height=3.0, width=600, height=600)


def outline_cases():
    """(view name, camera) pairs of the real-mesh acceptance: a front perspective, a side orthographic view."""
    return [("front", FRONT), ("side", SIDE_ORTHO)]
