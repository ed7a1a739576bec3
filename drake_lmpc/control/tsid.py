"""Task-space inverse dynamics as a QP over the joint torques (§4.2, Appendix D).

With ``q̈(τ) = M⁻¹(τ − b)`` (4.1, no external wrench) and ``v̇(τ) = J q̈(τ) + J̇q̇`` (4.8),
in the body frame of the end effector:

    min_τ ‖v̇(τ) − v̇*‖² + w_reg ‖M⁻¹(τ_reg − τ)‖²                     (4.7, 4.11)
    s.t.  τ_m ≤ τ ≤ τ_M                                                (4.14)
          τ_k − Δt·τ̇_M ≤ τ ≤ τ_k + Δt·τ̇_M                             (4.20)
          2(q_m − q − q̇Δt_q)/Δt_q² ≤ q̈(τ) ≤ 2(q_M − q − q̇Δt_q)/Δt_q²   (4.18)
          (q̇_m − q̇)/Δt_q ≤ q̈(τ) ≤ (q̇_M − q̇)/Δt_q                     (4.19)

with the PD + feed-forward law (4.9)/(D.16)
``v̇* = K_p log(X⁻¹X_mpc) + K_d(v_mpc − v) + v̇_mpc`` and the posture task (4.12)
``τ_reg = K_q(q_reg − q) − K_q̇ q̇`` towards the middle of the joint range (printed as
``(q_M − q_m)/2`` in (4.13), which is the half-range; the mid-range is meant). The
reference twist and acceleration, planned at X_mpc, are moved into the current body frame
with ``Ad(X⁻¹X_mpc)``. ``Δt_q`` is the joint-limit look-ahead, several control periods
[Rubrecht 2010]; the torque rate uses the control period.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import lie
from ..qp import SolverSettings, make_backend, solve_checked
from ..robot import (
    FRANKA_LIMITS,
    NQ,
    DynamicsSnapshot,
    FrankaLimits,
    shrunk_joint_bounds,
    spd_solve,
)
from .nullspace import nullspace_projector

__all__ = ["TsidConfig", "TsidGains", "TsidResult", "TsidSolver", "desired_acceleration"]

_EYE = np.eye(NQ)  # the torque rows of the constraint matrix


def _gain(name, value, n):
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,) or not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError(f"{name} must be a finite scalar or {n}-vector >= 0, got {value!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class TsidGains:
    """Gains and weights of Table 4.1: task PD (K_p s⁻², K_d s⁻¹), posture PD (K_q N·m,
    K_q̇ N·m·s), and the regularisation weight w_reg."""

    kp: object = 150.0
    kd: object = 24.5
    kq: object = 100.0
    kqd: object = 10.0
    w_reg: float = 1e-5

    def __post_init__(self):
        object.__setattr__(self, "kp", _gain("gains.kp", self.kp, 6))
        object.__setattr__(self, "kd", _gain("gains.kd", self.kd, 6))
        object.__setattr__(self, "kq", _gain("gains.kq", self.kq, NQ))
        object.__setattr__(self, "kqd", _gain("gains.kqd", self.kqd, NQ))
        if not (math.isfinite(self.w_reg) and self.w_reg > 0):
            raise ValueError(f"gains.w_reg must be finite and > 0, got {self.w_reg!r}")


@dataclass(frozen=True, eq=False)
class TsidConfig:
    """``control_period``: Δt of the torque-rate limit (4.20) and of the update;
    ``joint_lookahead``: Δt_q of (4.17–4.19); ``safe_damping``: joint damping (N·m·s/rad)
    of the safe torque used when the QP fails.

    ``posture_in_nullspace``: weigh the posture term (4.11) only in the null space of the
    task Jacobian, ``‖N M⁻¹(τ_reg − τ)‖²`` with ``N = I − J⁺J``. Taken literally, (4.11)
    trades task acceleration against posture torque: near the target, where the planned
    acceleration is small, the posture pull (K_q = 100 N·m/rad towards mid-range) holds the
    end effector millimetres off its plan. ``False`` gives the thesis's cost."""

    gains: TsidGains = field(default_factory=TsidGains)
    control_period: float = 1e-3
    joint_lookahead: float = 0.02
    limits: FrankaLimits = FRANKA_LIMITS
    q_reg: object = None
    safe_damping: float = 5.0
    posture_in_nullspace: bool = True
    solver: SolverSettings = field(
        default_factory=lambda: SolverSettings(eps_abs=1e-7, eps_rel=1e-7, fallback="daqp")
    )

    def __post_init__(self):
        for name in ("control_period", "joint_lookahead"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0 seconds, got {v!r}")
        if self.joint_lookahead < self.control_period:
            raise ValueError(
                f"joint_lookahead ({self.joint_lookahead}) must be >= control_period "
                f"({self.control_period})"
            )
        if not (math.isfinite(self.safe_damping) and self.safe_damping >= 0):
            raise ValueError(f"safe_damping must be finite and >= 0, got {self.safe_damping!r}")
        lim = self.limits
        q_reg = 0.5 * (lim.q_max + lim.q_min) if self.q_reg is None else self.q_reg
        q_reg = np.array(q_reg, dtype=float).reshape(-1)
        if q_reg.shape != (NQ,) or not np.isfinite(q_reg).all():
            raise ValueError(f"q_reg must be a finite {NQ}-vector, got {self.q_reg!r}")
        if (q_reg < lim.q_min).any() or (q_reg > lim.q_max).any():
            raise ValueError(f"q_reg must lie within the joint limits, got {q_reg.tolist()}")
        q_reg.setflags(write=False)
        object.__setattr__(self, "q_reg", q_reg)


def desired_acceleration(X, v, X_ref, v_ref, a_ref, kp, kd) -> np.ndarray:
    """(D.16): ``K_p log(X⁻¹X_ref) + K_d(v_ref − v) + v̇_ref``, all in the body frame at X.

    ``v_ref``/``a_ref`` are body quantities at ``X_ref``; ``Ad(X⁻¹X_ref)`` moves them to X.
    """
    return _desired_acceleration(
        lie.as_pose(X), v, lie.as_pose(X_ref, "X_ref"), v_ref, a_ref, kp, kd
    )


def _desired_acceleration(X, v, X_ref, v_ref, a_ref, kp, kd) -> np.ndarray:
    """(D.16) on validated 4×4 poses."""
    E = lie._inv(X) @ X_ref
    Ad = lie._Ad(E)
    return kp * lie._se3_log(E) + kd * (Ad @ v_ref - v) + Ad @ a_ref


@dataclass(frozen=True)
class TsidResult:
    tau: np.ndarray
    ok: bool
    status: str
    solve_time: float
    vdot_star: np.ndarray


class TsidSolver:
    """The QP of this module; :meth:`solve` maps one :class:`DynamicsSnapshot` to torques."""

    def __init__(self, config: TsidConfig | None = None):
        self.config = config if config is not None else TsidConfig()
        self._backend = make_backend(NQ, self.config.solver)
        fb = self.config.solver.fallback_settings
        self._fallback = make_backend(NQ, fb) if fb is not None else None

    def safe_torque(self, s: DynamicsSnapshot, tau_prev) -> np.ndarray:
        """Gravity compensation plus joint damping, within the torque and torque-rate limits."""
        lim = self.config.limits
        tau = -s.tau_g - self.config.safe_damping * s.qd
        step = lim.taud_max * self.config.control_period
        tau = np.clip(tau, tau_prev - step, tau_prev + step)
        return np.clip(tau, -lim.tau_max, lim.tau_max)

    def joint_acceleration_bounds(self, s: DynamicsSnapshot, R_q: float = 1.0, R_qd: float = 1.0):
        """Bounds on q̈ from the joint position (4.18) and velocity (4.19) limits, the
        position range shrunk by R_q (5.90) and the velocity limit scaled by R_q̇ (5.92), so
        that the null-space motion the MPC's task-space sets cannot see keeps to them too.

        A joint already outside a shrunk bound (the factor was just lowered) is not asked to
        jump back, which the torque limits would not allow: it may not move further out and
        is braked at most at q̈_max (Table 5.4) — likewise for a velocity above R_q̇·q̇_M.
        The full limits (4.18–4.19) hold in every case.
        """
        lim, dq = self.config.limits, self.config.joint_lookahead
        q, qd = s.q, s.qd
        lo = np.maximum(2.0 * (lim.q_min - q - qd * dq) / dq**2, (-lim.qd_max - qd) / dq)
        hi = np.minimum(2.0 * (lim.q_max - q - qd * dq) / dq**2, (lim.qd_max - qd) / dq)
        if R_q < 1.0 or R_qd < 1.0:
            q_lo, q_hi = shrunk_joint_bounds(R_q, lim)
            brake = lim.qdd_max
            # position: the second-order prediction of (4.18) against the shrunk range,
            # or, outside it, no further outward velocity (braking at most at q̈_max)
            hi_q = np.where(
                q > q_hi, np.maximum(-qd / dq, -brake), 2.0 * (q_hi - q - qd * dq) / dq**2
            )
            lo_q = np.where(
                q < q_lo, np.minimum(-qd / dq, brake), 2.0 * (q_lo - q - qd * dq) / dq**2
            )
            # velocity: (4.19) against R_q̇·q̇_M, ramped down at q̈_max when above it
            v_hi = np.maximum(R_qd * lim.qd_max, qd - brake * dq)
            v_lo = np.minimum(-R_qd * lim.qd_max, qd + brake * dq)
            hi = np.minimum(hi, np.minimum(hi_q, (v_hi - qd) / dq))
            lo = np.maximum(lo, np.maximum(lo_q, (v_lo - qd) / dq))
            lo = np.minimum(lo, hi)  # never tighter than the full limits make feasible
        return lo, hi

    def qp(self, s: DynamicsSnapshot, vdot_star, tau_prev, R_q: float = 1.0, R_qd: float = 1.0):
        """``H, f, G, lo, hi`` of ½τᵀHτ + fᵀτ, lo ≤ Gτ ≤ hi (the module docstring's QP)."""
        c, lim = self.config, self.config.limits
        g = c.gains
        Minv, _ = spd_solve(s.M, _EYE)
        Minv = 0.5 * (Minv + Minv.T)
        A = s.J @ Minv  # v̇(τ) = A τ + a0
        a0 = s.bias - A @ s.b
        tau_reg = g.kq * (c.q_reg - s.q) - g.kqd * s.qd
        if c.posture_in_nullspace:
            N = nullspace_projector(s.J)
            NMinv = N @ Minv
            M2 = NMinv.T @ NMinv
        else:
            M2 = Minv @ Minv
        H = 2.0 * (A.T @ A + g.w_reg * M2)
        f = 2.0 * (A.T @ (a0 - vdot_star) - g.w_reg * M2 @ tau_reg)
        dt = c.control_period
        step = lim.taud_max * dt
        tau_lo = np.maximum(-lim.tau_max, tau_prev - step)
        tau_hi = np.minimum(lim.tau_max, tau_prev + step)
        qdd_lo, qdd_hi = self.joint_acceleration_bounds(s, R_q, R_qd)
        Minv_b = Minv @ s.b
        G = np.concatenate((_EYE, Minv))
        lo = np.concatenate((tau_lo, qdd_lo + Minv_b))
        hi = np.concatenate((tau_hi, qdd_hi + Minv_b))
        return H, f, G, lo, hi

    def solve(
        self, s: DynamicsSnapshot, X_ref, v_ref, a_ref, tau_prev, R_q=1.0, R_qd=1.0
    ) -> TsidResult:
        g = self.config.gains
        # s.X comes from the plant's kinematics: only the reference needs validating
        X_ref = lie.as_pose(X_ref, "X_ref")
        vdot_star = _desired_acceleration(s.X, s.v, X_ref, v_ref, a_ref, g.kp, g.kd)
        H, f, G, lo, hi = self.qp(s, vdot_star, tau_prev, R_q, R_qd)
        x, status, total = solve_checked(
            (self._backend, self._fallback),
            H,
            f,
            G,
            lo,
            hi,
            tau_prev,
            self.config.solver.feasibility_tol,
        )
        if x is not None:
            # the torque and torque-rate boxes (the first NQ rows) are hardware limits:
            # remove the solver's last ~1e-7 of excess exactly
            return TsidResult(np.clip(x, lo[:NQ], hi[:NQ]), True, "ok", total, vdot_star)
        return TsidResult(self.safe_torque(s, tau_prev), False, status, total, vdot_star)
