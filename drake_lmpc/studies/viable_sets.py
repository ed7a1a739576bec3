"""The viable joint sets validated on the robot (thesis §5.5, the experiment it left out).

The chapter-4 cascade with Table 5.3's Cartesian limits (``chapter5_mpc``) starts at the
home configuration with the elbow raised to ``q4_start`` and is asked for a target
``reach_m`` nearer the base axis than it can go: the shoulder (joint 2) runs into its
bound. Two runs of the same motion:

- ``plain``: the MPC's sets are the reachable set (5.26), the twist capacity (5.15) and the
  acceleration capacity;
- ``viable``: the same with the viable joint sets of (5.95) (:mod:`drake_lmpc.workspace.viable`).

The measure is the one §5.5 defines: a state is viable when a stop within the joint's
own limits (5.3), |q̈| ≤ a_M and |q⃛| ≤ j_M, keeps it inside its range. At every step the
distance the joint still needs to stop (:func:`~drake_lmpc.workspace.viability.stopping_excursion`
from its measured q̇ and q̈) is compared with the distance left to its bound; where it
needs more, a violation is inevitable unless the limits of (5.3) are broken (here the
plant's joint limit takes it, an impact). Also: the joint speed when it first comes within
1 mm of its bound, the largest joint acceleration against a_M, MPC failures.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

__all__ = ["VARIANTS", "run_variant", "run_viable_sets_study", "viability_margin"]

VARIANTS = ("plain", "viable")


def _sources(variant: str) -> tuple:
    from drake_lmpc.workspace import (
        AccelerationCapacity,
        ReachableSet,
        TwistCapacity,
        ViableReachableSet,
        ViableTwistCapacity,
    )

    if variant == "plain":
        return (ReachableSet(), TwistCapacity(), AccelerationCapacity())
    return (ViableReachableSet(), ViableTwistCapacity(), AccelerationCapacity())


def run_variant(variant: str, q4_start: float, reach_m: float, duration: float):
    """The run's log and its cascade configuration."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from drake_lmpc.diagram import CascadeConfig, build_cascade
    from drake_lmpc.experiments.poses import pose
    from drake_lmpc.presets import chapter4_tsid, chapter5_mpc
    from drake_lmpc.robot import HOME_Q, PandaKinematics
    from drake_lmpc.runs import simulate

    q0 = np.array(HOME_Q, dtype=float)
    q0[3] = q4_start
    X0 = PandaKinematics().ee_pose(q0).GetAsMatrix4()
    out = X0[:3, 3].copy()
    out[2] = 0.0
    out /= np.linalg.norm(out)
    X_t = pose(X0[:3, 3] - reach_m * out, X0[:3, :3])  # towards the base axis
    cfg = CascadeConfig(q0=q0, tsid=replace(chapter4_tsid(), q_reg=q0), mpc=chapter5_mpc(),
                        workspace_sources=_sources(variant))  # fmt: skip
    diagram = build_cascade(cfg)
    return simulate(diagram, duration, RigidTransform(X_t), simulator=Simulator(diagram)), cfg


def viability_margin(t, q, qd, measured_qdd: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Per sample and joint: the distance left to the bound the joint moves towards, and
    that less the distance its stop within (5.3) needs (negative: not viable), from the
    measured q̇ and its finite-difference q̈ (``measured_qdd``) or q̈ = 0, the stop that
    needs least but for a joint already braking."""
    from drake_lmpc.robot import FRANKA_LIMITS as L
    from drake_lmpc.workspace.viability import stopping_excursion

    qdd = np.gradient(qd, t, axis=0) if measured_qdd else np.zeros_like(qd)
    lo, hi = stopping_excursion(qd.ravel(), qdd.ravel(), np.tile(L.qdd_max, len(t)),
                                np.tile(L.qddd_max, len(t)))  # fmt: skip
    lo, hi = lo.reshape(q.shape), hi.reshape(q.shape)
    left = np.where(qd >= 0, L.q_max - q, q - L.q_min)
    need = np.where(qd >= 0, hi, -lo)
    return left, left - need


def _metrics(log, variant: str) -> dict:
    from drake_lmpc.experiments.metrics import joint_limit_margin, mpc_failures
    from drake_lmpc.robot import FRANKA_LIMITS as L

    margin = joint_limit_margin(log.q)
    j = int(np.argmin(margin.min(axis=0)))
    left, slack = viability_margin(log.t, log.q, log.qd)
    _, slack0 = viability_margin(log.t, log.q, log.qd, measured_qdd=False)
    near = np.flatnonzero(margin[:, j] < 1e-3)
    qdd = np.diff(log.qd, axis=0) / np.diff(log.t)[:, None]
    return {
        "variant": variant,
        "closest_joint": j + 1,
        "closest_approach_rad": float(margin[:, j].min()),
        "speed_within_1mm_rad_s": float(abs(log.qd[near[0], j])) if near.size else None,
        "worst_viability_slack_rad": float(slack[:, j].min()),
        "worst_viability_slack_at_s": float(log.t[int(np.argmin(slack[:, j]))]),
        "worst_viability_slack_zero_qdd_rad": float(slack0[:, j].min()),
        "time_not_viable_s": float(np.count_nonzero(slack[:, j] < -1e-6)
                                   * np.median(np.diff(log.t))),  # fmt: skip
        "peak_joint_acceleration_ratio": float((np.abs(qdd) / L.qdd_max).max()),
        "mpc_failures": mpc_failures(log),
        "target_error_mm_end": float(1e3 * log.target_error()[0][-1]),
        "_series": (log.t, margin[:, j], log.qd[:, j], slack[:, j]),
    }


def run_viable_sets_study(out_dir, q4_start: float = -2.4, reach_m: float = 0.35,
                          duration: float = 2.0) -> dict:  # fmt: skip
    """Write ``metrics.json`` and ``viable_sets.png`` to ``out_dir``; return the metrics."""
    from drake_lmpc.studies.viable_sets_figures import plot_viable_runs

    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = {v: _metrics(run_variant(v, q4_start, reach_m, duration)[0], v) for v in VARIANTS}
    series = {v: r.pop("_series") for v, r in runs.items()}
    plain, viable = runs["plain"], runs["viable"]
    metrics = {
        "study": "viable-sets",
        "thesis": "section 5.5 (5.95), the validation it lacks",
        "q4_start_rad": q4_start,
        "reach_m": reach_m,
        "duration_s": duration,
        "mpc": "chapter5_mpc (Table 5.3 Cartesian limits, h = 5, T = 0.1 s)",
        "runs": runs,
        "checks": {
            "plain_sets_reach_a_non_viable_state": plain["worst_viability_slack_rad"] < 0,
            "viable_sets_stay_viable": viable["worst_viability_slack_rad"] >= -1e-6,
            "viable_sets_approach_slower": (viable["speed_within_1mm_rad_s"] or 0.0)
            < (plain["speed_within_1mm_rad_s"] or np.inf),
            "viable_sets_no_mpc_failure": viable["mpc_failures"] == 0,
        },
    }
    metrics["checks"] = {k: bool(v) for k, v in metrics["checks"].items()}
    plot_viable_runs(out / "viable_sets.png", series, runs)
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
