"""Thesis §5.4.7, Fig 5.13: the ch. 4 cascade back and forth between two poses.

The Panda starts at home (pose A) and the target alternates B, A, B, A every 2 s, with B
0.3 m to the side and 0.1 m lower (``translation``) and also turned 0.6 rad about z
(``reorientation``); MPC h = 5, T = 100 ms, Table 5.3 limits; TSID, Table 4.1.

    python diagrams/back_and_forth.py [--variant {translation,reorientation}] [--out DIR]

Prints per request the reach time, the final error and the peak twist over its bound and
writes the figure; ``drake-lmpc run back-and-forth`` runs both variants with
metrics.json, diagram.svg and replay.html (:mod:`drake_lmpc.scenarios.back_and_forth`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pydrake.math import RigidTransform

from drake_lmpc.diagram import build_cascade
from drake_lmpc.runs import simulate
from drake_lmpc.scenarios.back_and_forth import BackAndForthScenario, cascade_config, poses
from drake_lmpc.scenarios.target_sequence import plot_requests, request_metrics


def _s(t) -> str:
    return "never" if t is None else f"{t:.3g} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--variant", choices=("translation", "reorientation"), default="translation"
    )
    parser.add_argument("--out", type=Path, default=Path("results/back_and_forth"))
    args = parser.parse_args()
    s = BackAndForthScenario(variants=(args.variant,))
    config = cascade_config(s)
    diagram = build_cascade(config)  # TangentSpaceMPC -> TSIDController -> Panda
    A, B = (RigidTransform(X) for X in poses(s, args.variant))
    log = simulate(diagram, s.duration_s, lambda t: B if int(t / s.hold_s) % 2 == 0 else A)
    requests = s.requests(args.variant)
    for r in request_metrics(log, requests, config.mpc.v_max, s.reach_tol_m, s.reach_tol_rad):
        print(
            f"to {r['target']} at {r['requested_at_s']:g} s: reached after "
            f"{_s(r['reach_time_s'])}, "
            f"final error {r['final_error_mm']:.3g} mm / {r['final_error_rad']:.3g} rad, "
            f"peak |v|/v_max {max(r['peak_twist_ratio']):.3f}"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"fig_5_13_back_and_forth_{args.variant}.png"
    plot_requests(
        path, log, requests, config.mpc.v_max, f"Back and forth ({args.variant}), Fig 5.13"
    )
    print(f"realtime factor {log.realtime_factor:.2f}; figure {path.resolve()}")


if __name__ == "__main__":
    main()
