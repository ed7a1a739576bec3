"""The inputs of the moving-target experiment (§4.4): the brick's pose over the three
phases (:class:`BrickTrajectory`, the ``target_pose`` signal) and the operator who moves it
while holding the robot (:class:`OperatorPush` or :class:`OperatorGrip`, the
``external_wrench`` signal), both shaped in time by :func:`hold_envelope`."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from drake_lmpc import lie
from drake_lmpc.experiments.poses import pose, smootherstep

if TYPE_CHECKING:
    from drake_lmpc.scenarios.moving_target import MovingTargetScenario

__all__ = ["BrickTrajectory", "OperatorGrip", "OperatorPush", "hold_envelope"]


def hold_envelope(t: float, window: tuple[float, float], ramp: float) -> float:
    """0 outside ``window``, 1 inside, with raised-cosine ramps of ``ramp`` seconds at
    both ends (continuous with a continuous derivative: no step for the controller)."""
    a, b = window
    if t <= a or t >= b:
        return 0.0
    u = min((t - a) / ramp, (b - t) / ramp, 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * u)


# --------------------------------------------------------------------------- the brick


def _ramp_integral(u: float) -> float:
    """∫₀ᵘ s(x) dx of the smoothstep s = 3x² − 2x³, clamped to [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    return u**3 - 0.5 * u**4


class BrickTrajectory:
    """The target pose ``X_t(t)`` (the brick's grasp pose) over the three phases.

    ``pose(t)`` is a 4×4 array and ``__call__(t)`` a ``RigidTransform`` (the cascade's
    ``target_pose`` input). The path does not depend on how long the run is, so a
    shortened run is a prefix of the full one. ``jump_times``: where the target is
    discontinuous (the task switches).
    """

    def __init__(self, X_home, scenario: MovingTargetScenario, seed: int = 0):
        from pydrake.math import RigidTransform

        self._rigid = RigidTransform
        s = scenario
        self.scenario = s
        self.seed = int(seed)
        self.X_home = lie.as_pose(X_home, "X_home").copy()
        R_home = self.X_home[:3, :3]
        p1, p2, p3 = s.phases
        self.phases = (p1, p2, p3)
        self.jump_times = (s.switch_s, p2.start_s)
        self.X_static = pose(s.static_position, lie.so3_exp(s.static_rotation) @ R_home)
        self.X_slow_start = pose(s.slow_position, lie.so3_exp(s.slow_rotation) @ R_home)
        self._slow_d = np.array(s.slow_displacement, dtype=float)
        self._slow_b = np.array(s.slow_bow, dtype=float)
        self._slow_psi = np.array(s.slow_turn, dtype=float)
        self.X_slow_end = self._slow_pose(1.0)
        self._op = _OperatorPath(s, self.seed)

    # ------------------------------------------------------------------ pieces
    def _slow_pose(self, sigma: float) -> np.ndarray:
        X0 = self.X_slow_start
        p = X0[:3, 3] + sigma * self._slow_d + math.sin(math.pi * sigma) * self._slow_b
        return pose(p, lie.so3_exp(sigma * self._slow_psi) @ X0[:3, :3])

    def pose(self, t: float) -> np.ndarray:
        s = self.scenario
        p1, p2, p3 = self.phases
        if t < s.switch_s:
            return self.X_home
        if t < p2.start_s:
            return self.X_static
        if t < p3.start_s:
            a, b = s.slow_move_at_s
            return self._slow_pose(smootherstep((t - p2.start_s - a) / (b - a)))
        dp, phi = self._op.offset(t - p3.start_s)
        X0 = self.X_slow_end
        return pose(X0[:3, 3] + dp, lie.so3_exp(phi) @ X0[:3, :3])

    def __call__(self, t: float):
        return self._rigid(self.pose(t))

    def speeds(self, t0: float, t1: float, dt: float = 0.01) -> tuple[float, float]:
        """Peak linear (m/s) and angular (rad/s) speed of the target over ``[t0, t1]``,
        by central differences, away from the task switches."""
        h = 1e-4
        lin = ang = 0.0
        for t in np.arange(t0 + h, t1 - h + 1e-12, dt):
            if any(abs(t - tj) <= h for tj in self.jump_times):
                continue
            A, B = self.pose(t - h), self.pose(t + h)
            lin = max(lin, float(np.linalg.norm(B[:3, 3] - A[:3, 3])) / (2 * h))
            ang = max(ang, float(np.linalg.norm(lie.so3_log(A[:3, :3].T @ B[:3, :3]))) / (2 * h))
        return lin, ang


class _OperatorPath:
    """A seeded smooth random displacement ``(Δp(u), φ(u))`` over the operator phase.

    ``f(τ) = Σ_k A_k (sin(ω_k τ + θ_k) − sin θ_k)`` per coordinate (zero at τ = 0), played
    at a warped time τ(u) whose rate rises from 0 to 1 over ``operator_ramp_s``, stays 1,
    and falls back to 0 ``operator_rest_s`` before the end: the brick leaves and returns to
    rest smoothly. Amplitudes are scaled so that the peak speeds and the reach are those
    of the scenario (whichever binds).
    """

    def __init__(self, s: MovingTargetScenario, seed: int):
        rng = np.random.default_rng(seed)
        n = s.operator_harmonics
        lo, hi = s.operator_frequencies
        self._omega = rng.uniform(lo, hi, size=(6, n))
        self._theta = rng.uniform(0.0, 2 * math.pi, size=(6, n))
        self._amp = rng.uniform(0.5, 1.0, size=(6, n)) / self._omega
        self._R = s.operator_ramp_s
        self._end = s.operator_s - s.operator_rest_s  # u at which the brick is at rest
        self.tau_end = self._tau(self._end)
        grid = np.linspace(0.0, self.tau_end, 2001)
        # linear part: ‖ṗ‖ ≤ ‖f'(τ)‖ since τ̇ ≤ 1
        f, df = self._f(grid)
        scale = min(
            s.operator_speed / np.linalg.norm(df[:3], axis=0).max(),
            s.operator_reach / np.linalg.norm(f[:3], axis=0).max(),
        )
        self._amp[:3] *= scale
        # angular part: ω = J_l(φ) φ̇ for R = exp(φ) R0 (world); J_l depends on φ, so
        # rescale until both bounds hold
        for _ in range(5):
            f, df = self._f(grid)
            rate = max(
                float(np.linalg.norm(lie.so3_left_jacobian(f[3:, i]) @ df[3:, i]))
                for i in range(grid.size)
            )
            turn = np.linalg.norm(f[3:], axis=0).max()
            k = min(s.operator_turn_rate / rate, s.operator_turn / turn)
            if k >= 1.0 - 1e-9:
                break
            self._amp[3:] *= k * (1.0 - 1e-6)

    def _f(self, tau) -> tuple[np.ndarray, np.ndarray]:
        tau = np.asarray(tau, dtype=float)
        arg = self._omega[..., None] * tau + self._theta[..., None]
        a = self._amp[..., None]
        f = (a * (np.sin(arg) - np.sin(self._theta)[..., None])).sum(axis=1)
        df = (a * self._omega[..., None] * np.cos(arg)).sum(axis=1)
        return f, df

    def _tau(self, u: float) -> float:
        R, E = self._R, self._end
        if u <= R:
            return R * _ramp_integral(u / R)
        full = R * _ramp_integral(1.0)
        if u <= E - R:
            return full + (u - R)
        return full + (E - 2 * R) + R * (_ramp_integral(1.0) - _ramp_integral((E - u) / R))

    def offset(self, u: float) -> tuple[np.ndarray, np.ndarray]:
        tau = self._tau(min(max(u, 0.0), self._end))
        arg = self._omega * tau + self._theta
        f = (self._amp * (np.sin(arg) - np.sin(self._theta))).sum(axis=1)
        return f[:3], f[3:]


# --------------------------------------------------------------------------- the operator


class OperatorPush:
    """The ``"force"`` hold: a prescribed world force ``hold_force`` at the end effector,
    scaled by :func:`hold_envelope`; ``[f; τ]`` for the ``external_wrench`` input."""

    def __init__(self, scenario: MovingTargetScenario):
        self._f = np.array(scenario.hold_force, dtype=float)
        self._window = scenario.hold_window
        self._ramp = scenario.hold_ramp_s
        self.peak_force = 0.0
        self.peak_torque = 0.0

    def __call__(self, t: float) -> np.ndarray:
        e = hold_envelope(t, self._window, self._ramp)
        w = np.zeros(6)
        if e > 0.0:
            w[:3] = e * self._f
            self.peak_force = max(self.peak_force, float(np.linalg.norm(w[:3])))
        return w


class OperatorGrip:
    """The ``"grip"`` hold: the operator's hand grabs the end effector where it is when
    the hold begins and holds it there, ``f = −K (p − p_g) − D ṗ`` and
    ``τ = −K_r R_g log(R_gᵀ R) − D_r ω`` (world), each saturated at the operator's
    strength and scaled by :func:`hold_envelope`.

    It reads the end-effector pose and twist from ``diagram``'s outputs in ``context`` (the
    simulator's), so it acts on the state sampled every input period."""

    def __init__(self, scenario: MovingTargetScenario, diagram, context):
        s = scenario
        self._s = s
        self._window = s.hold_window
        self._pose_port = diagram.GetOutputPort("ee_pose")
        self._twist_port = diagram.GetOutputPort("ee_twist")
        self._context = context
        self._grab: np.ndarray | None = None
        self.peak_force = 0.0
        self.peak_torque = 0.0

    def __call__(self, t: float) -> np.ndarray:
        s = self._s
        e = hold_envelope(t, self._window, s.hold_ramp_s)
        if e <= 0.0:
            self._grab = None
            return np.zeros(6)
        X = self._pose_port.Eval(self._context).GetAsMatrix4()
        v = np.asarray(self._twist_port.Eval(self._context), dtype=float)
        if self._grab is None:
            self._grab = X.copy()
        R, Rg = X[:3, :3], self._grab[:3, :3]
        f = -s.grip_stiffness * (X[:3, 3] - self._grab[:3, 3]) - s.grip_damping * (R @ v[:3])
        R_err = lie.so3_log(Rg.T @ R, checked=False)
        tau = -s.grip_rot_stiffness * (Rg @ R_err) - s.grip_rot_damping * (R @ v[3:])
        f = e * _saturate(f, s.grip_max_force)
        tau = e * _saturate(tau, s.grip_max_torque)
        self.peak_force = max(self.peak_force, float(np.linalg.norm(f)))
        self.peak_torque = max(self.peak_torque, float(np.linalg.norm(tau)))
        return np.concatenate((f, tau))


def _saturate(x: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(x))
    return x if n <= limit else x * (limit / n)
