"""``sketchex stress``: random and adversarial inputs, every invariant checked on every case.

Each case ends in one of: ``valid`` (finite output, every invariant holds), ``rejected``
(a clear, typed error: bad stroke, impossible camera, bad mesh), ``invariant`` (finite but an
invariant broken: reported with which) or ``crash`` (anything else: must be zero).
"""

from __future__ import annotations

import dataclasses
import math
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from .. import mesh as mesh_mod
from ..camera import Camera, CameraError
from ..example import pipeline
from ..example.post.multiview import combine_views
from ..example.shared.stroke import StrokeError
from ..mesh import MeshError
from ..sim import shape_matching as sm
from ..sim.fem_simulator import make_simulator
from ..sim.simulator import Simulator

REJECTIONS = (StrokeError, CameraError, MeshError)


@dataclass
class Tally:
    tried: int = 0
    valid: int = 0
    rejected: int = 0
    invariant: int = 0
    crash: int = 0
    notes: dict = field(default_factory=dict)
    failures: list = field(default_factory=list)

    def add(self, kind: str, what: str, detail: str = "") -> None:
        self.tried += 1
        setattr(self, kind, getattr(self, kind) + 1)
        if kind in ("invariant", "crash"):
            self.failures.append(f"{what}: {detail}")

    def as_dict(self) -> dict:
        return {"tried": self.tried, "valid": self.valid, "rejected": self.rejected, "invariant_broken": self.invariant, "crashes": self.crash, "notes": self.notes, "failures": self.failures[:20]}


# ----------------------------------------------------------------------------- strokes and cameras


def random_stroke(rng: np.random.Generator, kind: str, centre=(300.0, 300.0), radius=170.0) -> np.ndarray:
    """A stroke of one of the adversarial kinds, in pixels."""
    cx, cy = centre
    k = int(rng.integers(3, 40))
    t = np.sort(rng.uniform(0, 2 * np.pi, k)) if kind != "regular" else 2 * np.pi * np.arange(k) / k
    if kind in ("star", "regular"):
        r = radius * rng.uniform(0.4, 1.3, k)
    elif kind == "concave":
        r = radius * np.where(np.arange(k) % 2 == 0, 1.2, rng.uniform(0.3, 0.6))
    elif kind == "thin":
        r = radius * np.ones(k)
        P = np.column_stack([cx + r * np.cos(t), cy + 0.04 * r * np.sin(t)])
        return P
    elif kind == "tiny":
        r = rng.uniform(0.5, 3.0) * np.ones(k)
    elif kind == "huge":
        r = radius * rng.uniform(5, 50) * np.ones(k)
    elif kind == "far":
        cx, cy = cx + rng.choice([-1, 1]) * 2000, cy + rng.uniform(-2000, 2000)
        r = radius * rng.uniform(0.3, 1.0, k)
    elif kind == "duplicates":
        r = radius * rng.uniform(0.6, 1.1, k)
        P = np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)])
        P = np.repeat(P, rng.integers(1, 4, k), axis=0)  # repeated points
        mid = 0.5 * (P[:-1] + P[1:])
        return np.insert(P, np.arange(1, len(P)), mid, axis=0)  # collinear points
    elif kind == "spiky":  # not star-shaped around the centre: a random walk around a circle
        r = radius * (0.8 + 0.4 * rng.standard_normal(k).cumsum() / math.sqrt(k))
    else:
        raise ValueError(kind)
    P = np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)])
    return P[::-1] if rng.random() < 0.5 else P  # clockwise or counter-clockwise


STROKE_KINDS = ("star", "regular", "concave", "thin", "tiny", "huge", "far", "duplicates", "spiky")


def random_camera(rng: np.random.Generator, kind: str, scale: float = 1.0) -> Camera:
    if kind == "grazing":  # looking almost along the surface, from the side
        d = np.array([1.0, rng.uniform(-0.05, 0.05), rng.uniform(-1, 1)])
        eye = 4 * scale * d / np.linalg.norm(d)
        return Camera(eye=tuple(eye), target=(0.0, 0.0, 0.0), fov_y_deg=float(rng.uniform(20, 60)))
    if kind == "close":
        d = rng.normal(size=3)
        return Camera(eye=tuple(1.6 * scale * d / np.linalg.norm(d)), target=(0.0, 0.0, 0.0), fov_y_deg=float(rng.uniform(90, 150)))
    if kind == "narrow":
        d = rng.normal(size=3)
        return Camera(eye=tuple(60 * scale * d / np.linalg.norm(d)), target=(0.0, 0.0, 0.0), fov_y_deg=float(rng.uniform(1, 4)))
    if kind == "ortho":
        d = rng.normal(size=3)
        return Camera(eye=tuple(5 * scale * d / np.linalg.norm(d)), target=(0.0, 0.0, 0.0), projection="orthographic", ortho_height=float(3 * scale))
    d = rng.normal(size=3)
    return Camera(eye=tuple(5 * scale * d / np.linalg.norm(d)), target=(0.0, 0.0, 0.0), fov_y_deg=float(rng.uniform(20, 60)))


CAMERA_KINDS = ("normal", "grazing", "close", "narrow", "ortho")


def stress_meshes(rng: np.random.Generator, quick: bool) -> dict:
    out = {"sphere": mesh_mod.sphere(1), "box (no interior)": mesh_mod.box(cells=(1, 1, 1)), "tiny coordinates": _scaled(mesh_mod.sphere(1), 1e-6), "huge coordinates": _scaled(mesh_mod.sphere(1), 1e6)}
    V = mesh_mod.sphere(2).V.copy()
    V[:, 1] *= 0.05  # flattened: slivers everywhere
    out["slivers"] = mesh_mod.make_mesh(V, mesh_mod.sphere(2).T, "flattened sphere")
    if not quick:
        out["torus"] = mesh_mod.torus()
        out["1k sphere"] = mesh_mod.sphere(5)
    return out


def _scaled(m, s):
    return mesh_mod.make_mesh(m.V * s, m.T, f"{m.source} x {s:g}")


def check_example(ex, m, vp) -> list[str]:
    """The core issue's invariants on one example; returns the broken ones."""
    broken = []
    if ex.X.shape != m.V.shape or not np.isfinite(ex.X).all():
        return ["non-finite or wrong-shaped output"]
    _, d = vp.camera.project(ex.X, check=False)
    sv = m.surface_vertices
    err = float(np.max(np.abs(d[sv] - vp.depth[sv]) / np.abs(vp.depth[sv])))
    if err > 1e-9:
        broken.append(f"surface depth changed by {err:.1e}")

    if not np.isfinite([v for v in dataclasses.asdict(ex.stats).values() if isinstance(v, float)]).all():
        broken.append("non-finite figure in the stats")
    return broken


def stress_examples(rng: np.random.Generator, cases: int, quick: bool, log) -> Tally:
    tally = Tally()
    meshes = stress_meshes(rng, quick)
    opt = pipeline.Options()
    inverted, folds, ious = 0, 0, []
    for i in range(cases):
        mname = list(meshes)[i % len(meshes)]
        m = meshes[mname]
        scale = float(np.linalg.norm(m.V.max(0) - m.V.min(0))) / 2
        ckind = CAMERA_KINDS[(i // len(meshes)) % len(CAMERA_KINDS)]
        skind = STROKE_KINDS[int(rng.integers(len(STROKE_KINDS)))]
        what = f"case {i}: {mname}, {ckind} camera, {skind} stroke"
        try:
            cam = random_camera(rng, ckind, scale)
            mp = pipeline.prepare_mesh(m, opt)
            vp = pipeline.prepare_view(m, cam, "v", opt)
            P = vp.P[vp.handles]
            c, r = P.mean(0), float(np.linalg.norm(P.max(0) - P.min(0))) / 2 or 100.0
            S = random_stroke(rng, skind, tuple(c), r)
            ex = pipeline.make_example(mp, vp, S, "s", opt)
        except REJECTIONS as exc:
            tally.add("rejected", what)
            tally.notes.setdefault("rejections", {}).setdefault(type(exc).__name__, 0)
            tally.notes["rejections"][type(exc).__name__] += 1
            continue
        except ValueError as exc:  # the pipeline's own clear refusals (e.g. no contour visible)
            tally.add("rejected", what)
            tally.notes.setdefault("rejections", {}).setdefault("ValueError: " + str(exc)[:60], 0)
            continue
        except Exception as exc:
            tally.add("crash", what, f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3).splitlines()[-3:]}")
            continue
        broken = check_example(ex, m, vp)
        if broken:
            tally.add("invariant", what, "; ".join(broken))
        else:
            tally.add("valid", what)
        inverted += ex.stats.inverted_tets > 0
        folds += ex.stats.folds > 0
        ious.append(ex.stats.iou)
    tally.notes.update(cases_with_inverted_tets=int(inverted), cases_with_folds=int(folds), iou_median=float(np.median(ious)) if ious else None, iou_min=float(min(ious)) if ious else None)
    log(f"examples: {tally.tried} tried, {tally.valid} valid, {tally.rejected} rejected with a clear error, {tally.invariant} invariant broken, {tally.crash} crashes")
    return tally


# ----------------------------------------------------------------------------- several views


def stress_multiview(rng: np.random.Generator, cases: int, quick: bool, log) -> Tally:
    """Examples from two or three random views with random strokes: whatever the strokes
    (contradicting, tiny, far apart), the combination is finite, the input's shape, within
    twice the reach of the views' own examples, its figures finite; a failed check is a
    result, not a crash."""

    tally = Tally()
    meshes = stress_meshes(rng, quick)
    opt = pipeline.Options()
    failed_checks, inverted = 0, 0
    for i in range(cases):
        mname = list(meshes)[i % len(meshes)]
        m = meshes[mname]
        scale = float(np.linalg.norm(m.V.max(0) - m.V.min(0))) / 2
        k = 2 + int(rng.integers(2))
        ckinds = [CAMERA_KINDS[int(rng.integers(len(CAMERA_KINDS)))] for _ in range(k)]
        skind = ("regular", "star", "concave", "spiky")[int(rng.integers(4))]
        what = f"multi-view case {i}: {mname}, {k} views ({', '.join(ckinds)}), {skind} strokes"
        try:
            mp = pipeline.prepare_mesh(m, opt)
            parts = []
            for j, ck in enumerate(ckinds):
                vp = pipeline.prepare_view(m, random_camera(rng, ck, scale), f"v{j}", opt)
                P = vp.P[vp.handles]
                c, r = P.mean(0), float(np.linalg.norm(P.max(0) - P.min(0))) / 2 or 100.0
                parts.append((vp, pipeline.make_example(mp, vp, random_stroke(rng, skind, tuple(c), r * rng.uniform(0.6, 1.4)), f"s{j}", opt)))
            mv = combine_views("e", m, parts, opt.min_iou, options=opt)
        except np.linalg.LinAlgError as exc:  # a ValueError, but never a clear refusal
            tally.add("crash", what, f"{type(exc).__name__}: {exc}")
            continue
        except REJECTIONS + (ValueError,) as exc:
            tally.add("rejected", what)
            tally.notes.setdefault("rejections", {}).setdefault(type(exc).__name__, 0)
            tally.notes["rejections"][type(exc).__name__] += 1
            continue
        except Exception as exc:
            tally.add("crash", what, f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3).splitlines()[-3:]}")
            continue
        broken = []
        if mv.X.shape != m.V.shape or not np.isfinite(mv.X).all():
            broken.append("non-finite or wrong-shaped output")
        else:
            far = float(np.abs(mv.X - m.V.mean(0)).max()) / scale
            reach = max(float(np.abs(ex.X - m.V.mean(0)).max()) / scale for _, ex in parts)
            if far > 2 * reach:  # never far beyond what the views' own examples reach
                broken.append(f"a vertex {far:.3g} half-diagonals from the centre (the views' own examples reach {reach:.3g})")
        if not np.isfinite([x for f in mv.fits for x in (f.iou, f.hausdorff_rel)]).all():
            broken.append("non-finite figure in a view's fit")
        tally.add("invariant" if broken else "valid", what, "; ".join(broken))
        failed_checks += bool(mv.failures)
        inverted += mv.inverted_tets > 0
    tally.notes.update(cases_failing_their_checks=int(failed_checks), cases_with_inverted_tets=int(inverted))
    log(f"several views: {tally.tried} tried, {tally.valid} valid ({failed_checks} failing their own checks, as contradicting strokes do), "
        f"{tally.rejected} rejected with a clear error, {tally.invariant} invariant broken, {tally.crash} crashes")
    return tally


# ----------------------------------------------------------------------------- simulation


def stress_simulation(rng: np.random.Generator, quick: bool, log) -> Tally:
    tally = Tally()
    m = mesh_mod.sphere(1)
    diag = m.diagonal
    ex = pipeline.make_example(pipeline.prepare_mesh(m), pipeline.prepare_view(m, Camera(eye=(0, 0, 5), target=(0, 0, 0))), [[300, 120], [470, 420], [130, 420]], "t")
    far = m.V * [3.0, 0.3, 1.0]  # an example far from the rest shape
    tangled = rng.normal(size=m.V.shape)
    tangled[:, 1] += -1.5 + 0.5 - tangled[:, 1].min()  # scrambled, but above the floor
    starts = {"rest": m.V, "inverted": m.V * [1, 1, -1], "collapsed": np.zeros_like(m.V), "flat": m.V * [1, 0, 1], "random": tangled}
    example_sets = {"none": [], "sketched": [ex.X], "coinciding": [ex.X, ex.X.copy(), ex.X.copy()], "far": [far], "many": [ex.X, far, m.V * 1.3, m.V * 0.7]}
    steps = 2000 if quick else 10_000
    # shape matching: dt and alpha; fem: dt and Young's modulus (its documented range, soft to stiff)
    settings = [(dt, "shape_matching", alpha) for dt in (1 / 1000, 1 / 300, 1 / 30, 1 / 10) for alpha in (1e-4, 0.2, 1.0)]
    settings += [(dt, "fem", E) for dt in (1 / 1000, 1 / 300, 1 / 30) for E in (1e4, 3e5, 1e7)]
    for dt, solver, stiffness in settings:
        for sname, X0 in starts.items():
            ename = list(example_sets)[int(rng.integers(len(example_sets)))]
            what = f"{solver}, dt {dt:.4f}, {'alpha' if solver == 'shape_matching' else 'E'} {stiffness}, start {sname}, examples {ename}"
            n_steps = steps if solver == "shape_matching" else min(steps, int(round((1.0 if quick else 2.0) / dt)))  # fem: 1 s (quick) or 2 s of simulated time
            try:
                kw = {"alpha": stiffness} if solver == "shape_matching" else {"youngs_modulus": stiffness}
                s = make_simulator(m.V, m.T, example_sets[ename], sm.Params(solver=solver, dt=dt, beta=float(rng.uniform(0.9, 1.0)), floor_height=-1.5, **kw))
                s.reset(X0)
                r = s.run(n_steps, record_every=max(1, n_steps // 10))
            except FloatingPointError as exc:
                tally.add("invariant", what, str(exc))
                continue
            except Exception as exc:
                tally.add("crash", what, f"{type(exc).__name__}: {exc}")
                continue
            broken = []
            if not (np.isfinite(r.positions).all() and np.isfinite(r.weights).all()):
                broken.append("non-finite")
            extent = np.linalg.norm(r.positions - r.positions.mean(axis=1, keepdims=True), axis=2).max()
            if extent > 10 * diag:
                broken.append(f"blew up: a point {extent / diag:.0f} diagonals from the centre")
            travel = float(np.linalg.norm(r.positions.mean(axis=1) - r.positions[0].mean(axis=0), axis=1).max())
            tally.notes["max_travel_diagonals"] = max(tally.notes.get("max_travel_diagonals", 0.0), travel / diag)
            if s.vmax * dt > 2 * diag:
                broken.append(f"a step moved a point {s.vmax * dt / diag:.1f} diagonals")
            if r.positions[:, :, 1].min() < -1.5 - 1e-9:
                broken.append("passed the floor")
            w = r.weights
            if (w < -1e-12).any() or np.abs(w.sum(1) - 1).max() > 1e-9:
                broken.append("weights not a convex combination")
            tally.add("invariant" if broken else "valid", what, "; ".join(broken))
    # a long run on a small mesh
    n_long = 20_000 if quick else 100_000
    s = Simulator(m.V, m.T, [ex.X], sm.Params(floor_height=-1.5))
    s.reset(m.V + [0, 1.0, 0], np.tile([1.0, 0, 0.5], (m.n, 1)))
    t = time.perf_counter()
    try:
        r = s.run(n_long, record_every=1000)
        ok = np.isfinite(r.positions).all() and np.abs(r.positions).max() < 20 * diag + 1e3
        tally.add("valid" if ok else "invariant", f"long run, {n_long} steps", "" if ok else "unbounded")
    except Exception as exc:
        tally.add("crash", f"long run, {n_long} steps", f"{type(exc).__name__}: {exc}")
    tally.notes["long_run_steps"] = n_long
    tally.notes["long_run_seconds"] = time.perf_counter() - t
    log(f"simulation: {tally.tried} tried, {tally.valid} valid, {tally.invariant} invariant broken, {tally.crash} crashes (long run: {n_long} steps in {tally.notes['long_run_seconds']:.1f} s; "
        f"furthest the body's centre travelled: {tally.notes.get('max_travel_diagonals', 0):.0f} diagonals)")
    return tally


def run_stress(cases: int = 200, seed: int = 0, quick: bool = False, log=print) -> dict:
    rng = np.random.default_rng(seed)
    a = stress_examples(rng, cases, quick, log)
    b = stress_simulation(rng, quick, log)
    c = stress_multiview(np.random.default_rng([seed, 1]), max(4, cases // 8), quick, log)  # its own stream: a seed's other cases stay as they were
    return {"seed": seed, "examples": a.as_dict(), "multiview": c.as_dict(), "simulation": b.as_dict(), "crashes": a.crash + b.crash + c.crash}
