"""Compiled predicates on the small vectors every block checks every control tick.

``np.isfinite(a).all()`` and ``(a == b).all()`` are two numpy calls each, the second
through numpy's Python-level ``_all`` wrapper; on 6- to 14-vectors one compiled call
costs a fraction of that, and the loop checks some twenty of them per tick.
"""

from numba import njit

__all__ = ["all_finite", "all_zero", "equal", "exceeds"]


@njit(cache=True)
def all_finite(a) -> bool:
    """Whether every entry of ``a`` is finite (no NaN, no ±inf)."""
    for v in a.flat:
        if not (v - v == 0.0):  # NaN − NaN and inf − inf are NaN
            return False
    return True


@njit(cache=True)
def equal(a, b) -> bool:
    """Whether ``a`` and ``b`` have the same shape and entries (NaN equals nothing)."""
    if a.shape != b.shape:
        return False
    x, y = a.ravel(), b.ravel()  # views of contiguous arrays
    for i in range(x.size):
        if not x[i] == y[i]:
            return False
    return True


@njit(cache=True)
def all_zero(a) -> bool:
    """Whether every entry of ``a`` is zero (``not a.any()``)."""
    for v in a.flat:
        if v != 0.0:
            return False
    return True


@njit(cache=True)
def exceeds(C, y, d) -> bool:
    """Whether ``C y <= d`` fails in some row (``(C @ y > d).any()``, without the
    temporaries)."""
    for i in range(C.shape[0]):
        s = 0.0
        for j in range(C.shape[1]):
            s += C[i, j] * y[j]
        if s > d[i]:
            return True
    return False
