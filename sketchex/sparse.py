"""A sparse symmetric positive definite factorization, factored once, solved many times."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


class Factor:
    """LU factorization (SuperLU) of a sparse SPD matrix with a fill-reducing ordering.

    ``MMD_AT_PLUS_A`` (minimum degree on A + A^T) suits symmetric matrices; with symmetric
    mode SuperLU keeps the diagonal pivots, so the fill stays that of a Cholesky factor.
    """

    def __init__(self, A: sp.spmatrix):
        A = sp.csc_matrix(A)
        self.shape = A.shape
        self._tri = None  # triangular factors as arrays, on first use
        if A.shape[0] == 0:
            self._lu = None
            return
        self._lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})

    @property
    def nnz(self) -> int:
        return 0 if self._lu is None else int(self._lu.L.nnz + self._lu.U.nnz)

    def triangular(self) -> tuple:
        """The factors as plain arrays for ``_sparse_kernels.lu_solve``: ``(perm_r, perm_c, L.indptr,
        L.indices, L.data, U.indptr, U.indices, U.data, diag(U))`` with ``Pr A Pc = L U``
        (L unit lower, U upper, both CSC). Built on first use."""
        if self._tri is None:
            lu = self._lu
            if lu is None:
                z = np.zeros(0, np.int64)
                self._tri = (z, z, np.zeros(1, np.int64), z, np.zeros(0), np.zeros(1, np.int64), z, np.zeros(0), np.zeros(0))
            else:
                L, U = lu.L.tocsc(), lu.U.tocsc()
                i64 = lambda a: np.ascontiguousarray(a, np.int64)  # noqa: E731
                self._tri = (i64(lu.perm_r), i64(lu.perm_c), i64(L.indptr), i64(L.indices), np.ascontiguousarray(L.data), i64(U.indptr), i64(U.indices),
                             np.ascontiguousarray(U.data), np.ascontiguousarray(U.diagonal()))
        return self._tri

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, float)
        if self._lu is None:
            return np.zeros_like(b)
        return self._lu.solve(b)
