"""Compiled twin of the rasteriser in :mod:`sketchex.example.shared.metrics` (numba).

``nonzero_winding`` accumulates the same signed row crossings as
``metrics.nonzero_winding_reference`` (one loop over the edges instead of arrays of every
crossing) and ``fill_holes`` is
``scipy.ndimage.binary_fill_holes`` with its default 4-connected background, by a flood fill
from the grid's border; ``overlap_and_boundary`` is ``metrics.overlap_and_boundary_reference``
(the masks' overlap counts and a mask's boundary samples in one pass). Each is tested
against its twin.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def nonzero_winding(xa, ya, xb, yb, weight, nx, ny):
    """Samples ``(ny, nx)`` where the edges ``(xa, ya) -> (xb, yb)``, given in cell units
    (sample ``(r, c)`` at ``(c, r)``) and each counted ``weight`` times, wind non-zero."""
    acc = np.zeros((ny, nx + 1))
    for e in range(len(xa)):
        # interpolate from the lower end, as the reference does (shared edges cross a row at
        # bit-identical x whichever way they are directed)
        if ya[e] <= yb[e]:
            x0, y0, x1, y1 = xa[e], ya[e], xb[e], yb[e]
        else:
            x0, y0, x1, y1 = xb[e], yb[e], xa[e], ya[e]
        lo = min(max(np.ceil(y0), 0.0), ny)
        hi = min(max(np.ceil(y1), 0.0), ny)
        sign = (1.0 if yb[e] - ya[e] > 0 else -1.0) * weight[e]
        for r in range(int(lo), int(hi)):
            x = x0 + (r - y0) * (x1 - x0) / (y1 - y0)
            c = min(max(int(np.floor(x)) + 1, 0), nx)
            acc[r, c] += sign
    out = np.empty((ny, nx), np.bool_)
    for r in range(ny):
        s = 0.0
        for c in range(nx):
            s += acc[r, c]
            out[r, c] = abs(s) > 0.5
    return out


@nb.njit(cache=True)
def fill_holes(M):
    """``M`` with every region of False cells not 4-connected to the border set True.

    A scanline flood fill of the outside from the border: each popped seed is widened to
    its whole run of the row, and the runs above and below it seed the next ones.
    """
    ny, nx = M.shape
    outside = np.zeros((ny, nx), np.bool_)
    stack = np.empty(2 * ny * nx + 2 * (ny + nx), np.int64)  # seeds (flat indices): a cell is pushed by at most its row's two neighbouring runs, and the border
    top = 0
    for r in range(ny):
        for c in range(nx):
            if (r == 0 or c == 0 or r == ny - 1 or c == nx - 1) and not M[r, c]:
                stack[top] = r * nx + c
                top += 1
    while top > 0:
        top -= 1
        r, c = divmod(stack[top], nx)
        if outside[r, c]:
            continue
        lo, hi = c, c
        while lo > 0 and not M[r, lo - 1] and not outside[r, lo - 1]:
            lo -= 1
        while hi < nx - 1 and not M[r, hi + 1] and not outside[r, hi + 1]:
            hi += 1
        for cc in range(lo, hi + 1):
            outside[r, cc] = True
        for rr in (r - 1, r + 1):
            if rr < 0 or rr >= ny:
                continue
            run = False  # inside a run of fillable cells of row rr
            for cc in range(lo, hi + 1):
                free = not M[rr, cc] and not outside[rr, cc]
                if free and not run:
                    stack[top] = rr * nx + cc
                    top += 1
                run = free
    return ~outside


@nb.njit(cache=True)
def overlap_and_boundary(Ms, Mk):
    """One pass over two ``(ny, nx)`` masks: the samples in both, in either, and the
    ``(rows, cols)`` of ``Ms``'s boundary (its samples with a 4-neighbour outside it or off
    the grid), in row-major order."""
    ny, nx = Ms.shape
    both, either, count = 0, 0, 0
    at = np.empty(ny * nx, np.int64)  # boundary samples' flat indices
    for r in range(ny):
        for c in range(nx):
            s, k = Ms[r, c], Mk[r, c]
            both += s and k
            either += s or k
            if s and (r == 0 or c == 0 or r == ny - 1 or c == nx - 1 or not (Ms[r - 1, c] and Ms[r + 1, c] and Ms[r, c - 1] and Ms[r, c + 1])):
                at[count] = r * nx + c
                count += 1
    return both, either, at[:count] // nx, at[:count] % nx
