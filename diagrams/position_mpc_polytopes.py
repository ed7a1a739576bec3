"""Thesis ch. 5, §5.3.5, Figs 5.5–5.7: one position-MPC horizon under zonotope and
polyhedral constraints.

A 4 s horizon (h = 100, T = 40 ms, P_T of 5.57, γ = 5T²/2) towards a target outside the
position box: Fig 5.5 zonotope (box) constraints from rest, Fig 5.6 with the initial
velocity (2, 1.3, 1) m/s, Fig 5.7 with a polyhedral velocity set.

    python diagrams/position_mpc_polytopes.py [--out DIR] [--seed N]

Same computation as ``drake-lmpc study position-mpc-polytopes``; see
:mod:`drake_lmpc.studies.position_polytopes`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_lmpc.studies.position_polytopes import run_position_polytopes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=Path("results/position_mpc_polytopes"), help="output folder"
    )
    parser.add_argument("--seed", type=int, default=3, help="seed of the Fig 5.7 polytope")
    args = parser.parse_args()
    metrics = run_position_polytopes(args.out, seed=args.seed)
    for s in metrics["scenarios"]:
        if s["status"] != "ok":
            print(f"Fig {s['figure']}: solve failed ({s['status']})")
            continue
        print(
            f"Fig {s['figure']} ({s['description']}): final position "
            f"{[round(x, 4) for x in s['final_position']]}, "
            f"{1e3 * s['distance_to_nearest_point_m']:.2g} mm from the closest feasible point"
        )
    print(f"study took {metrics['runtime_s']:.1f} s; files in {args.out.resolve()}")


if __name__ == "__main__":
    main()
