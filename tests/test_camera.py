import numpy as np
import pytest

from sketchex.camera import Camera, CameraError


def random_camera(rng):
    eye = rng.normal(size=3) * rng.uniform(2, 20)
    target = rng.normal(size=3) * 0.5
    up = rng.normal(size=3)
    if rng.random() < 0.5:
        return Camera(eye=tuple(eye), target=tuple(target), up=tuple(up), fov_y_deg=rng.uniform(5, 150), width=int(rng.integers(50, 2000)), height=int(rng.integers(50, 2000)))
    return Camera(eye=tuple(eye), target=tuple(target), up=tuple(up), projection="orthographic", ortho_height=rng.uniform(0.1, 10), width=int(rng.integers(50, 2000)), height=int(rng.integers(50, 2000)))


def test_round_trip_random_cameras():
    rng = np.random.default_rng(0)
    for _ in range(200):
        cam = random_camera(rng)
        f = np.subtract(cam.target, cam.eye)
        d = np.linalg.norm(f)
        X = np.asarray(cam.target) + rng.normal(size=(50, 3)) * 0.2 * d
        P, depth = cam.project(X)
        np.testing.assert_allclose(cam.unproject(P, depth), X, rtol=0, atol=1e-12 * max(1.0, d) * 10)


def test_pixel_conventions():
    cam = Camera(eye=(0, 0, 5), target=(0, 0, 0), fov_y_deg=90, width=800, height=400)
    P, depth = cam.project(np.array([[0.0, 0, 0], [0, 1, 0], [1, 0, 0], [0, 0, 1]]))
    np.testing.assert_allclose(P[0], [400, 200])  # target at the centre
    assert P[1, 1] < 200  # up in the world is up in the picture: smaller y (origin top-left)
    assert P[2, 0] > 400  # world +x is to the right
    np.testing.assert_allclose(depth, [5, 5, 5, 4])
    # fov 90: a point at height d at depth d sits on the top edge
    P, _ = cam.project(np.array([[0.0, 5, 0]]))
    np.testing.assert_allclose(P[0], [400, 0], atol=1e-12)
    o = Camera(eye=(0, 0, 5), target=(0, 0, 0), projection="orthographic", ortho_height=2, width=400, height=400)
    P, _ = o.project(np.array([[1.0, 1.0, 3.0], [1.0, 1.0, -3.0]]))
    np.testing.assert_allclose(P, [[400, 0], [400, 0]])  # no perspective: depth does not matter


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(eye=(0, 0, 0), target=(0, 0, 0)), "coincide"),
        (dict(eye=(0, 5, 0), target=(0, 0, 0), up=(0, 1, 0)), "parallel"),
        (dict(eye=(0, 0, 5), fov_y_deg=180), "fov_y_deg"),
        (dict(eye=(0, 0, 5), width=0), "viewport"),
        (dict(eye=(0, 0, 5), projection="orthographic", ortho_height=-1), "ortho_height"),
        (dict(eye=(0, 0, float("nan"))), "finite"),
    ],
)
def test_impossible_cameras(kw, msg):
    kw.setdefault("target", (0, 0, 0))
    with pytest.raises(CameraError, match=msg):
        Camera(**kw)


def test_mesh_behind_the_eye_is_an_error():
    cam = Camera(eye=(0, 0, 0.5), target=(0, 0, 0))
    with pytest.raises(CameraError, match="behind"):
        cam.project(np.array([[0.0, 0, 1.0]]))
