"""The null-space projector of a task Jacobian, shared by the TSID and IK posture terms."""

import numpy as np

from ..robot import damped_pinv

NULLSPACE_DAMPING = 1e-8  # λ of J⁺ in the posture tasks' projector (m², rad²)


def nullspace_projector(J: np.ndarray, damping: float = NULLSPACE_DAMPING) -> np.ndarray:
    """``N = I − J⁺J`` with the damped pseudo-inverse ``J⁺ = Jᵀ(JJᵀ + λI)⁻¹``
    (:func:`~drake_lmpc.robot.damped_pinv`), defined at singular configurations too."""
    P = damped_pinv(J, damping) @ J
    P *= -1.0
    P.flat[:: P.shape[0] + 1] += 1.0
    return P
