"""The live session (``drake-lmpc run interactive``): the ch. 4–5 cascade with Meshcat
sliders for the target pose, R_q, R_q̇, a velocity scale and a human
(:mod:`drake_lmpc.interactive`), run for a while; what the sliders asked and what the
robot did is written as ``fig_interactive.png`` and ``metrics.json``."""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_lmpc.experiments.robot import OnRobot, on_robot

__all__ = ["InteractiveScenario", "build_session", "cascade_config", "run_session"]


@dataclass(frozen=True)
class InteractiveScenario(OnRobot):
    """The live session (:func:`drake_lmpc.interactive.run_interactive`): how long it runs and
    the MPC's re-planning period (10 ms keeps the loop near real time with the default
    sets: TwistCapacity, ReachableSet, HumanVelocityModulation); the robot
    (:class:`~drake_lmpc.experiments.robot.OnRobot`)."""

    duration_s: float = 120.0
    mpc_period_s: float = 0.01

    def __post_init__(self):
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be finite and > 0, got {self.duration_s!r}")
        if not (1e-3 <= self.mpc_period_s <= 0.1):
            raise ValueError(f"mpc_period_s must be in [0.001, 0.1] s, got {self.mpc_period_s!r}")


def cascade_config(s: InteractiveScenario):
    """The session's cascade: the twist capacity, the reachable set and a human (the
    sliders' Figs 5.3–5.4 and (3.52)), the MPC at ``mpc_period_s``."""
    from drake_lmpc.diagram import CascadeConfig
    from drake_lmpc.workspace import HumanVelocityModulation, ReachableSet, TwistCapacity

    return CascadeConfig(
        mpc_period=s.mpc_period_s,
        workspace_sources=(TwistCapacity(), ReachableSet(), HumanVelocityModulation()),
    )


def build_session(s: InteractiveScenario, meshcat):
    """The diagram a session runs (:func:`drake_lmpc.interactive.build_interactive`)."""
    from drake_lmpc import interactive

    cfg, realism = on_robot(cascade_config(s), s)
    return interactive.build_interactive(meshcat, cfg, realism)


def run_session(out, s: InteractiveScenario, *, duration=None, meshcat, realtime=None) -> dict:
    """Run the live session for ``duration`` s (default ``s.duration_s``) at ``realtime``
    × real time (default 1) on ``meshcat``; write ``fig_interactive.png`` and
    ``metrics.json`` into ``out`` and return the metrics."""
    from drake_lmpc import interactive
    from drake_lmpc.mpc import STATUS_FIELDS

    total = s.duration_s if duration is None else float(duration)
    rate = 1.0 if realtime is None else realtime
    cfg, realism = on_robot(cascade_config(s), s)
    print(
        f"interactive: {total:g} s at {rate:g}x real time; sliders at {meshcat.web_url()}",
        file=sys.stderr,
    )
    wall = time.perf_counter()
    history: list = []
    sim = interactive.run_interactive(
        meshcat, total, realtime=rate, config=cfg, history=history, realism=realism
    )
    wall = time.perf_counter() - wall
    _plot(Path(out, "fig_interactive.png"), np.array(history))
    diagram, ctx = sim.get_system(), sim.get_context()
    X = diagram.GetOutputPort("ee_pose").Eval(ctx)
    status = diagram.GetOutputPort("mpc_status").Eval(ctx)
    sliders = {n: float(meshcat.GetSliderValue(n)) for n in interactive.FACTOR_SLIDERS}
    metrics = {
        "experiment": "interactive",
        "thesis": "ch. 4-5 cascade with Meshcat sliders (R_q, R_qd of §5.4.6-5.4.7, the "
        "target pose, a human (3.52))",
        "duration_s": float(ctx.get_time()),
        "wall_time_s": wall,
        "realtime_factor": float(ctx.get_time() / wall) if wall > 0 else None,
        "target_realtime_rate": rate,
        "final_ee_position": [float(v) for v in X.translation()],
        "final_mpc_status": dict(zip(STATUS_FIELDS, (float(v) for v in status), strict=False)),
        "final_q": [float(v) for v in np.asarray(diagram.GetOutputPort("state").Eval(ctx))[:7]],
        "sliders": sliders,
    }
    Path(out, "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def _plot(path: Path, h) -> None:
    """Target and end-effector positions, speed and the factors over a live session."""
    from drake_lmpc.experiments.figures import figure

    fig, axes = figure(3, 1, (9, 7), sharex=True)
    ax = axes[:, 0]
    if len(h):
        t = h[:, 0]
        for i, axis in enumerate("xyz"):
            (line,) = ax[0].plot(t, h[:, 1 + i], lw=1.2, label=f"end effector {axis}")
            ax[0].plot(
                t, h[:, 4 + i], ls="--", lw=1.0, color=line.get_color(), label=f"target {axis}"
            )
        ax[1].plot(t, h[:, 7], color="k", lw=1.0)
        ax[2].plot(t, h[:, 8], label="R_q")
        ax[2].plot(t, h[:, 9], label="R_q̇")
    ax[0].set_ylabel("position [m]")
    ax[0].legend(fontsize=7, ncol=3)
    ax[1].set_ylabel("speed [m/s]")
    ax[2].set_ylabel("factor")
    ax[2].set_ylim(-0.05, 1.05)
    ax[2].legend(fontsize=8)
    ax[2].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle("Interactive session: the sliders' target and factors, and the robot")
    fig.savefig(path, dpi=90)


# --------------------------------------------------------------------------- the protocol


def run_experiment(out, s, duration, progress, meshcat, realtime, options) -> dict:
    """:func:`run_session` (paced by the session itself)."""
    return run_session(out, s, duration=duration, meshcat=meshcat, realtime=realtime)


def experiment_diagram(s, options):
    from drake_lmpc import viz

    return build_session(s, viz.make_meshcat())


def simulated_seconds(s, duration) -> float:
    return 0.0  # the session paces itself and draws no progress bar
