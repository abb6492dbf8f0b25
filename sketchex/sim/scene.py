"""What a simulation's world holds beyond the body: gravity as a vector, collision planes at
any orientation, pinned vertices and kinematic handles that move chosen vertices along a
keyframed path (the recorded equivalent of dragging with the mouse in Koyama's app).

A :class:`Scene` is plain arrays, read by the compiled step (``_step_kernels``) and by the
numpy reference (``shape_matching.step_reference``) alike:

- ``gravity (3,)``: acceleration;
- planes ``normal (P, 3)`` (unit), ``offset (P,)``: the allowed side is ``normal . x >= offset``,
  with per-plane ``friction`` and ``restitution``;
- ``colliders`` (:class:`sim.colliders.Colliders`): the same planes and any spheres and boxes,
  as one table of shapes with a signed distance each (the ``fem`` solver's; shape matching
  reads the planes above);
- ``handle (n,) int``: -1 for a free vertex, else the handle moving it; handle ``k``'s
  keyframes are rows ``key_ptr[k]:key_ptr[k+1]`` of ``key_t`` (seconds, increasing) and
  ``key_offset`` (offsets from the vertex's start position, linear in between, held after the
  last); a pin is a handle whose one keyframe is no offset.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .colliders import Colliders, make_colliders
from .params import Params


@dataclass(frozen=True)
class Scene:
    gravity: np.ndarray
    normal: np.ndarray
    offset: np.ndarray
    friction: np.ndarray
    restitution: np.ndarray
    handle: np.ndarray
    key_ptr: np.ndarray
    key_t: np.ndarray
    key_offset: np.ndarray
    colliders: Colliders = dataclasses.field(default_factory=make_colliders)

    @property
    def planes(self) -> int:
        return len(self.offset)

    @property
    def handles(self) -> int:
        return len(self.key_ptr) - 1


def make_scene(n: int, gravity=Params().gravity_vector, planes=(), handles=(), obstacles=()) -> Scene:
    """``planes``: ``(point, normal, friction, restitution)``; ``handles``: ``(vertices,
    [(t, offset), ...])`` (a pin: ``[(0, (0, 0, 0))]``); ``obstacles``: rows of
    :func:`sim.colliders.make_colliders` (spheres, boxes), after the planes in the collider
    table. A vertex in two handles is the later's."""
    g = np.asarray(gravity, float).reshape(3)
    N, c, fr, rs = [], [], [], []
    for point, normal, friction, restitution in planes:
        nn = np.asarray(normal, float)
        big = float(np.abs(nn).max())
        if not (big > 0 and np.isfinite(big)):
            raise ValueError("a plane's normal must be finite and not zero")
        nn = nn / big  # scaled first: tiny or huge normals are fine
        nn = nn / np.linalg.norm(nn)
        N.append(nn)
        c.append(float(nn @ np.asarray(point, float)))
        fr.append(float(friction))
        rs.append(float(restitution))
    handle = np.full(n, -1, np.int64)
    ptr, kt, ko = [0], [], []
    for k, (verts, keys) in enumerate(handles):
        keys = sorted(((float(t), np.asarray(o, float).reshape(3)) for t, o in keys), key=lambda x: x[0])
        if not keys:
            raise ValueError("a handle needs at least one keyframe")
        handle[np.asarray(verts, np.int64)] = k
        kt += [t for t, _ in keys]
        ko += [o for _, o in keys]
        ptr.append(len(kt))
    colliders = make_colliders([("plane", (point, normal), f, r) for point, normal, f, r in planes] + list(obstacles))
    return Scene(g, np.asarray(N, float).reshape(-1, 3), np.asarray(c, float), np.asarray(fr, float), np.asarray(rs, float), handle,
                 np.asarray(ptr, np.int64), np.asarray(kt, float), np.asarray(ko, float).reshape(-1, 3), colliders)


def scene_for(n: int, params, scene: Scene | None = None) -> Scene:
    """The scene a simulation of ``n`` points runs in: ``scene`` (None: gravity
    ``params.gravity`` and nothing else) with the plane y = ``params.floor_height`` (its
    friction and restitution) added."""
    scene = scene if scene is not None else make_scene(n, params.gravity_vector)
    if params.floor_height is None:
        return scene
    floor = make_colliders([("plane", ((0.0, params.floor_height, 0.0), (0.0, 1.0, 0.0)), params.friction, params.restitution)])
    col = scene.colliders
    planes = col.kind == 0
    # the floor after the other planes and before the obstacles, as in the planes' arrays
    order = lambda a, b: np.concatenate([a[planes], b, a[~planes]])  # noqa: E731
    colliders = Colliders(order(col.kind, floor.kind), np.concatenate([col.data[planes], floor.data, col.data[~planes]]), order(col.friction, floor.friction),
                          order(col.restitution, floor.restitution))
    return dataclasses.replace(scene, normal=np.vstack([scene.normal, [0.0, 1.0, 0.0]]), offset=np.append(scene.offset, params.floor_height),
                               friction=np.append(scene.friction, params.friction), restitution=np.append(scene.restitution, params.restitution), colliders=colliders)


def handle_offsets(scene: Scene, t: float) -> np.ndarray:
    """``(H, 3)``: each handle's offset at time ``t`` (numpy reference of the kernel's)."""
    out = np.zeros((scene.handles, 3))
    for k in range(scene.handles):
        a, b = scene.key_ptr[k], scene.key_ptr[k + 1]
        tk, ok = scene.key_t[a:b], scene.key_offset[a:b]
        out[k] = [np.interp(t, tk, ok[:, j]) for j in range(3)]
    return out


def select(V: np.ndarray, box=None, plane=None, vertices=None) -> np.ndarray:
    """Vertex indices inside ``box`` ((lo, hi) corners), on the side of ``plane`` ((point,
    normal)) its normal points away from, or listed; the union of those given."""
    V = np.asarray(V, float)
    mask = np.zeros(len(V), bool)
    if box is not None:
        lo, hi = (np.asarray(b, float) for b in box)
        mask |= np.all((V >= lo) & (V <= hi), axis=1)
    if plane is not None:
        p, nn = (np.asarray(b, float) for b in plane)
        mask |= (V - p) @ nn <= 0
    if vertices is not None:
        idx = np.asarray(vertices, np.int64)
        if len(idx) and (idx.min() < 0 or idx.max() >= len(V)):
            raise ValueError(f"vertex indices must be in 0..{len(V) - 1}")
        mask[idx] = True
    return np.flatnonzero(mask)


def with_live_handle(scene: Scene, vertices) -> Scene:
    """``scene`` with one more handle, over ``vertices (k,) int`` (free ones: a vertex the
    scene already holds keeps its handle), whose one keyframe is no offset: the vertices go
    to their start positions (``base``), which the caller sets to the targets it wants (the
    mouse's drag, ``Simulator.hold``)."""
    verts = np.asarray(vertices, np.int64)
    verts = verts[scene.handle[verts] < 0]
    handle = scene.handle.copy()
    handle[verts] = scene.handles
    return dataclasses.replace(scene, handle=handle, key_ptr=np.append(scene.key_ptr, scene.key_ptr[-1] + 1), key_t=np.append(scene.key_t, 0.0),
                               key_offset=np.vstack([scene.key_offset, np.zeros((1, 3))]))
