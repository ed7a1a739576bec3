"""Velocity-level inverse kinematics as a QP over the joint velocities (§3.2, Appendix C).

    min_q̇ ‖v* − J q̇‖² + w_reg ‖q̇_reg − q̇‖²                             (C.1, C.8, C.10)
    s.t.  q̇_m ≤ q̇ ≤ q̇_M                                               (C.2)
          (q_m − q)/Δt ≤ q̇ ≤ (q_M − q)/Δt                              (C.6)
          q̇_k + q̈_m Δt ≤ q̇ ≤ q̇_k + q̈_M Δt                             (C.7)
          v_l ≤ J q̇ ≤ v_u   (optional twist bounds)                    (C.11)

with ``v* = K_p log(X⁻¹X_ref) + Ad(X⁻¹X_ref) v_ref`` (C.9, the reference twist moved into
the current body frame) and the posture task ``q̇_reg = K_q(q_reg − q)`` towards the
middle of the joint range (C.10 prints the half-range ``(q_M − q_m)/2``; the mid-range is
meant). ``q̇_k`` is the previously commanded joint velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import lie
from ..checks import check_fields
from ..config import require_positive
from ..qp import SolverSettings, make_backend, solve_checked
from ..robot import FRANKA_LIMITS, NQ, FrankaLimits
from .nullspace import nullspace_projector

__all__ = ["DiffIkConfig", "DiffIkResult", "DiffIkSolver"]


@dataclass(frozen=True, eq=False)
class DiffIkConfig:
    kp: float = 20.0
    kq: float = 1.0
    w_reg: float = 1e-4
    control_period: float = 1e-3
    limits: FrankaLimits = FRANKA_LIMITS
    v_bound: object = None  # optional symmetric twist bound (C.11), 6-vector [v; ω]
    # weigh the posture term only in the null space of J, so it never trades task accuracy
    # (C.10 taken literally pulls the end effector off its reference); False: the thesis
    posture_in_nullspace: bool = True
    solver: SolverSettings = field(
        default_factory=lambda: SolverSettings(eps_abs=1e-7, eps_rel=1e-7, fallback="daqp")
    )

    def __post_init__(self):
        check_fields(self, "")
        require_positive(self, "kp", "kq", "w_reg", "control_period")
        if self.v_bound is not None:
            vb = np.array(self.v_bound, dtype=float).reshape(-1)
            if vb.shape != (6,) or not np.isfinite(vb).all() or (vb <= 0).any():
                raise ValueError(
                    f"v_bound must be a finite positive 6-vector, got {self.v_bound!r}"
                )
            vb.setflags(write=False)
            object.__setattr__(self, "v_bound", vb)


@dataclass(frozen=True)
class DiffIkResult:
    qd: np.ndarray
    ok: bool
    status: str
    solve_time: float


class DiffIkSolver:
    def __init__(self, config: DiffIkConfig | None = None):
        self.config = config if config is not None else DiffIkConfig()
        lim = self.config.limits
        self._q_reg = 0.5 * (lim.q_max + lim.q_min)
        self._backend = make_backend(NQ, self.config.solver)
        fb = self.config.solver.fallback_settings
        self._fallback = make_backend(NQ, fb) if fb is not None else None

    def qp(self, q, X, J, X_ref, v_ref, qd_prev):
        c, lim = self.config, self.config.limits
        E = lie.se3_inverse(X) @ X_ref
        v_star = c.kp * lie.se3_log(E) + lie.Ad(E) @ v_ref  # (C.9)
        qd_reg = c.kq * (self._q_reg - q)
        W = nullspace_projector(J) if c.posture_in_nullspace else np.eye(NQ)
        W = W.T @ W
        H = 2.0 * (J.T @ J + c.w_reg * W)
        f = -2.0 * (J.T @ v_star + c.w_reg * W @ qd_reg)
        dt = c.control_period
        lo = np.maximum.reduce([-lim.qd_max, (lim.q_min - q) / dt, qd_prev - lim.qdd_max * dt])
        hi = np.minimum.reduce([lim.qd_max, (lim.q_max - q) / dt, qd_prev + lim.qdd_max * dt])
        G, glo, ghi = [np.eye(NQ)], [lo], [hi]
        if c.v_bound is not None:
            G.append(J)
            glo.append(-c.v_bound)
            ghi.append(c.v_bound)
        return H, f, np.vstack(G), np.concatenate(glo), np.concatenate(ghi)

    def solve(self, q, X, J, X_ref, v_ref, qd_prev) -> DiffIkResult:
        """Joint velocities for one control period; on failure, a braking command."""
        H, f, G, lo, hi = self.qp(q, X, J, X_ref, v_ref, qd_prev)
        x, status, total = solve_checked(
            (self._backend, self._fallback),
            H,
            f,
            G,
            lo,
            hi,
            qd_prev,
            self.config.solver.feasibility_tol,
        )
        if x is not None:
            return DiffIkResult(x, True, "ok", total)
        # decelerate as fast as the joint acceleration limit allows
        lim = self.config.limits
        step = lim.qdd_max * self.config.control_period
        return DiffIkResult(qd_prev - np.clip(qd_prev, -step, step), False, status, total)
