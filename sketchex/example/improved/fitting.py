"""The default's contour-to-stroke correspondence, order-preserving: it keeps the loop's order,
pins every sharp stroke corner to a contour vertex and spreads the others along the stroke in
proportion to their contour arc length; and the flattening of turned ears after the map."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...polygon import arc_lengths, point_at, polygon_area, roll1, turning_angles
from ...tolerances import CORNER_ANGLE_DEG, CORNER_ATTRACTION, EDGE_ON_REL_AREA
from ..shared.contour import folded, signed_areas_2d


@dataclass(frozen=True)
class AlongStroke:
    """Result of the order-preserving fitting.

    targets : (k, 2) positions on the stroke, in the contour's order
    params : (k,) arc-length fractions of each target along the stroke, oriented like the loop
    corners : (q,) int, stroke vertex indices that are sharp corners
    corner_vertices : (q,) int, which contour point (0..k-1) each corner is pinned to (-1: none)
    offset : the rotation (arc-length fraction) aligning the contour with the stroke
    """

    targets: np.ndarray
    params: np.ndarray
    corners: np.ndarray
    corner_vertices: np.ndarray
    offset: float


def _signed_turn(S: np.ndarray) -> np.ndarray:
    """Signed turning angle (degrees) at each vertex of a closed polygon."""
    d_in = S - roll1(S, 1)
    d_out = roll1(S, -1) - S
    cross = d_in[:, 0] * d_out[:, 1] - d_in[:, 1] * d_out[:, 0]
    return np.degrees(np.arctan2(cross, np.einsum("ij,ij->i", d_in, d_out)))


def _normalised(X: np.ndarray) -> np.ndarray:
    Y = X - X.mean(0)
    return Y / max(np.sqrt((Y**2).sum(1).mean()), 1e-300)


def _circ(x: np.ndarray) -> np.ndarray:
    """Signed circular difference in [-0.5, 0.5)."""
    return (x + 0.5) % 1.0 - 0.5


def _pin_corners(tau: np.ndarray, tc: np.ndarray, affinity: np.ndarray | None = None, allowed: np.ndarray | None = None) -> np.ndarray:
    """Assign each corner param ``tc (q,)`` (sorted, in [0,1)) to a distinct contour point so
    that the cyclic order is kept and ``sum (tau_p - tc_j)^2`` (circular) is minimal.

    Dynamic programming over the loop cut in the largest gap between corners.
    ``affinity (q, k)``, if given, is subtracted from the cost (corners of the contour that
    turn the same way as a stroke corner attract it); ``allowed (k,) bool``, if given, are
    the only points a corner may take.
    """
    k, q = len(tau), len(tc)
    gaps = np.diff(np.concatenate([tc, [tc[0] + 1]]))
    g = int(np.argmax(gaps))
    cut = tc[g] + gaps[g] / 2
    tcr = np.sort((tc - cut) % 1.0)
    cidx = np.argsort((tc - cut) % 1.0)
    taur = (tau - cut) % 1.0
    order = np.argsort(taur, kind="stable")
    taus = taur[order]
    cost = _circ(taus[None, :] - tcr[:, None]) ** 2  # (q, k)
    if affinity is not None:  # (q, k) bonus for a stroke corner landing on a like contour corner
        cost = cost - affinity[cidx][:, order]
    if allowed is not None and allowed.sum() >= q:
        cost = np.where(allowed[order][None, :], cost, np.inf)
    D = np.full((q, k), np.inf)
    arg = np.zeros((q, k), np.int64)
    D[0] = cost[0]
    for j in range(1, q):  # q corners: a handful
        best = np.minimum.accumulate(D[j - 1])
        run = np.arange(k)
        # index of the running minimum of D[j-1][:p]
        is_new = np.concatenate([[True], D[j - 1][1:] < best[:-1]])
        barg = np.maximum.accumulate(np.where(is_new, run, 0))
        D[j, 1:] = cost[j, 1:] + best[:-1]
        arg[j, 1:] = barg[:-1]
    if not np.isfinite(D[-1]).any():  # the allowed points admit no ordered assignment
        return _pin_corners(tau, tc, affinity)
    p = np.empty(q, np.int64)
    p[-1] = int(np.argmin(D[-1]))
    for j in range(q - 1, 0, -1):
        p[j - 1] = arg[j, p[j]]
    pinned = np.full(q, -1)
    pinned[cidx] = order[p]
    return pinned


def _snap(C: np.ndarray, S: np.ndarray, cum: np.ndarray, params: np.ndarray, pinned: np.ndarray, reach: float) -> np.ndarray:
    """Arc-length fractions moved toward each contour point's nearest stroke point, fully for
    points on the stroke and not at all for points ``reach`` or farther from it; the order is
    kept (each gap at least a fifth of what arc length gave it) and pinned corners stay."""
    k = len(C)
    near = np.empty(k)
    dist = np.empty(k)
    A, D = S, roll1(S, -1) - S
    L = np.einsum("ij,ij->i", D, D)
    for s0 in range(0, k, 2048):
        Q = C[s0 : s0 + 2048]
        t = np.clip(np.einsum("ksj,sj->ks", Q[:, None, :] - A[None], D) / np.maximum(L, 1e-300), 0, 1)
        d = np.linalg.norm(A[None] + t[..., None] * D[None] - Q[:, None, :], axis=2)
        j = np.argmin(d, axis=1)
        r = np.arange(len(Q))
        dist[s0 : s0 + 2048] = d[r, j]
        near[s0 : s0 + 2048] = (cum[j] + t[r, j] * np.sqrt(L[j])) / cum[-1]
    w = np.clip(1.0 - dist / max(reach, 1e-300), 0.0, 1.0)
    w[pinned[pinned >= 0]] = 0.0
    shift = _circ(near - params)
    w[np.abs(shift) > 0.1] = 0.0  # a nearest point far along the stroke is another part's
    base = np.unwrap(params * 2 * np.pi) / (2 * np.pi)  # increasing, from params[0]
    gap0 = np.diff(np.concatenate([base, [base[0] + 1.0]]))
    target = base + w * shift
    gap = np.maximum(np.diff(np.concatenate([target, [target[0] + 1.0]])), 0.2 * gap0)  # the order is kept
    # between pinned corners (or around the whole loop) the gaps add up to what they did
    anchors = np.sort(pinned[pinned >= 0])
    if len(anchors) == 0:
        gap *= 1.0 / gap.sum()
        out = target[0] + np.concatenate([[0.0], np.cumsum(gap[:-1])])
    else:
        out = base.copy()
        for a, b in zip(anchors, np.roll(anchors, -1)):
            idx = (a + np.arange((b - a) % k or k)) % k  # gaps a -> a+1 ... b-1 -> b
            g = gap[idx] * (gap0[idx].sum() / gap[idx].sum())
            out[(idx[1:])] = base[a] + np.cumsum(g[:-1])
    return out % 1.0


def fit_contour_along_stroke(C: np.ndarray, S: np.ndarray, corner_deg: float = CORNER_ANGLE_DEG, offsets: int = 96, snap: float = 0.0,
                             pinnable: np.ndarray | None = None, weights: np.ndarray | None = None) -> AlongStroke:
    """Order-preserving correspondence of the contour loop ``C (k, 2)`` with the stroke ``S``.

    1. Orient the stroke like the loop; parametrise both by arc-length fraction.
    2. Rotation: the offset ``delta`` minimising ``sum_i |c_i - s(u_i + delta)|^2`` with both
       curves centred and scaled to unit RMS radius (so offset and scaled strokes align).
    3. Every stroke vertex turning by more than ``corner_deg`` is pinned to one contour
       point by an order-preserving assignment (dynamic programming).
    4. Between pinned points, contour points are spread along the stroke in proportion to
       their contour arc length. Targets lie on the stroke, in the loop's order.
    5. ``snap > 0``: contour points within ``snap`` (of the stroke's diagonal) of the stroke
       move toward their nearest stroke point (:func:`_snap`), so a stroke drawn along the
       outline leaves the outline where it is.

    ``pinnable (k,) bool``: the only contour points corners may take (mesh vertices, so a
    corner is reached by the mesh). ``weights (k,)``: each contour edge ``i -> i + 1`` counts
    that many times its length in the arc-length parametrisation (a bridge between pieces
    counts little, so it takes little of the stroke).
    """
    C = np.asarray(C, float)
    S = np.asarray(S, float)
    k = len(C)
    reversed_ = np.sign(polygon_area(S)) != np.sign(polygon_area(C))
    Sx = S[::-1].copy() if reversed_ else S
    cum_s = arc_lengths(Sx)
    cum_c = arc_lengths(C) if weights is None else np.concatenate([[0.0], np.cumsum(np.linalg.norm(roll1(C, -1) - C, axis=1) * np.asarray(weights, float))])
    u = cum_c[:-1] / cum_c[-1]
    Cn, Sn = _normalised(C), _normalised(Sx)

    def cost(grid):
        X = point_at(Sn, cum_s, (u[None, :] + grid[:, None]).ravel()).reshape(len(grid), k, 2)
        return ((X - Cn[None]) ** 2).sum(axis=(1, 2))

    coarse = np.arange(offsets) / offsets
    best = float(coarse[np.argmin(cost(coarse))])
    fine = best + np.arange(-10, 11) / (10 * offsets)  # refine around the coarse optimum
    best = float(fine[np.argmin(cost(fine))]) % 1.0
    tau = (u + best) % 1.0

    corners_x = np.flatnonzero(turning_angles(Sx) > corner_deg)
    if len(corners_x) > k:  # more corners than contour points: keep the sharpest
        keep = np.argsort(-turning_angles(Sx)[corners_x])[:k]
        corners_x = np.sort(corners_x[keep])
    tc = cum_s[corners_x] / cum_s[-1]
    params = tau.copy()
    pinned = np.full(len(corners_x), -1)
    if len(corners_x):
        # a sharp contour corner that turns like a stroke corner and lies near it takes it
        ts = _signed_turn(Sx)[corners_x]
        tcn = _signed_turn(C)
        like = (np.abs(tcn) > corner_deg)[None, :] & (np.sign(tcn)[None, :] == np.sign(ts)[:, None])
        near = np.abs(_circ(tau[None, :] - tc[:, None])) < CORNER_ATTRACTION
        pinned = _pin_corners(tau, tc, np.where(like & near, CORNER_ATTRACTION**2, 0.0), None if pinnable is None else np.asarray(pinnable, bool))
        # piecewise-linear reparametrisation between pinned points, along contour arc length
        order = np.argsort(pinned)
        anchors, anchor_t = pinned[order], tc[order]
        A = len(anchors)
        for a in range(A):  # a handful of corners
            i0, i1 = anchors[a], anchors[(a + 1) % A]
            t0, t1 = anchor_t[a], anchor_t[(a + 1) % A]
            span_i = (i1 - i0) % k or k
            dt = (t1 - t0) % 1.0 or 1.0
            idx = (i0 + np.arange(span_i)) % k
            ell = (cum_c[idx] - cum_c[i0]) % cum_c[-1]
            total = (cum_c[i1] - cum_c[i0]) % cum_c[-1] or cum_c[-1]
            params[idx] = (t0 + dt * ell / total) % 1.0
    if snap > 0:
        params = _snap(C, Sx, cum_s, params, pinned, snap * float(np.linalg.norm(Sx.max(0) - Sx.min(0))))
    targets = point_at(Sx, cum_s, params)
    corners = (len(S) - 1 - corners_x) % len(S) if reversed_ else corners_x
    return AlongStroke(targets=targets, params=params, corners=corners, corner_vertices=pinned, offset=best)


def flatten_turned_ears(P: np.ndarray, F: np.ndarray, handles: np.ndarray, fitted: np.ndarray, protected: np.ndarray, rounds: int = 10) -> tuple[np.ndarray, int]:
    """Fitted handle positions in which no all-handle triangle is turned over.

    A triangle spanning three silhouette points straddles the contour; where the stroke is
    concave, points placed in order on it turn such triangles over. Each run of handles
    spanned by turned triangles is put on the chord between the run's ends (split at pinned
    corners): the triangles are then seen edge-on, as triangles on the contour generator
    should be, and the outline moves by at most the chord's sagitta.
    """
    n, k = len(P), len(handles)
    pos = np.full(n, -1)
    pos[handles] = np.arange(k)
    Fb = F[(pos[F] >= 0).all(axis=1)]
    fitted = fitted.copy()
    moved = np.zeros(k, bool)
    if len(Fb) == 0:
        return fitted, 0
    rest = signed_areas_2d(P, Fb)
    diag = float(np.linalg.norm(P[handles].max(0) - P[handles].min(0)))
    eps = EDGE_ON_REL_AREA * diag**2
    corner = np.zeros(k, bool)
    corner[pos[protected]] = True
    for _ in range(rounds):  # a flattened run can turn a neighbour over: merge and repeat
        Q = np.zeros((n, 2))
        Q[handles] = fitted
        turned = folded(Q, Fb, rest, eps)
        if not turned.any():
            break
        mark = np.zeros(k, bool)  # loop positions inside some turned triangle's span
        for p in np.sort(pos[Fb[turned]], axis=1):  # a handful of triangles
            gaps = np.diff(np.concatenate([p, [p[0] + k]]))
            g = int(np.argmax(gaps))
            start = p[(g + 1) % 3]  # the span is the complement of the largest gap
            mid = p[(g + 2) % 3]
            if corner[mid]:
                # a pinned corner in the middle (a concave corner): the nearer neighbour joins it
                ends = [p[(g + 1) % 3], p[g]]
                near = min(ends, key=lambda q: float(np.linalg.norm(fitted[q] - fitted[mid])))
                fitted[near] = fitted[mid]
                moved[near] = True
                continue
            span = k - int(gaps.max())
            mark[(start + np.arange(span + 1)) % k] = True
        # runs of marked positions, cut at corners, flattened onto their end-to-end chord
        idx = np.flatnonzero(mark)
        if len(idx) == k:
            break  # everything turned: nothing sensible to flatten onto
        first = int(np.flatnonzero(~mark)[0])
        order = (first + np.arange(k)) % k
        run = []
        for q in list(order) + [first]:  # one pass around the loop
            if mark[q] and not (corner[q] and len(run) > 1):
                run.append(q)
                continue
            if corner[q] and mark[q]:
                run.append(q)
            if len(run) >= 3:
                A, B = fitted[run[0]], fitted[run[-1]]
                inner = np.array(run[1:-1])
                t = np.clip((fitted[inner] - A) @ (B - A) / max(float((B - A) @ (B - A)), 1e-300), 0, 1)
                fitted[inner] = A + t[:, None] * (B - A)
                moved[inner] = True
            run = [q] if (corner[q] and mark[q]) else []
    return fitted, int(moved.sum())
