"""Thesis ch. 3, §3.4.2, Fig 3.7 (and the ch. 4 pose MPC): how close re-planning gets to
time-optimal.

Part A reproduces Fig 3.7: a 0.3 m motion along x re-planned at 50 Hz by the velocity
MPC (h = 15, T = 5 ms) and by the acceleration MPC (default and thesis presets), beside
ruckig's jerk-limited time-optimal trajectory under Table 4.2's linear limits. Part B
runs 6-DoF pose targets (0.3–0.5 m, 0.6–1 rad) re-planned every 10 ms against ruckig on
the tangent coordinates log(X0⁻¹ Xt).

    python diagrams/time_optimality.py [--out DIR]

Same computation as ``drake-lmpc study time-optimality``; see
:mod:`drake_lmpc.studies.time_optimality`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_lmpc.studies.time_optimality import run_time_optimality


def _ratio(r) -> str:
    return "not settled" if r is None else f"{r:.3f}x"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=Path("results/time_optimality"), help="output folder"
    )
    args = parser.parse_args()
    metrics = run_time_optimality(args.out)
    a = metrics["fig_3_7"]
    print(f"Fig 3.7: ruckig {a['ruckig']['duration_s']:.3f} s")
    for name, r in a["runs"].items():
        print(f"  {name}: settle {r['settle_time_s']} s, {_ratio(r['ratio_to_ruckig'])} ruckig")
    for e in metrics["pose_targets"]["targets"]:
        ratios = ", ".join(f"{n} {_ratio(r['ratio_to_ruckig'])}" for n, r in e["runs"].items())
        print(f"{e['name']}: ruckig {e['ruckig']['duration_s']:.3f} s; {ratios}")
    print(f"study took {metrics['runtime_s']:.1f} s; files in {args.out.resolve()}")


if __name__ == "__main__":
    main()
