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
        if A.shape[0] == 0:
            self._lu = None
            return
        self._lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})

    @property
    def nnz(self) -> int:
        return 0 if self._lu is None else int(self._lu.L.nnz + self._lu.U.nnz)

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, float)
        if self._lu is None:
            return np.zeros_like(b)
        return self._lu.solve(b)
