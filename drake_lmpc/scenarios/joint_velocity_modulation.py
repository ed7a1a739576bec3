"""Joint-velocity modulation of the task-space plan (thesis §5.4.7, Figs 5.13–5.16; (5.86)–(5.88),
(5.91)–(5.92)).

The chapter-4 cascade with ``TwistCapacity`` (P_{v|Q̇'}, (5.91)) and ``AccelerationCapacity``
as workspace sources — and, unless ``nonkernel_limit=False``, ``NonKernelTwistLimit``, the
twists whose non-kernel joint velocity J⁺v (5.87) keeps within R_q̇ — moves back and forth
between two poses (every ``hold_s`` seconds) while
the velocity factor R_q̇ (5.92), written to the cascade's ``R_qd`` input, steps through
``factors`` (1 → 0.5 → 0.25 → 1 by default), each for ``segment_s`` seconds. Three variants:
``translation`` (the poses differ by ``displacement``, Fig 5.13), ``reorientation`` (the
second pose is also turned by ``rotation``, Fig 5.14) and ``moving-target`` (the target
follows a smooth closed path — an ellipse of semi-axes ``path_radii`` around home at
``path_period_s`` per lap, turning back and forth by ``path_yaw`` about the vertical —
standing in for the piece an operator moves in the interactive experiment, Figs 5.10,
5.16).

The MPC uses the Cartesian limits of Table 5.3 (as the thesis's ch. 5 experiments, §5.4.1)
rather than Table 4.2's 0.2 m/s, which would cap the joint velocities far below any R_q̇ of
interest; horizon h = 5 of T = 100 ms (Table 5.2). Unlike the thesis's tracker, which kept
the full joint limits (§5.4.7), the TSID receives R_q̇ too (its joint-velocity bound
(4.19) becomes R_q̇ q̇_M), so the joints themselves never exceed the modulated limit;
``modulate_tracker=False`` is the thesis's setup (``CascadeConfig.modulate_tracker``),
in which the null-space motion the task-space sets cannot see is free to.

Why the non-kernel velocity (5.88) can still read above R_q̇ with P_{v|Q̇'} alone: that set
holds the twists some q̇ in the box produces, while (5.88) measures J⁺v, the least-squares
(least 2-norm) joint velocity of the twist, which can leave the box joint by joint while a
kernel motion keeps the actual q̇ inside. ``NonKernelTwistLimit`` bounds J⁺v itself.

Metrics per variant and segment: the peak normalised joint velocity (5.86) and the peak
non-kernel normalised joint velocity (5.88) (q̇ − q̇_ker with q̇_ker = (I − J⁺J) q̇ (5.87), J the
body Jacobian at each recorded q), also excluding the first ``transient_s`` after a step
down of R_q̇ (when the robot must first brake), MPC failures.

Figure per variant: ``fig_5_13_translation.png`` / ``fig_5_14_reorientation.png``: normalised
and non-kernel normalised joint velocities with R_q̇, target position/orientation error.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from drake_lmpc.experiments.figures import figure, label_target_errors
from drake_lmpc.experiments.metrics import mpc_failures
from drake_lmpc.experiments.protocol import cascade_diagram, plain_run, span
from drake_lmpc.experiments.robot import OnRobot, on_robot, source
from drake_lmpc.presets import chapter5_mpc
from drake_lmpc.runs import prepare_run
from drake_lmpc.scenarios.back_and_forth import poses
from drake_lmpc.scenarios.joint_bounds import factor_driver

__all__ = [
    "cascade_config",
    "AIM_MARGIN",
    "VARIANTS",
    "JointVelocityModulationScenario",
    "run_joint_velocity_modulation",
    "run_variant",
    "segment_metrics",
]

VARIANTS = ("translation", "reorientation", "moving-target")
AIM_MARGIN = 0.1  # the non-kernel peak may exceed R_q̇ by this much


@dataclass(frozen=True)
class JointVelocityModulationScenario(OnRobot):
    factors: tuple = (1.0, 0.5, 0.25, 1.0)
    segment_s: float = 3.0
    hold_s: float = 1.5
    displacement: tuple = (0.0, 0.3, -0.1)  # m, world
    rotation: tuple = (0.0, 0.0, 0.6)  # rad, world rotation vector (reorientation only)
    transient_s: float = 0.3
    variants: tuple = VARIANTS
    nonkernel_limit: bool = True
    modulate_tracker: bool = True
    path_radii: tuple = (0.2, 0.12)  # m: world y and z semi-axes (moving-target only)
    path_period_s: float = 2.0
    path_yaw: float = 0.6  # rad: amplitude of the target's turn about world z

    def __post_init__(self):
        if not (math.isfinite(self.path_period_s) and self.path_period_s > 0):
            raise ValueError(f"path_period_s must be finite and > 0, got {self.path_period_s!r}")
        if len(self.path_radii) != 2 or not all(0 <= r <= 0.3 for r in self.path_radii):
            raise ValueError(
                f"path_radii must be two values in [0, 0.3] m, got {self.path_radii!r}"
            )
        if not (math.isfinite(self.path_yaw) and abs(self.path_yaw) <= math.pi / 2):
            raise ValueError(f"path_yaw must be in [-pi/2, pi/2] rad, got {self.path_yaw!r}")
        for name in ("segment_s", "hold_s", "transient_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not self.factors or not all(0.0 <= f <= 1.0 for f in self.factors):
            raise ValueError(f"factors must be in [0, 1], got {self.factors!r}")
        for v in self.variants:
            if v not in VARIANTS:
                raise ValueError(f"variants must be among {VARIANTS}, got {v!r}")
        for name in ("nonkernel_limit", "modulate_tracker"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not self.variants:
            raise ValueError(f"variants must name at least one of {VARIANTS}")
        if not self.segment_s > 0:
            raise ValueError(f"segment_s must be > 0, got {self.segment_s!r}")
        for name in ("displacement", "rotation"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"{name} must be a finite 3-vector, got {getattr(self, name)!r}")

    @property
    def duration_s(self) -> float:
        return self.segment_s * len(self.factors)

    def factor(self, t: float) -> float:
        return float(self.factors[min(int(t / self.segment_s), len(self.factors) - 1)])


def _moving_target(s: JointVelocityModulationScenario, X_home: np.ndarray):
    """t ↦ the moving target's pose: the ellipse starts at home with zero speed (the
    phase ramps in over the first lap) so the first request is not a jump."""
    from drake_lmpc import lie

    ry, rz = s.path_radii
    w = 2.0 * math.pi / s.path_period_s

    def pose(t: float) -> np.ndarray:
        # phase φ(t) with φ̇ ramping 0 → ω over one lap (smooth start)
        T = s.path_period_s
        phi = w * (t * t / (2 * T) if t < T else t - T / 2)
        X = X_home.copy()
        X[:3, 3] += [0.0, ry * math.sin(phi), rz * (1.0 - math.cos(phi))]
        X[:3, :3] = lie.so3_exp(np.array([0.0, 0.0, s.path_yaw * math.sin(phi)])) @ X[:3, :3]
        return X

    return pose


def cascade_config(s: JointVelocityModulationScenario, mpc=None):
    """Every variant's cascade: Table 5.3's MPC (or ``mpc``) with the twist and
    acceleration capacities, the non-kernel twist limit if the scenario has it, and the
    factors on the tracker's limits unless ``modulate_tracker`` is False."""
    from drake_lmpc.diagram import CascadeConfig
    from drake_lmpc.workspace import AccelerationCapacity, NonKernelTwistLimit, TwistCapacity

    sources = (TwistCapacity(), AccelerationCapacity())
    if s.nonkernel_limit:
        sources += (NonKernelTwistLimit(),)
    return CascadeConfig(mpc=mpc if mpc is not None else chapter5_mpc(), workspace_sources=sources,
                         modulate_tracker=s.modulate_tracker)  # fmt: skip


def run_variant(
    s: JointVelocityModulationScenario,
    variant: str,
    duration: float,
    progress=None,
    mpc=None,
    meshcat=None,
):
    """Simulate one variant for ``duration`` s; return ``(log, R_qd(t), config)``."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator

    from drake_lmpc.diagram import build_cascade
    from drake_lmpc.runs import simulate

    A, B = (RigidTransform(X) for X in poses(s, variant))
    cfg, realism = on_robot(cascade_config(s, mpc), s)
    diagram = build_cascade(cfg, meshcat=meshcat, realism=realism)
    sim = Simulator(diagram)

    if variant == "moving-target":
        path = _moving_target(s, A.GetAsMatrix4())

        def target(t):
            return RigidTransform(path(t))

    else:

        def target(t):
            return B if int(t / s.hold_s) % 2 == 0 else A

    driver = factor_driver(
        diagram, sim.get_mutable_context(), target, lambda t: {"R_qd": s.factor(t)}
    )
    log = simulate(diagram, duration, driver, simulator=sim, progress=progress)
    return log, s.factor, cfg


def _velocities(log):
    from drake_lmpc.robot import PandaDynamics
    from drake_lmpc.workspace.reachable import (
        nonkernel_normalized_joint_velocity,
        normalized_joint_velocity,
    )

    dyn = PandaDynamics()
    J = np.array([dyn.ee_pose_and_jacobian(q)[1] for q in log.q])
    return normalized_joint_velocity(log.qd), nonkernel_normalized_joint_velocity(log.qd, J)


def segment_metrics(log, s: JointVelocityModulationScenario) -> list[dict]:
    """Per R_q̇ segment that the run reached: peaks of (5.86) and (5.88), also after the
    braking transient that follows a step down."""
    from drake_lmpc.mpc import STATUS_FIELDS

    norm, nonker = _velocities(log)
    fails = log.mpc_status[:, STATUS_FIELDS.index("total_failures")]
    out = []
    for i, R in enumerate(s.factors):
        a, b = i * s.segment_s, (i + 1) * s.segment_s
        m = (log.t >= a) & (log.t < b)
        if not m.any():
            break
        step_down = i > 0 and R < s.factors[i - 1]
        after = m & (log.t >= a + (s.transient_s if step_down else 0.0))
        idx = np.flatnonzero(m)
        peak_after = float(nonker[after].max()) if after.any() else None
        out.append(
            {
                "R_qd": float(R),
                "start_s": float(a),
                "end_s": float(min(b, log.t[-1])),
                "peak_nonkernel_normalized_velocity": float(nonker[m].max()),
                "peak_normalized_velocity": float(norm[m].max()),
                "step_down": bool(step_down),
                "peak_nonkernel_normalized_velocity_after_transient": peak_after,
                "peak_normalized_velocity_after_transient": float(norm[after].max())
                if after.any()
                else None,
                "within_aim": None if peak_after is None else bool(peak_after <= R + AIM_MARGIN),
                "within_aim_including_transient": bool(nonker[m].max() <= R + AIM_MARGIN),
                "mpc_failures": int(fails[idx[-1]] - (fails[idx[0] - 1] if idx[0] > 0 else 0)),
            }
        )
    return out


def run_joint_velocity_modulation(
    out_dir,
    *,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    scenario: JointVelocityModulationScenario | None = None,
    meshcat=None,
    figures: bool = True,
) -> dict:
    """Run each variant, write ``metrics.json`` and one figure per variant to ``out_dir``;
    return the metrics. ``duration`` shortens each variant; ``progress`` gets the
    simulated time summed over the variants; ``meshcat`` draws the first variant."""
    started = time.perf_counter()
    s = scenario if scenario is not None else JointVelocityModulationScenario()
    out, total = prepare_run(out_dir, duration, s.duration_s)
    metrics = {
        "experiment": "joint-velocity-modulation",
        "thesis": "section 5.4.7, Figs 5.13-5.16, (5.86)-(5.88), (5.91)-(5.92)",
        "duration_s": float(total),
        "aim": f"non-kernel peak <= R_qd + {AIM_MARGIN} per segment (after the transient)",
        "variants": {},
        "scenario": asdict(s),
    }
    names = {
        "translation": "fig_5_13_translation.png",
        "reorientation": "fig_5_14_reorientation.png",
        "moving-target": "fig_5_16_moving_target.png",
    }
    for k, variant in enumerate(s.variants):
        prog = None if progress is None else (lambda t, k=k: progress(k * total + t))
        log, R_qd, cfg = run_variant(s, variant, total, prog, meshcat=meshcat if k == 0 else None)
        segs = segment_metrics(log, s)
        el, ea = log.target_error()
        metrics["variants"][variant] = {
            "segments": segs,
            "mpc_failures": mpc_failures(log),
            "realtime_factor": float(log.realtime_factor),
            "target_error_mm_end": float(1e3 * el[-1]),
            "target_error_rad_end": float(ea[-1]),
            "all_within_aim": all(x["within_aim"] is not False for x in segs),
        }
        if figures:
            _plot(out / names[variant], log, s, variant)
    metrics["segments"] = metrics["variants"][s.variants[0]]["segments"]
    c = cfg.mpc
    metrics["config"] = {
        "mpc": {
            "horizon_steps": c.horizon_steps,
            "step_duration_s": c.step_duration,
            "v_max": [float(v) for v in c.v_max],
            "a_max": [float(v) for v in c.a_max],
            "j_max": [float(v) for v in c.j_max],
            "limits_source": source("Table 5.3", s.mpc, "v_max", "a_max", "j_max"),
        },
        "workspace_sources": [type(x).__name__ for x in cfg.workspace_sources],
        "tsid_joint_velocity_limits": "R_qd times Table 5.4 (the TSID receives R_qd)",
    }
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def _plot(path: Path, log, s: JointVelocityModulationScenario, variant: str) -> None:
    t = log.t
    norm, nonker = _velocities(log)
    R = np.array([s.factor(x) for x in t])
    el, ea = log.target_error()
    fig, ax = figure(4, 1, (10, 11), sharex=True)
    for j in range(7):
        ax[0, 0].plot(t, norm[:, j], lw=0.9, label=f"joint {j + 1}")
        ax[1, 0].plot(t, nonker[:, j], lw=0.9, label=f"joint {j + 1}")
    for a in ax[:2, 0]:
        a.plot(t, R, color="k", lw=1.6, label="R_q̇")
        a.fill_between(t, 0, R, color="0.85", alpha=0.5, lw=0)
    ax[0, 0].set_ylabel("|q̇|/q̇_M (5.86)")
    ax[1, 0].set_ylabel("non-kernel (5.88)")
    ax[0, 0].set_title("(a) normalised joint velocities", fontsize=10, loc="left")
    ax[1, 0].set_title("(b) non-kernel normalised joint velocities", fontsize=10, loc="left")
    ax[2, 0].plot(t, 1e3 * el, color="k", lw=0.9)
    ax[3, 0].plot(t, ea, color="k", lw=0.9)
    label_target_errors(ax[2, 0], ax[3, 0])
    for a in ax[:, 0]:
        a.grid(alpha=0.3)
        for i in range(1, len(s.factors)):
            if i * s.segment_s < t[-1]:
                a.axvline(i * s.segment_s, color="k", ls="--", lw=0.8)
    ax[0, 0].legend(fontsize=7, ncol=4, loc="upper right")
    what, fig_no = {
        "translation": ("back and forth (translation)", "5.13"),
        "reorientation": ("back and forth (reorientation)", "5.14"),
        "moving-target": ("tracking a moving target", "5.16"),
    }[variant]
    fig.suptitle(f"Joint-velocity modulation, {what}, §5.4.7 (Fig {fig_no})")
    fig.savefig(path, dpi=90)


# --------------------------------------------------------------------------- the protocol

run_experiment = plain_run(run_joint_velocity_modulation)
experiment_diagram = cascade_diagram(cascade_config)


def simulated_seconds(s, duration) -> float:
    return span(s.duration_s, duration) * len(s.variants)
