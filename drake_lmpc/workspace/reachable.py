"""The convex reachable set on the lifted pose (5.18–5.26, 5.89–5.90) and the normalised
joint metrics of the chapter-5 experiments (5.85–5.88).

**Reachable set.** The poses FK(q), q ∈ [q_m, q_M] (5.24) form no convex set; to first order
in the joint displacement Δq, the pose logarithm moves as ξ(Δq) ≈ ξ_k + dlog(ξ_k) J Δq
(5.25), and the displacements that stay inside the joint bounds are Δq ∈ [q_m − q_k,
q_M − q_k] (5.20), hence the zonotope (5.26)

    P̂_{ξ|Q}(q_k) = {ξ_k + dlog(ξ_k) J Δq : Δq ∈ [q_m − q_k, q_M − q_k]}.

The acceleration MPC lifts at the current pose (4.47): ξ_k = 0 and dlog(0) = I, so the set
is {J Δq} with J the body Jacobian, on the MPC's ``pose`` variable. The approximation is
coarse far from the bounds and tightens as a joint approaches one (5.22); it is recomputed
every tick.

**Shrunk bounds** (5.89–5.90): q' = R_q q for R_q ∈ [0, 1], except the upper bound of
joint 4 (−0.0698) and the lower bound of joint 6 (−0.0175), which stay: they are the
bounds near zero of the two asymmetric joints: scaling them about 0 changes them by
hundredths of a radian, and joint 4's negative upper bound would even move past the
manufacturer's bound (R_q·(−0.0698) > −0.0698). Table 5.5 (R_q = 0.6) keeps both.
For R_q < 0.0698/3.0718 ≈ 0.023 the scaled lower bound of joint 4 would pass its kept
upper bound; it is clamped there (joint 4 may then not move).

**Outside the shrunk range.** A joint already beyond [q'_m, q'_M] (R_q just lowered, or an
overshoot) would make the interval [q'_m − q, q'_M − q] exclude 0, and with it the current
pose ξ = 0: the MPC's first knot would be infeasible. Each interval is therefore widened
to contain 0, [min(q'_m − q, 0), max(q'_M − q, 0)]: the joint may come back inside and
may not go further out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..checks import check_fields
from ..mpc.constraints import ConstraintSet
from ..robot import (
    FRANKA_LIMITS,
    KEPT_LOWER,
    KEPT_UPPER,
    FrankaLimits,
    damped_pinv,
    shrunk_joint_bounds,
)
from .base import Measurement
from .capacity import _box_capacity, capacity_polyhedron

__all__ = [
    "KEPT_LOWER",
    "KEPT_UPPER",
    "ReachableSet",
    "kernel_joint_velocity",
    "nonkernel_normalized_joint_velocity",
    "normalized_joint_bound_distance",
    "normalized_joint_velocity",
    "reachable_interval",
    "shrunk_joint_bounds",
]

# (5.90): joints (0-based) whose bound near zero is not scaled by R_q.


# --------------------------------------------------------------------------- the math


def reachable_interval(q, q_lo, q_hi):
    """The joint displacement box [Δq_m, Δq_M] = [q'_m − q, q'_M − q] (5.20, 5.89), widened
    to contain 0 for a joint outside [q'_m, q'_M]: it may return, not go further out."""
    q = np.asarray(q, dtype=float)
    return np.minimum(q_lo - q, 0.0), np.maximum(q_hi - q, 0.0)


def normalized_joint_bound_distance(q, limits: FrankaLimits = FRANKA_LIMITS) -> np.ndarray:
    """q̂_i = |q_i| / max(|q_m,i|, |q_M,i|) (5.85): 1 at the farther bound of the joint.

    ``q`` is (7,) or a stack (T, 7)."""
    return np.abs(np.asarray(q, dtype=float)) / np.maximum(
        np.abs(limits.q_min), np.abs(limits.q_max)
    )


def normalized_joint_velocity(qd, limits: FrankaLimits = FRANKA_LIMITS) -> np.ndarray:
    """|q̇_i| / q̇_M,i (5.86); ``qd`` is (7,) or (T, 7)."""
    return np.abs(np.asarray(qd, dtype=float)) / limits.qd_max


def kernel_joint_velocity(qd, J, damping: float = 1e-8) -> np.ndarray:
    """q̇_ker = (I − J⁺J) q̇ (5.87), the part of q̇ that does not move the end effector.

    J⁺ = Jᵀ(JJᵀ + λI)⁻¹ is the right pseudo-inverse, damped by λ = ``damping``
    (:func:`~drake_lmpc.robot.damped_pinv`, the one the tracker's posture task uses).
    ``qd`` (n,) with ``J`` (m, n), or stacks (T, n) with (T, m, n)."""
    qd = np.asarray(qd, dtype=float)
    J = np.asarray(J, dtype=float)
    return qd - (damped_pinv(J, damping) @ (J @ qd[..., None]))[..., 0]


def nonkernel_normalized_joint_velocity(
    qd, J, limits: FrankaLimits = FRANKA_LIMITS, damping: float = 1e-8
) -> np.ndarray:
    """|q̇_i − q̇_ker,i| / q̇_M,i (5.88): the normalised joint velocity that moves the end
    effector (J⁺J q̇), with q̇_ker from :func:`kernel_joint_velocity`."""
    qd = np.asarray(qd, dtype=float)
    return np.abs(qd - kernel_joint_velocity(qd, J, damping)) / limits.qd_max


# --------------------------------------------------------------------------- source


@dataclass(frozen=True, eq=False)
class ReachableSet:
    """The linearised reachable set P̂_{ξ|Q'} (5.26, 5.89) → ``ConstraintSet(pose=...)``.

    ``R_q`` ∈ [0, 1] shrinks the joint range (5.90); change it at run time with
    ``dataclasses.replace(source, R_q=...)``. The set always contains ξ = 0, the current
    pose (see the module docstring). ``tol``: relative rank tolerance of the
    H-representation.
    """

    limits: FrankaLimits = FRANKA_LIMITS
    R_q: float = 1.0
    tol: float = 1e-6
    name: str = "reachable_set"

    def __post_init__(self):
        check_fields(self, "ReachableSet.")
        if not isinstance(self.limits, FrankaLimits):
            raise ValueError(
                f"ReachableSet.limits must be a FrankaLimits, got {type(self.limits).__name__}"
            )
        for f, closed in (("R_q", True), ("tol", False)):
            try:
                x = float(getattr(self, f))
            except (TypeError, ValueError):
                x = np.nan
            if not (0.0 <= x and (x <= 1.0 if closed else x < 1.0)):
                raise ValueError(
                    f"ReachableSet.{f} must be a number in [0, 1{']' if closed else ')'}, "
                    f"got {getattr(self, f)!r}"
                )
            object.__setattr__(self, f, x)
        lo, hi = shrunk_joint_bounds(self.R_q, self.limits)
        object.__setattr__(self, "q_lo", lo)
        object.__setattr__(self, "q_hi", hi)

    def constraints(self, m: Measurement) -> ConstraintSet:
        # ξ0 = 0 ⇒ dlog(ξ0) = I: the set is {J Δq}, no bias; its facet normals are those
        # of the twist capacity of the same J (computed once per tick)
        q = m.q
        if isinstance(q, np.ndarray) and q.shape == self.q_lo.shape and q.dtype == np.float64:
            ok, half, mid = _reachable_box(q, self.q_lo, self.q_hi)
            if ok:  # every width finite and > 0: the box as half-widths about its middle
                P = _box_capacity(m.J, half, mid, None, self.tol)
                return ConstraintSet._of_valid(pose=P)
        lo, hi = reachable_interval(q, self.q_lo, self.q_hi)
        return ConstraintSet(pose=capacity_polyhedron(m.J, lo, hi, tol=self.tol))


@njit(cache=True)
def _reachable_box(q, q_lo, q_hi):
    """``(ok, half, mid)`` of :func:`reachable_interval`'s box; ``ok`` is False when a
    width is not finite and > 0 (NaN compares False), the case for the general path."""
    n = q.shape[0]
    half = np.empty(n)
    mid = np.empty(n)
    ok = True
    for i in range(n):
        lo = min(q_lo[i] - q[i], 0.0)
        hi = max(q_hi[i] - q[i], 0.0)
        if not (hi > lo and hi - lo < np.inf):
            ok = False
        half[i] = 0.5 * (hi - lo)
        mid[i] = 0.5 * (hi + lo)
    return ok, half, mid
