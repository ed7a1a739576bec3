"""Small dense linear algebra, compiled for the 1 kHz loop.

The facet normals' rank test (``workspace.polytopes``) and the TSID's M⁻¹ (``control.tsid``)
factor 6 × 6 and 7 × 7 symmetric positive-definite matrices every tick. Called from
compiled code these loops cost less than a LAPACK call each, and they keep one definition.
"""

import math

import numpy as np
from numba import njit

__all__ = ["cholesky", "gram", "lower_inverse", "spd_inverse"]


@njit(cache=True)
def cholesky(A):
    """``(ok, L)`` with ``L Lᵀ = A`` (lower triangular) for a symmetric A; ``ok`` is False
    when a pivot is not positive (A not positive definite, or NaN), L then partial."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        for i in range(j, n):
            s = A[i, j]
            for p in range(j):
                s -= L[i, p] * L[j, p]
            if i == j:
                if not s > 0.0:
                    return False, L
                L[j, j] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    return True, L


@njit(cache=True)
def gram(A):
    """``A Aᵀ`` (m × m) of the rows of ``A`` (m × k), exactly symmetric (loops: ``A`` may be
    any view)."""
    m, k = A.shape
    out = np.empty((m, m))
    for i in range(m):
        for j in range(i + 1):
            s = 0.0
            for c in range(k):
                s += A[i, c] * A[j, c]
            out[i, j] = out[j, i] = s
    return out


@njit(cache=True)
def lower_inverse(L):
    """``L⁻¹`` of a lower-triangular L with a nonzero diagonal (forward substitution)."""
    n = L.shape[0]
    Linv = np.zeros((n, n))
    for c in range(n):
        for i in range(c, n):
            s = 1.0 if i == c else 0.0
            for p in range(c, i):
                s -= L[i, p] * Linv[p, c]
            Linv[i, c] = s / L[i, i]
    return Linv


@njit(cache=True)
def spd_inverse(A):
    """``(ok, A⁻¹)`` of a symmetric positive-definite A, as L⁻ᵀL⁻¹ (exactly symmetric);
    ``ok`` False when the Cholesky factorisation fails."""
    ok, L = cholesky(A)
    if not ok:
        return False, L
    Linv = lower_inverse(L)
    n = A.shape[0]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for p in range(j, n):
                s += Linv[p, i] * Linv[p, j]
            out[i, j] = out[j, i] = s
    return True, out
