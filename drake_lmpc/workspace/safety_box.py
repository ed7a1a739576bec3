"""An axis-aligned safety box on the end-effector position (5.42, 5.64–5.66).

The MPC's pose variable is ξ = log(X0⁻¹X), lifted at the current pose X0 = (R0, p0); to
first order the world position along the horizon is ``p ≈ p0 + R0 ρ`` (ρ the linear part of
ξ). The box ``p_m ≤ p ≤ p_M`` becomes the displacement bound (5.64) rotated into the body
frame (5.66):

    R0 ρ ≤ p_M − p0,   −R0 ρ ≤ p0 − p_m

which is re-computed from the measured pose every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..checks import check_fields
from ..mpc.constraints import ConstraintSet, Polyhedron
from .base import Measurement

__all__ = ["SafetyBox"]


@dataclass(frozen=True, eq=False)
class SafetyBox:
    lower: np.ndarray
    upper: np.ndarray
    name: str = "safety_box"

    def __post_init__(self):
        check_fields(self, "SafetyBox.")
        lo = np.array(self.lower, dtype=float).reshape(-1)
        hi = np.array(self.upper, dtype=float).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError(f"SafetyBox: lower and upper must be 3-vectors, got {lo}, {hi}")
        if not (np.isfinite(lo).all() and np.isfinite(hi).all()) or (lo >= hi).any():
            raise ValueError(f"SafetyBox: need finite lower < upper, got {lo} and {hi}")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def constraints(self, m: Measurement) -> ConstraintSet:
        C, d, finite = _box_rows(m.X, self.lower, self.upper)
        if not finite:  # else the rows are valid as they are
            raise ValueError(f"SafetyBox: the measured pose is not finite: {m.X.tolist()}")
        # [R0; −R0]: three pairs
        return ConstraintSet._of_valid(pose=Polyhedron._of_valid(C, d, 3))


def box_rows_5_66(X, lower, upper) -> tuple[np.ndarray, np.ndarray]:
    """(5.66) for the box ``p_m <= p <= p_M`` in numpy products: ``C = [R0, 0; −R0, 0]``
    (6, 6) and ``d = [p_M − p0; p0 − p_m]`` in the frame lifted at ``X`` = (R0, p0). The
    readable twin of the compiled :func:`_box_rows`."""
    X = np.asarray(X, dtype=float)
    R0, p0 = X[:3, :3], X[:3, 3]
    C = np.block([[R0, np.zeros((3, 3))], [-R0, np.zeros((3, 3))]])
    return C, np.concatenate((np.asarray(upper) - p0, p0 - np.asarray(lower)))


@njit(cache=True)
def _box_rows(X, lower, upper):
    """(5.66): ``C = [R0, 0; −R0, 0]`` and ``d = [p_M − p0; p0 − p_m]``, and whether they
    are finite (one compiled call)."""
    C = np.zeros((6, 6))
    d = np.empty(6)
    total = 0.0  # finite only if every entry is
    for i in range(3):
        for j in range(3):
            C[i, j] = X[i, j]
            C[i + 3, j] = -X[i, j]
            total += X[i, j]
        d[i] = upper[i] - X[i, 3]
        d[i + 3] = X[i, 3] - lower[i]
        total += d[i] + d[i + 3]
    return C, d, math.isfinite(total)
