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

The ground truth, the propagations and their timing (with the frame they work in, the
profile limits and the timing caveats) are in :mod:`drake_lmpc.studies.me2_propagation`;
the figures in :mod:`drake_lmpc.studies.me2_figures`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from pydrake.math import RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve

from drake_lmpc.experiments.poses import RelativePose
from drake_lmpc.lie import me2, right_jacobian_inv, so3_log
from drake_lmpc.robot import HOME_Q, PandaKinematics, make_panda_plant
from drake_lmpc.studies.me2_figures import plot_fig_2_9, plot_fig_2_10, plot_fig_2_11
from drake_lmpc.studies.me2_propagation import (
    COLLABORATIVE_LIMITS,
    GeodesicTrajectory,
    ProfileLimits,
    absolute_log,
    check_horizon,
    geodesic_trajectory,
    pose_errors,
    propagate_exact,
    propagate_linear,
    time_per_step,
)

__all__ = [
    "DEFAULT_SWEEP",
    "THESIS_TABLE_2_1",
    "TRAJECTORIES",
    "home_pose",
    "horizon_sweep",
    "reachable_configuration",
    "run_me2_study",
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


def _stats(x: np.ndarray) -> dict:
    return {"avg": float(np.mean(x)), "max": float(np.max(x)), "std": float(np.std(x))}


# --------------------------------------------------------------------------- sweep


def horizon_sweep(trajectories: Sequence[GeodesicTrajectory], sweep: Sequence[int]) -> list:
    """Average and max errors of ME2 and closed-form dlog against H (Fig 2.11)."""
    rows = []
    for traj in trajectories:
        truth = traj.poses[1:]
        for H in sweep:
            H = check_horizon(H)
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
    """Run the Table 2.1 / Figs 2.9–2.11 study and write its files to ``out_dir``.

    Writes ``metrics.json`` (returned as a dict), ``table.md`` (ours beside Table 2.1),
    ``time_scaling.png`` (Fig 2.9: s(t) and ṡ of each trajectory), ``errors.png`` (Fig
    2.10: errors along time, horizon resets marked) and ``horizon_sweep.png`` (Fig 2.11).
    ``horizon_steps`` and the ``sweep`` lengths are in
    steps of ``dt`` seconds. The top-level ``linear_error_mm`` / ``angular_error_deg`` of
    each trajectory are ME2's, as in Table 2.1; the closed-form dlog's are beside them.
    """
    started = time.perf_counter()
    H = check_horizon(horizon_steps)
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    sweep = tuple(check_horizon(h) for h in sweep)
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
                    "s_end": float(traj.s[-1]),
                    "s_monotone": bool(np.all(np.diff(traj.s) >= 0.0)),
                    "sdot_peak_sampled": float(np.max(np.diff(traj.s)) / dt),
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
    plot_fig_2_9(out / "time_scaling.png", trajs)
    plot_fig_2_10(out / "errors.png", series, H)
    plot_fig_2_11(out / "horizon_sweep.png", metrics["horizon_sweep"])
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
