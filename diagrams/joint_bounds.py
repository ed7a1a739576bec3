"""Thesis §5.4.6, Figs 5.11–5.12: joint-bounds aware planning (reachable set, R_q = 0.6 → 1).

    python diagrams/joint_bounds.py [--duration S] [--out DIR]

Writes ``fig_5_11_motionless.png`` and ``fig_5_12_joint_bounds.png`` and ``metrics.json``;
see :mod:`drake_lmpc.scenarios.joint_bounds`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_lmpc.experiments.progress import text_progress
from drake_lmpc.scenarios.joint_bounds import JointBoundsScenario, run_joint_bounds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/joint_bounds"))
    parser.add_argument("--duration", type=float, default=None, help="simulate only S seconds")
    args = parser.parse_args()
    total = args.duration or JointBoundsScenario().duration_s
    m = run_joint_bounds(args.out, duration=args.duration, progress=text_progress(total))
    print(
        f"R_q = 0.6: worst excursion {m['worst_excursion_rad_Rq06']:.3g} rad, end error "
        f"{m['target_error_mm_end_Rq06']} mm; R_q = 1: end error {m['target_error_mm_end_Rq1']} mm"
    )
    for k, a in m["motionless"].items():
        print(
            f"{k}: closest approach {a['closest_approach_rad']:.3g} rad (joint "
            f"{a['closest_joint']}), plan lead {a['plan_lead_mm_end_mean']:.3g} mm"
        )
    print(f"figures in {args.out.resolve()}")


if __name__ == "__main__":
    main()
