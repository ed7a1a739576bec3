"""Thesis ch. 3, §3.4 (the architecture of Figs 3.5–3.6): velocity MPC + differential IK.

The ch. 3 cascade: the velocity MPC (3.46–3.50; 15 steps of 5 ms, Table 4.2 bounds)
re-planned at 50 Hz, the velocity-level IK QP (App. C) at 1 kHz, its integrated joint
command tracked by Drake's ``InverseDynamicsController`` on the torque-controlled Panda;
the target steps through three poses, one every 3 s.

    python diagrams/velocity_cascade.py [--mpc-period S] [--out DIR]

Prints per target the reach time, the final error and the peak twist over its bound and
writes the figure; ``drake-lmpc run velocity-cascade`` adds metrics.json, diagram.svg and
replay.html (:mod:`drake_lmpc.scenarios.velocity_cascade`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pydrake.math import RigidTransform

from drake_lmpc.diagram import build_velocity_cascade
from drake_lmpc.runs import simulate
from drake_lmpc.scenarios.target_sequence import plot_requests, request_metrics
from drake_lmpc.scenarios.velocity_cascade import (
    VelocityCascadeScenario,
    cascade_config,
    target_poses,
)


def _s(t) -> str:
    return "never" if t is None else f"{t:.3g} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mpc-period", type=float, default=0.02, help="MPC period, s")
    parser.add_argument("--out", type=Path, default=Path("results/velocity_cascade"))
    args = parser.parse_args()
    s = VelocityCascadeScenario(mpc_period_s=args.mpc_period)
    config = cascade_config(s)
    diagram = build_velocity_cascade(config)  # TangentSpaceMPC -> DiffIKController -> Panda
    targets = [RigidTransform(X) for X in target_poses(s)]
    log = simulate(diagram, s.duration_s, lambda t: targets[min(int(t / s.hold_s), 2)])
    requests = s.requests()
    for r in request_metrics(log, requests, config.mpc.v_max, s.reach_tol_m, s.reach_tol_rad):
        print(
            f"target {r['target']}: reached after {_s(r['reach_time_s'])}, final error "
            f"{r['final_error_mm']:.3g} mm / {r['final_error_rad']:.3g} rad, peak |v|/v_max "
            f"{max(r['peak_twist_ratio']):.3f} (planned {max(r['peak_planned_twist_ratio']):.3f})"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "fig_3_velocity_cascade.png"
    plot_requests(path, log, requests, config.mpc.v_max, "Chapter-3 cascade (§3.4)")
    print(f"realtime factor {log.realtime_factor:.2f}; figure {path.resolve()}")


if __name__ == "__main__":
    main()
