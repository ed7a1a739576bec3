"""The manufacturer's Cartesian limits (Table 5.3) as boxes on the body twist,
acceleration and jerk (5.70–5.72)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import check_fields
from ..mpc.constraints import ConstraintSet, Polyhedron
from ..robot import FRANKA_LIMITS
from .base import Measurement

__all__ = ["CartesianLimits"]


@dataclass(frozen=True, eq=False)
class CartesianLimits:
    v_max: object = tuple(FRANKA_LIMITS.v_max6)
    a_max: object = tuple(FRANKA_LIMITS.a_max6)
    j_max: object = tuple(FRANKA_LIMITS.j_max6)
    name: str = "cartesian_limits"

    def __post_init__(self):
        check_fields(self, "CartesianLimits.")
        for f in ("v_max", "a_max", "j_max"):
            arr = np.array(getattr(self, f), dtype=float).reshape(-1)
            if arr.shape != (6,) or not np.isfinite(arr).all() or (arr <= 0).any():
                raise ValueError(f"CartesianLimits.{f} must be a positive finite 6-vector")
            object.__setattr__(self, f, arr)
        sets = ConstraintSet(
            twist=Polyhedron.symmetric_box(self.v_max),
            acceleration=Polyhedron.symmetric_box(self.a_max),
            jerk=Polyhedron.symmetric_box(self.j_max),
        )
        object.__setattr__(self, "_sets", sets)

    def constraints(self, m: Measurement) -> ConstraintSet:
        return self._sets
