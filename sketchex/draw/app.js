// sketchex draw: draw a closed stroke over a view, see its example at once, save it.
"use strict";

const $ = (id) => document.getElementById(id);

// history, future: per stroke (view and name), its earlier drawings and those Undo went back
// from; dirty: the drawing is not in the file as shown; inflight: the stroke being made;
// fileUndo, fileRedo: backups this page's file edits made, and those its undos made
// surface: the 3D view's triangles and rest positions (GET /api/surface, read with the first stroke)
const state = { exp: null, view: null, raw: null, points: null, result: null, history: {}, future: {}, dirty: false, drawing: false, orbit: null,
                inflight: null, fileUndo: [], fileRedo: [], surface: null };

async function api(path, body, signal) {
  const opts = body === undefined ? { signal } : { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body), signal };
  const r = await fetch(path, opts);
  let data;
  try { data = await r.json(); } catch (e) { throw new Error(`HTTP ${r.status}: the server's answer is not JSON`); }
  if (!r.ok) throw new Error(data.error || `HTTP ${r.status}`);
  return data;
}

function el(tag, text, props = {}) {
  // an element whose text is text: whatever the text holds, it is shown, never read as HTML
  const e = Object.assign(document.createElement(tag), props);
  if (text !== undefined) e.textContent = text;
  return e;
}

function showNote(text) { $("result").replaceChildren(el("em", text)); }

function message(text, ok = false) {
  const m = $("message");
  m.textContent = text;
  m.className = ok ? "ok" : "";
  m.dataset.error = ok ? "" : text;
}

// ------------------------------------------------------------------ the stroke

// how pointer samples become a stroke: the server's settings (/api/experiment "stroke": the
// resampling spacing, smoothing passes, and the corner angle, which is the pipeline's corner_deg:
// a turn sharper than it over corner_reach_px is a corner, kept, not smoothed or resampled away)
const strokeSettings = () => state.exp.stroke;

function dedupe(P) {
  const out = [P[0]];
  for (const p of P.slice(1)) { const q = out[out.length - 1]; if (Math.hypot(p[0] - q[0], p[1] - q[1]) > 0.5) out.push(p); }
  const a = out[0], z = out[out.length - 1];
  if (out.length > 1 && Math.hypot(a[0] - z[0], a[1] - z[1]) <= 0.5) out.pop();
  return out;
}

function corners(P) {
  // indices where the stroke turns by more than corner_deg between the points corner_reach_px
  // before and after (so pointer jitter is no corner); the sharpest point of each turn
  const n = P.length, turn = new Array(n).fill(0);
  const step = (i, dir) => {
    let j = i, d = 0;
    for (let k = 0; k < n - 1 && d < strokeSettings().corner_reach_px; k++) { const q = (j + dir + n) % n; d += Math.hypot(P[q][0] - P[j][0], P[q][1] - P[j][1]); j = q; }
    return j;
  };
  for (let i = 0; i < n; i++) {
    const a = P[step(i, -1)], b = P[i], c = P[step(i, 1)];
    const u = [b[0] - a[0], b[1] - a[1]], v = [c[0] - b[0], c[1] - b[1]];
    turn[i] = Math.abs(Math.atan2(u[0] * v[1] - u[1] * v[0], u[0] * v[0] + u[1] * v[1])) * 180 / Math.PI;
  }
  const out = [];
  for (let i = 0; i < n; i++) {
    if (turn[i] < strokeSettings().corner_deg) continue;
    let peak = true;
    for (let k = 1; k <= 3 && peak; k++) peak = turn[i] >= turn[(i + k) % n] && turn[i] > turn[(i - k + n) % n];
    if (peak) out.push(i);
  }
  return out;
}

function smooth(P, passes, keep) {
  let Q = P;
  const n = P.length, fixed = new Set(keep);
  for (let k = 0; k < passes; k++) {
    Q = Q.map((p, i) => {
      if (fixed.has(i)) return p;
      const a = Q[(i - 1 + n) % n], b = Q[(i + 1) % n];
      return [(a[0] + 2 * p[0] + b[0]) / 4, (a[1] + 2 * p[1] + b[1]) / 4];
    });
  }
  return Q;
}

function resampleSpan(P, spacing, out) {
  // open polyline P: its first point and points every ~spacing px up to (not including) its last
  const cum = [0];
  for (let i = 1; i < P.length; i++) cum.push(cum[i - 1] + Math.hypot(P[i][0] - P[i - 1][0], P[i][1] - P[i - 1][1]));
  const total = cum[cum.length - 1];
  const k = Math.max(1, Math.round(total / spacing));
  let j = 0;
  for (let i = 0; i < k; i++) {
    const s = (total * i) / k;
    while (j < P.length - 2 && cum[j + 1] < s) j++;
    const t = cum[j + 1] > cum[j] ? (s - cum[j]) / (cum[j + 1] - cum[j]) : 0;
    out.push([P[j][0] + t * (P[j + 1][0] - P[j][0]), P[j][1] + t * (P[j + 1][1] - P[j][1])]);
  }
}

function strokeFrom(raw) {
  // the pointer samples as a closed stroke: jitter smoothed, corners kept, points every spacing_px
  const P = dedupe(raw);
  if (P.length < 3) return [];
  const cs = corners(P);
  const Q = smooth(P, strokeSettings().smoothing, cs);
  const starts = cs.length ? cs : [0];
  const out = [];
  for (let c = 0; c < starts.length; c++) {
    const a = starts[c], b = starts[(c + 1) % starts.length];
    const span = [];
    for (let i = a; ; i = (i + 1) % Q.length) { span.push(Q[i]); if (i === b && span.length > 1) break; if (span.length > Q.length + 1) break; }
    resampleSpan(span, strokeSettings().spacing_px, out);
  }
  return out.map((p) => [Math.round(p[0] * 100) / 100, Math.round(p[1] * 100) / 100]);
}

function boardPoint(ev) {
  const r = $("overlay").getBoundingClientRect();
  const v = currentView();
  return [((ev.clientX - r.left) * v.width) / r.width, ((ev.clientY - r.top) * v.height) / r.height];
}

function setupDrawing() {
  const c = $("overlay");
  c.addEventListener("pointerdown", (ev) => {
    c.setPointerCapture(ev.pointerId);
    state.drawing = true;
    state.raw = [boardPoint(ev)];
    state.result = null;
    renderOverlay();
  });
  c.addEventListener("pointermove", (ev) => {
    if (!state.drawing) return;
    const evs = ev.getCoalescedEvents ? ev.getCoalescedEvents() : [ev];
    for (const e of (evs.length ? evs : [ev])) state.raw.push(boardPoint(e));
    renderOverlay();
  });
  const finish = (ev) => {
    if (!state.drawing) return;
    state.drawing = false;
    const t0 = performance.now();
    const pts = state.raw.length >= 3 ? strokeFrom(state.raw) : [];
    state.raw = null;
    if (pts.length < 3) { message("stroke too short: draw a closed outline"); renderOverlay(); return; }
    setPoints(pts, t0);
  };
  c.addEventListener("pointerup", finish);
  c.addEventListener("pointercancel", finish);
}

function strokeKey() { return `${state.view}\u0000${$("name").value}`; }

function setPoints(pts, t0, remember = true) {
  // the points before are this stroke's previous version only if they were this stroke's
  const key = strokeKey();
  if (remember && state.points && state.pointsKey === key) {
    (state.history[key] = state.history[key] || []).push(state.points);
    state.future[key] = [];
  }
  state.points = pts;
  state.pointsKey = key;
  state.dirty = true;
  renderOverlay();
  tryStroke(t0 === undefined ? performance.now() : t0);
}

function stepHistory(from, to, none) {
  // Undo (from history to future) and Redo (the other way) of this stroke's drawing
  const key = strokeKey(), back = from[key];
  if (!back || !back.length) return message(none);
  if (state.points && state.pointsKey === key) (to[key] = to[key] || []).push(state.points);
  setPoints(back.pop(), undefined, false);
}

function leaveStroke(doing) {
  // true if the drawing may be dropped: it is in the file as shown, or the user says so
  return !state.dirty || !state.points || confirm(`Stroke ${$("name").value} in view ${state.view} is not saved: ${doing} and drop it?`);
}

function stopWaiting() {
  // the stroke being made is not waited for any more: its answer, when it comes, is ignored
  if (state.inflight) state.inflight.abort();
  state.inflight = null;
  $("busy").hidden = true;
}

async function tryStroke(t0) {
  stopWaiting();  // a new stroke supersedes the one in flight
  const ctl = new AbortController();
  state.inflight = ctl;
  const res = $("result");
  res.dataset.state = "busy";
  $("busy").hidden = false;
  let r = null, error = null;
  try {
    const surface = state.surface ? null : api("/api/surface", undefined, ctl.signal);  // alongside the first stroke
    if (surface) surface.catch(() => {});  // a refused or cancelled stroke says why; this one is read again with the next
    r = await api("/api/try", { view: state.view, name: $("name").value, points: state.points }, ctl.signal);
    if (surface) state.surface = await surface;
  } catch (e) { error = e; r = null; }
  if (ctl.signal.aborted) return;  // cancelled or superseded: not this drawing's answer
  state.inflight = null;
  $("busy").hidden = true;
  state.result = r;
  if (r) {
    message("");
    renderResult(r);
    showExample();
  } else {
    showNote("No example: see the message below.");
    message(error.message);
  }
  renderOverlay();
  render3d();
  requestAnimationFrame(() => {
    res.dataset.feedbackMs = (performance.now() - t0).toFixed(1);
    res.dataset.state = state.result ? "done" : "refused";
  });
}

function cancelStroke() {
  if (!state.inflight) return;
  stopWaiting();
  api("/api/cancel", { view: state.view }).catch(() => {});  // the server stops making it too (that stroke answers 409, unread)
  state.result = null;
  showNote("Cancelled: no example for this drawing (draw again, or Undo).");
  $("result").dataset.state = "cancelled";
  message("cancelled: the example of this stroke is not shown", true);
  renderOverlay();
  render3d();
}

function renderResult(r) {
  const ok = r.failures.length === 0;
  const cls = (good) => (good ? "good" : "bad");
  const head = el("div");
  head.append(el("strong", r.name), ` (${r.view}): `, el("span", ok ? "passes its checks" : "fails: " + r.failures.join("; "), { id: "verdict", className: cls(ok) }));
  const table = el("table");
  const row = (label, value, props) => { const tr = el("tr"); tr.append(el("td", label), el("td", value, props)); table.append(tr); };
  row("silhouette IoU", r.iou.toFixed(4), { id: "iou", className: cls(r.iou >= r.min_iou), title: `the check asks for at least ${r.min_iou}` });
  row("Hausdorff", `${(100 * r.hausdorff_rel).toFixed(2)}% of the stroke's diagonal`, { id: "hausdorff" });
  row("folded triangles", `${r.folds}`, { id: "folds", className: cls(r.folds === 0) });
  row("inverted tets", `${r.inverted_tets}`, { id: "inverted", className: cls(r.inverted_tets === 0) });
  row("fit rounds", `${r.rounds}`);
  row("example made in", `${r.server_ms.toFixed(0)} ms`);
  const res = $("result");
  res.replaceChildren(head, table, ...r.warnings.map((w) => el("div", w, { className: "hint" })));
  res.dataset.iou = r.iou;
  res.dataset.folds = r.folds;
  res.dataset.inverted = r.inverted_tets;
}

// ------------------------------------------------------------------ 2D overlay

function poly(ctx, P, close) {
  if (!P || P.length === 0) return;
  ctx.beginPath();
  ctx.moveTo(P[0][0], P[0][1]);
  for (let i = 1; i < P.length; i++) ctx.lineTo(P[i][0], P[i][1]);
  if (close) ctx.closePath();
  ctx.stroke();
}

function renderOverlay() {
  const c = $("overlay"), ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  ctx.lineJoin = "round";
  ctx.strokeStyle = "rgba(120,120,120,0.8)";
  ctx.lineWidth = 1.2;
  for (const s of state.exp.strokes) if (s.view === state.view && s.name !== $("name").value) poly(ctx, s.points, true);
  const r = state.result;
  if (r) {
    ctx.strokeStyle = "rgba(59,111,216,0.5)";  // each edge once, a little darker than two strokes of 0.35 overlapping
    ctx.lineWidth = 0.6;
    ctx.beginPath();
    const Q = r.planar.points;
    for (const [a, b] of r.planar.edges) { ctx.moveTo(Q[a][0], Q[a][1]); ctx.lineTo(Q[b][0], Q[b][1]); }
    ctx.stroke();
  }
  ctx.strokeStyle = state.raw ? "#d62728" : "rgba(214,39,40,0.55)";
  ctx.lineWidth = state.raw ? 2 : 4;
  if (state.raw) poly(ctx, state.raw, false);
  else poly(ctx, state.points, true);
  if (r) {  // on top: the outline's nodes where the fit put them (on the stroke)
    ctx.strokeStyle = "#2e7d32";
    ctx.lineWidth = 1.5;
    poly(ctx, r.fitted, true);
  }
}

// ------------------------------------------------------------------ 3D panel

function norm(v) { const l = Math.hypot(...v) || 1; return v.map((x) => x / l); }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function rotate(v, axis, ang) {  // Rodrigues
  const c = Math.cos(ang), s = Math.sin(ang), k = axis, kv = cross(k, v), kd = dot(k, v);
  return [0, 1, 2].map((i) => v[i] * c + kv[i] * s + k[i] * kd * (1 - c));
}

function resetOrbit(turned = true) {
  // the view's camera; turned: 30 degrees around and 15 down from it, so depth shows
  const m = showingSim() ? live.scene.views[0] : state.result && state.result.mesh3d;
  if (!m) return;
  let f = norm(m.target.map((t, i) => t - m.eye[i]));
  let r = norm(cross(f, m.up)), u = cross(r, f);
  if (turned) {
    f = rotate(f, u, 0.52); r = rotate(r, u, 0.52);
    f = rotate(f, r, -0.26); u = rotate(u, r, -0.26);
  }
  state.orbit = { f: norm(f), r: norm(r), u: norm(u) };
}

const SHADES = Array.from({ length: 65 }, (_, k) => { const l = 0.3 + (0.7 * k) / 64; return `rgb(${Math.round(235 * l)},${Math.round(180 * l)},${Math.round(60 * l)})`; });

function drawBody(ctx, proj, X, triangles, f, cull = false) {
  // X's surface as shaded triangles, far first (the painter's algorithm); cull: not those
  // facing away (the simulation's closed, outward-oriented surface: the near side hides them)
  const PX = X.map(proj), m = triangles.length;
  const depth = new Float64Array(m), shade = new Uint8Array(m), order = [];
  for (let k = 0; k < m; k++) {
    const [a, b, d] = triangles[k], A = X[a], B = X[b], D = X[d];
    const e1 = [B[0] - A[0], B[1] - A[1], B[2] - A[2]], e2 = [D[0] - A[0], D[1] - A[1], D[2] - A[2]];
    const n = cross(e1, e2), facing = dot(n, f) / (Math.hypot(n[0], n[1], n[2]) || 1);
    if (cull && facing > 0) continue;
    depth[k] = PX[a][2] + PX[b][2] + PX[d][2];
    shade[k] = Math.round(64 * Math.abs(facing));
    order.push(k);
  }
  order.sort((i, j) => depth[j] - depth[i]);
  for (const k of order) {
    const [a, b, d] = triangles[k];
    ctx.fillStyle = SHADES[shade[k]];
    ctx.beginPath();
    ctx.moveTo(PX[a][0], PX[a][1]); ctx.lineTo(PX[b][0], PX[b][1]); ctx.lineTo(PX[d][0], PX[d][1]); ctx.closePath();
    ctx.fill();
  }
  return PX;
}

function projector(c, ctr, scale) {
  const { f, r: right, u } = state.orbit;
  return (p) => { const d = [p[0] - ctr[0], p[1] - ctr[1], p[2] - ctr[2]]; return [c.width / 2 + scale * dot(d, right), c.height / 2 - scale * dot(d, u), dot(d, f)]; };
}

function bounds(P) {
  let lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (const p of P) for (let i = 0; i < 3; i++) { lo[i] = Math.min(lo[i], p[i]); hi[i] = Math.max(hi[i], p[i]); }
  return { ctr: lo.map((l, i) => (l + hi[i]) / 2), rad: Math.hypot(...hi.map((h, i) => h - lo[i])) / 2 || 1 };
}

function render3d() {
  const c = $("view3d"), ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  if (showingSim()) return renderSim(c, ctx);
  const r = state.result;
  if (!r) return;
  if (!state.orbit) resetOrbit();
  const m = r.mesh3d, X = m.example, V = state.surface.rest;
  const { ctr, rad } = bounds(V.concat(X));
  const scale = (0.9 * Math.min(c.width, c.height)) / (2 * rad);
  const proj = projector(c, ctr, scale);
  const PV = V.map(proj);
  drawBody(ctx, proj, X, state.surface.triangles, state.orbit.f);
  // the rest shape over it: its edges, faint
  ctx.strokeStyle = "rgba(60,60,80,0.16)";
  ctx.lineWidth = 0.5;
  ctx.beginPath();
  for (const [a, b, d] of state.surface.triangles) { ctx.moveTo(PV[a][0], PV[a][1]); ctx.lineTo(PV[b][0], PV[b][1]); ctx.lineTo(PV[d][0], PV[d][1]); }
  ctx.stroke();
}

function setupOrbit() {
  const c = $("view3d");
  let last = null;
  c.addEventListener("pointerdown", (ev) => {
    c.setPointerCapture(ev.pointerId);
    if (showingSim() && grab(ev)) return;
    last = [ev.clientX, ev.clientY];
  });
  c.addEventListener("pointermove", (ev) => {
    if (live.grab) return dragTo(ev);
    if (!last || !state.orbit) return;
    const dx = ev.clientX - last[0], dy = ev.clientY - last[1];
    last = [ev.clientX, ev.clientY];
    let { f, r, u } = state.orbit;
    f = rotate(f, u, -dx * 0.01); r = rotate(r, u, -dx * 0.01);
    f = rotate(f, r, -dy * 0.01); u = rotate(u, r, -dy * 0.01);
    state.orbit = { f: norm(f), r: norm(r), u: norm(u) };
    render3d();
  });
  const up = () => { last = null; if (live.grab) release(); };
  c.addEventListener("pointerup", up);
  c.addEventListener("pointercancel", up);
  c.addEventListener("dblclick", () => { resetOrbit(false); render3d(); });
}

// ------------------------------------------------------------------ the live simulation

const PICK_PX = 14;        // a press this near (px) a surface vertex grabs the body
const WEIGHT_FRAMES = 200; // frames of weights the plot keeps
const COLOURS = ["#888", "#d62728", "#3b6fd8", "#2e7d32", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2", "#bcbd22"];
const PARAM_LABELS = { youngs_modulus: "Young's modulus (Pa)", alpha: "alpha", beta: "beta", viscosity: "viscosity (Pa s)", damping: "damping (1/s)", gravity: "gravity (m/s\u00b2)" };

// scene: the surface and planes (GET /api/sim/scene); frame: the newest frame; X: its positions
// as [x, y, z] rows; frame box: the 3D view's fixed centre and scale; grab: the drag under way
const live = { source: null, scene: null, frame: null, X: null, box: null, weights: [], shown: [], grab: null, moving: false, pendingMove: null,
               sentAt: {}, drawnLog: [], latencies: [], applied: [], renderMs: [], drawn: 0, paramsShown: false };

const EXAMPLE_SHOW_MS = 3000;  // a new example is shown this long in the 3D view over the simulation, then the simulation again

function showingSim() { return $("sim-show").checked && live.scene !== null && live.X !== null && !(live.exampleUntil > performance.now() && state.result); }

function showExample() {
  // a stroke's new example while the simulation is in the 3D view: the example for a while (it joins the simulation meanwhile)
  if (!$("sim-show").checked || live.X === null || !state.result) return;
  live.exampleUntil = performance.now() + EXAMPLE_SHOW_MS;
  $("view3d").dataset.showing = "example";
  clearTimeout(live.exampleTimer);
  live.exampleTimer = setTimeout(() => { live.exampleUntil = 0; $("view3d").dataset.showing = "simulation"; state.orbit = null; render3d(); }, EXAMPLE_SHOW_MS);
  state.orbit = null;
  $("sim-status").textContent = `the example of ${state.result.name}; the simulation again in ${EXAMPLE_SHOW_MS / 1000} s`;
}

async function openStream() {
  // the page watches the simulation from its first press of a button (the server steps only while a page watches)
  if (live.source) return;
  live.scene = await api("/api/sim/scene");
  live.source = new EventSource("/api/sim/stream");
  live.source.addEventListener("frame", (ev) => onFrame(JSON.parse(ev.data)));
  live.source.addEventListener("error", () => { $("sim-status").textContent = "reconnecting..."; });
}

function decode(b64) {
  const bin = atob(b64), bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  const F = new Float32Array(bytes.buffer), X = new Array(F.length / 3);
  for (let i = 0; i < X.length; i++) X[i] = [F[3 * i], F[3 * i + 1], F[3 * i + 2]];
  return X;
}

function onFrame(fr) {
  live.frame = fr;  // its positions decoded when it is drawn (frames that come faster than the page draws are not)
  if (fr.X && !live.X) live.X = decode(fr.X);
  if (!live.box && live.X) {  // the view's box: the rest shape and the start, with room to move
    const b = bounds(live.scene.rest.concat(live.X));
    live.box = { ctr: b.ctr, rad: 1.6 * b.rad };
  }
  live.weights.push(fr.w);
  if (live.weights.length > WEIGHT_FRAMES) live.weights.shift();
  if (!live.paramsShown && fr.params && fr.params.solver) showParams(fr.params);
  if (!live.drawPending) { live.drawPending = true; requestAnimationFrame(drawFrame); }  // the newest frame only
}

function drawFrame() {
  live.drawPending = false;
  const fr = live.frame, now = performance.now(), v = $("view3d");
  if (fr.X && live.decoded !== fr) { live.X = decode(fr.X); live.decoded = fr; }
  if (showingSim()) { render3d(); v.dataset.showing = "simulation"; }
  renderWeights();
  live.renderMs.push(performance.now() - now);
  live.drawn += 1;
  live.shown.push(now);
  while (live.shown.length && live.shown[0] < now - 1000) live.shown.shift();
  v.dataset.frames = live.drawn;
  v.dataset.seq = fr.seq;
  v.dataset.t = fr.t;
  v.dataset.fps = live.shown.length;
  live.drawnLog.push([now, fr.drag_seq]);  // a frame may be drawn before the answer of the move it includes
  if (live.drawnLog.length > 120) live.drawnLog.shift();
  for (const k of Object.keys(live.sentAt)) {  // pointer move to the body moved, as shown
    if (+k <= fr.drag_seq) { live.latencies.push(now - live.sentAt[k]); delete live.sentAt[k]; }
  }
  if (live.latencies.length) v.dataset.latencyMs = live.latencies[live.latencies.length - 1].toFixed(1);
  $("weights").dataset.w = JSON.stringify(fr.w);
  if (fr.error) message(fr.error);
  if (!(live.exampleUntil > now)) $("sim-status").textContent = fr.error ? fr.error : `t = ${fr.t.toFixed(2)} s, ${fr.playing ? "playing" : "paused"}, ${live.shown.length} frames/s${fr.held ? `, ${fr.held} vertices held` : ""}`;
}

function renderSim(c, ctx) {
  if (!state.orbit) resetOrbit();
  const { ctr, rad } = live.box;
  const scale = (0.9 * Math.min(c.width, c.height)) / (2 * rad);
  const proj = projector(c, ctr, scale);
  live.proj = { ctr, scale };
  for (const pl of live.scene.planes) {  // a square of each plane around the body, with a grid
    const n = pl.normal, a = norm(Math.abs(n[0]) < 0.9 ? cross(n, [1, 0, 0]) : cross(n, [0, 1, 0])), b = cross(n, a);
    const o = ctr.map((x, i) => x - (dot(ctr, n) - dot(pl.point, n)) * n[i]);
    const at = (s, t) => proj(o.map((x, i) => x + rad * (s * a[i] + t * b[i])));
    ctx.fillStyle = "rgba(90,110,140,0.10)";
    ctx.strokeStyle = "rgba(90,110,140,0.35)";
    ctx.lineWidth = 0.6;
    ctx.beginPath();
    const q = [at(-1, -1), at(1, -1), at(1, 1), at(-1, 1)];
    ctx.moveTo(q[0][0], q[0][1]); for (const p of q.slice(1)) ctx.lineTo(p[0], p[1]); ctx.closePath(); ctx.fill();
    for (let k = -4; k <= 4; k++) {
      const s = k / 4, p1 = at(s, -1), p2 = at(s, 1), p3 = at(-1, s), p4 = at(1, s);
      ctx.moveTo(p1[0], p1[1]); ctx.lineTo(p2[0], p2[1]); ctx.moveTo(p3[0], p3[1]); ctx.lineTo(p4[0], p4[1]);
    }
    ctx.stroke();
  }
  live.PX = drawBody(ctx, proj, live.X, live.scene.triangles, state.orbit.f, true);
  if (live.grab && live.grab.at) {
    ctx.fillStyle = "#d62728";
    ctx.beginPath(); ctx.arc(live.grab.at[0], live.grab.at[1], 4, 0, 2 * Math.PI); ctx.fill();
  }
}

function renderWeights() {
  const c = $("weights"), ctx = c.getContext("2d"), W = live.weights;
  ctx.clearRect(0, 0, c.width, c.height);
  if (!W.length) return;
  const K = W[W.length - 1].length, y = (w) => c.height - 4 - (c.height - 8) * Math.max(0, Math.min(1, w));
  ctx.strokeStyle = "#e4e6ec";
  ctx.beginPath(); ctx.moveTo(0, y(0)); ctx.lineTo(c.width, y(0)); ctx.moveTo(0, y(1)); ctx.lineTo(c.width, y(1)); ctx.stroke();
  for (let k = 0; k < K; k++) {
    ctx.strokeStyle = COLOURS[k % COLOURS.length];
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    W.forEach((w, i) => { const x = (i * c.width) / (WEIGHT_FRAMES - 1); if (i === 0) ctx.moveTo(x, y(w[k] || 0)); else ctx.lineTo(x, y(w[k] || 0)); });
    ctx.stroke();
  }
  const names = live.frame.names;
  if (live.legend !== names.join()) {
    live.legend = names.join();
    $("sim-legend").replaceChildren(...names.flatMap((n, k) => { const sw = el("span"); sw.style.background = COLOURS[k % COLOURS.length]; return [sw, n]; }));
  }
}

function showParams(p) {
  live.paramsShown = true;
  const box = $("sim-params");
  const keys = p.solver === "fem" ? ["youngs_modulus", "beta", "viscosity", "gravity"] : ["alpha", "beta", "damping", "gravity"];
  box.replaceChildren(...keys.map((k) => {
    const lab = el("label", PARAM_LABELS[k] + " ");
    lab.append(el("input", undefined, { id: `param-${k}`, value: String(p[k]), type: "text" }));
    return lab;
  }));
  const apply = el("button", "Apply", { id: "sim-apply", title: "these values in the running simulation (checked against the experiment schema's bounds)" });
  const save = el("button", "Save parameters", { id: "sim-save-params", title: "write them into the file's [simulation] table (a backup keeps the previous version)" });
  apply.addEventListener("click", async () => {
    const values = {};
    for (const k of keys) {
      const v = Number($(`param-${k}`).value);
      if ($(`param-${k}`).value.trim() === "" || !Number.isFinite(v)) return message(`${k} must be a number`);
      if (v !== p[k]) values[k] = v;
    }
    if (!Object.keys(values).length) return message("no parameter changed");
    try { await api("/api/sim/params", { values }); Object.assign(p, values); message(`applied ${Object.keys(values).join(", ")}`, true); } catch (e) { message(e.message); }
  });
  save.addEventListener("click", async () => {
    try {
      const r = await api("/api/sim/save-params", {});
      edited(r.backup);
      message(`saved ${r.saved.join(", ")} into ${r.file} (the previous version is ${r.backup})`, true);
    } catch (e) { message(e.message); }
  });
  box.append(apply, save);
}

async function control(action) {
  try {
    await openStream();
    $("sim-show").checked = true;
    const r = await api("/api/sim/control", { action });
    if (r.error) message(r.error);
  } catch (e) { message(e.message); }
}

function canvasPoint(ev) {
  const c = $("view3d"), r = c.getBoundingClientRect();
  return [((ev.clientX - r.left - c.clientLeft) * c.width) / c.clientWidth, ((ev.clientY - r.top - c.clientTop) * c.height) / c.clientHeight];
}

function grab(ev) {
  // the surface vertex nearest the pointer on the screen, if near enough: the drag's handle
  if (!live.PX) return false;
  const [x, y] = canvasPoint(ev);
  let best = -1, bd = PICK_PX;
  live.PX.forEach((p, i) => { const d = Math.hypot(p[0] - x, p[1] - y); if (d < bd || (d === bd && best >= 0 && p[2] < live.PX[best][2])) { bd = d; best = i; } });
  if (best < 0) return false;
  const g = { vertex: best, point: null, at: [x, y] };
  live.grab = g;
  g.req = api("/api/sim/grab", { vertex: best }).then((r) => { g.point = r.point; if (g.pendingAt) dragTo(null); }).catch((e) => { live.grab = null; message(e.message); });
  $("view3d").dataset.grabbed = best;
  return true;
}

function dragTo(ev) {
  // the pointer's point in the plane through the grabbed point facing the camera
  const g = live.grab;
  if (ev) g.at = canvasPoint(ev);
  if (!g.point || !live.proj) { g.pendingAt = true; return; }
  const c = $("view3d"), { ctr, scale } = live.proj, { f, r, u } = state.orbit;
  const depth = dot(g.point.map((x, i) => x - ctr[i]), f);
  const sx = (g.at[0] - c.width / 2) / scale, sy = -(g.at[1] - c.height / 2) / scale;
  const point = ctr.map((x, i) => x + sx * r[i] + sy * u[i] + depth * f[i]);
  live.pendingMove = { point, t: performance.now() };  // t: the pointer's move, for the latency the page shows
  sendMove();
}

async function sendMove() {
  // one move in flight at a time; the newest point waits for it (stale ones dropped)
  if (live.moving || !live.pendingMove || !live.grab) return;
  const { point, t } = live.pendingMove;
  live.pendingMove = null;
  live.moving = true;
  try {
    const r = await api("/api/sim/move", { point });
    const drawn = live.drawnLog.find(([at, seq]) => seq >= r.drag_seq && at >= t);
    if (drawn) live.latencies.push(drawn[0] - t);  // drawn already, before this answer came
    else live.sentAt[r.drag_seq] = t;
    live.applied.push(performance.now() - t);  // pointer move to the server's handle moved (the bench's breakdown)
  } catch (e) { message(e.message); }
  live.moving = false;
  sendMove();
}

async function release() {
  const g = live.grab;
  live.grab = null;
  live.pendingMove = null;
  delete $("view3d").dataset.grabbed;
  await g.req;  // let go after the grab, not before it
  try { await api("/api/sim/release", {}); $("sim-save-gesture").disabled = false; } catch (e) { message(e.message); }
}

function setupSimulation() {
  for (const a of ["play", "pause", "step", "reset"]) $(`sim-${a}`).addEventListener("click", () => control(a));
  $("sim-show").addEventListener("change", () => { state.orbit = null; render3d(); });
  $("sim-save-gesture").addEventListener("click", async () => {
    try {
      const r = await api("/api/sim/save-gesture", {});
      edited(r.backup);
      $("sim-save-gesture").disabled = true;
      message(`saved ${r.saved} into ${r.file} (the previous version is ${r.backup})`, true);
    } catch (e) { message(e.message); }
  });
}

// ------------------------------------------------------------------ the experiment file

function currentView() { return state.exp.views.find((v) => v.name === state.view); }

function renderStrokeList() {
  const ul = $("strokes");
  ul.replaceChildren();
  for (const s of state.exp.strokes) {
    const li = document.createElement("li");
    li.textContent = `${s.name} (${s.view}, ${s.points.length} points)`;
    li.dataset.name = s.name;
    if (s.name === $("name").value) li.className = "current";
    li.addEventListener("click", () => {
      if (!leaveStroke(`open stroke ${s.name}`)) return;
      $("name").value = s.name;
      if (s.view !== state.view) selectView(s.view);
      setPoints(s.points);
      state.dirty = false;  // as the file has it
      renderStrokeList();
    });
    ul.appendChild(li);
  }
}

function selectView(name) {
  state.view = name;
  $("view").value = name;
  const v = currentView();
  const img = $("picture"), c = $("overlay"), board = $("board");
  img.src = `/api/picture?view=${encodeURIComponent(name)}`;
  img.width = v.width; img.height = v.height;
  c.width = v.width; c.height = v.height;
  board.style.width = `${v.width}px`; board.style.height = `${v.height}px`;
  stopWaiting();
  state.points = null; state.result = null; state.orbit = null; state.pointsKey = null; state.dirty = false;
  showNote("No stroke yet.");
  delete $("result").dataset.state;
  message("");
  renderOverlay();
  render3d();
}

function freshName() {
  const taken = new Set(state.exp.strokes.map((s) => s.name));
  let i = 1;
  while (taken.has(`stroke${i}`)) i++;
  return `stroke${i}`;
}

async function reload() {
  state.exp = await api("/api/experiment");
  renderStrokeList();
}

function fileButtons() {
  $("undo-file").disabled = state.fileUndo.length === 0;
  $("redo-file").disabled = state.fileRedo.length === 0;
}

function edited(backup) {
  // a save or delete of this page: undone by restoring the backup it made
  state.fileUndo.push(backup);
  state.fileRedo = [];
  fileButtons();
}

async function restore(from, to, what) {
  const backup = from.pop();
  try {
    const r = await api("/api/restore", { backup });
    to.push(r.backup);  // what the file was: restoring it takes this back
    await reload();
    renderOverlay();
    message(`${what}: ${r.file} is as ${r.restored} has it (what it was is ${r.backup})`, true);
  } catch (e) {
    from.push(backup);
    message(e.message);
  }
  fileButtons();
}

async function main() {
  state.exp = await api("/api/experiment");
  while (!state.exp.ready) {  // the server answers at once; the kernels and the mesh are prepared behind it
    document.body.dataset.preparing = "1";
    $("result").textContent = `Preparing: ${state.exp.preparing}...`;
    if (state.exp.preparing.startsWith("preparing failed")) return message(state.exp.preparing);
    await new Promise((done) => setTimeout(done, 500));
    state.exp = await api("/api/experiment");
  }
  delete document.body.dataset.preparing;
  showNote("No stroke yet.");
  $("name").value = freshName();
  $("file").textContent = `${state.exp.name} (${state.exp.file})`;
  for (const v of state.exp.views) {
    const o = document.createElement("option");
    o.value = o.textContent = v.name;
    $("view").appendChild(o);
  }
  $("view").addEventListener("change", () => {
    if (!leaveStroke(`switch to view ${$("view").value}`)) { $("view").value = state.view; return message("still in view " + state.view); }
    selectView($("view").value);
  });
  $("name").addEventListener("input", () => { renderStrokeList(); renderOverlay(); });
  $("undo").addEventListener("click", () => stepHistory(state.history, state.future, "nothing to undo for this stroke"));
  $("redo").addEventListener("click", () => stepHistory(state.future, state.history, "nothing to redo for this stroke"));
  $("cancel").addEventListener("click", cancelStroke);
  $("clear").addEventListener("click", () => {
    stopWaiting();
    state.points = null; state.result = null; state.dirty = false;
    renderOverlay(); render3d(); showNote("No stroke yet."); message("");
  });
  $("save").addEventListener("click", async () => {
    if (!state.points) return message("draw a stroke first");
    const name = $("name").value, there = state.exp.strokes.find((s) => s.name === name);
    if (there && (there.view !== state.view || there.svg) && !confirm(`Stroke ${name} is in the file already (${there.svg ? "read from " + there.svg : "in view " + there.view}): replace it?`)) return message("not saved");
    if (state.result && state.result.failures.length && !confirm(`This example fails its checks (${state.result.failures.join("; ")}): sketchex run will stop on it. Save anyway?`)) return message("not saved");
    try {
      const r = await api("/api/save", { view: state.view, name, points: state.points });
      edited(r.backup);
      state.dirty = false;
      await reload();  // the list shows the saved stroke before the page says it is saved
      $("name").value = freshName();  // so the next stroke is a new one, not this one replaced
      state.pointsKey = strokeKey();
      renderStrokeList();
      renderOverlay();
      message(`saved ${r.saved} into ${r.file} (the previous version is ${r.backup}); the next stroke is ${$("name").value}`, true);
    } catch (e) { message(e.message); }
  });
  $("delete").addEventListener("click", async () => {
    const name = $("name").value;
    if (!state.exp.strokes.some((s) => s.name === name)) return message(`no stroke named ${name} in the file`);
    if (!confirm(`Delete stroke ${name} from ${state.exp.file}? (Undo file edit brings it back)`)) return message("not deleted");
    try {
      const r = await api("/api/delete", { name });
      edited(r.backup);
      await reload();
      renderOverlay();
      message(`deleted ${r.deleted} from ${r.file} (the previous version is ${r.backup})`, true);
    } catch (e) { message(e.message); }
  });
  $("undo-file").addEventListener("click", () => restore(state.fileUndo, state.fileRedo, "undone"));
  $("redo-file").addEventListener("click", () => restore(state.fileRedo, state.fileUndo, "redone"));
  setupDrawing();
  setupOrbit();
  setupSimulation();
  selectView(state.exp.views[0].name);
  renderStrokeList();
  document.body.dataset.ready = "1";
}

main().catch((e) => message(e.message));
