"""Virtual walls: half-spaces ``n·p ≤ c`` on the end-effector position (world frame).

As for the safety box (5.64–5.66), the MPC's pose variable is ξ = log(X0⁻¹X) lifted at
the current pose X0 = (R0, p0), so to first order ``p ≈ p0 + R0 ρ`` (ρ the linear part of
ξ) and the wall becomes a displacement bound rotated into the body frame:

    n·(p0 + R0 ρ) ≤ c   ⇔   (R0ᵀn)·ρ ≤ c − n·p0                              (5.65–5.66)

one row on ``pose`` (zeros on the angular part), re-computed from the measured pose
every tick. The normal is normalised (with c scaled alike) so ``c − n·p0`` is the
distance to the wall in metres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..checks import check_fields
from ..mpc.constraints import ConstraintSet, Polyhedron
from .base import Measurement

__all__ = ["VirtualWall", "VirtualWalls"]


@dataclass(frozen=True, eq=False)
class VirtualWall:
    """The half-space ``normal·p ≤ offset`` (world frame) the end effector must stay in."""

    normal: np.ndarray
    offset: float
    name: str = "virtual_wall"

    def __post_init__(self):
        check_fields(self, "VirtualWall.")
        n = np.array(self.normal, dtype=float).reshape(-1)
        c = float(self.offset)
        if n.shape != (3,) or not np.isfinite(n).all() or not np.isfinite(c):
            raise ValueError(
                f"VirtualWall: normal must be a finite 3-vector and offset finite, "
                f"got {self.normal!r}, {self.offset!r}"
            )
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            raise ValueError(f"VirtualWall: the normal must be nonzero, got {n}")
        n = n / norm
        n.setflags(write=False)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "offset", c / norm)

    def row(self, X0) -> tuple[np.ndarray, float]:
        """(5.66): the pose row ``[R0ᵀn, 0]`` and its bound ``c − n·p0``."""
        C, d, _ = _wall_row(np.asarray(X0, dtype=float), self.normal, self.offset)
        return C[0], float(d[0])

    def constraints(self, m: Measurement) -> ConstraintSet:
        C, d, finite = _wall_row(m.X, self.normal, self.offset)
        if not finite:
            raise ValueError(f"VirtualWall: the measured pose is not finite: {m.X.tolist()}")
        return ConstraintSet._of_valid(pose=Polyhedron._of_valid(C, d))


def wall_row_5_66(X, n, c) -> tuple[np.ndarray, np.ndarray]:
    """(5.66) for the wall ``n·p <= c`` in numpy products: the pose row ``[R0ᵀn, 0]`` (1, 6)
    and its bound ``c − n·p0`` (1,), in the frame lifted at ``X`` = (R0, p0). The readable
    twin of the compiled :func:`_wall_row`."""
    X, n = np.asarray(X, dtype=float), np.asarray(n, dtype=float)
    C = np.concatenate((X[:3, :3].T @ n, np.zeros(3)))[None, :]
    return C, np.array([c - n @ X[:3, 3]])


@njit(cache=True)
def _wall_row(X, n, c):
    """:meth:`VirtualWall.row` as a (1, 6) row and a (1,) bound, and whether both are
    finite, in one compiled call."""
    C = np.zeros((1, 6))
    d = np.empty(1)
    s = c
    total = 0.0  # finite only if every entry is
    for j in range(3):
        C[0, j] = X[0, j] * n[0] + X[1, j] * n[1] + X[2, j] * n[2]
        total += C[0, j]
        s -= n[j] * X[j, 3]
    d[0] = s
    return C, d, math.isfinite(total + s)


@dataclass(frozen=True, eq=False)
class VirtualWalls:
    """Several walls as one source: their rows stacked into one ``pose`` polyhedron."""

    walls: Sequence[VirtualWall]
    name: str = "virtual_walls"

    def __post_init__(self):
        check_fields(self, "VirtualWalls.")
        walls = tuple(self.walls)
        for w in walls:
            if not isinstance(w, VirtualWall):
                raise TypeError(f"VirtualWalls: expected VirtualWall items, got {w!r}")
        object.__setattr__(self, "walls", walls)

    def constraints(self, m: Measurement) -> ConstraintSet:
        if not self.walls:
            return ConstraintSet()
        rows = [w.row(m.X) for w in self.walls]
        return ConstraintSet(
            pose=Polyhedron(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]))
        )
