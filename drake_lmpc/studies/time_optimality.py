"""Time-optimality of the re-planning MPCs against ruckig (thesis Fig 3.7, §3.4.2; §4.4).

Part A — Fig 3.7. A 1-DoF Cartesian motion along x (0.3 m, rest to rest) re-planned
by the full 6-DoF MPCs, beside ruckig's jerk-limited time-optimal trajectory under the
same limits. The thesis's Fig 3.7 text gives the velocity MPC's grid (h = 15 steps of
5 ms, 75 ms) and its 50 Hz re-planning, not the limits; we use the linear limits of
Table 4.2 (0.2 m/s, 2 m/s², 1000 m/s³) for every planner. Three planners:

- the velocity MPC (3.46–3.50), uniform grid (``first_step_fraction = 1``), twist and
  twist-rate boxes (3.49), re-planned every 20 ms; its planned twist ``Horizon.sample``
  (the knot twists interpolated linearly, 4.58) is applied at every 1 ms substep and the
  pose integrated exactly, ``X ← X exp(Δt v)`` (3.41);
- the acceleration MPC (4.45–4.57) with the library's default configuration (h = 5,
  T = 0.15 s, shortened first interval, held accelerations), re-planned at 50 Hz too;
- the same with :meth:`MpcConfig.thesis` (uniform grid, weights of 4.30 / Table 5.2,
  accelerations interpolated by 4.58, jerk rows between knots only as in 4.42).

Part B — the 6-DoF case (§4.4's free-floating end effector). Pose targets 0.3–0.5 m and
0.6–1 rad away (:data:`POSE_TARGETS`) under all of Table 4.2, re-planned every 10 ms,
against ruckig run on the six tangent coordinates ``ξ = log(X0⁻¹ Xt)`` (3.44) with the
same per-component limits; ruckig synchronises the DoFs so that they all arrive at once.

Metrics (each run):

- ``settle_time_s``: the first time after which the end effector stays within
  ``1 mm`` (and, in part B, ``0.01 rad``) of the target until the end of the run; ruckig's
  trajectory is sampled on the same 1 ms grid and judged with the same tolerance.
  ``ratio_to_ruckig`` is the quotient of the two settle times;
  ``ratio_to_ruckig_duration`` divides by ruckig's full duration instead (slightly
  kinder, since ruckig enters the tolerance before it ends).
- ``violation``: the largest ``|y|/y_max − 1`` over components and time of the twist
  (``velocity``), its derivative (``acceleration``) and jerk, for the executed motion on
  the 1 ms grid (finite differences of the applied signal) and for every planned horizon
  (knot values, the first rate step against the applied value); ≤ 0 means no violation.
  ``max_constrained`` is the largest over what the planner bounds: the velocity MPC has no
  jerk bound (the thesis says so of Fig 3.7), so its jerk is reported but not counted; the
  thesis preset bounds the jerk between its knots only (4.42), so its executed jerk, which
  jumps at every re-plan, is reported but not counted either.

The planners' closed loops (the exact integration, the QP solvers and the executed-rate
bound) are in :mod:`drake_lmpc.studies.time_optimality_closed_loop`; the figures in
:mod:`drake_lmpc.studies.time_optimality_figures`.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import ruckig

from drake_lmpc import lie
from drake_lmpc.experiments.metrics import limit_excess, settle_time
from drake_lmpc.experiments.poses import RelativePose
from drake_lmpc.experiments.records import mpc_record
from drake_lmpc.mpc import AccelerationMPC, MpcConfig, VelocityMPC
from drake_lmpc.studies.time_optimality_closed_loop import (
    DT,
    LIMITS,
    ClosedLoopRun,
    acceleration_mpc_configs,
    simulate_acceleration_mpc,
    simulate_velocity_mpc,
    velocity_mpc_config,
)
from drake_lmpc.studies.time_optimality_figures import plot_fig_3_7, plot_pose_targets

__all__ = [
    "POSE_TARGETS",
    "pose_errors",
    "ruckig_reference",
    "run_fig_3_7",
    "run_pose_targets",
    "run_time_optimality",
    "sample_reference",
]

LIN_TOL = 1e-3  # m
ANG_TOL = 1e-2  # rad


POSE_TARGETS: tuple[RelativePose, ...] = (
    # the DESIGN.md prototype's target: a translation in the plane of the rotation
    RelativePose("target-1", 0.3, 0.6, (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    RelativePose("target-2", 0.4, 0.8, (1.0, -1.0, 0.5), (0.3, 1.0, -0.2)),
    RelativePose("target-3", 0.5, 1.0, (-0.4, 0.7, -0.6), (1.0, 0.5, 0.8)),
)


# --------------------------------------------------------------------------- ruckig


def ruckig_reference(delta, v_max, a_max, j_max) -> ruckig.Trajectory:
    """Ruckig's time-optimal rest-to-rest trajectory from 0 to ``delta`` (one DoF per
    component), with the DoFs time-synchronised (ruckig's default)."""
    delta = np.atleast_1d(np.asarray(delta, dtype=float))
    n = delta.size
    otg = ruckig.Ruckig(n)
    inp = ruckig.InputParameter(n)
    inp.current_position = [0.0] * n
    inp.current_velocity = [0.0] * n
    inp.current_acceleration = [0.0] * n
    inp.target_position = delta.tolist()
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = [float(x) for x in np.broadcast_to(v_max, n)]
    inp.max_acceleration = [float(x) for x in np.broadcast_to(a_max, n)]
    inp.max_jerk = [float(x) for x in np.broadcast_to(j_max, n)]
    traj = ruckig.Trajectory(n)
    res = otg.calculate(inp, traj)
    if res != ruckig.Result.Working:
        raise RuntimeError(f"ruckig could not compute the reference: {res}")
    return traj


def sample_reference(traj: ruckig.Trajectory, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity, acceleration at times ``t`` (held at rest past the end)."""
    d = float(traj.duration)
    out = [traj.at_time(min(float(tk), d)) for tk in np.asarray(t, dtype=float)]
    p, v, a = (np.array([o[i] for o in out]) for i in range(3))
    past = np.asarray(t) > d
    v[past] = 0.0
    a[past] = 0.0
    return p, v, a


# --------------------------------------------------------------------------- metrics


def pose_errors(poses, X_target) -> tuple[np.ndarray, np.ndarray]:
    """``‖p − p_t‖`` (m) and ``‖log(R_tᵀ R)‖`` (rad) of each pose."""
    poses = np.asarray(poses, dtype=float)
    Xt = np.asarray(X_target, dtype=float)
    lin = np.linalg.norm(poses[:, :3, 3] - Xt[:3, 3], axis=1)
    ang = np.array([np.linalg.norm(lie.so3_log(Xt[:3, :3].T @ X[:3, :3])) for X in poses])
    return lin, ang


def _run_metrics(run: ClosedLoopRun, lin, ang, cfg: MpcConfig, ref_settle, ref_duration, kind):
    reach, settle = settle_time(run.t, lin, ang, LIN_TOL, ANG_TOL)
    executed = {
        "velocity": limit_excess(run.twists, cfg.v_max),
        "acceleration": limit_excess(run.accelerations, cfg.a_max),
        "jerk": limit_excess(run.jerks, LIMITS["j_max"] if cfg.j_max is None else cfg.j_max),
    }
    constrained = ["velocity", "acceleration"] + ([] if kind == "velocity" else ["jerk"])
    # the executed jerk is bounded only where the planner rates the first planned
    # acceleration against the executed one (the literal (4.42) rates the knots only)
    on_executed = [k for k in constrained if k != "jerk" or cfg.jerk_from_executed]
    planned = {k: run.planned.get(k) for k in ("velocity", "acceleration", "jerk")}
    worst = max(
        max(executed[k] for k in on_executed),
        max(planned[k] for k in constrained if planned[k] is not None),
    )
    return {
        "mpc": kind,
        "config": mpc_record(cfg),
        "time_to_reach_s": reach,
        "settle_time_s": settle,
        "settled": settle is not None,
        "ratio_to_ruckig": None if settle is None else settle / ref_settle,
        "ratio_to_ruckig_duration": None if settle is None else settle / ref_duration,
        # first entry into the tolerance: the settle time less any final overshoot
        "reach_ratio_to_ruckig": None if reach is None else reach / ref_settle,
        "final_error": {"linear_m": float(lin[-1]), "angular_rad": float(ang[-1])},
        "run_duration_s": float(run.t[-1]),
        "violation": {
            "executed": executed,
            "planned": planned,
            "constrained": constrained,
            "constrained_executed": on_executed,
            "max_constrained": worst,
        },
        "peak_use": {
            "velocity": (np.abs(run.twists).max(axis=0) / cfg.v_max).tolist(),
            "acceleration": (np.abs(run.accelerations).max(axis=0) / cfg.a_max).tolist(),
        },
        "solves": run.solves,
        "failures": run.failures,
        "fallback_solves": int(run.fallback_solves),
        "qp_time_ms": _ms_stats(run.solve_times),
        "solve_call_ms": _ms_stats(run.call_times),
    }


def _ms_stats(x: np.ndarray) -> dict:
    return {"median": float(1e3 * np.median(x)), "max": float(1e3 * np.max(x))}


# --------------------------------------------------------------------------- part A


def run_fig_3_7(
    out_dir, *, distance: float = 0.3, duration_factor: float = 3.0, write: bool = True
) -> dict:
    """Part A (Fig 3.7): the 1-DoF motion along x; writes ``fig_3_7.png`` and returns the
    metrics (``write=False`` skips the figure)."""
    if not (math.isfinite(distance) and distance > 0):
        raise ValueError(f"distance must be finite and > 0, got {distance!r}")
    lin = slice(0, 1)
    traj = ruckig_reference(
        [distance], LIMITS["v_max"][lin], LIMITS["a_max"][lin], LIMITS["j_max"][lin]
    )
    T_ref = float(traj.duration)
    duration = duration_factor * T_ref
    t = DT * np.arange(math.ceil(duration / DT - 1e-9) + 1)
    p_ref, v_ref, a_ref = sample_reference(traj, t)
    _, ref_settle = settle_time(t, np.abs(p_ref[:, 0] - distance), None, LIN_TOL, ANG_TOL)

    X0 = np.eye(4)
    Xt = np.eye(4)
    Xt[0, 3] = distance
    runs, series = {}, {}
    vcfg = velocity_mpc_config()
    run = simulate_velocity_mpc(VelocityMPC(vcfg), X0, Xt, duration, replan_period=0.02)
    runs["velocity_mpc"] = (run, vcfg, "velocity")
    for name, cfg in acceleration_mpc_configs().items():
        run = simulate_acceleration_mpc(AccelerationMPC(cfg), X0, Xt, duration, replan_period=0.02)
        runs[f"acceleration_mpc_{name}"] = (run, cfg, "acceleration")

    entries = {}
    for name, (run, cfg, kind) in runs.items():
        e_lin, e_ang = pose_errors(run.poses, Xt)
        m = _run_metrics(run, e_lin, e_ang, cfg, ref_settle, T_ref, kind)
        m["replan_period_s"] = 0.02
        m["overshoot_m"] = float(max(0.0, run.poses[:, 0, 3].max() - distance))
        m["off_axis_max_m"] = float(np.abs(run.poses[:, 1:3, 3]).max())
        entries[name] = m
        series[name] = run
    metrics = {
        "distance_m": distance,
        "axis": "x (world = start frame)",
        "limits": {"v_max_m_s": 0.2, "a_max_m_s2": 2.0, "j_max_m_s3": 1000.0},
        "limits_source": "Table 4.2 linear (the Fig 3.7 text gives no limits)",
        "tolerance_m": LIN_TOL,
        "ruckig": {"duration_s": T_ref, "settle_time_s": ref_settle},
        "runs": entries,
    }
    if write:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        plot_fig_3_7(
            Path(out_dir) / "fig_3_7.png", t, (p_ref, v_ref, a_ref), series, distance, LIN_TOL
        )
    return metrics


# --------------------------------------------------------------------------- part B


def run_pose_targets(
    out_dir,
    *,
    targets: Sequence[RelativePose] = POSE_TARGETS,
    duration_factor: float = 3.0,
    replan_period: float = 0.01,
    write: bool = True,
) -> dict:
    """Part B: 6-DoF pose targets under Table 4.2, default and thesis configurations;
    writes ``pose_targets.png`` and returns the metrics."""
    if not targets:
        raise ValueError("targets must hold at least one RelativePose")
    configs = acceleration_mpc_configs()
    entries, series = [], []
    for spec in targets:
        Xt = spec.from_pose()  # X0 = I: the MPC lifts at the current pose (4.47)
        xi = lie.se3_log(Xt)
        traj = ruckig_reference(xi, LIMITS["v_max"], LIMITS["a_max"], LIMITS["j_max"])
        T_ref = float(traj.duration)
        duration = duration_factor * T_ref
        t = DT * np.arange(math.ceil(duration / DT - 1e-9) + 1)
        xi_ref, xid_ref, _ = sample_reference(traj, t)
        ref_poses = np.array([lie.se3_exp(x) for x in xi_ref])
        r_lin, r_ang = pose_errors(ref_poses, Xt)
        _, ref_settle = settle_time(t, r_lin, r_ang, LIN_TOL, ANG_TOL)
        runs = {}
        for name, cfg in configs.items():
            run = simulate_acceleration_mpc(
                AccelerationMPC(cfg), np.eye(4), Xt, duration, replan_period=replan_period
            )
            e_lin, e_ang = pose_errors(run.poses, Xt)
            m = _run_metrics(run, e_lin, e_ang, cfg, ref_settle, T_ref, "acceleration")
            m["error_at_ruckig_duration"] = {
                "linear_m": float(np.interp(T_ref, run.t, e_lin)),
                "angular_rad": float(np.interp(T_ref, run.t, e_ang)),
            }
            runs[name] = m
            series.append((spec.name, name, run.t, e_lin, e_ang, run.twists))
        series.append((spec.name, "ruckig", t, r_lin, r_ang, xid_ref))
        entries.append(
            {
                "name": spec.name,
                "displacement_m": spec.displacement_m,
                "rotation_rad": spec.rotation_rad,
                "direction": list(spec.direction),
                "axis": list(spec.axis),
                "xi": xi.tolist(),
                "ruckig": {"duration_s": T_ref, "settle_time_s": ref_settle},
                "runs": runs,
            }
        )
    summary = {}
    for name in configs:
        ratios = [e["runs"][name]["ratio_to_ruckig"] for e in entries]
        done = [r for r in ratios if r is not None]
        summary[name] = {
            "all_settled": len(done) == len(ratios),
            "ratios": ratios,
            "max_ratio": max(done) if len(done) == len(ratios) else None,
            "mean_ratio": float(np.mean(done)) if done else None,
            "max_violation": max(e["runs"][name]["violation"]["max_constrained"] for e in entries),
            "failures": sum(e["runs"][name]["failures"] for e in entries),
        }
    metrics = {
        "start_pose": "identity (free-floating end effector)",
        "replan_period_s": replan_period,
        "dt_s": DT,
        "tolerance": {"linear_m": LIN_TOL, "angular_rad": ANG_TOL},
        "limits": {k: v.tolist() for k, v in LIMITS.items()},
        "reference": "ruckig on xi = log(X0^-1 Xt), per-component Table 4.2 limits, "
        "time-synchronised DoFs",
        "targets": entries,
        "summary": summary,
    }
    if write:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        plot_pose_targets(
            Path(out_dir) / "pose_targets.png",
            entries,
            series,
            LIMITS["v_max"],
            LIN_TOL,
            ANG_TOL,
        )
    return metrics


# --------------------------------------------------------------------------- study


def run_time_optimality(
    out_dir,
    *,
    distance: float = 0.3,
    targets: Sequence[RelativePose] = POSE_TARGETS,
    duration_factor: float = 3.0,
) -> dict:
    """Run parts A and B and write ``metrics.json``, ``fig_3_7.png``, ``pose_targets.png``.

    ``duration_factor``: each run lasts this many times ruckig's duration (a run that has
    not settled by then reports ``settle_time_s = None``).
    """
    if not (math.isfinite(duration_factor) and duration_factor > 1.0):
        raise ValueError(f"duration_factor must be finite and > 1, got {duration_factor!r}")
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = {
        "study": "time-optimality",
        "thesis": "Fig 3.7 (section 3.4.2) and the chapter-4 pose MPC under Table 4.2",
        "solver": "daqp (clarabel fallback)",
        "fig_3_7": run_fig_3_7(out, distance=distance, duration_factor=duration_factor),
        "pose_targets": run_pose_targets(out, targets=targets, duration_factor=duration_factor),
    }
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
