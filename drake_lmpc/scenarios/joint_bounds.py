"""Joint-bounds aware planning (thesis §5.4.6, Figs 5.11–5.12; (5.85), (5.89)–(5.90)).

Two experiments on the chapter-4 cascade (:func:`drake_lmpc.diagram.build_cascade`) with
the workspace analyzer feeding the MPC the actuation polytopes of chapter 5:

(a) ``motionless planning`` (Fig 5.11): the Panda starts with its elbow (joint 4) folded
    close to its lower bound (−2.85 of −3.0718 rad) and is asked for a target closer to
    the base axis, same orientation, which needs the elbow to fold past its bound. Run twice: with
    ``(TwistCapacity, AccelerationCapacity)`` the MPC plans straight to the target and
    only the TSID's joint-limit constraints (4.17–4.19) stop the joint; with
    ``ReachableSet`` added (5.26) the plan itself stays inside the (linearised) reachable
    set. Compared: the closest approach of any joint to its bound, and how far the plan
    runs ahead of the end effector (the planned horizon's end, the plan's first knot).
(b) ``back and forth`` (Fig 5.12): from the mid-range posture (4.13) the target alternates
    between two poses, every ``hold_s`` seconds: ``A`` (the home end-effector pose, whose
    elbow angle −3π/4 lies outside the R_q = 0.6 range of Table 5.5) and ``B`` (inside).
    The first stage runs with R_q = 0.6 (5.90), the second with R_q = 1; the factor is
    written to the cascade's ``R_q`` input at the switch. The TSID's posture target is
    the initial (mid-range) posture, so the null-space posture task does not pull the
    joints out of the shrunk range (the reachable set only constrains the task-space
    plan: a null-space reconfiguration is invisible to it).

``metrics.json``: ``worst_excursion_rad_Rq06`` (the largest distance of any joint outside
its shrunk range (5.90) while R_q = 0.6; 0 if never), ``target_error_mm_end_Rq06`` and
``target_error_mm_end_Rq1`` (position error (5.83) at the end of each stage, ``None`` if
the run stopped before), ``motionless`` (part (a), with and without the reachable set),
``aims`` and the configuration.

Figures: ``fig_5_11_motionless.png`` (joint-4 normalised distance, margins, plan lead),
``fig_5_12_joint_bounds.png`` (normalised joint bound distance (5.85) with R_q and the
shrunk bounds, target position and orientation errors, R_q switch dashed).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from drake_lmpc.config import require_positive
from drake_lmpc.experiments.metrics import joint_limit_margin, mpc_failures, plan_lead
from drake_lmpc.experiments.poses import pose
from drake_lmpc.experiments.protocol import cascade_diagram, plain_run, span
from drake_lmpc.experiments.records import mpc_record, vector
from drake_lmpc.experiments.robot import OnRobot, on_robot
from drake_lmpc.runs import prepare_run
from drake_lmpc.scenarios.joint_bounds_figures import plot_fig_5_11, plot_fig_5_12

__all__ = [
    "cascade_config",
    "AIMS",
    "JointBoundsScenario",
    "factor_driver",
    "mid_range_q",
    "run_joint_bounds",
    "shrunk_range_excursion",
]

AIMS = {
    "worst_excursion_rad_Rq06": 0.02,  # rad, at most
    "target_error_mm_end_Rq1": 5.0,  # mm, at most
}


def mid_range_q() -> np.ndarray:
    """The middle of the joint range (4.13): inside Q' for every R_q (5.90)."""
    from drake_lmpc.robot import FRANKA_LIMITS

    return 0.5 * (FRANKA_LIMITS.q_min + FRANKA_LIMITS.q_max)


@dataclass(frozen=True)
class JointBoundsScenario(OnRobot):
    """Durations, configurations and targets of both parts (see the module doc).

    Part (b): ``stage1_targets`` with R_q = ``R_q_low``, then ``stage2_targets`` with R_q = 1,
    each held ``hold_s`` seconds; ``"A"`` is the end-effector pose at ``q_A``, ``"B"`` at
    ``q_B``. Part (a): start at ``q_near``, target ``reach_m`` further out, horizontally
    from the end effector towards the base axis, same orientation, for ``planning_s`` seconds.
    """

    hold_s: float = 2.5
    R_q_low: float = 0.6
    stage1_targets: tuple = ("A", "B", "A")
    stage2_targets: tuple = ("B", "A")
    q_A: tuple = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)
    q_B: tuple = (0.3, 0.2, 0.0, -1.6, 0.0, 1.9, 0.6)
    q_near: tuple = (0.0, -0.3, 0.0, -2.85, 0.0, 2.6, math.pi / 4)
    reach_m: float = 0.12
    planning_s: float = 2.0

    def __post_init__(self):
        require_positive(self, "hold_s", "planning_s", "reach_m")
        if not 0.0 <= self.R_q_low <= 1.0:
            raise ValueError(f"R_q_low must be in [0, 1], got {self.R_q_low!r}")
        for t in (*self.stage1_targets, *self.stage2_targets):
            if t not in ("A", "B"):
                raise ValueError(f"targets must be 'A' or 'B', got {t!r}")
        from drake_lmpc.robot import FRANKA_LIMITS as L

        for name in ("q_A", "q_B", "q_near"):
            q = np.asarray(getattr(self, name), dtype=float)
            if q.shape != (7,) or not np.isfinite(q).all():
                raise ValueError(
                    f"{name} must be 7 finite joint angles, got {getattr(self, name)!r}"
                )
            if (q < L.q_min).any() or (q > L.q_max).any():
                raise ValueError(
                    f"{name} must lie within the joint limits (Table 5.4) "
                    f"[{', '.join(f'{a:.4g}' for a in L.q_min)}] .. "
                    f"[{', '.join(f'{b:.4g}' for b in L.q_max)}], got {q.tolist()}"
                )

    @property
    def switch_s(self) -> float:
        return self.hold_s * len(self.stage1_targets)

    @property
    def duration_s(self) -> float:
        return self.hold_s * (len(self.stage1_targets) + len(self.stage2_targets))


# --------------------------------------------------------------------------- helpers


def factor_driver(diagram, context, target_fn, factors_fn):
    """A ``simulate(target=...)`` callable that also writes the ``R_q`` / ``R_qd`` inputs.

    ``simulate`` writes only the target, wrench and humans; it calls a time-varying target
    every input period, so this wrapper fixes ``factors_fn(t)`` (a dict such as
    ``{"R_q": 0.6}``) on the diagram's inputs whenever a value changes, then returns
    ``target_fn(t)``."""
    ports = {n: diagram.GetInputPort(n) for n in ("R_q", "R_qd")}
    last: dict[str, float] = {}

    def fn(t):
        for name, value in factors_fn(t).items():
            if last.get(name) != value:
                ports[name].FixValue(context, [float(value)])
                last[name] = value
        return target_fn(t)

    return fn


def shrunk_range_excursion(q, R_q: float) -> np.ndarray:
    """Per sample (and joint), how far ``q`` lies outside [q'_m, q'_M] of (5.90); 0 inside."""
    from drake_lmpc.workspace.reachable import shrunk_joint_bounds

    lo, hi = shrunk_joint_bounds(R_q)
    q = np.asarray(q, dtype=float)
    return np.maximum(np.maximum(lo - q, q - hi), 0.0)


def _config(mpc_cfg, tsid_cfg, sources) -> dict:
    mpc = mpc_record(mpc_cfg)
    keys = ("horizon_steps", "step_duration_s", "v_max", "a_max", "j_max", "solver")
    return {
        "mpc": {k: mpc[k] for k in keys},
        "tsid_q_reg": vector(tsid_cfg.q_reg),
        "workspace_sources": [type(s).__name__ for s in sources],
    }


# --------------------------------------------------------------------------- part (a)


def _motionless(s: JointBoundsScenario, duration: float, with_reachable: bool):
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from drake_lmpc.diagram import CascadeConfig, build_cascade
    from drake_lmpc.presets import chapter4_tsid
    from drake_lmpc.robot import PandaKinematics
    from drake_lmpc.runs import simulate
    from drake_lmpc.workspace import AccelerationCapacity, ReachableSet, TwistCapacity

    q0 = np.array(s.q_near)
    X0 = PandaKinematics().ee_pose(q0).GetAsMatrix4()
    out = X0[:3, 3].copy()
    out[2] = 0.0
    out /= np.linalg.norm(out)
    X_t = pose(X0[:3, 3] - s.reach_m * out, X0[:3, :3])  # towards the base axis
    sources = (TwistCapacity(), AccelerationCapacity())
    if with_reachable:
        sources = (ReachableSet(), *sources)
    tsid = chapter4_tsid()
    from dataclasses import replace

    tsid = replace(tsid, q_reg=q0)
    cfg, realism = on_robot(CascadeConfig(q0=q0, tsid=tsid, workspace_sources=sources), s)
    diagram = build_cascade(cfg, realism=realism)
    sim = Simulator(diagram)
    log = simulate(diagram, duration, RigidTransform(X_t), simulator=sim)
    return log, X_t, cfg


def _motionless_metrics(log, X_t) -> dict:
    from drake_lmpc.robot import FRANKA_LIMITS as L

    margin = joint_limit_margin(log.q)
    j = int(np.argmin(margin.min(axis=0)))
    tl, _ = log.tracking_error()
    el, _ = log.target_error()
    _, lead = plan_lead(log)
    n_end = max(1, len(log.t) // 10)  # the last tenth of the run
    return {
        "closest_joint": j + 1,
        "closest_approach_rad": float(margin[:, j].min()),
        "final_q": [float(v) for v in log.q[-1]],
        "peak_normalized_bound_distance_joint4": float(
            np.max(np.abs(log.q[:, 3]) / max(abs(L.q_min[3]), abs(L.q_max[3])))
        ),
        "joint4_min_rad": float(log.q[:, 3].min()),
        "plan_lead_mm_end_mean": float(1e3 * np.mean(lead[-n_end:])) if lead.size else None,
        "plan_lead_mm_max": float(1e3 * lead.max()) if lead.size else None,
        "tracking_error_mm_end": float(1e3 * tl[-1]),
        "target_error_mm_end": float(1e3 * el[-1]),
        "mpc_failures": mpc_failures(log),
    }


# --------------------------------------------------------------------------- part (b)


def cascade_config(s: JointBoundsScenario):
    """Part (b)'s cascade: from the mid-range posture (also its posture target), with the
    reachable set and the twist and acceleration capacities."""
    from dataclasses import replace

    from drake_lmpc.diagram import CascadeConfig
    from drake_lmpc.presets import chapter4_tsid
    from drake_lmpc.workspace import AccelerationCapacity, ReachableSet, TwistCapacity

    q0 = mid_range_q()
    sources = (ReachableSet(), TwistCapacity(), AccelerationCapacity())
    return CascadeConfig(q0=q0, tsid=replace(chapter4_tsid(), q_reg=q0), workspace_sources=sources)


def _back_and_forth(s: JointBoundsScenario, duration: float, progress=None, meshcat=None):
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from drake_lmpc.diagram import build_cascade
    from drake_lmpc.robot import PandaKinematics
    from drake_lmpc.runs import simulate

    kin = PandaKinematics()
    poses = {k: kin.ee_pose(np.array(q)).GetAsMatrix4() for k, q in (("A", s.q_A), ("B", s.q_B))}
    seq = [*s.stage1_targets, *s.stage2_targets]
    rigid = {k: RigidTransform(X) for k, X in poses.items()}
    cfg, realism = on_robot(cascade_config(s), s)
    diagram = build_cascade(cfg, meshcat=meshcat, realism=realism)
    sim = Simulator(diagram)

    def target(t):
        return rigid[seq[min(int(t / s.hold_s), len(seq) - 1)]]

    def R_q(t):
        return s.R_q_low if t < s.switch_s else 1.0

    driver = factor_driver(diagram, sim.get_mutable_context(), target, lambda t: {"R_q": R_q(t)})
    log = simulate(diagram, duration, driver, simulator=sim, progress=progress)
    return log, poses, cfg, R_q


def _stage_end_error(log, t_end: float) -> float | None:
    if log.t[-1] < t_end - 2e-3:
        return None
    i = int(np.searchsorted(log.t, t_end - 1e-9)) - 1
    el, _ = log.target_error()
    return float(1e3 * el[max(i, 0)])


# --------------------------------------------------------------------------- the run


def run_joint_bounds(
    out_dir,
    *,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    scenario: JointBoundsScenario | None = None,
    meshcat=None,
    figures: bool = True,
) -> dict:
    """Run parts (a) and (b) of §5.4.6, write ``metrics.json`` and the two figures to
    ``out_dir``; return the metrics. ``duration`` shortens part (b) (and part (a) to at
    most that long); ``progress`` is called with part (b)'s simulated time; ``meshcat``
    draws part (b)."""
    from drake_lmpc.robot import FRANKA_LIMITS

    started = time.perf_counter()
    s = scenario if scenario is not None else JointBoundsScenario()
    out, total = prepare_run(out_dir, duration, s.duration_s)
    plan_s = min(s.planning_s, total)

    # (a) motionless planning near the bounds
    runs_a = {}
    for key, with_rs in (("without_reachable_set", False), ("with_reachable_set", True)):
        log_a, X_t, cfg_a = _motionless(s, plan_s, with_rs)
        runs_a[key] = (log_a, _motionless_metrics(log_a, X_t))
    # (b) back and forth with R_q = 0.6 then 1
    log, poses, cfg, R_q = _back_and_forth(s, total, progress, meshcat)
    low = log.t < s.switch_s
    exc = shrunk_range_excursion(log.q[low], s.R_q_low)
    worst = float(exc.max()) if exc.size else 0.0
    worst_joint = int(np.argmax(exc.max(axis=0))) + 1 if exc.size and worst > 0 else None
    end_low = _stage_end_error(log, s.switch_s)
    end_high = _stage_end_error(log, s.duration_s)
    el, ea = log.target_error()
    metrics = {
        "experiment": "joint-bounds",
        "thesis": "section 5.4.6, Figs 5.11-5.12, (5.85), (5.89)-(5.90), Table 5.5",
        "duration_s": float(total),
        "worst_excursion_rad_Rq06": worst,
        "worst_excursion_joint_Rq06": worst_joint,
        "target_error_mm_end_Rq06": end_low,
        "target_error_mm_end_Rq1": end_high,
        "target_error_rad_end_Rq06": None
        if end_low is None
        else float(ea[max(int(np.searchsorted(log.t, s.switch_s - 1e-9)) - 1, 0)]),
        "target_error_rad_end_Rq1": None if end_high is None else float(ea[-1]),
        "shrunk_bounds_Rq06": {
            k: [float(v) for v in b]
            for k, b in zip(("q_min", "q_max"), _shrunk(s.R_q_low), strict=True)
        },
        "mpc_failures": mpc_failures(log),
        "realtime_factor": float(log.realtime_factor),
        "motionless": {k: m for k, (_, m) in runs_a.items()},
        "scenario": asdict(s),
        "config": _config(cfg.mpc, cfg.tsid, cfg.workspace_sources),
        "poses": {k: X.tolist() for k, X in poses.items()},
    }
    values = {
        "worst_excursion_rad_Rq06": worst,
        "target_error_mm_end_Rq1": end_high,
    }
    metrics["aims"] = {
        k: {"value": v, "aim": AIMS[k], "met": None if v is None else bool(v <= AIMS[k])}
        for k, v in values.items()
    }
    if figures:
        plot_fig_5_11(out / "fig_5_11_motionless.png", runs_a, FRANKA_LIMITS)
        plot_fig_5_12(out / "fig_5_12_joint_bounds.png", log, s, R_q, el, ea, FRANKA_LIMITS)
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def _shrunk(R_q):
    from drake_lmpc.workspace.reachable import shrunk_joint_bounds

    return shrunk_joint_bounds(R_q)


# --------------------------------------------------------------------------- the protocol

run_experiment = plain_run(run_joint_bounds)
experiment_diagram = cascade_diagram(cascade_config)  # part (b); part (a) runs two more


def simulated_seconds(s, duration) -> float:
    return span(s.duration_s, duration)
