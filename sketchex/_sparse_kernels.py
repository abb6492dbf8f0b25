"""Compiled twin of :class:`sketchex.sparse.Factor`'s solve (numba): triangular solves on
SuperLU's own factors, so a compiled loop can solve without calling back into SciPy.
Tested against ``Factor.solve``.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def lu_solve(perm_r, perm_c, Lp, Li, Lx, Up, Ui, Ux, Ud, b, x, work):
    """``x = A^-1 b`` for ``b, x (n, c)`` from SuperLU's factors ``Pr A Pc = L U`` (reference:
    ``sparse.Factor.solve``; arrays from ``Factor.triangular``). ``work (n,)``."""
    n = b.shape[0]
    for col in range(b.shape[1]):
        for i in range(n):
            work[perm_r[i]] = b[i, col]
        for j in range(n):  # L y = Pr b, column by column (unit diagonal)
            yj = work[j]
            for p in range(Lp[j], Lp[j + 1]):
                if Li[p] > j:
                    work[Li[p]] -= Lx[p] * yj
        for j in range(n - 1, -1, -1):  # U z = y
            zj = work[j] / Ud[j]
            work[j] = zj
            for p in range(Up[j], Up[j + 1]):
                if Ui[p] < j:
                    work[Ui[p]] -= Ux[p] * zj
        for i in range(n):
            x[i, col] = work[perm_c[i]]
