"""Thesis ch. 3, §3.4, Fig 3.9: velocity modulation by the distance to a human.

The Panda cycles through four preset poses (one every 4 s) while a human walks from 2 m
to inside d_m = 0.2 m of the end effector and back, twice; the MPC's twist box follows
(3.52) with d_m, d_M, V_m of (3.53) and V_M the MPC's own bounds. Default: the chapter-4
cascade (acceleration MPC + TSID at 1 kHz); ``--cascade ch3`` uses the velocity MPC at
50 Hz + IK.

    python diagrams/velocity_modulation.py [--duration S] [--cascade {ch4,ch3}] [--out DIR]

Same computation as ``drake-lmpc run velocity-modulation``; see
:mod:`drake_lmpc.scenarios.velocity_modulation`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_lmpc.experiments.progress import text_progress
from drake_lmpc.scenarios.velocity_modulation import (
    CASCADES,
    VelocityModulationScenario,
    run_velocity_modulation,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=Path("results/velocity_modulation"), help="output folder"
    )
    parser.add_argument("--duration", type=float, default=None, help="simulate only S seconds")
    parser.add_argument("--cascade", choices=CASCADES, default="ch4", help="which cascade")
    args = parser.parse_args()
    if args.duration is not None and not args.duration > 0:
        parser.error(f"--duration must be > 0, got {args.duration}")
    total = args.duration or VelocityModulationScenario().duration_s
    m = run_velocity_modulation(
        args.out, duration=args.duration, cascade=args.cascade, progress=text_progress(total)
    )
    r = m["max_twist_to_bound_ratio"]
    print(
        f"planned twist / bound: max {max(r['raw']):.3f} (raw), "
        f"{max(r['excluding_deceleration_transient']):.3f} (excluding transients); "
        f"speed inside d_m after braking "
        f"{m['max_speed_while_human_within_dm']['after_braking']} m/s; "
        f"planned limit violation {m['planned_limit_violation']:.2g}; targets reached "
        f"{m['targets_reached']}/{m['targets_requested']}"
    )
    print(
        f"realtime factor {m['realtime_factor']:.2f}; aims "
        f"{'met' if m['aims']['all_met'] else 'not all met'}; "
        f"Fig 3.9 in {(args.out / 'fig_3_9.png').resolve()}"
    )


if __name__ == "__main__":
    main()
