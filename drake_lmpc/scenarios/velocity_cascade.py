"""The chapter-3 cascade reaching a sequence of targets (thesis §3.4, Figs 3.5–3.6).

The architecture of §3.4 (:func:`drake_lmpc.diagram.build_velocity_cascade`): the velocity
MPC (3.46–3.50; a 75 ms horizon of 15 steps of 5 ms, Table 4.2's twist and acceleration
bounds) re-planned every ``mpc_period_s`` (50 Hz), the velocity-level differential IK QP
(3.8–3.20, App. C) at 1 kHz, whose integrated joint command Drake's
``InverseDynamicsController`` tracks on the torque-controlled Panda. Starting at home, the
target steps through ``targets`` (position in the world, m; rotation vector applied to the
home TCP orientation, rad), each requested for ``hold_s`` seconds; with ``cycles`` > 1 the
sequence repeats.

Metrics (:mod:`drake_lmpc.scenarios.target_sequence`): per request the reach time, the
final position and orientation errors and the peak measured and planned twist over the
MPC's bounds; their worst values; MPC failures; the IK's joint-velocity peak over q̇_M.

Figure ``fig_3_velocity_cascade.png``: target errors and twists against the bounds.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from drake_lmpc.config import require_positive
from drake_lmpc.experiments.protocol import cascade_diagram, plain_run, span
from drake_lmpc.experiments.robot import OnRobot, on_robot, source
from drake_lmpc.runs import prepare_run
from drake_lmpc.scenarios.target_sequence import Request, plot_requests, request_metrics, summary

__all__ = ["VelocityCascadeScenario", "cascade_config", "run_velocity_cascade", "target_poses"]


@dataclass(frozen=True)
class VelocityCascadeScenario(OnRobot):
    """Targets, how long each is requested, the MPC period (see the module doc)."""

    targets: tuple = (
        ((0.45, 0.15, 0.35), (0.20, 0.0, 0.30)),
        ((0.45, -0.15, 0.35), (-0.20, 0.0, -0.30)),
        ((0.55, -0.05, 0.50), (0.0, 0.25, 0.0)),
    )
    hold_s: float = 3.0
    cycles: int = 1
    mpc_period_s: float = 0.02
    reach_tol_m: float = 2e-3
    reach_tol_rad: float = 0.01

    def __post_init__(self):
        require_positive(self, "hold_s", "reach_tol_m", "reach_tol_rad")
        if self.tsid:
            raise ValueError("tsid: the chapter-3 cascade has no TSID (its IK follows the "
                             "velocity MPC); leave tsid out")  # fmt: skip
        if not (isinstance(self.mpc_period_s, (int, float)) and 1e-3 <= self.mpc_period_s <= 0.1):
            raise ValueError(
                "mpc_period_s must be in [0.001, 0.1] s (1 kHz to 10 Hz), got "
                f"{self.mpc_period_s!r}"
            )
        if isinstance(self.cycles, bool) or not isinstance(self.cycles, int) or self.cycles < 1:
            raise ValueError(f"cycles must be an integer >= 1, got {self.cycles!r}")
        if not self.targets:
            raise ValueError("targets must hold at least one (position, rotation) pair")
        for i, tgt in enumerate(self.targets):
            p, phi = (np.asarray(x, dtype=float) for x in tgt)
            if p.shape != (3,) or phi.shape != (3,):
                raise ValueError(f"targets[{i}] must be (position 3-vector, rotation 3-vector)")
            r = float(np.linalg.norm(p[:2]))
            if not (0.2 <= r <= 0.75 and 0.05 <= p[2] <= 0.9):
                raise ValueError(
                    f"targets[{i}] position must lie in the Panda's workspace (horizontal "
                    f"distance from the base 0.2-0.75 m, height 0.05-0.9 m), got {p.tolist()}"
                )
            if float(np.linalg.norm(phi)) > math.pi / 2:
                raise ValueError(f"targets[{i}] rotation must be at most pi/2 rad")

    @property
    def duration_s(self) -> float:
        return self.hold_s * len(self.targets) * self.cycles

    def requests(self, duration: float | None = None) -> list[Request]:
        end = self.duration_s if duration is None else min(duration, self.duration_s)
        poses = target_poses(self)
        out = []
        for k in range(len(self.targets) * self.cycles):
            a = k * self.hold_s
            if a >= end:
                break
            i = k % len(self.targets)
            out.append(Request(str(i), a, min(a + self.hold_s, end), poses[i]))
        return out


def target_poses(s: VelocityCascadeScenario) -> list[np.ndarray]:
    """The targets as 4×4 poses (rotations applied to the home TCP orientation)."""
    from drake_lmpc import lie
    from drake_lmpc.experiments.poses import pose
    from drake_lmpc.robot import HOME_Q, PandaKinematics

    R_home = PandaKinematics().ee_pose(HOME_Q).GetAsMatrix4()[:3, :3]
    return [pose(p, lie.so3_exp(phi) @ R_home) for p, phi in s.targets]


def cascade_config(s: VelocityCascadeScenario):
    """The :class:`~drake_lmpc.diagram.VelocityCascadeConfig` of this scenario."""
    from drake_lmpc.diagram import VelocityCascadeConfig

    return VelocityCascadeConfig(mpc_period=float(s.mpc_period_s))


def run_velocity_cascade(
    out_dir,
    *,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    scenario: VelocityCascadeScenario | None = None,
    meshcat=None,
    figures: bool = True,
) -> dict:
    """Simulate the target sequence, write ``metrics.json`` and
    ``fig_3_velocity_cascade.png`` to ``out_dir``; return the metrics."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from drake_lmpc.diagram import build_velocity_cascade
    from drake_lmpc.mpc import STATUS_FIELDS
    from drake_lmpc.runs import simulate

    started = time.perf_counter()
    s = scenario if scenario is not None else VelocityCascadeScenario()
    out, total = prepare_run(out_dir, duration, s.duration_s)

    cfg, realism = on_robot(cascade_config(s), s)
    diagram = build_velocity_cascade(cfg, meshcat=meshcat, realism=realism)
    rigid = [RigidTransform(X) for X in target_poses(s)]

    def target(t):
        return rigid[min(int(t / s.hold_s), len(rigid) * s.cycles - 1) % len(rigid)]

    log = simulate(diagram, total, target, simulator=Simulator(diagram), progress=progress)
    requests = s.requests(total)
    c = cfg.mpc
    reqs = request_metrics(log, requests, c.v_max, s.reach_tol_m, s.reach_tol_rad)
    fails = log.mpc_status[:, STATUS_FIELDS.index("total_failures")]
    qd_ratio = np.abs(log.qd) / cfg.ik.limits.qd_max
    metrics = {
        "experiment": "velocity-cascade",
        "thesis": "section 3.4 (the chapter-3 architecture, Figs 3.5-3.6): velocity MPC "
        "(3.46-3.50) at 50 Hz + velocity IK (App. C) at 1 kHz",
        "duration_s": float(total),
        "requests": reqs,
        "summary": summary(reqs),
        "mpc_failures": int(fails[-1]) if fails.size else 0,
        "max_joint_velocity_ratio": float(qd_ratio.max()),
        "realtime_factor": float(log.realtime_factor),
        "config": {
            "mpc_period_s": cfg.mpc_period,
            "ik_period_s": cfg.ik.control_period,
            "mpc": {
                "horizon_steps": c.horizon_steps,
                "step_duration_s": c.step_duration,
                "v_max": [float(v) for v in np.asarray(c.v_max)],
                "a_max": [float(v) for v in np.asarray(c.a_max)],
                "limits_source": source("Table 4.2", s.mpc, "v_max", "a_max", "j_max"),
            },
            "joint_kp": cfg.joint_kp,
            "joint_kd": cfg.joint_kd,
        },
        "scenario": asdict(s),
        "poses": [X.tolist() for X in target_poses(s)],
    }
    if figures:
        plot_requests(
            out / "fig_3_velocity_cascade.png",
            log,
            requests,
            c.v_max,
            f"Chapter-3 cascade (§3.4): velocity MPC at {1 / cfg.mpc_period:g} Hz + IK at "
            f"{1 / cfg.ik.control_period:g} Hz, a target every {s.hold_s:g} s",
        )
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


# --------------------------------------------------------------------------- the protocol

run_experiment = plain_run(run_velocity_cascade)
experiment_diagram = cascade_diagram(cascade_config, velocity=True)


def simulated_seconds(s, duration) -> float:
    return span(s.duration_s, duration)
