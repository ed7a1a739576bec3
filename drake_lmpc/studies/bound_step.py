"""The horizon reacting to a velocity bound changed while moving (thesis §4.4, Fig 4.3).

A free-floating end effector (the kinematic closed loop of
:func:`~drake_lmpc.studies.time_optimality_closed_loop.simulate_acceleration_mpc`:
the planned acceleration integrated exactly on SE(3) every 1 ms) is sent 0.46 m and
0.4 rad away by the default acceleration MPC (h = 5, T = 0.15 s, Table 4.2's boxes),
re-planned every 10 ms. Mid-motion the linear twist bound steps from Table 4.2's 0.2 m/s
down to ``v_low`` (0.05 m/s) at ``t_down`` and back up at ``t_up``, given to each solve
as a twist set (a ``ConstraintSet``, as the workspace analyzer gives it), not a new
configuration: what a human's approach or an operator's slider does (ch. 3, ch. 5).

What Fig 4.3 (a, b) shows and the metrics measure: the horizons planned after the step
down shrink at once (the distance one horizon covers falls with the bound); while the
measured twist still exceeds the new bound the MPC plans a return to it that never goes
outwards (:func:`~drake_lmpc.mpc.constraints.recoverable`): at full deceleration while
the gap exceeds a_max·τ_0, then, the plan meeting the bound at its first knot τ_0 = T/3
ahead and re-planned every 10 ms, exponentially with time constant τ_0 (the approach the
short first interval of ``MpcConfig`` speeds up, T on the thesis's grid); every plan made
from inside the bound keeps to it; after the step up the horizons stretch again and the
target is reached. Acceleration and jerk stay within their boxes throughout.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from drake_lmpc import lie
from drake_lmpc.experiments.metrics import limit_excess
from drake_lmpc.experiments.poses import pose
from drake_lmpc.mpc import AccelerationMPC, MpcConfig, SolverSettings
from drake_lmpc.mpc.constraints import ConstraintSet, Polyhedron
from drake_lmpc.studies.time_optimality_closed_loop import simulate_acceleration_mpc

__all__ = ["run_bound_step_study", "simulate"]

DT = 1e-3
REPLAN = 0.01


def simulate(mpc: AccelerationMPC, X_target, bound, duration: float):
    """The closed loop of :func:`simulate_acceleration_mpc` (re-planned every ``REPLAN`` s,
    the planned acceleration integrated exactly every ``DT``) with the twist set
    ``bound(t)`` (a 6-vector of symmetric bounds) at every solve; ``(run, horizons)``,
    each plan kept with its time, knot times and twists, the bound it had and its reach."""
    horizons = []

    def sets(t: float) -> ConstraintSet:
        return ConstraintSet(twist=Polyhedron.symmetric_box(np.asarray(bound(t), dtype=float)))

    def keep(t: float, hz, v, given) -> None:
        P = hz.poses
        horizons.append({"t": t, "times": t + hz.times, "twists": hz.twists,
                         "accelerations": hz.accelerations, "jerks": hz.jerks,
                         "bound": np.asarray(bound(t), dtype=float), "measured": v,
                         "covered": float(np.linalg.norm(P[-1][:3, 3] - P[0][:3, 3]))})  # fmt: skip

    run = simulate_acceleration_mpc(mpc, np.eye(4), X_target, duration, replan_period=REPLAN,
                                    dt=DT, constraints=sets, on_plan=keep)  # fmt: skip
    return run, horizons


def run_bound_step_study(out_dir, v_low: float = 0.05, t_down: float = 0.8, t_up: float = 1.8,
                         duration: float = 4.5) -> dict:  # fmt: skip
    """Write ``metrics.json`` and ``fig_4_3.png`` to ``out_dir``; return the metrics."""
    from drake_lmpc.studies.bound_step_figures import plot_fig_4_3

    config = MpcConfig(solver=SolverSettings(solver="daqp"))
    v_max = np.asarray(config.v_max, dtype=float)
    a_max = np.asarray(config.a_max, dtype=float)
    if not (0 < v_low < v_max[0]):
        raise ValueError(f"v_low must be in (0, {v_max[0]:g}) m/s, got {v_low!r}")
    if not (0 < t_down < t_up < duration):
        raise ValueError(f"need 0 < t_down < t_up < duration, got {t_down}, {t_up}, {duration}")
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    low = v_max.copy()
    low[:3] = v_low

    def bound(t: float) -> np.ndarray:
        return low if t_down <= t < t_up else v_max

    X_target = pose((0.4, 0.2, -0.1), lie.so3_exp([0.0, 0.0, 0.4]))
    run, hzs = simulate(AccelerationMPC(config), X_target, bound, duration)
    t, tw = run.t, run.twists
    speed = np.linalg.norm(tw[:, :3], axis=1)
    lin = np.abs(tw[:, :3]).max(axis=1)  # the box bounds each component
    tau0 = float(config.step_durations[0])
    # the twist's approach to the new bound: at full deceleration while the gap exceeds
    # a_max·τ_0, then, the plan reaching the bound at its first knot τ_0 ahead and
    # re-planned long before that, exponentially with time constant τ_0
    near = (t >= t_down) & (lin <= 1.05 * v_low)
    t_near = float(t[np.argmax(near)]) - t_down if near.any() else None
    gap = float(lin[np.searchsorted(t, t_down)] - v_low)
    knee = a_max[0] * tau0
    model = max(gap - knee, 0.0) / a_max[0] + tau0 * np.log(min(gap, knee) / (0.05 * v_low))

    def planned_excess(sel) -> float:
        return max((limit_excess(h["twists"][1:], h["bound"]) for h in sel), default=-1.0)

    def outside(h) -> bool:  # the measured twist breaks the bound the plan was given
        return bool(np.any(np.abs(h["measured"]) > h["bound"] * (1 + 1e-9)))

    during = [h for h in hzs if t_down <= h["t"] < t_up]
    inside_plans = [h for h in during if not outside(h)]
    relaxed = [h for h in during if outside(h)]

    def outwards_of(h) -> float:  # the components outside their bound: never planned faster
        out = np.abs(h["measured"]) > h["bound"]
        return float(np.max(np.abs(h["twists"][1:, out]) - np.abs(h["measured"][out])))

    outwards = max((outwards_of(h) for h in relaxed), default=-1.0)
    covered = {
        "before": float(np.median([h["covered"] for h in hzs if 0.3 <= h["t"] < t_down])),
        "low_bound": float(np.median([h["covered"] for h in inside_plans]))
        if inside_plans else None,
        "box_reach_at_v_low_m": float(np.linalg.norm(low[:3]) * config.horizon_duration),
    }
    err = lie.se3_log(np.linalg.solve(run.poses[-1], X_target))
    metrics = {
        "study": "velocity-bound-step",
        "thesis": "section 4.4, Fig 4.3 (a, b)",
        "mpc": {"horizon_steps": config.horizon_steps, "step_duration_s": config.step_duration,
                "replan_period_s": REPLAN},  # fmt: skip
        "bound": {"v_max_m_s": float(v_max[0]), "v_low_m_s": v_low, "t_down_s": t_down,
                  "t_up_s": t_up},  # fmt: skip
        "solves": len(hzs) + run.failures,
        "failures": run.failures,
        "time_to_within_5_percent_of_the_new_bound_s": t_near,
        "model_time_s": float(model),
        "first_interval_s": tau0,
        "planned_twist_excess_inside": planned_excess(inside_plans),
        "relaxed_horizons": len(relaxed),
        "relaxed_plans_outwards_m_s": outwards,
        "peak_speed_at_low_bound_m_s": float(speed[(t >= t_down + (t_near or 0.0))
                                                   & (t < t_up)].max()),  # fmt: skip
        "covered_per_horizon_m": covered,
        "planned_acceleration_excess": max(limit_excess(h["accelerations"][:-1], a_max)
                                           for h in hzs),  # fmt: skip
        "planned_jerk_excess": max(limit_excess(h["jerks"], np.asarray(config.j_max)) for h in hzs),
        "executed_acceleration_excess": limit_excess(run.accelerations, a_max),
        "final_error": {"linear_m": float(np.linalg.norm(err[:3])),
                        "angular_rad": float(np.linalg.norm(err[3:]))},  # fmt: skip
    }
    metrics["checks"] = {
        "approaches_the_new_bound_as_modelled": t_near is not None
        and t_near <= 1.25 * model + 2 * REPLAN,
        "plans_from_inside_keep_to_the_new_bound": metrics["planned_twist_excess_inside"] <= 1e-6,
        "relaxed_plans_never_outwards": outwards <= 1e-9,
        "horizon_shrinks_with_the_bound": covered["low_bound"] is not None
        and covered["low_bound"] <= covered["box_reach_at_v_low_m"] * (1 + 1e-6)
        and covered["low_bound"] < 0.5 * covered["before"],
        "within_acceleration_and_jerk": max(
            metrics["planned_acceleration_excess"], metrics["planned_jerk_excess"],
            metrics["executed_acceleration_excess"]) <= 1e-6,  # fmt: skip
        "reaches_the_target": metrics["final_error"]["linear_m"] < 1e-3
        and metrics["final_error"]["angular_rad"] < 1e-2,
        "no_failed_solve": run.failures == 0,
    }
    metrics["checks"] = {k: bool(v) for k, v in metrics["checks"].items()}
    plot_fig_4_3(out / "fig_4_3.png", run, hzs, metrics, bound)
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
