"""Compiled twin of :mod:`sketchex.example.improved.repair` (numba): the per-vertex max-min step and the sweeps.

``vertex_rows`` builds the linear program of one vertex (the same rows as
``repair.vertex_rows_reference``), ``interior_point_lp`` solves it (``repair.solve_lp_reference``
is SciPy's HiGHS on the same rows), ``repair_sweeps`` runs the sweeps of
``repair.repair_sweeps_reference``. Each is tested against its twin.

About 600 lines: one solver. numba compiles a kernel together with the helpers it calls
(the rows, the LP, the cluster step), so they stay in the module of the sweeps.
"""

from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from ...tolerances import REPAIR_CLUSTER_ROUNDS as CLUSTER_ROUNDS
from ...tolerances import REPAIR_PATIENCE as PATIENCE
from ...tolerances import REPAIR_STALL_SWEEPS as STALL_SWEEPS
from ...tolerances import REPAIR_STROKE_GAP_KEPT as STROKE_GAP_KEPT
from ...tolerances import REPAIR_STROKE_ROWS as STROKE_ROWS

MAX_ROWS = 512  # rows of one vertex's program (its tets, triangles, stroke and box rows)


class Problem(NamedTuple):
    """What the sweeps read and never write: the elements, the moves' bounds, the rules
    (built by ``repair.Repair.run`` and ``planar.PictureMap``; the numpy twins take it too)."""

    kind: np.ndarray  # (n,) int64: 0 fixed, 1 slides at its depth, 2 moves in 3D, 3 on the outline
    off: np.ndarray  # (n, 2) screen position at view x, y = 0 (depth fixed) ...
    scale: np.ndarray  # (n, 2) ... and per unit of view x, y
    T: np.ndarray  # (m, 4) int64 tets
    wt: np.ndarray  # (m,) rest volumes
    vt_ptr: np.ndarray  # (n + 1,) int64: tets of vertex v are vt_idx[vt_ptr[v]:vt_ptr[v + 1]]
    vt_idx: np.ndarray
    F: np.ndarray  # (f, 3) int64 surface triangles
    wf: np.ndarray  # (f,) rest screen areas (0: edge-on, no orientation to keep)
    vf_ptr: np.ndarray  # (n + 1,) int64: triangles of vertex v
    vf_idx: np.ndarray
    home: np.ndarray  # (n, 3) where the map put each vertex (screen for kinds 1, 3; view for 2)
    radius: np.ndarray  # (n,) a move's box half-width
    S: np.ndarray  # (s, 2) the stroke, positive shoelace area (surface vertices stay inside)
    max_sweeps: int
    margin: float  # an element at or below this relative measure is bad
    target: float  # what a move aims its elements at
    stop: np.ndarray  # (1,) int64: nonzero, the sweeps stop (``stop.Stop.flag``, set from another thread)


class Scratch(NamedTuple):
    """Work arrays of one run of the sweeps (rows of a program, an element set, queue marks)."""

    A: np.ndarray  # (MAX_ROWS, 13)
    b: np.ndarray  # (MAX_ROWS,)
    soft: np.ndarray  # (MAX_ROWS,) bool: element rows (carry the bound t)
    et: np.ndarray  # (MAX_ROWS,) int64: a cluster's tets ...
    ef: np.ndarray  # ... and triangles
    mark_t: np.ndarray  # (m,) bool
    mark_f: np.ndarray  # (f,) bool
    inq: np.ndarray  # (n,) bool: in the queue
    moved_at: np.ndarray  # (n,) int64: the move count when the vertex last moved
    moves: np.ndarray  # (1,) int64: moves so far (a clock: a joint move that failed is not tried
    failed_t: np.ndarray  # (m,) int64  again on a tet or triangle whose neighbourhood has not moved since)
    failed_f: np.ndarray  # (f,) int64


@nb.njit(cache=True)
def new_scratch(n, mt, mf):
    """The :class:`Scratch` of a run over ``n`` vertices, ``mt`` tets and ``mf`` triangles."""
    return Scratch(np.zeros((MAX_ROWS, 13)), np.zeros(MAX_ROWS), np.zeros(MAX_ROWS, np.bool_), np.zeros(MAX_ROWS, np.int64), np.zeros(MAX_ROWS, np.int64),
                   np.zeros(mt, np.bool_), np.zeros(mf, np.bool_), np.zeros(n, np.bool_), np.zeros(n, np.int64), np.zeros(1, np.int64), np.full(mt, -1, np.int64), np.full(mf, -1, np.int64))


@nb.njit(cache=True, inline="always")
def _det3(ax, ay, az, bx, by, bz, cx, cy, cz):
    return ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)


@nb.njit(cache=True)
def tet_volume(X, T, e):
    a, b, c, d = T[e, 0], T[e, 1], T[e, 2], T[e, 3]
    return _det3(X[b, 0] - X[a, 0], X[b, 1] - X[a, 1], X[b, 2] - X[a, 2], X[c, 0] - X[a, 0], X[c, 1] - X[a, 1], X[c, 2] - X[a, 2],
                 X[d, 0] - X[a, 0], X[d, 1] - X[a, 1], X[d, 2] - X[a, 2]) / 6.0


@nb.njit(cache=True)
def tri_area(U, F, e):
    a, b, c = F[e, 0], F[e, 1], F[e, 2]
    return 0.5 * ((U[b, 0] - U[a, 0]) * (U[c, 1] - U[a, 1]) - (U[b, 1] - U[a, 1]) * (U[c, 0] - U[a, 0]))


@nb.njit(cache=True)
def _solve_dense(H, g, k):
    """``H[:k, :k] x = g[:k]`` by Gaussian elimination with partial pivoting; ok flag."""
    A = H[:k, :k].copy()
    b = g[:k].copy()
    for i in range(k):
        p = i
        for r in range(i + 1, k):
            if abs(A[r, i]) > abs(A[p, i]):
                p = r
        if abs(A[p, i]) < 1e-300:
            return np.zeros(k), False
        if p != i:
            for c in range(k):
                A[i, c], A[p, c] = A[p, c], A[i, c]
            b[i], b[p] = b[p], b[i]
        for r in range(i + 1, k):
            f = A[r, i] / A[i, i]
            for c in range(i, k):
                A[r, c] -= f * A[i, c]
            b[r] -= f * b[i]
    x = np.zeros(k)
    for i in range(k - 1, -1, -1):
        s = b[i]
        for c in range(i + 1, k):
            s -= A[i, c] * x[c]
        x[i] = s / A[i, i]
    return x, True


@nb.njit(cache=True)
def interior_point_lp(A, b, y0, tol=1e-9, iterations=60):
    """Maximise ``y[-1]`` subject to ``A y <= b`` from the strictly feasible ``y0``.

    Mehrotra's predictor-corrector primal-dual interior-point method (Nocedal and Wright,
    Numerical Optimization, algorithm 14.3), with the dual started at ``1 / slack``: about 11
    iterations on the repair's programs, against about 80 Newton steps of the log barrier it
    replaced (5x faster per program). Like the barrier it ends strictly inside the feasible
    set, off the bounds of the optimal face: a vertex optimum (a simplex or active-set
    solver's) puts a move's other elements and box rows at their bounds, and the repair was
    worse with it (tried). Stops when the mean complementarity and the dual residual are
    below ``tol``: within ``m * tol`` of the optimum in ``y[-1]``.

    Each row is read through its nonzero columns only (a joint move's element row has those
    of the vertices in it, a box row one): the same sums, term for term, a few times faster
    on the repair's joint programs.
    """
    m, k = A.shape
    y = y0.copy()
    nz = np.empty((m, k), np.int64)  # the nonzero columns of each row ...
    cnt = np.zeros(m, np.int64)  # ... how many
    for i in range(m):
        for j in range(k):
            if A[i, j] != 0.0:
                nz[i, cnt[i]] = j
                cnt[i] += 1
    s = np.empty(m)  # slacks b - A y, kept positive
    lam = np.empty(m)  # multipliers, kept positive
    for i in range(m):
        acc = b[i]
        for jj in range(cnt[i]):
            j = nz[i, jj]
            acc -= A[i, j] * y[j]
        s[i] = acc
        lam[i] = 1.0 / acc
    M = np.zeros((k, k))
    rd = np.zeros(k)
    r = np.zeros(k)
    ds = np.empty(m)
    dl = np.empty(m)
    w = np.empty(m)
    for _ in range(iterations):
        mu = 0.0
        for i in range(m):
            mu += s[i] * lam[i]
        mu /= m
        rd[:] = 0.0  # dual residual e_k - A^T lam
        rd[k - 1] = 1.0
        for i in range(m):
            for jj in range(cnt[i]):
                j = nz[i, jj]
                rd[j] -= A[i, j] * lam[i]
        rn = 0.0
        for j in range(k):
            rn = max(rn, abs(rd[j]))
        if mu <= 0.0 or (mu < tol and rn < tol):
            break
        M[:, :] = 0.0  # A^T diag(lam / s) A
        for i in range(m):
            di = lam[i] / s[i]
            for jj in range(cnt[i]):
                j = nz[i, jj]
                aj = A[i, j] * di
                for ll in range(cnt[i]):
                    l = nz[i, ll]
                    M[j, l] += aj * A[i, l]
        for j in range(k):
            M[j, j] += 1e-14 * (1.0 + M[j, j])
        # predictor (affine scaling): complementarity to zero
        for j in range(k):
            r[j] = rd[j]
        for i in range(m):
            for jj in range(cnt[i]):
                j = nz[i, jj]
                r[j] += A[i, j] * lam[i]
        dy, ok = _solve_dense(M, r, k)
        if not ok:
            break
        ap, ad = 1.0, 1.0
        for i in range(m):
            a = 0.0
            for jj in range(cnt[i]):
                j = nz[i, jj]
                a += A[i, j] * dy[j]
            ds[i] = -a
            dl[i] = -lam[i] - lam[i] * ds[i] / s[i]
            if ds[i] < 0 and -s[i] / ds[i] < ap:
                ap = -s[i] / ds[i]
            if dl[i] < 0 and -lam[i] / dl[i] < ad:
                ad = -lam[i] / dl[i]
        mu_aff = 0.0
        for i in range(m):
            mu_aff += (s[i] + ap * ds[i]) * (lam[i] + ad * dl[i])
        sigma = (mu_aff / m / mu) ** 3
        # corrector: centred on sigma mu, with the predictor's second-order term
        for i in range(m):
            w[i] = (sigma * mu - s[i] * lam[i] - ds[i] * dl[i]) / s[i]
        for j in range(k):
            r[j] = rd[j]
        for i in range(m):
            for jj in range(cnt[i]):
                j = nz[i, jj]
                r[j] -= A[i, j] * w[i]
        dy, ok = _solve_dense(M, r, k)
        if not ok:
            break
        ap, ad = 1.0, 1.0  # separate primal and dual steps, 0.99 of the way to the boundary
        for i in range(m):
            a = 0.0
            for jj in range(cnt[i]):
                j = nz[i, jj]
                a += A[i, j] * dy[j]
            ds[i] = -a
            dl[i] = w[i] + lam[i] * a / s[i]
            if ds[i] < 0 and -0.99 * s[i] / ds[i] < ap:
                ap = -0.99 * s[i] / ds[i]
            if dl[i] < 0 and -0.99 * lam[i] / dl[i] < ad:
                ad = -0.99 * lam[i] / dl[i]
        for j in range(k):
            y[j] += ap * dy[j]
        for i in range(m):
            s[i] += ap * ds[i]
            lam[i] += ad * dl[i]
    return y


@nb.njit(cache=True)
def _place(Xv, U, off, scale, v, kind, x):
    """Put vertex ``v`` at ``x``: a screen position (kinds 1 and 3, depth fixed) or a view
    position (kind 2)."""
    if kind == 2:
        Xv[v, 0], Xv[v, 1], Xv[v, 2] = x[0], x[1], x[2]
    else:
        U[v, 0], U[v, 1] = x[0], x[1]
        Xv[v, 0] = (x[0] - off[v, 0]) / scale[v, 0]
        Xv[v, 1] = (x[1] - off[v, 1]) / scale[v, 1]


@nb.njit(cache=True)
def _position(v, kind, U, Xv, d, x):
    """The position of vertex ``v`` moved by ``d``, into ``x``: screen (kinds 1, 3) or view (kind 2)."""
    if kind == 2:
        x[0] = Xv[v, 0] + d[0]
        x[1] = Xv[v, 1] + d[1]
        x[2] = Xv[v, 2] + d[2]
    else:
        x[0] = U[v, 0] + d[0]
        x[1] = U[v, 1] + d[1]


@nb.njit(cache=True)
def stroke_rows(x0, kv, h, S, A, b, soft, m, col, width):
    """Rows keeping the screen vertex at ``x0`` inside the stroke ``S`` (positive shoelace
    area) through a move of at most ``h`` per coordinate, written from row ``m`` with the
    move's two unknowns at columns ``col, col + 1`` of ``width`` columns; returns the next row.

    Every stroke segment within ``2 h`` gets a row (the nearest ``STROKE_ROWS`` if more), a
    line the vertex may not cross that separates it from the whole segment: the segment's own
    line where the vertex is on its inner side (so a straight run of the stroke is one line,
    however finely sampled), else (beyond it, by a reflex corner) the line through the
    segment's nearest point perpendicular to the gap. So no move crosses the stroke, at a
    corner or across a narrow slit as anywhere. A move closes at most ``STROKE_GAP_KEPT`` of
    a gap; a vertex on a segment (an outline vertex, kind 3) may move inward. A surface vertex
    already outside the stroke gets no row.
    """
    ns = S.shape[0]
    inside = False
    for j in range(ns):  # crossing number
        ay, by = S[j, 1], S[(j + 1) % ns, 1]
        if (ay > x0[1]) != (by > x0[1]):
            if x0[0] < S[j, 0] + (x0[1] - ay) * (S[(j + 1) % ns, 0] - S[j, 0]) / (by - ay):
                inside = not inside
    dist2 = np.empty(ns)
    near = np.empty((ns, 2))
    cand = np.empty(ns, np.int64)
    nc = 0
    for j in range(ns):
        ax, ay = S[j, 0], S[j, 1]
        dx, dy = S[(j + 1) % ns, 0] - ax, S[(j + 1) % ns, 1] - ay
        ll = dx * dx + dy * dy
        t = ((x0[0] - ax) * dx + (x0[1] - ay) * dy) / ll if ll > 0 else 0.0
        t = min(1.0, max(0.0, t))
        near[j, 0], near[j, 1] = ax + t * dx, ay + t * dy
        ex, ey = near[j, 0] - x0[0], near[j, 1] - x0[1]
        dist2[j] = ex * ex + ey * ey
        if dist2[j] < 4 * h * h and ll > 0:
            cand[nc] = j
            nc += 1
    cand = cand[:nc]
    if nc > STROKE_ROWS:
        cand = np.sort(cand[np.argsort(dist2[cand], kind="mergesort")[:STROKE_ROWS]])
    touch = 1e-9 * h
    for j in cand:
        if not (kv == 3 or inside or dist2[j] <= touch * touch):
            continue
        ax, ay = S[j, 0], S[j, 1]
        nx, ny = S[(j + 1) % ns, 1] - ay, -(S[(j + 1) % ns, 0] - ax)
        ln = np.sqrt(nx * nx + ny * ny)
        nx, ny = nx / ln, ny / ln  # the segment's outward normal
        gap = -(nx * (x0[0] - ax) + ny * (x0[1] - ay))  # to its line, positive on the inner side
        if dist2[j] <= touch * touch:
            rhs = max(gap, touch)  # on it: may move inward (round-off outward)
        elif gap > 0:
            rhs = STROKE_GAP_KEPT * gap
        else:  # beyond its line (by a reflex corner): the line through its nearest point
            dd = np.sqrt(dist2[j])
            nx, ny = (near[j, 0] - x0[0]) / dd, (near[j, 1] - x0[1]) / dd
            rhs = STROKE_GAP_KEPT * dd
        for l in range(width):
            A[m, l] = 0.0
        A[m, col], A[m, col + 1] = nx, ny
        b[m] = rhs
        soft[m] = False
        m += 1
    return m


@nb.njit(cache=True)
def vertex_rows(v, Xv, U, p, A, b, soft):
    """The rows of vertex ``v``'s program ``A [d, t] <= b`` over its move ``d`` and the
    quality bound ``t``; returns (rows, unknowns in d, worst element measure).

    Element rows (soft, carry ``t``): the relative measure ``q_e(d) / w_e >= t`` of each
    incident tet (signed volume over rest volume) and, for surface vertices, of each incident
    oriented surface triangle (signed screen area over rest area); both are affine in ``d``.
    Hard rows: at most ``radius`` per coordinate from where it is and ``4 radius`` from
    ``home`` (outline vertices, kind 3: ``radius`` from ``home``, their place on the stroke);
    surface and outline vertices stay inside the stroke (:func:`stroke_rows`). ``p``: the
    :class:`Problem`; the rows are written into ``A``, ``b``, ``soft``.
    """
    kind, off, scale, T, wt, vt_ptr, vt_idx, F, wf, vf_ptr, vf_idx, home, radius, S = p.kind, p.off, p.scale, p.T, p.wt, p.vt_ptr, p.vt_idx, p.F, p.wf, p.vf_ptr, p.vf_idx, p.home, p.radius, p.S
    kv = kind[v]
    k = 3 if kv == 2 else 2
    screen = kv != 2
    m = 0
    worst = 1e300
    h = radius[v]
    x0 = np.empty(3)
    x = np.empty(3)
    d = np.zeros(3)
    _position(v, kv, U, Xv, d, x0)
    keep = np.empty(5)  # the vertex's own values, restored exactly after each probe
    keep[0], keep[1], keep[2], keep[3], keep[4] = Xv[v, 0], Xv[v, 1], Xv[v, 2], U[v, 0], U[v, 1]
    for ip in range(vt_ptr[v], vt_ptr[v + 1]):
        e = vt_idx[ip]
        q0 = tet_volume(Xv, T, e)
        for j in range(k):
            d[j] = h
            _position(v, kv, U, Xv, d, x)
            _place(Xv, U, off, scale, v, kv, x)
            A[m, j] = -(tet_volume(Xv, T, e) - q0) / (h * wt[e])
            Xv[v, 0], Xv[v, 1], Xv[v, 2], U[v, 0], U[v, 1] = keep[0], keep[1], keep[2], keep[3], keep[4]
            d[j] = 0.0
        A[m, k] = 1.0
        b[m] = q0 / wt[e]
        soft[m] = True
        worst = min(worst, b[m])
        m += 1
        if m >= A.shape[0] - 2 * k - STROKE_ROWS:
            break
    if screen:
        for ip in range(vf_ptr[v], vf_ptr[v + 1]):
            e = vf_idx[ip]
            if wf[e] == 0.0:  # edge-on at rest: no orientation to keep
                continue
            q0 = tri_area(U, F, e)
            for j in range(k):
                d[j] = h
                _position(v, kv, U, Xv, d, x)
                U[v, 0], U[v, 1] = x[0], x[1]
                A[m, j] = -(tri_area(U, F, e) - q0) / (h * wf[e])
                U[v, 0], U[v, 1] = x0[0], x0[1]
                d[j] = 0.0
            A[m, k] = 1.0
            b[m] = q0 / wf[e]
            soft[m] = True
            worst = min(worst, b[m])
            m += 1
            if m >= A.shape[0] - 2 * k - STROKE_ROWS:
                break
    if screen and S.shape[0] >= 3:
        m = stroke_rows(x0, kv, h, S, A, b, soft, m, 0, k + 1)
    for j in range(k):
        for l in range(k + 1):
            A[m, l] = 0.0
            A[m + 1, l] = 0.0
        reach = h if kv == 3 else 4 * h
        up = min(h, home[v, j] + reach - x0[j])
        down = min(h, x0[j] - home[v, j] + reach)
        A[m, j] = 1.0
        b[m] = max(up, 1e-12 * h)
        A[m + 1, j] = -1.0
        b[m + 1] = max(down, 1e-12 * h)
        soft[m] = False
        soft[m + 1] = False
        m += 2
    return m, k, worst


@nb.njit(cache=True)
def _queue_star(v, p, inq, nq):
    """The movable vertices of ``v``'s elements not queued yet, onto ``nq``."""
    kind, T, vt_ptr, vt_idx, F, vf_ptr, vf_idx = p.kind, p.T, p.vt_ptr, p.vt_idx, p.F, p.vf_ptr, p.vf_idx
    for ip in range(vt_ptr[v], vt_ptr[v + 1]):
        e = vt_idx[ip]
        for c in range(4):
            u = T[e, c]
            if kind[u] != 0 and not inq[u]:
                inq[u] = True
                nq.append(u)
    if kind[v] != 2:
        for ip in range(vf_ptr[v], vf_ptr[v + 1]):
            e = vf_idx[ip]
            for c in range(3):
                u = F[e, c]
                if kind[u] != 0 and not inq[u]:
                    inq[u] = True
                    nq.append(u)


@nb.njit(cache=True)
def count_bad(Xv, U, p):
    """Tets and oriented triangles whose relative measure is at most ``p.margin``, and the smallest measure."""
    T, wt, F, wf, margin = p.T, p.wt, p.F, p.wf, p.margin
    c, low = 0, 1e300
    for e in range(T.shape[0]):
        r = tet_volume(Xv, T, e) / wt[e]
        low = min(low, r)
        c += r <= margin
    for e in range(F.shape[0]):
        if wf[e] != 0.0:
            r = tri_area(U, F, e) / wf[e]
            low = min(low, r)
            c += r <= margin
    return c, low


@nb.njit(cache=True)
def _sweeps(q, Xv, U, p, w):
    """Sweeps of single-vertex max-min moves from the queue ``q``, until it is empty, or the
    number of bad elements has not fallen for ``STALL_SWEEPS`` sweeps; returns (sweeps, moves)."""
    kind, off, scale, max_sweeps, margin, target = p.kind, p.off, p.scale, p.max_sweeps, p.margin, p.target
    A, b, soft, inq = w.A, w.b, w.soft, w.inq
    sweeps, moves = 0, 0
    best, _ = count_bad(Xv, U, p)
    stale = 0
    while len(q) > 0 and sweeps < max_sweeps and stale < STALL_SWEEPS and p.stop[0] == 0:
        sweeps += 1
        nq = nb.typed.List.empty_list(nb.int64)
        for v in q:
            inq[v] = False
        for v in q:
            m, k, worst = vertex_rows(v, Xv, U, p, A, b, soft)
            if worst > margin:
                continue
            y0 = np.zeros(k + 1)
            y0[k] = worst - 1e-3 * (1.0 + abs(worst))
            y = interior_point_lp(A[:m, : k + 1], b[:m], y0)
            tstar = y[k]
            # the smallest blend toward the optimum that mends the elements (all of it when
            # they cannot be mended)
            goal = min(target, 0.5 * tstar) if tstar > margin else tstar
            lam = 0.0
            for i in range(m):
                if not soft[i] or b[i] >= goal:
                    continue
                r1 = b[i]
                for j in range(k):
                    r1 -= A[i, j] * y[j]
                if r1 > b[i]:
                    lam = max(lam, (goal - b[i]) / (r1 - b[i]))
            lam = min(lam, 1.0)
            # a vertex that cannot mend its elements alone waits a few sweeps: a neighbour
            # may mend them with a small move where its own best move would be large
            if tstar > worst and (tstar > margin or sweeps > PATIENCE):
                dd = np.zeros(3)
                for j in range(k):
                    dd[j] = lam * y[j]
                x = np.empty(3)
                _position(v, kind[v], U, Xv, dd, x)
                _place(Xv, U, off, scale, v, kind[v], x)
                _moved(w, v)
                moves += 1
            if tstar <= margin:
                _queue_star(v, p, inq, nq)
        q = nq
        c, _ = count_bad(Xv, U, p)
        if c < best:
            best, stale = c, 0
        else:
            stale += 1
    for v in q:
        inq[v] = False
    return sweeps, moves


@nb.njit(cache=True)
def _moved(w, v):
    w.moves[0] += 1
    w.moved_at[v] = w.moves[0]


@nb.njit(cache=True)
def _last_move_around(cl, p, w):
    """The move count when a vertex of an element around the vertices ``cl`` last moved:
    a joint move's program reads these positions only."""
    last = 0
    for a in range(cl.shape[0]):
        v = cl[a]
        for ip in range(p.vt_ptr[v], p.vt_ptr[v + 1]):
            e = p.vt_idx[ip]
            for cc in range(4):
                last = max(last, w.moved_at[p.T[e, cc]])
        for ip in range(p.vf_ptr[v], p.vf_ptr[v + 1]):
            e = p.vf_idx[ip]
            for cc in range(3):
                last = max(last, w.moved_at[p.F[e, cc]])
    return last


@nb.njit(cache=True)
def cluster_step(cl, Xv, U, p, frac, w):
    """One joint move of the vertices ``cl`` (those of an element no single vertex mends).

    The measures of every element around them, linearised in the moves (exact in each
    vertex alone, bilinear jointly), give one program as in :func:`vertex_rows` with boxes
    of ``frac`` times each vertex's radius; the move is kept if the exact measures show a
    better minimum and no more bad elements. Returns True when kept.
    """
    kind, off, scale, T, wt, vt_ptr, vt_idx, F, wf, vf_ptr, vf_idx, home, radius, S, margin = (p.kind, p.off, p.scale, p.T, p.wt, p.vt_ptr, p.vt_idx, p.F, p.wf, p.vf_ptr, p.vf_idx,
                                                                                          p.home, p.radius, p.S, p.margin)
    A, b, soft, et, ef, mark_t, mark_f = w.A, w.b, w.soft, w.et, w.ef, w.mark_t, w.mark_f
    c = len(cl)
    col = np.zeros(c + 1, np.int64)
    for a in range(c):
        col[a + 1] = col[a] + (3 if kind[cl[a]] == 2 else 2)
    nv = col[c]
    # the elements around the cluster
    nt, nf = 0, 0
    for a in range(c):
        v = cl[a]
        for ip in range(vt_ptr[v], vt_ptr[v + 1]):
            e = vt_idx[ip]
            if not mark_t[e] and nt < et.shape[0]:
                mark_t[e] = True
                et[nt] = e
                nt += 1
        if kind[v] != 2:
            for ip in range(vf_ptr[v], vf_ptr[v + 1]):
                e = vf_idx[ip]
                if wf[e] != 0.0 and not mark_f[e] and nf < ef.shape[0]:
                    mark_f[e] = True
                    ef[nf] = e
                    nf += 1
    for i in range(nt):
        mark_t[et[i]] = False
    for i in range(nf):
        mark_f[ef[i]] = False
    ne = nt + nf
    if ne + 2 * nv + c * STROKE_ROWS > A.shape[0]:
        return False
    worst, bad0 = 1e300, 0
    x0 = np.empty(3)
    x = np.empty(3)
    d = np.zeros(3)
    for r in range(ne):
        for j in range(nv + 1):
            A[r, j] = 0.0
        tet = r < nt
        e = et[r] if tet else ef[r - nt]
        q0 = tet_volume(Xv, T, e) if tet else tri_area(U, F, e)
        we = wt[e] if tet else wf[e]
        for a in range(c):
            v = cl[a]
            inside = False
            if tet:
                for cc in range(4):
                    inside = inside or T[e, cc] == v
            else:
                for cc in range(3):
                    inside = inside or F[e, cc] == v
            if not inside:
                continue
            k = col[a + 1] - col[a]
            h = radius[v]
            _position(v, kind[v], U, Xv, d, x0)
            k0, k1, k2, k3, k4 = Xv[v, 0], Xv[v, 1], Xv[v, 2], U[v, 0], U[v, 1]
            for j in range(k):
                d[j] = h
                _position(v, kind[v], U, Xv, d, x)
                _place(Xv, U, off, scale, v, kind[v], x)
                q1 = tet_volume(Xv, T, e) if tet else tri_area(U, F, e)
                A[r, col[a] + j] = -(q1 - q0) / (h * we)
                Xv[v, 0], Xv[v, 1], Xv[v, 2], U[v, 0], U[v, 1] = k0, k1, k2, k3, k4
                d[j] = 0.0
        A[r, nv] = 1.0
        b[r] = q0 / we
        soft[r] = True
        worst = min(worst, b[r])
        bad0 += b[r] <= margin
    m = ne
    for a in range(c):
        v = cl[a]
        k = col[a + 1] - col[a]
        h = frac * radius[v]
        _position(v, kind[v], U, Xv, d, x0)
        reach = radius[v] if kind[v] == 3 else 4 * radius[v]
        for j in range(k):
            for l in range(nv + 1):
                A[m, l] = 0.0
                A[m + 1, l] = 0.0
            A[m, col[a] + j] = 1.0
            b[m] = max(min(h, home[v, j] + reach - x0[j]), 1e-12 * h)
            A[m + 1, col[a] + j] = -1.0
            b[m + 1] = max(min(h, x0[j] - home[v, j] + reach), 1e-12 * h)
            soft[m] = False
            soft[m + 1] = False
            m += 2
        if kind[v] != 2 and S.shape[0] >= 3:  # inside the stroke, as in vertex_rows
            m = stroke_rows(x0, kind[v], radius[v], S, A, b, soft, m, col[a], nv + 1)
    if worst > margin:
        return False
    y0 = np.zeros(nv + 1)
    y0[nv] = worst - 1e-3 * (1.0 + abs(worst))
    y = interior_point_lp(A[:m, : nv + 1], b[:m], y0)
    if y[nv] <= worst:
        return False
    # apply, then judge by the exact measures
    old = np.empty((c, 5))
    for a in range(c):
        v = cl[a]
        old[a, 0], old[a, 1], old[a, 2], old[a, 3], old[a, 4] = Xv[v, 0], Xv[v, 1], Xv[v, 2], U[v, 0], U[v, 1]
        for j in range(3):
            d[j] = 0.0
        for j in range(col[a + 1] - col[a]):
            d[j] = y[col[a] + j]
        _position(v, kind[v], U, Xv, d, x)
        _place(Xv, U, off, scale, v, kind[v], x)
        for j in range(3):
            d[j] = 0.0
    low, bad1 = 1e300, 0
    for r in range(ne):
        tet = r < nt
        e = et[r] if tet else ef[r - nt]
        q = tet_volume(Xv, T, e) / wt[e] if tet else tri_area(U, F, e) / wf[e]
        low = min(low, q)
        bad1 += q <= margin
    if low > worst and bad1 <= bad0:
        for a in range(c):
            _moved(w, cl[a])
        return True
    for a in range(c):  # revert, exactly
        v = cl[a]
        Xv[v, 0], Xv[v, 1], Xv[v, 2], U[v, 0], U[v, 1] = old[a, 0], old[a, 1], old[a, 2], old[a, 3], old[a, 4]
    return False


@nb.njit(cache=True, nogil=True)
def repair_sweeps(Xv, U, p, queue, give_up):
    """Single-vertex max-min sweeps, then joint moves of the vertices of what is left.

    Single-vertex moves (see ``_sweeps``): a vertex whose incident elements are all above
    ``margin`` is left alone; otherwise it moves to the point that maximises the smallest
    relative measure of its elements (within ``radius`` of where it is and ``4 radius`` of
    ``home``), blended back toward where it was as far as keeps that minimum at
    ``min(target, t*/2)``. The move is taken when it lifts the vertex's minimum, so the
    smallest measure over the mesh never decreases. A vertex that cannot lift its minimum
    above ``margin`` queues its neighbours. Elements still bad after that get joint moves of
    their vertices (``cluster_step``), each followed by sweeps again. The state with the
    fewest bad elements is returned in ``Xv``, ``U``; returns (sweeps, moves). ``p``: the
    :class:`Problem` (``p.max_sweeps``, ``p.margin``, ``p.target``). ``give_up``: no joint
    moves when the single-vertex sweeps leave at least as many bad elements as they found (a
    map bent further than local moves follow, for a caller with another way out).
    """
    kind, T, wt, F, wf, margin = p.kind, p.T, p.wt, p.F, p.wf, p.margin
    w = new_scratch(Xv.shape[0], T.shape[0], F.shape[0])
    inq = w.inq
    q = nb.typed.List.empty_list(nb.int64)
    for v in queue:
        if not inq[v] and kind[v] != 0:
            inq[v] = True
            q.append(v)
    best, _ = count_bad(Xv, U, p)
    bestX, bestU = Xv.copy(), U.copy()
    sweeps, moves = _sweeps(q, Xv, U, p, w)
    rounds = 0 if give_up and count_bad(Xv, U, p)[0] >= best else CLUSTER_ROUNDS
    for _ in range(rounds):
        if p.stop[0] != 0:
            break
        c, _ = count_bad(Xv, U, p)
        if c < best:
            best = c
            bestX[:, :] = Xv
            bestU[:, :] = U
        if c == 0:
            break
        q = nb.typed.List.empty_list(nb.int64)
        joint = 0
        for tet in (True, False):
            for e in range(T.shape[0] if tet else F.shape[0]):
                if tet:
                    r = tet_volume(Xv, T, e) / wt[e]
                else:
                    if wf[e] == 0.0:
                        continue
                    r = tri_area(U, F, e) / wf[e]
                if r > margin:
                    continue
                cl = nb.typed.List.empty_list(nb.int64)
                for cc in range(4 if tet else 3):
                    v = T[e, cc] if tet else F[e, cc]
                    if kind[v] != 0:
                        cl.append(v)
                if len(cl) == 0:
                    continue
                cla = np.empty(len(cl), np.int64)
                for a in range(len(cl)):
                    cla[a] = cl[a]
                failed = w.failed_t if tet else w.failed_f
                if failed[e] >= 0 and failed[e] >= _last_move_around(cla, p, w):
                    continue  # tried on these very positions: the same programs would fail again
                kept = False
                for frac in (1.0, 0.3, 0.1):
                    if cluster_step(cla, Xv, U, p, frac, w):
                        joint += 1
                        kept = True
                        for v in cla:
                            if not inq[v]:
                                inq[v] = True
                                q.append(v)
                        break
                if not kept:
                    failed[e] = w.moves[0]
        if joint == 0:
            break
        moves += joint
        s2, m2 = _sweeps(q, Xv, U, p, w)
        sweeps += s2
        moves += m2
    c, _ = count_bad(Xv, U, p)
    if c > best:
        Xv[:, :] = bestX
        U[:, :] = bestU
    return sweeps, moves
