"""The ME2 study's model: the ground-truth geodesic and the three propagations (§2.5).

Ground truth (§2.5.4): ``X*(t) = X_0 exp(s(t) δ)`` with a time-optimal ``s(t)``,
trapezoidal in ṡ (Fig 2.9), and twists ``v*_k = log(X*_k⁻¹ X*_{k+1}) / Δt``; it is
propagated in horizons of H steps by ME2 (2.81), by the closed-form dlog (2.56) and by
the exact product of exponentials (2.82).

Frame. As in (2.81), ξ_0 is the log of the *absolute* pose: poses are in the world frame,
which is the robot base frame (``panda_link0`` welded at the origin). K and J_R⁻¹ are
evaluated at ``log(X_0)``, so the error depends on where the world frame is: it grows
with ‖log(X_0)‖. At ``HOME_Q`` the TCP rotation is ``diag(1, −1, −1)``, a half turn, so
the first horizon linearises at ‖φ_0‖ = π, on the cut locus of log (its sign is decided by
round-off; both signs are valid logs, and :func:`absolute_log` fixes one) and where ME2
is least accurate (its ``ad²`` coefficient is 1/12 against dlog's 1/π²). The ch. 4–5 MPC
avoids all this by lifting at the current pose (4.47, ξ_0 = 0); this study keeps the
thesis's chapter-2 scheme.

Profile limits. Along the geodesic the body twist is ``ṡ δ`` and its derivative ``s̈ δ``,
so a Cartesian bound (v, v̇ on the linear part, ω, ω̇ on the angular part) bounds
``ṡ ≤ min(v/‖ρ‖, ω/‖φ‖)`` and ``s̈ ≤ min(v̇/‖ρ‖, ω̇/‖φ‖)`` with ``δ = [ρ; φ]``
(:func:`profile_bounds`). The thesis does not state the limits behind Table 2.1; the
default here is its own collaborative Cartesian limits of Table 4.2 (0.2 m/s, 2 m/s²,
0.8 rad/s, 5 rad/s²), which gives errors of the size of Table 2.1. The Franka
manufacturer limits of Table 5.3 (``limits=LIMIT_PRESETS["franka"]``) are about 8× faster
and give ME2 errors 10–20× larger (traj-1: 39 mm avg, 145 mm max).

Timing (:func:`time_per_step`) is Python/numpy, where one ``se3_exp`` call costs about
ten times a 6×6 matrix-vector product, so ME2 + exp and the exact exp + product cost the
same per step; the thesis's 62–72 % is C++. The tangent-only ME2 step (no exp), which is
the prediction a linear MPC uses, is reported beside them.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import ruckig

from drake_lmpc.lie import (
    me2,
    right_jacobian_inv,
    se3_exp,
    se3_log,
    so3_left_jacobian,
    so3_log,
)
from drake_lmpc.robot import FRANKA_LIMITS

__all__ = [
    "COLLABORATIVE_LIMITS",
    "FRANKA_CARTESIAN_LIMITS",
    "LIMIT_PRESETS",
    "ProfileLimits",
    "GeodesicTrajectory",
    "absolute_log",
    "check_horizon",
    "geodesic_trajectory",
    "pose_errors",
    "profile_bounds",
    "propagate_exact",
    "propagate_linear",
    "time_per_step",
    "time_optimal_profile",
]


# --------------------------------------------------------------------------- limits


@dataclass(frozen=True)
class ProfileLimits:
    """Bounds on the end effector twist and its derivative (magnitudes)."""

    lin_vel: float  # m/s
    lin_acc: float  # m/s²
    ang_vel: float  # rad/s
    ang_acc: float  # rad/s²
    source: str = ""

    def __post_init__(self) -> None:
        for name in _PROFILE_UNITS:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ProfileLimits.{name} must be finite and > 0, got {v!r}")

    def as_dict(self) -> dict:
        """The limits with their units in the keys (``lin_vel_m_s`` ...) and the source."""
        out = {f"{name}_{unit}": getattr(self, name) for name, unit in _PROFILE_UNITS.items()}
        return {**out, "source": self.source}


_PROFILE_UNITS = {"lin_vel": "m_s", "lin_acc": "m_s2", "ang_vel": "rad_s", "ang_acc": "rad_s2"}


COLLABORATIVE_LIMITS = ProfileLimits(0.2, 2.0, 0.8, 5.0, "thesis Table 4.2")
FRANKA_CARTESIAN_LIMITS = ProfileLimits(
    FRANKA_LIMITS.lin_vel_max,
    FRANKA_LIMITS.lin_acc_max,
    FRANKA_LIMITS.ang_vel_max,
    FRANKA_LIMITS.ang_acc_max,
    "thesis Table 5.3 (Franka Emika)",
)
LIMIT_PRESETS: dict[str, ProfileLimits] = {
    "collaborative": COLLABORATIVE_LIMITS,
    "franka": FRANKA_CARTESIAN_LIMITS,
}


# --------------------------------------------------------------------------- ground truth


def profile_bounds(delta, limits: ProfileLimits) -> tuple[float, float, str]:
    """Bounds (ṡ_max, s̈_max) on the normalised path parameter, and which limit binds.

    On ``X_0 exp(s δ)`` the body twist is ``ṡ δ`` and its derivative ``s̈ δ``, so each
    Cartesian bound divides by the norm of the matching part of ``δ = [ρ; φ]``.
    """
    delta = np.asarray(delta, dtype=float)
    rho, phi = np.linalg.norm(delta[:3]), np.linalg.norm(delta[3:])
    inf = math.inf
    v_lin = limits.lin_vel / rho if rho > 0 else inf
    v_ang = limits.ang_vel / phi if phi > 0 else inf
    a_lin = limits.lin_acc / rho if rho > 0 else inf
    a_ang = limits.ang_acc / phi if phi > 0 else inf
    if not (math.isfinite(min(v_lin, v_ang)) and math.isfinite(min(a_lin, a_ang))):
        raise ValueError("delta is zero: the start and end poses coincide")
    binding = f"{'linear' if v_lin <= v_ang else 'angular'} velocity, " + (
        f"{'linear' if a_lin <= a_ang else 'angular'} acceleration"
    )
    return min(v_lin, v_ang), min(a_lin, a_ang), binding


def time_optimal_profile(
    sdot_max: float, sddot_max: float, dt: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """Time-optimal s(t) from 0 to 1 at rest, trapezoidal in ṡ (Fig 2.9), sampled every dt.

    One-DoF ruckig problem with an infinite jerk limit, for which ruckig returns the
    acceleration-limited (second-order) profile. Returns ``(t, s, duration)`` with
    ``t_k = k·dt`` for k = 0…N, N = ⌈duration/dt⌉; the last sample is held at s = 1.
    """
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [1.0], [0.0], [0.0]
    inp.max_velocity = [float(sdot_max)]
    inp.max_acceleration = [float(sddot_max)]
    inp.max_jerk = [math.inf]
    traj = ruckig.Trajectory(1)
    res = otg.calculate(inp, traj)
    if res != ruckig.Result.Working:
        raise RuntimeError(f"ruckig could not compute the s(t) profile: {res}")
    duration = float(traj.duration)
    n = max(1, math.ceil(duration / dt - 1e-9))
    t = dt * np.arange(n + 1)
    s = np.array([traj.at_time(min(tk, duration))[0][0] for tk in t])
    s[-1] = 1.0
    return t, np.clip(s, 0.0, 1.0), duration


@dataclass(frozen=True)
class GeodesicTrajectory:
    """Ground truth X*_k = X_0 exp(s_k δ) and twists v*_k = log(X*_k⁻¹ X*_{k+1})/Δt."""

    name: str
    X0: np.ndarray
    Xf: np.ndarray
    delta: np.ndarray
    dt: float
    duration: float
    sdot_max: float
    sddot_max: float
    binding: str
    limits: ProfileLimits
    t: np.ndarray  # (N+1,)
    s: np.ndarray  # (N+1,)
    poses: np.ndarray  # (N+1, 4, 4)
    twists: np.ndarray  # (N, 6), [linear; angular] body twists

    @property
    def steps(self) -> int:
        return len(self.twists)


def geodesic_trajectory(
    X0, Xf, *, dt: float = 1e-3, limits: ProfileLimits = COLLABORATIVE_LIMITS, name: str = ""
) -> GeodesicTrajectory:
    """Sample the time-optimal geodesic from ``X0`` to ``Xf`` (§2.5.4)."""
    X0 = np.asarray(X0, dtype=float)
    Xf = np.asarray(Xf, dtype=float)
    delta = se3_log(np.linalg.solve(X0, Xf))
    sdot, sddot, binding = profile_bounds(delta, limits)
    t, s, duration = time_optimal_profile(sdot, sddot, dt)
    poses = np.array([X0 @ se3_exp(sk * delta) for sk in s])
    twists = np.array(
        [se3_log(np.linalg.solve(poses[k], poses[k + 1])) / dt for k in range(len(s) - 1)]
    )
    return GeodesicTrajectory(
        name, X0, Xf, delta, dt, duration, sdot, sddot, binding, limits, t, s, poses, twists
    )


# --------------------------------------------------------------------------- propagation


# Within this of π both ±φ are logs of the rotation to round-off, and which one
# se3_log returns is decided by the last bits of R.
_CUT_LOCUS_TOL = 1e-9


def absolute_log(X) -> np.ndarray:
    """``ξ_0 = log(X)`` of an absolute pose (2.81), with a fixed choice on the cut locus.

    When the rotation is a half turn (``‖φ‖ = π``, as at ``HOME_Q``) both ``±φ`` are
    logs and round-off would pick one; the ME2/dlog linearisation differs between the
    two (in this study the first horizon's max error by up to 8×), so the sign is fixed:
    the largest component of φ is made positive, and ρ is recomputed for it.
    """
    xi = se3_log(X)
    phi = xi[3:]
    if abs(np.linalg.norm(phi) - math.pi) < _CUT_LOCUS_TOL and phi[np.argmax(np.abs(phi))] < 0:
        phi = -phi
        rho = np.linalg.solve(so3_left_jacobian(phi), np.asarray(X, dtype=float)[:3, 3])
        xi = np.concatenate((rho, phi))
    return xi


def check_horizon(horizon_steps) -> int:
    """``horizon_steps`` as an int, or ValueError unless it is an integer >= 1."""
    if isinstance(horizon_steps, bool) or int(horizon_steps) != horizon_steps:
        raise ValueError(f"horizon_steps must be an integer, got {horizon_steps!r}")
    if horizon_steps < 1:
        raise ValueError(f"horizon_steps must be >= 1, got {horizon_steps!r}")
    return int(horizon_steps)


def propagate_linear(
    poses, twists, dt: float, horizon_steps: int, dlog: Callable = me2
) -> np.ndarray:
    """Linear propagation in horizons of H steps, reset to ``poses`` at each start (2.81).

    In the horizon starting at step k0: ``ξ_0 = log(X*_{k0})`` (absolute pose,
    :func:`absolute_log`),
    ``ξ_{k+1} = ξ_0 + Δt D(ξ_0)(ν_{k0} + … + ν_k)`` with ``D = dlog(ξ_0)`` (ME2's K by
    default, or the closed-form ``right_jacobian_inv``) and ``X_{k+1} = exp(ξ_{k+1})``.
    Returns ``(N, 4, 4)``: entry k estimates ``poses[k + 1]``.
    """
    H = check_horizon(horizon_steps)
    twists = np.asarray(twists, dtype=float)
    n = len(twists)
    out = np.empty((n, 4, 4))
    for k0 in range(0, n, H):
        xi0 = absolute_log(poses[k0])
        B = dt * dlog(xi0)  # frozen over the horizon: this is what makes (2.80) linear
        xi = xi0 + np.cumsum(twists[k0 : k0 + H], axis=0) @ B.T
        for j, x in enumerate(xi):
            out[k0 + j] = se3_exp(x)
    return out


def propagate_exact(poses, twists, dt: float, horizon_steps: int) -> np.ndarray:
    """Product of exponentials ``X_{k+1} = X_k exp(Δt v_k)`` (2.82), reset every H steps.

    Returns ``(N, 4, 4)``: entry k estimates ``poses[k + 1]`` (to round-off).
    """
    H = check_horizon(horizon_steps)
    twists = np.asarray(twists, dtype=float)
    out = np.empty((len(twists), 4, 4))
    X = None
    for k, v in enumerate(twists):
        if k % H == 0:
            X = np.asarray(poses[k], dtype=float)
        X = X @ se3_exp(dt * v)
        out[k] = X
    return out


def pose_errors(X_est, X_true) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose linear error ``‖p − p*‖`` in mm and angular error ``‖log(R*ᵀR)‖`` in degrees."""
    X_est = np.asarray(X_est, dtype=float)
    X_true = np.asarray(X_true, dtype=float)
    lin = 1e3 * np.linalg.norm(X_est[:, :3, 3] - X_true[:, :3, 3], axis=1)
    rel = np.einsum("kji,kjl->kil", X_true[:, :3, :3], X_est[:, :3, :3])  # R*ᵀ R
    # the log, not arccos of the trace, keeps precision for errors of 1e-6 rad
    ang = np.degrees([np.linalg.norm(so3_log(R)) for R in rel])
    return lin, ang


# --------------------------------------------------------------------------- timing


def _timed_linear(poses, twists, dt, H, dlog, out, with_exp=True):
    clock = time.perf_counter
    n = len(twists)
    for k0 in range(0, n, H):
        t0 = clock()
        xi0 = absolute_log(poses[k0])
        B = dt * dlog(xi0)
        acc = np.zeros(6)
        setup = clock() - t0
        for k in range(k0, min(k0 + H, n)):
            t0 = clock()
            acc += twists[k]
            xi = xi0 + B @ acc
            if with_exp:
                se3_exp(xi)
            out[k] = clock() - t0
        out[k0] += setup  # the linearisation is paid by the first step of its horizon


def _timed_exact(poses, twists, dt, H, out):
    clock = time.perf_counter
    X = None
    for k, v in enumerate(twists):
        t0 = clock()
        if k % H == 0:
            X = poses[k]
        X = X @ se3_exp(dt * v)
        out[k] = clock() - t0


def time_per_step(poses, twists, dt: float, horizon_steps: int, repeats: int = 10) -> dict:
    """Wall time of one propagation step of each method, in µs, per step of the trajectory.

    Every step is timed on its own with ``time.perf_counter`` as an online predictor would
    run it: ME2/dlog accumulate ``Σν``, multiply by the frozen ``Δt·D`` and take one exp;
    the exact method takes one exp and one 4×4 product. The per-horizon linearisation
    (``log(X_{k0})`` and K or J_R⁻¹) is added to the first step of its horizon, so the
    mean over steps amortises it. ``"me2_tangent"`` is ME2 without the exp: the tangent
    space prediction itself, which is all a linear MPC needs. Each step's time is the
    median over ``repeats`` runs (methods interleaved, garbage collector paused).
    Returns ``{method: array (N,)}``.
    """
    H = check_horizon(horizon_steps)
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats!r}")
    poses = np.asarray(poses, dtype=float)
    twists = np.asarray(twists, dtype=float)
    n = len(twists)
    runs = {m: np.empty((repeats, n)) for m in ("me2", "dlog", "exact", "me2_tangent")}
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for r in range(repeats):
            _timed_exact(poses, twists, dt, H, runs["exact"][r])
            _timed_linear(poses, twists, dt, H, me2, runs["me2"][r])
            _timed_linear(poses, twists, dt, H, right_jacobian_inv, runs["dlog"][r])
            _timed_linear(poses, twists, dt, H, me2, runs["me2_tangent"][r], with_exp=False)
    finally:
        if gc_was_enabled:
            gc.enable()
    return {m: 1e6 * np.median(v, axis=0) for m, v in runs.items()}
