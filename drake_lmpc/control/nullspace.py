"""The null-space projector of a task Jacobian (shared by the TSID and IK posture terms)
and a fast symmetric positive-definite solve."""

import numpy as np
from scipy.linalg.lapack import dposv


def nullspace_projector(J: np.ndarray, damping: float = 1e-8) -> np.ndarray:
    """``N = I − J⁺J`` with the damped pseudo-inverse ``J⁺ = Jᵀ(JJᵀ + λI)⁻¹``.

    The damping keeps ``N`` defined (and close to the exact projector) at singular
    configurations, where ``JJᵀ`` loses rank.
    """
    m, n = J.shape
    JJt = J @ J.T
    JJt.flat[:: m + 1] += damping
    X, _ = spd_solve(JJt, J)
    P = J.T @ X
    P *= -1.0
    P.flat[:: n + 1] += 1.0
    return P


def spd_solve(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, int]:
    """``A⁻¹B`` for a symmetric positive-definite ``A`` by Cholesky (LAPACK ``posv``: a
    few µs, a third of ``np.linalg.solve`` at these sizes, which matters at 1 kHz).
    Returns ``(X, 0)``, or the general solve and LAPACK's ``info`` if ``A`` is not SPD."""
    _, X, info = dposv(A, B)
    if info != 0:
        X = np.linalg.solve(A, B)
    return X, info
