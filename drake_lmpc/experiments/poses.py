"""Target poses of the scenarios and studies: a pose from position and rotation, an end pose
relative to a start pose, and the rest-to-rest blend that moves targets smoothly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drake_lmpc import lie

__all__ = ["RelativePose", "pose", "smootherstep"]


def pose(p, R) -> np.ndarray:
    """The 4×4 pose with rotation ``R`` (3×3) and position ``p`` (3)."""
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = p
    return X


def smootherstep(u: float) -> float:
    """σ = 6u⁵ − 15u⁴ + 10u³ on [0, 1]: rest to rest with zero acceleration at both ends,
    so the target's twist and its rate are continuous."""
    u = min(max(u, 0.0), 1.0)
    return u**3 * (10 - 15 * u + 6 * u * u)


@dataclass(frozen=True)
class RelativePose:
    """An end pose given relative to a start pose X_0 (§2.5.4, §3.4):
    ``p = p_0 + displacement · direction`` (world) and ``R = R_0 exp(rotation · axis)``
    (axis in the X_0 frame), so ``‖p − p_0‖ = displacement`` and the rotation angle is
    ``rotation`` (< π)."""

    name: str
    displacement_m: float
    rotation_rad: float
    direction: tuple[float, float, float]
    axis: tuple[float, float, float]

    def from_pose(self, X0=None) -> np.ndarray:
        """The end pose (4×4) from ``X0`` (4×4; None: the identity)."""
        R = lie.so3_exp(self.rotation_rad * _unit(self.axis))
        p = self.displacement_m * _unit(self.direction)
        if X0 is not None:
            X0 = np.asarray(X0, dtype=float)
            R, p = X0[:3, :3] @ R, X0[:3, 3] + p
        return pose(p, R)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)
