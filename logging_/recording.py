"""One recording per run (see the package docstring for the entity hierarchy)."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from sketchex.mesh import signed_volumes

REST = [160, 160, 170]
FRONT = [70, 130, 220]
BACK = [220, 130, 70]
STROKE = [230, 30, 30]
FITTED = [30, 170, 60]
EXAMPLE = [240, 180, 60]


def _edges(F: np.ndarray) -> np.ndarray:
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0)


def _segments(P: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Triangle edges as ``(e, 2, 2)`` line segments."""
    E = _edges(F)
    return P[E]


def _closed(S: np.ndarray) -> np.ndarray:
    return np.vstack([S, S[:1]])


def _log_view(rec, name: str, vp, examples: dict) -> None:
    base = f"views/{name}"
    rec.log(f"{base}/rest/front", rr.LineStrips2D(_segments(vp.P, vp.front.F), colors=FRONT, radii=0.4), static=True)
    rec.log(f"{base}/rest/back", rr.LineStrips2D(_segments(vp.P, vp.back.F), colors=BACK, radii=0.4), static=True)
    L = vp.front.loops
    rec.log(f"{base}/contour/points", rr.Points2D(vp.P[L.vertices], colors=[210, 210, 210], radii=2.0), static=True)
    scale = 0.04 * float(np.linalg.norm(vp.P[L.vertices].max(0) - vp.P[L.vertices].min(0)) or 1.0)
    rec.log(f"{base}/contour/normals", rr.Arrows2D(origins=vp.P[L.vertices], vectors=scale * vp.front.normals, colors=[90, 90, 90]), static=True)
    if vp.outline is not None:
        rec.log(f"{base}/outline", rr.LineStrips2D([_closed(vp.outline.points)], colors=[235, 235, 235], radii=1.2), static=True)
    for sname, ex in examples.items():
        if ex.view != name:
            continue
        b = f"{base}/strokes/{sname}"
        rec.log(f"{b}/stroke", rr.LineStrips2D([_closed(ex.stroke)], colors=STROKE, radii=1.5), static=True)
        if len(ex.line_hits):
            rec.log(f"{b}/line_hits", rr.Points2D(ex.line_hits[ex.line_hit], colors=[200, 60, 200], radii=2.0), static=True)
            rec.log(f"{b}/fallbacks", rr.Points2D(ex.line_hits[~ex.line_hit], colors=[255, 140, 0], radii=3.0), static=True)
        rec.log(f"{b}/fitted", rr.LineStrips2D([_closed(ex.fitted)], colors=FITTED, radii=1.0), static=True)
        if ex.planar is not None:
            rec.log(f"{b}/planar", rr.LineStrips2D(_segments(ex.planar, ex.planar_T), colors=[150, 150, 150], radii=0.3), static=True)
        rec.log(f"{b}/relaxed", rr.LineStrips2D(_segments(ex.U2d, vp.F), colors=[60, 60, 200], radii=0.4), static=True)


def _log_multiview(rec, res) -> None:
    """Each multi-view example: in every one of its views the stroke, the example's projected
    surface and its outline against the stroke; in 3D the example; a table of the residuals."""
    mesh = res.mesh
    for name, mv in res.multiview.items():
        for fit in mv.fits:
            vp, ex = res.views[fit.view], res.examples[fit.stroke]
            b = f"views/{fit.view}/examples/{name}"
            P = vp.camera.project(mv.X, check=False)[0]
            rec.log(f"{b}/stroke", rr.LineStrips2D([_closed(ex.stroke)], colors=STROKE, radii=1.5), static=True)
            rec.log(f"{b}/surface", rr.LineStrips2D(_segments(P, mesh.F), colors=[60, 60, 200], radii=0.4), static=True)
        rec.log(f"world/examples/{name}/combined", _mesh(mv.X, mesh.F, EXAMPLE), static=True)
        rows = [f"| {f.view} | {f.stroke} | {f.iou:.4f} | {f.single_view_iou:.4f} | {100 * f.hausdorff_rel:.2f}% | {f.folds} |" for f in mv.fits]
        text = [f"# {name}: one example from {len(mv.views)} views", "", f"outline weight W = {mv.outline_weight:g}, {mv.inverted_tets} inverted tets, "
                f"volume / rest {mv.volume['volume_ratio']:.3f}; checks: {'; '.join(mv.failures) or 'pass'}", "",
                "| view | stroke | IoU | its own example's IoU | Hausdorff | triangles turned in the picture |", "|---|---|---|---|---|---|"] + rows
        rec.log(f"examples/{name}/residuals", rr.TextDocument("\n".join(text), media_type=rr.MediaType.MARKDOWN), static=True)


def _log_camera(rec, name: str, cam) -> None:
    R = cam.rotation  # world -> view rows
    if cam.projection == "perspective":
        pin = rr.Pinhole(fov_y=float(np.radians(cam.fov_y_deg)), aspect_ratio=float(cam.aspect), camera_xyz=rr.ViewCoordinates.RUB, image_plane_distance=0.5)
    else:
        f = cam.height / cam.ortho_height
        pin = rr.Pinhole(focal_length=f, width=cam.width, height=cam.height, camera_xyz=rr.ViewCoordinates.RUB, image_plane_distance=0.5)
    # one call per entity: two would let the batcher merge them or not, and the files differ
    rec.log(f"world/cameras/{name}", rr.Transform3D(translation=np.asarray(cam.eye, float), mat3x3=R.T), pin, static=True)


def _mesh(X: np.ndarray, F: np.ndarray, color) -> rr.Mesh3D:
    return rr.Mesh3D(vertex_positions=X, triangle_indices=F, vertex_normals=_normals(X, F), albedo_factor=color)


def _normals(X: np.ndarray, F: np.ndarray) -> np.ndarray:
    n = np.cross(X[F[:, 1]] - X[F[:, 0]], X[F[:, 2]] - X[F[:, 0]])
    N = np.zeros_like(X)
    for k in range(3):
        np.add.at(N, F[:, k], n)
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)


COLLIDER_COLOUR = [200, 200, 200, 120]


def _log_colliders(rec, col, centre: np.ndarray, reach: float) -> None:
    """Every collider of the scene (``sim.colliders``) under ``world/sim/colliders/<k>_<shape>``:
    a plane as a square of side ``2 reach`` about the point of it nearest ``centre``, a sphere
    as an ellipsoid, a box as a box."""
    for q, (kind, d) in enumerate(zip(col.names(), col.data)):
        path = f"world/sim/colliders/{q}_{kind}"
        if kind == "plane":
            n = d[0:3]
            p = centre - (centre @ n - d[3]) * n
            a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 0.0, 1.0])
            a /= np.linalg.norm(a)
            b = np.cross(n, a)
            quad = np.array([p - reach * a - reach * b, p + reach * a - reach * b, p + reach * a + reach * b, p - reach * a + reach * b])
            rec.log(path, rr.Mesh3D(vertex_positions=quad, triangle_indices=[[0, 1, 2], [0, 2, 3]], vertex_normals=np.tile(n, (4, 1)), albedo_factor=COLLIDER_COLOUR), static=True)
        elif kind == "sphere":
            rec.log(path, rr.Ellipsoids3D(centers=[d[0:3]], half_sizes=[[d[3]] * 3], colors=[COLLIDER_COLOUR], fill_mode="solid"), static=True)
        else:
            rec.log(path, rr.Boxes3D(centers=[d[0:3]], half_sizes=[d[3:6]], colors=[COLLIDER_COLOUR], fill_mode="solid"), static=True)


def _log_simulation(rec, res) -> None:
    sim, mesh = res.simulation, res.mesh
    F = mesh.F
    used = np.unique(F)  # only surface vertices are drawn: compact the index space
    remap = np.full(mesh.n, -1)
    remap[used] = np.arange(len(used))
    Fc = remap[F]
    rec.log("world/sim/mesh", rr.Mesh3D.from_fields(triangle_indices=Fc, albedo_factor=[120, 200, 140]), static=True)
    frames = np.arange(len(sim.times))
    pos = sim.positions[:, used].astype(np.float32)
    normals = np.stack([_normals(p.astype(np.float64), Fc) for p in pos]).astype(np.float32)
    nv = len(used)
    rec.send_columns(
        "world/sim/mesh",
        indexes=[rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("sim_time", duration=sim.times)],
        columns=rr.Mesh3D.columns(vertex_positions=pos.reshape(-1, 3), vertex_normals=normals.reshape(-1, 3)).partition([nv] * len(frames)),
    )
    if sim.colliders is not None:
        _log_colliders(rec, sim.colliders, sim.positions[0].mean(0), 3 * res.mesh.diagonal)
    names = ["rest", *res.simulation_examples]
    idx = [rr.TimeColumn("frame", sequence=frames), rr.TimeColumn("sim_time", duration=sim.times)]
    for k, n in enumerate(names):
        rec.log(f"metrics/weights/{n}", rr.SeriesLines(names=n), static=True)
        rec.send_columns(f"metrics/weights/{n}", indexes=idx, columns=rr.Scalars.columns(scalars=sim.weights[:, k]))
    for n, vals in (("kinetic", sim.kinetic), ("potential", sim.potential), ("elastic", sim.elastic)):
        rec.log(f"metrics/energy/{n}", rr.SeriesLines(names=n), static=True)
        rec.send_columns(f"metrics/energy/{n}", indexes=idx, columns=rr.Scalars.columns(scalars=vals))
    # the body's volume over rest, frame by frame (pipeline.volume: a squashed example that
    # loses volume makes the motion lose it too)

    rest = float(mesh.volumes.sum())
    volume = np.array([signed_volumes(X, mesh.T).sum() / rest for X in sim.positions])
    rec.log("metrics/volume/body", rr.SeriesLines(names="volume / rest volume"), static=True)
    rec.send_columns("metrics/volume/body", indexes=idx, columns=rr.Scalars.columns(scalars=volume))


def _summary(res) -> str:
    m = res.metrics
    lines = [f"# {res.experiment.name}", "", f"method: **{m.method}**, mesh: {res.mesh.n:,} vertices, {res.mesh.m:,} tets, {len(res.experiment.views)} views, "
             f"{len(res.examples)} strokes (one tab each)", ""]
    if res.examples:
        # no timings: equal runs give equal recordings (they are in metrics.json)
        lines += ["| stroke | view | IoU | Hausdorff | folds | inverted tets | rounds | volume / rest (tets: min, max) | checks |", "|---|---|---|---|---|---|---|---|---|"]
        for n, ex in res.examples.items():
            s = ex.stats
            vol = f"{s.volume_ratio:.3f} ({s.tet_volume_ratio_min:.2f}, {s.tet_volume_ratio_max:.2f}), {s.volume}" if s.volume_ratio is not None else "-"
            lines.append(f"| {n} | {ex.view} | {s.iou:.4f} | {100 * s.hausdorff_rel:.2f}% | {s.folds} | {s.inverted_tets} | {max(1, len(s.rounds))} | {vol} | "
                         f"{'; '.join(ex.failures) or 'pass'} |")
    if res.multiview:
        lines += ["", "| example | views | IoU per view | inverted tets | volume / rest | checks |", "|---|---|---|---|---|---|"]
        for n, mv in res.multiview.items():
            lines.append(f"| {n} | {', '.join(mv.views)} | {', '.join(f'{f.iou:.4f}' for f in mv.fits)} | {mv.inverted_tets} | {mv.volume['volume_ratio']:.3f} | {'; '.join(mv.failures) or 'pass'} |")
    if m.warnings:
        lines += ["", "**Warnings**", ""] + [f"- {w}" for w in m.warnings]
    if res.simulation is not None:
        st = res.simulation.stats
        lines += ["", f"simulation: {st.steps:,} steps, max speed {st.max_speed:.3f} m/s, min tet volume ratio {st.min_tet_volume_ratio:.3f}, "
                  f"examples: {', '.join(res.simulation_examples) or 'none'}"]
    return "\n".join(lines)


def _eye(cam) -> rrb.EyeControls3D:
    """A 3D view seen from the camera a view was drawn in."""
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=[float(x) for x in cam.eye], look_target=[float(x) for x in cam.target], eye_up=[float(x) for x in cam.up])


def _bounds(*pts: np.ndarray, margin: float = 0.08) -> rrb.VisualBounds2D:
    """2D bounds around the given point sets (a stroke and its outline), a margin around."""
    P = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in pts if p is not None and len(p)])
    lo, hi = P.min(0), P.max(0)
    pad = margin * float(max(hi - lo))
    return rrb.VisualBounds2D(x_range=[float(lo[0] - pad), float(hi[0] + pad)], y_range=[float(lo[1] - pad), float(hi[1] + pad)])


def blueprint(res, active_tab: int = 0) -> rrb.Blueprint:
    """Tabs that scale with the experiment: an overview (the summary of every stroke and the
    simulation), one tab per stroke (its 2D stages and its 3D example against the rest shape,
    seen from its view's camera), one per multi-view example (the example in each of its
    views against the stroke, in 3D, its residuals), one per view (projection and contour)."""
    views = {v.name: v.camera() for v in res.experiment.views}
    overview = [rrb.TextDocumentView(origin="/summary", name="summary: every stroke")]
    if res.simulation is not None:
        first = next(iter(views.values()), None)  # a simulation-only experiment may have no view: the viewer's own eye
        sim = rrb.Vertical(rrb.Spatial3DView(origin="/world", contents=["/world/sim/**"], name="simulation", eye_controls=_eye(first) if first else None),
                           rrb.Horizontal(rrb.TimeSeriesView(origin="/metrics/weights", name="example weights"), rrb.TimeSeriesView(origin="/metrics/energy", name="energies"),
                                          rrb.TimeSeriesView(origin="/metrics/volume", name="volume / rest volume")),
                           row_shares=[3, 2])
        overview.append(sim)
    tabs = [rrb.Horizontal(*overview, name="overview", column_shares=[2, 3] if len(overview) > 1 else None)]
    for s, ex in res.examples.items():
        v = ex.view
        b, sb = f"/views/{v}", f"/views/{v}/strokes/{s}"
        outline = ex.outline if ex.outline is not None and len(ex.outline) else None
        fit_contents = [f"{b}/rest/front", f"{b}/outline", f"{sb}/stroke", f"{sb}/line_hits", f"{sb}/fallbacks", f"{sb}/fitted", f"{b}/contour/points"]
        two_d = rrb.Vertical(rrb.Spatial2DView(origin=b, contents=fit_contents, name=f"{s} ({v}): stroke, outline, fitted", visual_bounds=_bounds(ex.stroke, outline, ex.fitted)),
                             rrb.Spatial2DView(origin=b, contents=[f"{sb}/planar", f"{sb}/relaxed", f"{sb}/stroke"], name=f"{s} ({v}): relaxed 2D mesh", visual_bounds=_bounds(ex.stroke, ex.U2d[res.mesh.surface_vertices])))
        three_d = rrb.Spatial3DView(origin="/world", contents=["/world/rest", f"/world/examples/{s}/relaxed"], name=f"{s} ({v}): example (gold) against the rest shape", eye_controls=_eye(views[v]))
        tabs.append(rrb.Horizontal(two_d, three_d, name=f"{s} ({v})"))
    for name, mv in res.multiview.items():
        per_view = [rrb.Spatial2DView(origin=f"/views/{f.view}", contents=[f"/views/{f.view}/rest/front", f"/views/{f.view}/examples/{name}/**"],
                                      name=f"{name} in {f.view}: stroke (red), example (blue)") for f in mv.fits]
        three_d = rrb.Spatial3DView(origin="/world", contents=["/world/rest", f"/world/examples/{name}/combined"], name=f"{name}: example (gold) against the rest shape",
                                    eye_controls=_eye(views[mv.views[0]]))
        tabs.append(rrb.Horizontal(rrb.Vertical(*per_view), rrb.Vertical(three_d, rrb.TextDocumentView(origin=f"/examples/{name}/residuals", name="residual per view"), row_shares=[3, 1]),
                                   name=f"{name} ({len(mv.views)} views)"))
    for name in res.views:
        b = f"/views/{name}"
        tabs.append(rrb.Spatial2DView(origin=b, contents=[f"{b}/rest/**", f"{b}/contour/**", f"{b}/outline"], name=f"view {name}: projection, contour, outline"))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=min(active_tab, len(tabs) - 1)), collapse_panels=True)


def record_run(res, path, active_tab: int = 0) -> Path:
    """Write ``path`` (.rrd) from a :class:`sketchex.experiment.runner.RunResult`; the viewer
    opens on tab ``active_tab`` (0: the overview, 1: the first stroke, ...)."""
    path = Path(path)
    run_id = str(uuid.uuid5(uuid.NAMESPACE_URL, f"sketchex/{res.experiment.name}"))  # stable: equal runs, equal files
    rec = rr.RecordingStream("sketchex", recording_id=run_id)
    rec.set_log_time_enabled(False)
    rec.save(path, default_blueprint=blueprint(res, active_tab))
    try:
        mesh = res.mesh
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        rec.log("world/rest", _mesh(mesh.V, mesh.F, REST + [110]), static=True)
        for name, vp in res.views.items():
            _log_view(rec, name, vp, res.examples)
            _log_camera(rec, name, vp.camera)
        for v in res.experiment.views:  # cameras of views nobody drew in
            if v.name not in res.views:
                _log_camera(rec, v.name, v.camera())
        _log_multiview(rec, res)
        for sname, ex in res.examples.items():
            rec.log(f"world/examples/{sname}/backprojected", _mesh(ex.X_surface, mesh.F, FRONT + [140]), static=True)
            rec.log(f"world/examples/{sname}/relaxed", _mesh(ex.X, mesh.F, EXAMPLE), static=True)
        if res.simulation is not None:
            _log_simulation(rec, res)
        rec.log("summary", rr.TextDocument(_summary(res), media_type=rr.MediaType.MARKDOWN), static=True)
    finally:
        rec.disconnect()  # writes the footer
    return path
