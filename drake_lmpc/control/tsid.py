"""Task-space inverse dynamics as a QP over the joint torques (§4.2, Appendix D).

With ``q̈(τ) = M⁻¹(τ − b)`` (4.1, no external wrench) and ``v̇(τ) = J q̈(τ) + J̇q̇`` (4.8),
in the body frame of the end effector:

    min_τ ‖v̇(τ) − v̇*‖² + w_reg ‖M⁻¹(τ_reg − τ)‖²                     (4.7, 4.11)
    s.t.  τ_m ≤ τ ≤ τ_M                                                (4.14)
          τ_k − Δt·τ̇_M ≤ τ ≤ τ_k + Δt·τ̇_M                             (4.20)
          2(q_m − q − q̇Δt_q)/Δt_q² ≤ q̈(τ) ≤ 2(q_M − q − q̇Δt_q)/Δt_q²   (4.18)
          (q̇_m − q̇)/Δt_q ≤ q̈(τ) ≤ (q̇_M − q̇)/Δt_q                     (4.19)
          q̈(τ) ≤ √(2j(q̇_M − q̇)),  −√(2j(q̇_M + q̇)) ≤ q̈(τ)          (viability)

with the PD + feed-forward law (4.9)/(D.16)
``v̇* = K_p log(X⁻¹X_mpc) + K_d(v_mpc − v) + v̇_mpc`` and the posture task (4.12)
``τ_reg = K_q(q_reg − q) − K_q̇ q̇`` towards the middle of the joint range (printed as
``(q_M − q_m)/2`` in (4.13), which is the half-range; the mid-range is meant). The
reference twist and acceleration, planned at X_mpc, are moved into the current body frame
with ``Ad(X⁻¹X_mpc)``. ``Δt_q`` is the joint-limit look-ahead, several control periods
[Rubrecht 2010]; the torque rate uses the control period.

The viability rows keep the joint velocity within q̇_M when the torque rate binds: the
QP sees one control period, a large acceleration built up at 1000 N·m/s takes tens of
periods to take back, and with (4.19) alone a joint overshot q̇_M by a third at a folded
posture, where its inertia is small. They ask q̈²/(2j) ≤ q̇_M − q̇, with j the jerk the
torque rate allows (:func:`acceleration_bounds`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from .. import lie
from ..checks import check_fields
from ..linalg import spd_inverse
from ..qp import SolverSettings, make_backend, solve_checked
from ..robot import (
    FRANKA_LIMITS,
    NQ,
    DynamicsSnapshot,
    FrankaLimits,
    shrunk_joint_bounds,
    spd_solve,
)
from .nullspace import NULLSPACE_DAMPING, nullspace_projector
from .observer import ObserverConfig

__all__ = ["TsidConfig", "TsidGains", "TsidResult", "TsidSolver", "desired_acceleration",
           "tsid_qp"]  # fmt: skip

_EYE = np.eye(NQ)  # the torque rows of the constraint matrix
_NO_INVERSE = np.zeros((0, 0))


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
        check_fields(self, "gains.")
        object.__setattr__(self, "kp", _gain("gains.kp", self.kp, 6))
        object.__setattr__(self, "kd", _gain("gains.kd", self.kd, 6))
        object.__setattr__(self, "kq", _gain("gains.kq", self.kq, NQ))
        object.__setattr__(self, "kqd", _gain("gains.kqd", self.kqd, NQ))
        if not (math.isfinite(self.w_reg) and self.w_reg > 0):
            raise ValueError(f"gains.w_reg must be finite and > 0, got {self.w_reg!r}")


@dataclass(frozen=True, eq=False)
class TsidConfig:
    """``control_period``: Δt of the torque-rate limit (4.20) and of the update;
    ``joint_lookahead``: Δt_q of (4.17–4.19), also the time constant of the braking law
    (:meth:`TsidSolver.safe_torque`) held when the QP fails.

    ``posture_in_nullspace``: weigh the posture term (4.11) only in the null space of the
    task Jacobian, ``‖N M⁻¹(τ_reg − τ)‖²`` with ``N = I − J⁺J``. Taken literally, (4.11)
    trades task acceleration against posture torque: near the target, where the planned
    acceleration is small, the posture pull (K_q = 100 N·m/rad towards mid-range) holds the
    end effector millimetres off its plan. ``False`` gives the thesis's cost.

    ``posture_in_acceleration``: the posture PD as a joint acceleration,
    ``τ_reg = M(q)(K_q(q_reg − q) − K_q̇ q̇) + b`` with K_q in s⁻² and K_q̇ in s⁻¹ (and b of
    (4.1), so that the null space holds its own weight): every null-space mode has the same
    stiffness and damping per unit of inertia (10 rad/s, ζ = 0.5 with Table 4.1's
    numbers). With torque gains (4.12), ``False`` (the thesis's, and the default in
    simulation), the wrist's light modes are damped at hundreds per second: stable at 1 kHz
    without delay, but a few milliseconds of delay in the loop, as a robot's link can
    have, make them oscillate (``tests/test_lcm_station.py``: with 4 periods of delay each
    way the arm at rest swings its joints at more than 0.5 rad/s). The LCM station's
    controller takes it (``LcmStationConfig.posture_in_acceleration``); in simulation the
    torque PD did better in the robustness study (docs/architecture.md).

    ``observer``: a disturbance observer (:mod:`~drake_lmpc.control.observer`) whose
    estimate the QP's model adds, for a robot that departs from the nominal model
    (friction, a payload); None (default): the thesis's TSID, the model taken as exact."""

    gains: TsidGains = field(default_factory=TsidGains)
    control_period: float = 1e-3
    joint_lookahead: float = 0.02
    limits: FrankaLimits = FRANKA_LIMITS
    q_reg: object = None
    posture_in_nullspace: bool = True
    posture_in_acceleration: bool = False
    observer: ObserverConfig | None = None
    solver: SolverSettings = field(
        default_factory=lambda: SolverSettings(eps_abs=1e-7, eps_rel=1e-7, fallback="daqp")
    )

    def __post_init__(self):
        check_fields(self, "")
        for name in ("control_period", "joint_lookahead"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0 seconds, got {v!r}")
        if self.joint_lookahead < self.control_period:
            raise ValueError(
                f"joint_lookahead ({self.joint_lookahead}) must be >= control_period "
                f"({self.control_period})"
            )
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
    six = np.ones(6)  # a scalar gain applies to every component
    vectors = [np.asarray(a, dtype=float) * six for a in (v, v_ref, a_ref, kp, kd)]
    return _desired_acceleration(
        lie.as_pose(X), vectors[0], lie.as_pose(X_ref, "X_ref"), *vectors[1:]
    )


def desired_acceleration_d16(X, v, X_ref, v_ref, a_ref, kp, kd) -> np.ndarray:
    """(D.16) in numpy products, ``E = X⁻¹X_ref``: ``K_p log(E) + K_d(Ad_E v_ref − v) +
    Ad_E v̇_ref``. The readable twin of the compiled :func:`_desired_acceleration`."""
    E = lie.se3_inverse(X) @ np.asarray(X_ref, dtype=float)
    Ad = lie.Ad(E)
    return kp * lie.se3_log(E) + kd * (Ad @ v_ref - v) + Ad @ a_ref


@njit(cache=True)
def _desired_acceleration(X, v, X_ref, v_ref, a_ref, kp, kd) -> np.ndarray:
    """(D.16) on validated 4×4 poses, in one compiled call."""
    E = lie._between(X, X_ref)
    Ad = lie._Ad(E)
    xi = lie._se3_log(E)
    out = np.empty(6)
    for i in range(6):
        s = kp[i] * xi[i] - kd[i] * v[i]
        for j in range(6):
            s += Ad[i, j] * (kd[i] * v_ref[j] + a_ref[j])
        out[i] = s
    return out


@dataclass(frozen=True)
class TsidResult:
    """``tau``; whether the QP gave it (``ok``, else the braking law) and its ``status``;
    ``vdot_star`` (D.16); ``shortfall``: ‖v̇(τ) − v̇*‖, how far the torque's task
    acceleration (4.1, 4.8) falls short of the plan's (0 for the braking law)."""

    tau: np.ndarray
    ok: bool
    status: str
    solve_time: float
    vdot_star: np.ndarray
    shortfall: float = 0.0


class TsidSolver:
    """The QP of this module; :meth:`solve` maps one :class:`DynamicsSnapshot` to torques."""

    def __init__(self, config: TsidConfig | None = None):
        self.config = config if config is not None else TsidConfig()
        self._backend = make_backend(NQ, self.config.solver)
        fb = self.config.solver.fallback_settings
        self._fallback = make_backend(NQ, fb) if fb is not None else None
        self._shrunk_for = (None, None)
        self._brake_qp = make_backend(NQ, SolverSettings(solver="daqp", fallback=None))
        # the most the torque may change in one control period (4.20)
        self._rate_step = self.config.limits.taud_max * self.config.control_period
        c = self.config
        self.aimed = lim = aimed_limits(c.limits)
        # the QP's per-joint constants as the rows of one array (named by _Q_REG ...
        # _QDD_MAX below): one argument of the compiled builder instead of nine
        self._constants = np.array(
            [c.q_reg, c.gains.kq, c.gains.kqd, lim.tau_max, self._rate_step,
             lim.q_min, lim.q_max, lim.qd_max, lim.qdd_max, lim.taud_max],
            dtype=float,
        )  # fmt: skip
        self._constants.setflags(write=False)

    def safe_torque(
        self, s: DynamicsSnapshot, tau_prev, R_q: float = 1.0, R_qd: float = 1.0
    ) -> np.ndarray:
        """The braking law held when the QP fails or a reference is refused.

        Every joint decelerates towards rest, ``q̈_b = clip(−q̇/Δt_q, −q̈_max, q̈_max)``,
        kept within the joint bounds of the QP (:meth:`joint_acceleration_bounds`); the torque
        is the one within the torque-rate (4.20) and torque (4.14) boxes whose q̈ comes
        closest to q̈_b (a box QP, DAQP; gravity is compensated through b), ``M q̈_b + b``
        itself when the boxes allow it."""
        lim = self.config.limits
        brake = np.clip(-s.qd / self.config.joint_lookahead, -lim.qdd_max, lim.qdd_max)
        lo, hi = self.joint_acceleration_bounds(s, R_q, R_qd)
        brake = np.clip(brake, lo, hi)
        step = self._rate_step
        tau_lo = np.maximum(np.asarray(tau_prev) - step, -lim.tau_max)
        tau_hi = np.minimum(np.asarray(tau_prev) + step, lim.tau_max)
        # min ‖M⁻¹(τ − b) − q̈_b‖² over the torque boxes: clipping τ = M q̈_b + b instead
        # would change every joint's q̈ through M⁻¹ and could speed one up
        Minv = spd_solve(s.M, _EYE)[0]
        H = 2.0 * Minv.T @ Minv
        f = -2.0 * Minv.T @ (brake + Minv @ s.b)
        r = self._brake_qp.solve(H, f, _EYE.copy(), tau_lo, tau_hi, None)
        if r.success and np.isfinite(r.x).all():
            return np.minimum(np.maximum(r.x, tau_lo), tau_hi)
        return np.clip(s.M @ brake + s.b, tau_lo, tau_hi)

    def joint_acceleration_bounds(self, s: DynamicsSnapshot, R_q: float = 1.0, R_qd: float = 1.0):
        """Bounds on q̈ from the joint position (4.18) and velocity (4.19) limits, the
        position range shrunk by R_q (5.90) and the velocity limit scaled by R_q̇ (5.92), so
        that the null-space motion the MPC's task-space sets cannot see keeps to them too.

        A joint already outside a shrunk bound (the factor was just lowered) is not asked to
        jump back, which the torque limits would not allow: it may not move further out and
        is braked at most at q̈_max (Table 5.4) — likewise for a velocity above R_q̇·q̇_M.
        The full limits (4.18–4.19) hold in every case, the velocity bound kept viable under
        the torque rate (:func:`acceleration_bounds`).
        """
        lim = self.aimed
        shrink = R_q < 1.0 or R_qd < 1.0
        q_lo, q_hi = self._shrunk(R_q)
        return _acceleration_bounds(
            s.q, s.qd, lim.q_min, lim.q_max, lim.qd_max, lim.qdd_max,
            self.config.joint_lookahead, rate_jerk(s.M, lim.taud_max), shrink, q_lo, q_hi,
            R_qd,
        )  # fmt: skip

    def _shrunk(self, R_q: float):
        """(5.90)'s bounds for ``R_q``, kept for the last value (it changes rarely)."""
        if self._shrunk_for[0] != R_q:
            self._shrunk_for = (R_q, shrunk_joint_bounds(R_q, self.config.limits))
        return self._shrunk_for[1]

    def qp(self, s: DynamicsSnapshot, vdot_star, tau_prev, R_q: float = 1.0, R_qd: float = 1.0):
        """``H, f, G, lo, hi`` of ½τᵀHτ + fᵀτ, lo ≤ Gτ ≤ hi (the module docstring's QP)."""
        c = self.config
        q_lo, q_hi = self._shrunk(R_q)
        args = (
            s.J, s.bias, s.b, s.q, s.qd, np.asarray(vdot_star, dtype=float),
            np.asarray(tau_prev, dtype=float), self._constants, c.gains.w_reg,
            c.posture_in_nullspace, c.posture_in_acceleration, c.joint_lookahead,
            R_q < 1.0 or R_qd < 1.0, q_lo, q_hi, R_qd,
        )  # fmt: skip
        packed = _tsid_qp(s.M, _NO_INVERSE, *args)
        if packed.shape[0] == 0:  # M not positive definite by Cholesky (never for the Panda)
            packed = _tsid_qp(s.M, spd_solve(s.M, _EYE)[0], *args)
        return _unpacked(packed, s.M.shape[0])

    def solve(
        self, s: DynamicsSnapshot, X_ref, v_ref, a_ref, tau_prev, R_q=1.0, R_qd=1.0
    ) -> TsidResult:
        # s.X comes from the plant's kinematics: only the reference needs validating
        return self._solve(s, lie.as_pose(X_ref, "X_ref"), v_ref, a_ref, tau_prev, R_q, R_qd)

    def _solve(self, s, X_ref, v_ref, a_ref, tau_prev, R_q, R_qd) -> TsidResult:
        """:meth:`solve` for a validated 4×4 ``X_ref``."""
        g = self.config.gains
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
            tau = np.minimum(
                np.maximum(x, lo[:NQ]), hi[:NQ]
            )  # ufuncs: np.clip's wrapper costs more
            # v̇(τ) = J M⁻¹(τ − b) + bias, with the M⁻¹ that is G's lower block
            shortfall = np.linalg.norm(s.J @ (G[NQ:] @ (tau - s.b)) + s.bias - vdot_star)
            return TsidResult(tau, True, "ok", total, vdot_star, float(shortfall))
        tau = self.safe_torque(s, tau_prev, R_q, R_qd)
        return TsidResult(tau, False, status, total, vdot_star)


# --------------------------------------------------------------------------- compiled
# The QP is rebuilt every control period from ~20 small matrix products: compiled, that is
# one call instead of ~60 numpy calls, each of which pays its dispatch and a cold cache.


# the share of τ̇_M / M_ii the viability rows count on: the coupled joints' own
# rate-limited torques and the changing bias forces take the rest (counting on all of it,
# a joint overshot q̇_M by 1 % in a failure streak at a folded posture; 0.8 kept it under)
RATE_JERK_SHARE = 0.8
# the QP aims this share under q̇_M: the plant's integration of a torque that brings a
# joint exactly to q̇_M lands up to 6e-7 over it (a 10-minute soak)
QD_MARGIN = 1e-4


def aimed_limits(limits: FrankaLimits) -> FrankaLimits:
    """The limits the QP aims at: ``limits`` with q̇_M lowered by :data:`QD_MARGIN`."""
    return replace(limits, qd_max=limits.qd_max * (1.0 - QD_MARGIN))


def rate_jerk(M: np.ndarray, taud_max: np.ndarray) -> np.ndarray:
    """``j_i = s·τ̇_M,i / M_ii`` (s = :data:`RATE_JERK_SHARE`): the joint jerk at which an
    acceleration is taken back; joint i's own torque rate gives at least τ̇_M,i / M_ii
    (1/M_ii <= (M⁻¹)_ii)."""
    return RATE_JERK_SHARE * taud_max / np.diag(M)


def acceleration_bounds(q, qd, limits: FrankaLimits, dq, jerk, shrink, q_lo, q_hi, R_qd):
    """Bounds ``(lo, hi)`` on q̈ (numpy; :func:`_acceleration_bounds` is the compiled twin
    that the QP uses, and a test compares them).

    - (4.18) position and (4.19) velocity, with look-ahead ``dq`` = Δt_q;
    - the velocity bound kept viable under the torque rate: an acceleration towards q̇_M
      must be removable at the jerk ``jerk`` (:func:`rate_jerk`) before q̇_M is reached,
      ``q̈²/(2j) <= q̇_M − q̇``;
    - with ``shrink``, the range (q_lo, q_hi) of (5.90) and the velocity R_q̇·q̇_M (5.92):
      outside them no further outward motion, braked at most at q̈_max;

    No box |q̈| <= q̈_max: these are the model's q̈(τ) = M⁻¹(τ − b), which under an
    external wrench (an operator holding the arm) is not the joints' acceleration, and a
    box on it would keep the controller from resisting the push.
    """
    lim = limits
    a_max = lim.qdd_max
    lo = np.maximum(2 * (lim.q_min - q - qd * dq) / dq**2, (-lim.qd_max - qd) / dq)
    hi = np.minimum(2 * (lim.q_max - q - qd * dq) / dq**2, (lim.qd_max - qd) / dq)
    gap_hi, gap_lo = lim.qd_max - qd, lim.qd_max + qd
    hi = np.where(gap_hi > 0, np.minimum(hi, np.sqrt(2 * jerk * np.maximum(gap_hi, 0))), hi)
    lo = np.where(gap_lo > 0, np.maximum(lo, -np.sqrt(2 * jerk * np.maximum(gap_lo, 0))), lo)
    if shrink:
        hi_q = np.where(q > q_hi, np.maximum(-qd / dq, -a_max), 2 * (q_hi - q - qd * dq) / dq**2)
        lo_q = np.where(q < q_lo, np.minimum(-qd / dq, a_max), 2 * (q_lo - q - qd * dq) / dq**2)
        v_hi = np.maximum(R_qd * lim.qd_max, qd - a_max * dq)
        v_lo = np.minimum(-R_qd * lim.qd_max, qd + a_max * dq)
        hi = np.minimum(hi, np.minimum(hi_q, (v_hi - qd) / dq))
        lo = np.maximum(lo, np.maximum(lo_q, (v_lo - qd) / dq))
    return np.minimum(lo, hi), hi


@njit(cache=True)
def _acceleration_bounds(q, qd, q_min, q_max, qd_max, qdd_max, dq, jerk, shrink, q_lo, q_hi, R_qd):
    """:func:`acceleration_bounds`, joint by joint (compiled)."""
    n = q.shape[0]
    lo = np.empty(n)
    hi = np.empty(n)
    for i in range(n):
        lo[i] = max(2.0 * (q_min[i] - q[i] - qd[i] * dq) / dq**2, (-qd_max[i] - qd[i]) / dq)
        hi[i] = min(2.0 * (q_max[i] - q[i] - qd[i] * dq) / dq**2, (qd_max[i] - qd[i]) / dq)
        # viable under the torque rate: q̈²/(2j) <= the velocity left
        if qd_max[i] - qd[i] > 0.0:
            hi[i] = min(hi[i], math.sqrt(2.0 * jerk[i] * (qd_max[i] - qd[i])))
        if qd_max[i] + qd[i] > 0.0:
            lo[i] = max(lo[i], -math.sqrt(2.0 * jerk[i] * (qd_max[i] + qd[i])))
        brake = qdd_max[i]
        if shrink:
            # position: the second-order prediction of (4.18) against the shrunk range, or,
            # outside it, no further outward velocity (braking at most at q̈_max)
            if q[i] > q_hi[i]:
                hi_q = max(-qd[i] / dq, -brake)
            else:
                hi_q = 2.0 * (q_hi[i] - q[i] - qd[i] * dq) / dq**2
            if q[i] < q_lo[i]:
                lo_q = min(-qd[i] / dq, brake)
            else:
                lo_q = 2.0 * (q_lo[i] - q[i] - qd[i] * dq) / dq**2
            # velocity: (4.19) against R_q̇·q̇_M, ramped down at q̈_max when above it
            v_hi = max(R_qd * qd_max[i], qd[i] - brake * dq)
            v_lo = min(-R_qd * qd_max[i], qd[i] + brake * dq)
            hi[i] = min(hi[i], min(hi_q, (v_hi - qd[i]) / dq))
            lo[i] = max(lo[i], max(lo_q, (v_lo - qd[i]) / dq))
        lo[i] = min(lo[i], hi[i])  # never tighter than the limits make feasible
    return lo, hi


def tsid_qp(s: DynamicsSnapshot, vdot_star, tau_prev, config: TsidConfig, R_q=1.0, R_qd=1.0):
    """``H, f, G, lo, hi`` of the module docstring's QP, (4.7), (4.11), (4.14), (4.18)–(4.20)
    and the viability rows, in numpy products: the readable twin of the compiled
    :func:`_tsid_qp` that :meth:`TsidSolver.qp` calls (the tests compare the two).
    ``G = [I; M⁻¹]``: the torque rows, then q̈(τ) = M⁻¹(τ − b) with b moved to the bounds."""
    c, g = config, config.gains
    lim = aimed_limits(c.limits)
    tau_prev = np.asarray(tau_prev, dtype=float)
    Minv = np.linalg.inv(s.M)
    A = s.J @ Minv  # v̇(τ) = A τ + a0  (4.1, 4.8)
    a0 = s.bias - A @ s.b
    tau_reg = g.kq * (c.q_reg - s.q) - g.kqd * s.qd  # (4.12)
    if c.posture_in_acceleration:
        tau_reg = s.M @ tau_reg + s.b
    B = nullspace_projector(s.J) @ Minv if c.posture_in_nullspace else Minv
    M2 = B.T @ B  # w_reg ‖B(τ_reg − τ)‖²  (4.11)
    H = 2.0 * (A.T @ A + g.w_reg * M2)
    f = 2.0 * (A.T @ (a0 - np.asarray(vdot_star, dtype=float)) - g.w_reg * M2 @ tau_reg)
    step = c.limits.taud_max * c.control_period  # (4.20)
    q_lo, q_hi = shrunk_joint_bounds(R_q, c.limits)
    jerk = rate_jerk(s.M, lim.taud_max)
    shrink = R_q < 1.0 or R_qd < 1.0
    qdd_lo, qdd_hi = acceleration_bounds(
        s.q, s.qd, lim, c.joint_lookahead, jerk, shrink, q_lo, q_hi, R_qd
    )  # (4.18), (4.19), viability
    G = np.vstack((np.eye(s.M.shape[0]), Minv))
    lo = np.concatenate((np.maximum(-lim.tau_max, tau_prev - step), qdd_lo + Minv @ s.b))
    hi = np.concatenate((np.minimum(lim.tau_max, tau_prev + step), qdd_hi + Minv @ s.b))
    return H, f, G, lo, hi


def _unpacked(packed: np.ndarray, n: int):
    """``(H, f, G, lo, hi)``: contiguous views of :func:`_tsid_qp`'s one array (all empty
    when it is: the builder failed, and the solve fails on them)."""
    if packed.shape[0] == 0:
        return np.zeros((0, 0)), packed, np.zeros((0, 0)), packed, packed
    nn = n * n
    H = packed[:nn].reshape(n, n)
    f = packed[nn : nn + n]
    G = packed[nn + n : 3 * nn + n].reshape(2 * n, n)
    return H, f, G, packed[3 * nn + n : 3 * nn + 3 * n], packed[3 * nn + 3 * n :]


# rows of TsidSolver._constants
_Q_REG, _KQ, _KQD, _TAU_MAX, _STEP, _Q_MIN, _Q_MAX, _QD_MAX, _QDD_MAX, _TAUD_MAX = range(10)


@njit(cache=True)
def _tsid_qp(
    M, Minv_given, J, bias, b, q, qd, vdot_star, tau_prev, K, w_reg, nullspace, per_inertia,
    dq, shrink, q_lo, q_hi, R_qd,
):  # fmt: skip
    """``[H; f; G; lo; hi]`` of :meth:`TsidSolver.qp` flattened into one array (one boxed
    return; :func:`_unpacked` views it), empty if M⁻¹ fails. ``K``: the per-joint
    constants of ``TsidSolver._constants``; ``Minv_given`` (n × n) is M⁻¹ when M is not
    positive definite, else empty (M⁻¹ by Cholesky)."""
    n, m = M.shape[0], J.shape[0]
    q_reg, kq, kqd, tau_max, step = K[_Q_REG], K[_KQ], K[_KQD], K[_TAU_MAX], K[_STEP]
    q_min, q_max, qd_max, qdd_max = K[_Q_MIN], K[_Q_MAX], K[_QD_MAX], K[_QDD_MAX]
    if Minv_given.shape[0] == n:
        Minv = 0.5 * (Minv_given + Minv_given.T)
    else:
        ok, Minv = spd_inverse(M)
        if not ok:
            return np.zeros(0)
    A = np.zeros((m, n))  # v̇(τ) = A τ + a0
    for i in range(m):
        for j in range(n):
            s = 0.0
            for p in range(n):
                s += J[i, p] * Minv[p, j]
            A[i, j] = s
    Minv_b = np.zeros(n)
    for i in range(n):
        for p in range(n):
            Minv_b[i] += Minv[i, p] * b[p]
    e = np.empty(m)  # a0 − v̇* = bias − J M⁻¹ b − v̇*
    for i in range(m):
        s = bias[i] - vdot_star[i]
        for p in range(n):
            s -= J[i, p] * Minv_b[p]
        e[i] = s
    tau_reg = np.empty(n)
    for i in range(n):
        tau_reg[i] = kq[i] * (q_reg[i] - q[i]) - kqd[i] * qd[i]
    if per_inertia:  # the PD as an acceleration: M times it, and the bias b
        tau_reg = M @ tau_reg + b
    if nullspace:
        # N = I − J⁺J, J⁺ = Jᵀ(JJᵀ + λI)⁻¹: N M⁻¹ = M⁻¹ − Jᵀ (JJᵀ + λI)⁻¹ (J M⁻¹)
        JJt = np.empty((m, m))
        for i in range(m):
            for j in range(m):
                s = NULLSPACE_DAMPING if i == j else 0.0
                for p in range(n):
                    s += J[i, p] * J[j, p]
                JJt[i, j] = s
        ok, W = spd_inverse(JJt)
        if not ok:
            return np.zeros(0)
        WA = W @ A
        B = Minv.copy()  # N M⁻¹
        for i in range(n):
            for j in range(n):
                s = 0.0
                for p in range(m):
                    s += J[p, i] * WA[p, j]
                B[i, j] -= s
    else:
        B = Minv
    M2 = np.empty((n, n))  # (N M⁻¹)ᵀ(N M⁻¹), or M⁻¹M⁻¹
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for p in range(n):
                s += B[p, i] * B[p, j]
            M2[i, j] = M2[j, i] = s
    nn = n * n
    out = np.zeros(3 * nn + 5 * n)  # [H (n·n); f (n); G (2n·n); lo (2n); hi (2n)]
    H = out[:nn].reshape(n, n)
    f = out[nn : nn + n]
    for i in range(n):
        for j in range(i, n):
            s = 0.0
            for p in range(m):
                s += A[p, i] * A[p, j]
            H[i, j] = H[j, i] = 2.0 * (s + w_reg * M2[i, j])
        s = 0.0
        for p in range(m):
            s += A[p, i] * e[p]
        r = 0.0
        for p in range(n):
            r += M2[i, p] * tau_reg[p]
        f[i] = 2.0 * (s - w_reg * r)
    jerk = np.empty(n)  # rate_jerk
    for i in range(n):
        jerk[i] = RATE_JERK_SHARE * K[_TAUD_MAX, i] / M[i, i]
    qdd_lo, qdd_hi = _acceleration_bounds(
        q, qd, q_min, q_max, qd_max, qdd_max, dq, jerk, shrink, q_lo, q_hi, R_qd
    )
    G = out[nn + n : 3 * nn + n].reshape(2 * n, n)
    lo = out[3 * nn + n : 3 * nn + 3 * n]
    hi = out[3 * nn + 3 * n :]
    for i in range(n):
        G[i, i] = 1.0
        for j in range(n):
            G[n + i, j] = Minv[i, j]
        lo[i] = max(-tau_max[i], tau_prev[i] - step[i])
        hi[i] = min(tau_max[i], tau_prev[i] + step[i])
        lo[n + i] = qdd_lo[i] + Minv_b[i]
        hi[n + i] = qdd_hi[i] + Minv_b[i]
    return out
