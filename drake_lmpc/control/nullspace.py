"""The null-space projector of a task Jacobian, shared by the TSID and IK posture terms."""

import numpy as np


def nullspace_projector(J: np.ndarray, damping: float = 1e-8) -> np.ndarray:
    """``N = I − J⁺J`` with the damped pseudo-inverse ``J⁺ = Jᵀ(JJᵀ + λI)⁻¹``.

    The damping keeps ``N`` defined (and close to the exact projector) at singular
    configurations, where ``JJᵀ`` loses rank.
    """
    m, n = J.shape
    return np.eye(n) - J.T @ np.linalg.solve(J @ J.T + damping * np.eye(m), J)
