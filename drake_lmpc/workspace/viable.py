"""Viable joint-space sets (5.95) as the boxes of the twist capacity and the reachable set
(thesis §5.5, Fig 5.22).

A state inside every instant limit can still be doomed: under |q̈| ≤ a_M and |q⃛| ≤ j_M
(5.3) a joint needs room to stop (:mod:`drake_lmpc.workspace.viability`). §5.5 proposes
to contract the joint sets by the worst-case stop and to build the polytopes of §5.2 on
the contracted sets. Nothing here measures q̈, so the worst case is taken: the joint may
be accelerating at a_M along its motion. Then

- a joint velocity q̇ ≥ 0 is viable at q when its stop from (q̇, +a_M) (reversing, then
  decelerating: E.2–E.13) keeps within q̇_M, q̇ + a_M²/(2 j_M) ≤ q̇_M (5.94), and travels at
  most q_M − q (5.93); :func:`viable_velocity_box` gives the largest such q̇ per joint
  and direction, the box of :class:`ViableTwistCapacity` (in place of ±q̇_M in 5.15);
- the joint range is contracted by the stop's excursion at the measured q̇ (as in
  :func:`~drake_lmpc.workspace.viability.viable_joint_limits`, the worse of q̈ = ±a_M on
  each side), the box of :class:`ViableReachableSet` (in place of [q_m, q_M] in 5.26).

The stop from (v, a_M) towards the bound travels, in closed form (t_R = a_M/j_M),

    d(v) = v t_R + a_M t_R²/3 + d_D(v + a_M²/(2 j_M)),
    d_D(w) = w²/(2 a_M) + w a_M/(2 j_M)   (w ≥ a_M²/j_M: trapezoidal, E.22)
           = w √(w / j_M)                  (below: triangular, E.20–E.21),

increasing in v; its inverse is a quadratic's root in the trapezoidal case and a cubic's
below it (speeds of a few 0.01 rad/s on the Panda), found by a few Newton steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import check_fields
from ..mpc.constraints import ConstraintSet
from ..robot import FRANKA_LIMITS, FrankaLimits, shrunk_joint_bounds
from .base import Measurement
from .capacity import _check_limits, _check_unit, capacity_polyhedron
from .reachable import reachable_interval
from .viability import stopping_excursion

__all__ = ["ViableReachableSet", "ViableTwistCapacity", "stop_distance", "viable_range",
           "viable_velocity_box"]  # fmt: skip

_NEWTON_STEPS = 8  # from above, quadratic convergence: round-off within 5 steps here


def stop_distance(v, A, J) -> np.ndarray:
    """d(v): the distance a joint moving at ``v`` ≥ 0 and accelerating at ``A`` along it
    travels before it is at rest under jerk ``J`` (module docstring)."""
    v, A, J = (np.asarray(x, dtype=float) for x in (v, A, J))
    tR = A / J
    w = v + A * A / (2 * J)
    tap = w >= A * A / J
    d_D = np.where(tap, w * w / (2 * A) + w * A / (2 * J), w * np.sqrt(w / J))
    return v * tR + A * tR * tR / 3 + d_D


def _speed_for_distance(d, A, J) -> np.ndarray:
    """The v ≥ 0 with d(v) = d (0 where even v = 0 needs more than d)."""
    d, A, J = (np.asarray(x, dtype=float) for x in (d, A, J))
    # trapezoidal: w²/(2A) + w (A/(2J) + A/J) − A³/(2J²) + A³/(3J²) − d = 0 in w = v + A²/(2J)
    a, b = 1.0 / (2 * A), 1.5 * A / J
    c = -(A**3) / (6 * J * J) - d
    w = (-b + np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))) / (2 * a)
    low = w < A * A / J
    if low.any():
        # triangular: with s = √w, d = s³/√J + s² A/J − A³/(6J²), a cubic increasing in s;
        # Newton from above (s³/√J alone would reach it) descends onto the root
        c = d + A**3 / (6 * J * J)
        rJ = np.sqrt(J)
        s = np.cbrt(c * rJ)
        for _ in range(_NEWTON_STEPS):
            s = s - (s**3 / rJ + s * s * A / J - c) / (3 * s * s / rJ + 2 * s * A / J)
        w = np.where(low, s * s, w)
    v = w - A * A / (2 * J)
    return np.where(d >= stop_distance(np.zeros_like(d), A, J), np.maximum(v, 0.0), 0.0)


def viable_range(qd, q_lo, q_hi, limits: FrankaLimits = FRANKA_LIMITS):
    """``[q_lo, q_hi]`` contracted by the stop from the measured ``qd`` (5.95): q̈ is not
    measured, so on each side the worse of the stops from (q̇, +a_M) and (q̇, −a_M)."""
    A, J = limits.qdd_max, limits.qddd_max
    lo_p, hi_p = stopping_excursion(qd, A, A, J)
    lo_m, hi_m = stopping_excursion(qd, -A, A, J)
    return q_lo - np.minimum(lo_p, lo_m), q_hi - np.maximum(hi_p, hi_m)


def viable_velocity_box(q, limits: FrankaLimits = FRANKA_LIMITS, q_lo=None, q_hi=None):
    """``(lo, hi)``: per joint the velocities whose worst-case stop (accelerating at a_M
    along the motion) keeps within q̇_M (5.94) and inside ``[q_lo, q_hi]`` (default the
    joint range) from ``q`` (5.93). ``lo ≤ 0 ≤ hi``; both 0 for a joint beyond a bound."""
    q = np.asarray(q, dtype=float)
    A, J = np.asarray(limits.qdd_max), np.asarray(limits.qddd_max)
    q_lo = limits.q_min if q_lo is None else np.asarray(q_lo, dtype=float)
    q_hi = limits.q_max if q_hi is None else np.asarray(q_hi, dtype=float)
    cap = np.maximum(limits.qd_max - A * A / (2 * J), 0.0)  # (5.94) at q̈ = a_M
    hi = np.minimum(cap, _speed_for_distance(np.maximum(q_hi - q, 0.0), A, J))
    lo = -np.minimum(cap, _speed_for_distance(np.maximum(q - q_lo, 0.0), A, J))
    return lo, hi


def _check_source(source, factor: str) -> None:
    """A viable source's fields: its limits, its factor in [0, 1], its tolerance in [0, 1)."""
    cls = type(source).__name__
    check_fields(source, f"{cls}.")
    _check_limits(cls, source.limits)
    value = _check_unit(cls, factor, getattr(source, factor), 0.0, 1.0, True)
    object.__setattr__(source, factor, value)
    object.__setattr__(source, "tol", _check_unit(cls, "tol", source.tol, 0.0, 1.0, False))


@dataclass(frozen=True, eq=False)
class ViableTwistCapacity:
    """P_{v|Q̇_V}: the twists of the viable velocity box (:func:`viable_velocity_box`,
    scaled by ``R_qd`` as in 5.92) → ``ConstraintSet(twist=...)`` (Fig 5.22)."""

    limits: FrankaLimits = FRANKA_LIMITS
    R_qd: float = 1.0
    tol: float = 1e-6
    name: str = "viable_twist_capacity"

    def __post_init__(self):
        _check_source(self, "R_qd")

    def constraints(self, m: Measurement) -> ConstraintSet:
        lo, hi = viable_velocity_box(m.q, self.limits)
        P = capacity_polyhedron(m.J, self.R_qd * lo, self.R_qd * hi, tol=self.tol)
        return ConstraintSet(twist=P)


@dataclass(frozen=True, eq=False)
class ViableReachableSet:
    """P̂_{ξ|Q_V}: the linearised reachable set (5.26) of the joint range (shrunk by
    ``R_q``, 5.90) contracted by the worst-case stop at the measured q̇ (5.95) →
    ``ConstraintSet(pose=...)`` (Fig 5.22)."""

    limits: FrankaLimits = FRANKA_LIMITS
    R_q: float = 1.0
    tol: float = 1e-6
    name: str = "viable_reachable_set"

    def __post_init__(self):
        _check_source(self, "R_q")
        lo, hi = shrunk_joint_bounds(self.R_q, self.limits)
        object.__setattr__(self, "_q_lo", lo)
        object.__setattr__(self, "_q_hi", hi)

    def constraints(self, m: Measurement) -> ConstraintSet:
        q_lo, q_hi = viable_range(np.asarray(m.qd, dtype=float), self._q_lo, self._q_hi,
                                  self.limits)  # fmt: skip
        lo, hi = reachable_interval(m.q, q_lo, q_hi)
        return ConstraintSet(pose=capacity_polyhedron(m.J, lo, hi, tol=self.tol))
