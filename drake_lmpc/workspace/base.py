"""What every workspace constraint source receives and returns.

A source is a small object whose ``constraints(m)`` turns one :class:`Measurement` into a
:class:`~drake_lmpc.mpc.ConstraintSet` on named MPC variables, already expressed in the
frame the MPC optimises in (the end effector's body frame at the current pose, 5.64–5.67).
The :class:`~drake_lmpc.workspace.analyzer.WorkspaceAnalyzer` intersects them (5.73–5.76).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..mpc.constraints import ConstraintSet

__all__ = ["ConstraintSource", "Measurement"]


@dataclass(frozen=True, eq=False)
class Measurement:
    """The measured robot state a source may use: joint state, EE pose (4×4), body twist
    ``[v; ω]``, body Jacobian, and the human positions (k×3, world frame; NaN rows where
    a human's position is unknown, which a source must treat as the worst case)."""

    time: float
    q: np.ndarray
    qd: np.ndarray
    X: np.ndarray
    v: np.ndarray
    J: np.ndarray
    humans: np.ndarray


class ConstraintSource(Protocol):
    name: str

    def constraints(self, m: Measurement) -> ConstraintSet: ...
