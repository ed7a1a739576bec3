"""Linear pose propagation in a horizon with ME2 (thesis §2.5, Table 2.1, Figs 2.9–2.11).

The study, as in the thesis:

1. Two Panda end effector (hand TCP) motions start at the TCP pose at ``HOME_Q`` and end
   at poses with ``‖p_f − p_0‖`` = 0.71 m / 0.32 m and ``‖ang(δ)‖`` = 0.94 rad / 0.90 rad,
   where ``δ = log(X_0⁻¹ X_f)`` (:data:`TRAJECTORIES`). The end poses are reachable
   within the joint limits (:func:`reachable_configuration`).
2. Ground truth: the geodesic ``X*(t) = X_0 exp(s(t) δ)`` with a time-optimal
   normalised profile ``s(t)`` that is trapezoidal in velocity (Fig 2.9), computed by
   ruckig; sampled every Δt, with twists ``v*_k = log(X*_k⁻¹ X*_{k+1}) / Δt``.
3. In each horizon of H steps the pose is reset to the ground truth ``X*_{k0}`` and
   propagated with the known twists by

   - ME2 (2.81): ``ξ_{k+1} = ξ_0 + Δt K(ξ_0)(ν_0 + … + ν_k)``, ``X_{k+1} = exp(ξ_{k+1})``
     with ``ξ_0 = log(X_{k0})`` and K the ME2 truncation of dlog (2.73);
   - the same with the closed-form dlog ``J_R⁻¹(ξ_0)`` in place of K (2.56), which
     isolates the error of freezing the linearisation from the error of truncating it;
   - the exact product of exponentials (2.82) ``X_{k+1} = X_k exp(Δt v_k)``, which
     reproduces the ground truth to round-off and is the reference for timing.

4. Errors against the ground truth at every step (linear ``‖p − p*‖`` in mm, angular
   ``‖log(R*ᵀR)‖`` in degrees), their avg/max/std (Table 2.1, Fig 2.10), the time per
   step of each method, and the average error against H (Fig 2.11).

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
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import ruckig
from pydrake.math import RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve

from drake_lmpc.experiments.figures import figure
from drake_lmpc.experiments.poses import RelativePose
from drake_lmpc.lie import (
    me2,
    right_jacobian_inv,
    se3_exp,
    se3_log,
    so3_left_jacobian,
    so3_log,
)
from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, PandaKinematics, make_panda_plant

__all__ = [
    "COLLABORATIVE_LIMITS",
    "DEFAULT_SWEEP",
    "FRANKA_CARTESIAN_LIMITS",
    "LIMIT_PRESETS",
    "THESIS_TABLE_2_1",
    "TRAJECTORIES",
    "ProfileLimits",
    "GeodesicTrajectory",
    "geodesic_trajectory",
    "absolute_log",
    "home_pose",
    "horizon_sweep",
    "pose_errors",
    "profile_bounds",
    "propagate_exact",
    "propagate_linear",
    "reachable_configuration",
    "run_me2_study",
    "time_per_step",
    "time_optimal_profile",
]

DEFAULT_SWEEP: tuple[int, ...] = (10, 25, 50, 100, 200, 300, 400, 500)
"""Horizon lengths of the Fig 2.11 sweep, in steps (= ms at Δt = 1 ms)."""

# Table 2.1 as printed. "relative" is ME2's time over the exact propagation's (the
# printed ratios come from unrounded times, so 0.15/0.23 ≠ 62.4 %).
THESIS_TABLE_2_1: dict[str, dict] = {
    "traj-1": {
        "time_per_step_us": {"me2": 0.15, "exact": 0.23},
        "time_per_step_max_us": {"me2": 3.74, "exact": 1.57},
        "relative_time": 0.624,
        "linear_error_mm": {"avg": 1.09, "max": 6.15, "std": 1.47},
        "angular_error_deg": {"avg": 0.05, "max": 0.27, "std": 0.06},
    },
    "traj-2": {
        "time_per_step_us": {"me2": 0.13, "exact": 0.18},
        "time_per_step_max_us": {"me2": 0.23, "exact": 0.82},
        "relative_time": 0.723,
        "linear_error_mm": {"avg": 2.26, "max": 12.74, "std": 2.99},
        "angular_error_deg": {"avg": 0.10, "max": 0.57, "std": 0.13},
    },
}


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


# --------------------------------------------------------------------------- end poses


# Typical Panda motions from HOME_Q: traj-1 sweeps to the robot's left and down to a
# table-height grasp while turning the hand; traj-2 reaches forward-right and tilts it.
TRAJECTORIES: tuple[RelativePose, ...] = (
    RelativePose("traj-1", 0.71, 0.94, (0.15, 0.75, -0.45), (0.3, -0.2, 0.93)),
    RelativePose("traj-2", 0.32, 0.90, (0.6, -0.45, -0.65), (0.6, 0.5, 0.62)),
)


def home_pose() -> np.ndarray:
    """X_0: the hand TCP pose at ``HOME_Q`` in the world (robot base) frame, 4×4."""
    return PandaKinematics().ee_pose(HOME_Q).GetAsMatrix4()


def reachable_configuration(
    X_WE, *, q_seed=HOME_Q, position_tol: float = 1e-5, angle_tol: float = 1e-4, kinematics=None
) -> np.ndarray | None:
    """Joint positions that put the hand TCP at ``X_WE`` within the joint limits, or None.

    Solves Drake's ``InverseKinematics`` on a continuous Panda plant (joint limits as
    bounds), staying close to ``q_seed``. The answer is accepted only if forward
    kinematics puts the TCP within ``position_tol`` (m) and ``angle_tol`` (rad) of
    ``X_WE`` and q is inside the limits; the constraints are imposed 100× tighter because
    the solver meets its constraints only to its feasibility tolerance (≈ 1e-6, which on
    the orientation constraint's ``cos θ`` form is ≈ 1e-5 rad).
    """
    X_WE = np.asarray(X_WE, dtype=float)
    kin = kinematics if kinematics is not None else PandaKinematics(*make_panda_plant(0.0))
    plant, model = kin.plant, kin.model
    ik = InverseKinematics(plant, with_joint_limits=True)
    p = X_WE[:3, 3]
    ik.AddPositionConstraint(
        model.ee_frame,
        np.zeros(3),
        plant.world_frame(),
        p - 0.01 * position_tol,
        p + 0.01 * position_tol,
    )
    ik.AddOrientationConstraint(
        plant.world_frame(),
        RotationMatrix(X_WE[:3, :3]),
        model.ee_frame,
        RotationMatrix(),
        0.01 * angle_tol,
    )
    q = ik.q()
    seed = np.asarray(q_seed, dtype=float)
    ik.get_mutable_prog().AddQuadraticErrorCost(np.eye(len(seed)), seed, q)
    result = Solve(ik.prog(), seed)
    q_sol = result.GetSolution(q)
    if not result.is_success():
        return None
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    if np.any(q_sol < lo - 1e-9) or np.any(q_sol > hi + 1e-9):
        return None
    X = kin.ee_pose(q_sol).GetAsMatrix4()
    ang = np.linalg.norm(so3_log(X_WE[:3, :3].T @ X[:3, :3]))
    if np.linalg.norm(X[:3, 3] - p) > position_tol or ang > angle_tol:
        return None
    return q_sol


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


def _check_horizon(horizon_steps) -> int:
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
    H = _check_horizon(horizon_steps)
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
    H = _check_horizon(horizon_steps)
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


def _stats(x: np.ndarray) -> dict:
    return {"avg": float(np.mean(x)), "max": float(np.max(x)), "std": float(np.std(x))}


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
    H = _check_horizon(horizon_steps)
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


# --------------------------------------------------------------------------- sweep


def horizon_sweep(trajectories: Sequence[GeodesicTrajectory], sweep: Sequence[int]) -> list:
    """Average and max errors of ME2 and closed-form dlog against H (Fig 2.11)."""
    rows = []
    for traj in trajectories:
        truth = traj.poses[1:]
        for H in sweep:
            H = _check_horizon(H)
            for method, dlog in (("me2", me2), ("dlog", right_jacobian_inv)):
                est = propagate_linear(traj.poses, traj.twists, traj.dt, H, dlog)
                lin, ang = pose_errors(est, truth)
                rows.append(
                    {
                        "trajectory": traj.name,
                        "method": method,
                        "horizon_steps": H,
                        "horizon_ms": 1e3 * H * traj.dt,
                        "linear_error_mm": {"avg": float(lin.mean()), "max": float(lin.max())},
                        "angular_error_deg": {"avg": float(ang.mean()), "max": float(ang.max())},
                    }
                )
    return rows


# --------------------------------------------------------------------------- the study


def run_me2_study(
    out_dir,
    *,
    horizon_steps: int = 300,
    dt: float = 1e-3,
    sweep: Sequence[int] = DEFAULT_SWEEP,
    limits: ProfileLimits = COLLABORATIVE_LIMITS,
    timing_repeats: int = 10,
) -> dict:
    """Run the Table 2.1 / Figs 2.10–2.11 study and write its files to ``out_dir``.

    Writes ``metrics.json`` (returned as a dict), ``table.md`` (ours beside Table 2.1),
    ``errors.png`` (Fig 2.10: errors along time, horizon resets marked) and
    ``horizon_sweep.png`` (Fig 2.11). ``horizon_steps`` and the ``sweep`` lengths are in
    steps of ``dt`` seconds. The top-level ``linear_error_mm`` / ``angular_error_deg`` of
    each trajectory are ME2's, as in Table 2.1; the closed-form dlog's are beside them.
    """
    started = time.perf_counter()
    H = _check_horizon(horizon_steps)
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    sweep = tuple(_check_horizon(h) for h in sweep)
    if not sweep:
        raise ValueError("sweep must hold at least one horizon length")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    kin = PandaKinematics()
    X0 = kin.ee_pose(HOME_Q).GetAsMatrix4()
    trajs, entries, series = [], [], []
    for spec in TRAJECTORIES:
        Xf = spec.from_pose(X0)
        q_end = reachable_configuration(Xf, kinematics=kin)
        if q_end is None:
            raise RuntimeError(f"{spec.name}: end pose is not reachable within the joint limits")
        traj = geodesic_trajectory(X0, Xf, dt=dt, limits=limits, name=spec.name)
        trajs.append(traj)
        truth = traj.poses[1:]
        lin, ang = pose_errors(propagate_linear(traj.poses, traj.twists, dt, H, me2), truth)
        lin_d, ang_d = pose_errors(
            propagate_linear(traj.poses, traj.twists, dt, H, right_jacobian_inv), truth
        )
        lin_x, ang_x = pose_errors(propagate_exact(traj.poses, traj.twists, dt, H), truth)
        times = time_per_step(traj.poses, traj.twists, dt, H, repeats=timing_repeats)
        avg_t = {m: float(v.mean()) for m, v in times.items()}
        series.append((traj, lin, ang, lin_d, ang_d))
        entries.append(
            {
                "name": spec.name,
                "displacement_m": float(np.linalg.norm(Xf[:3, 3] - X0[:3, 3])),
                "rotation_rad": float(np.linalg.norm(traj.delta[3:])),
                "linear_error_mm": _stats(lin),
                "angular_error_deg": _stats(ang),
                "time_per_step_us": {m: avg_t[m] for m in ("me2", "dlog", "exact")},
                "time_per_step_max_us": {
                    m: float(times[m].max()) for m in ("me2", "dlog", "exact")
                },
                "relative_time": {m: avg_t[m] / avg_t["exact"] for m in ("me2", "dlog")},
                "time_per_step_tangent_only_us": {"me2": avg_t["me2_tangent"]},
                "dlog_linear_error_mm": _stats(lin_d),
                "dlog_angular_error_deg": _stats(ang_d),
                "exact_max_error": {
                    "linear_mm": float(lin_x.max()),
                    "angular_deg": float(ang_x.max()),
                },
                "duration_s": traj.duration,
                "steps": traj.steps,
                "horizons": math.ceil(traj.steps / H),
                "profile": {
                    "sdot_max": traj.sdot_max,
                    "sddot_max": traj.sddot_max,
                    "binding": traj.binding,
                    "peak_linear_speed_m_s": traj.sdot_max * float(np.linalg.norm(traj.delta[:3])),
                    "peak_angular_speed_rad_s": traj.sdot_max
                    * float(np.linalg.norm(traj.delta[3:])),
                },
                "delta": traj.delta.tolist(),
                "X0": X0.tolist(),
                "Xf": Xf.tolist(),
                "q_end": q_end.tolist(),
                "thesis": THESIS_TABLE_2_1.get(spec.name),
            }
        )

    metrics = {
        "study": "me2",
        "thesis": "Table 2.1, Figs 2.9-2.11 (section 2.5)",
        "dt_s": dt,
        "horizon_steps": H,
        "horizon_ms": 1e3 * H * dt,
        "limits": limits.as_dict(),
        "frame": "world = Panda base (panda_link0); xi_0 = log(X_0) of the absolute pose (2.81)",
        "start": {"q": [float(x) for x in HOME_Q], "log_X0": absolute_log(X0).tolist()},
        "timing": {
            "repeats": timing_repeats,
            "statistic": "per step: median over repeats; reported: mean (and max) over steps",
            "amortised": "per-horizon log(X_k0) and K or J_R^-1 charged to its first step",
            "language": "Python/numpy (the thesis: C++)",
        },
        "trajectories": entries,
        "horizon_sweep": horizon_sweep(trajs, sweep),
    }
    _plot_errors(out / "errors.png", series, H)
    _plot_sweep(out / "horizon_sweep.png", metrics["horizon_sweep"])
    (out / "table.md").write_text(_table_markdown(metrics))
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


# --------------------------------------------------------------------------- outputs


def _table_markdown(m: dict) -> str:
    def row(label, e, rel, t_me2, t_ref):
        lin, ang = e["linear_error_mm"], e["angular_error_deg"]
        return (
            f"| {label} | {t_me2:.3g} µs | {t_ref:.3g} µs | {100 * rel:.1f} % | "
            f"{lin['avg']:.2f} mm | {lin['max']:.2f} mm | ±{lin['std']:.2f} mm | "
            f"{ang['avg']:.3f}° | {ang['max']:.3f}° | ±{ang['std']:.3f}° |"
        )

    lines = [
        "# ME2 linear pose propagation — Table 2.1",
        "",
        f"Horizon H = {m['horizon_steps']} steps of Δt = {1e3 * m['dt_s']:g} ms "
        f"({m['horizon_ms']:g} ms), pose reset to ground truth at every horizon start; "
        f"s(t) limits: {m['limits']['source']}.",
        "",
        "| trajectory | ME2 time/step | exact time/step | ME2 rel. | lin. avg | lin. max | "
        "lin. std | ang. avg | ang. max | ang. std |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in m["trajectories"]:
        t = e["time_per_step_us"]
        lines.append(row(f"{e['name']} (ours)", e, e["relative_time"]["me2"], t["me2"], t["exact"]))
        th = e["thesis"]
        if th:
            tt = th["time_per_step_us"]
            lines.append(
                row(f"{e['name']} (thesis)", th, th["relative_time"], tt["me2"], tt["exact"])
            )
    lines += [
        "",
        "Closed-form dlog (J_R⁻¹ frozen at the horizon start) in place of ME2's K, ours:",
        "",
        "| trajectory | dlog time/step | rel. | lin. avg | lin. max | lin. std | "
        "ang. avg | ang. max | ang. std |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for e in m["trajectories"]:
        lin, ang = e["dlog_linear_error_mm"], e["dlog_angular_error_deg"]
        lines.append(
            f"| {e['name']} | {e['time_per_step_us']['dlog']:.3g} µs | "
            f"{100 * e['relative_time']['dlog']:.1f} % | {lin['avg']:.2f} mm | "
            f"{lin['max']:.2f} mm | ±{lin['std']:.2f} mm | {ang['avg']:.3f}° | "
            f"{ang['max']:.3f}° | ±{ang['std']:.3f}° |"
        )
    lines += [
        "",
        "| trajectory | ‖Δp‖ | ‖ang(δ)‖ | duration | binding limits | ME2 tangent-only time |",
    ]
    lines.append("|---|---|---|---|---|---|")
    for e in m["trajectories"]:
        lines.append(
            f"| {e['name']} | {e['displacement_m']:.2f} m | {e['rotation_rad']:.2f} rad | "
            f"{e['duration_s']:.3f} s | {e['profile']['binding']} | "
            f"{e['time_per_step_tangent_only_us']['me2']:.3g} µs |"
        )
    lines += [
        "",
        "Times are per propagation step, Python/numpy here against C++ in the thesis: compare",
        "the relative column, not the absolute times. Each linear step takes one exp like",
        "the exact step, so in Python the two cost about the same; the tangent-only column",
        "is the prediction a linear MPC actually uses (no exp).",
        "",
    ]
    return "\n".join(lines)


def _plot_errors(path: Path, series, H: int) -> None:
    fig, axes = figure(2, len(series), (6 * len(series), 6))
    for col, (traj, lin, ang, lin_d, ang_d) in enumerate(series):
        t = traj.t[1:]
        resets = traj.t[:-1][::H][1:]
        for row, (y, yd, unit) in enumerate(((lin, lin_d, "mm"), (ang, ang_d, "deg"))):
            ax = axes[row, col]
            ax.plot(t, y, label="ME2 (2.81)", lw=1.2)
            ax.plot(t, yd, label="closed-form dlog", lw=1.0, ls="--")
            for tr in resets:
                ax.axvline(tr, color="0.6", lw=0.6, ls=":")
            kind = "linear" if row == 0 else "angular"
            ax.set_ylabel(f"{kind} error [{unit}]")
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(
                    f"{traj.name}: |Δp| = {np.linalg.norm(traj.Xf[:3, 3] - traj.X0[:3, 3]):.2f} m, "
                    f"|Δφ| = {np.linalg.norm(traj.delta[3:]):.2f} rad"
                )
                ax.legend(loc="upper right")
            else:
                ax.set_xlabel("time [s]")
    fig.suptitle(f"Pose propagation error, {1e3 * H * series[0][0].dt:g} ms horizon (Fig 2.10)")
    fig.savefig(path, dpi=120)


def _plot_sweep(path: Path, rows: list) -> None:
    fig, axes = figure(1, 2, (11, 4.2))
    names = sorted({r["trajectory"] for r in rows})
    for traj, method in ((n, m) for n in names for m in ("me2", "dlog")):
        sel = sorted(
            (r for r in rows if r["trajectory"] == traj and r["method"] == method),
            key=lambda r: r["horizon_ms"],
        )
        h = [r["horizon_ms"] for r in sel]
        if not sel:
            continue
        style = {
            "color": f"C{names.index(traj)}",  # one colour per trajectory, dashes for dlog
            "ls": "-" if method == "me2" else "--",
            "marker": "o",
            "ms": 3,
            "label": f"{traj}, {'ME2' if method == 'me2' else 'closed-form dlog'}",
        }
        for ax, key in zip(axes[0], ("linear_error_mm", "angular_error_deg"), strict=True):
            ax.plot(h, [r[key]["avg"] for r in sel], **style)
    axes[0, 0].set_ylabel("average linear error [mm]")
    axes[0, 1].set_ylabel("average angular error [deg]")
    for ax in axes[0]:
        ax.set_xlabel("horizon length [ms]")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Average propagation error against horizon length (Fig 2.11)")
    fig.savefig(path, dpi=120)
