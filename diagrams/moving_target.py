"""Thesis ch. 4, §4.4, Fig 4.5: online re-planning at the control rate towards a brick.

The chapter-4 cascade (TangentSpaceMPC, h = 5, T = 150 ms, Table 4.2 → TSIDController,
Table 4.1 → the simulated Panda at 1 kHz) starts at home and reaches a static brick, a
slowly moving brick and a brick moved by an operator who holds the robot for 2 s.

    python diagrams/moving_target.py [--duration S] [--seed N] [--hold {force,grip}] [--out DIR]

Same computation as ``drake-lmpc run moving-target``; see
:mod:`drake_lmpc.scenarios.moving_target`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_lmpc.experiments.progress import text_progress
from drake_lmpc.scenarios.moving_target import MovingTargetScenario, run_moving_target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=Path("results/moving_target"), help="output folder"
    )
    parser.add_argument("--duration", type=float, default=None, help="simulate only S seconds")
    parser.add_argument("--seed", type=int, default=0, help="seed of the operator's path")
    parser.add_argument(
        "--hold", choices=("force", "grip"), default="force", help="the operator's hold model"
    )
    args = parser.parse_args()
    if args.duration is not None and not args.duration > 0:
        parser.error(f"--duration must be > 0, got {args.duration}")
    total = args.duration or MovingTargetScenario().duration_s
    metrics = run_moving_target(
        args.out,
        duration=args.duration,
        seed=args.seed,
        progress=text_progress(total),
        scenario=MovingTargetScenario(hold_model=args.hold),
    )
    for p in metrics["phases"]:
        tr = p.get("tracking_error_mm_outside_hold", p["tracking_error_mm"])
        print(
            f"{p['name']}: tracking max {tr['max']:.3g} mm, mean {tr['mean']:.3g} mm; final "
            f"target error {p['final_target_error_mm']:.3g} mm, "
            f"{p['final_target_error_rad']:.3g} rad; MPC failures {p['mpc_failures']}"
        )
    print(
        f"realtime factor {metrics['realtime_factor']:.2f}; aims "
        f"{'met' if metrics['aims']['all_met'] else 'not all met'}; "
        f"Fig 4.5 in {(args.out / 'fig_4_5.png').resolve()}"
    )


if __name__ == "__main__":
    main()
