"""Thesis ch. 3, §3.4.2, Fig 3.7 (and the ch. 4 pose MPC): how close re-planning gets to
time-optimal.

Part A reproduces Fig 3.7: a 0.3 m motion along x re-planned at 50 Hz by the velocity
MPC (h = 15, T = 5 ms) and by the acceleration MPC (default and thesis presets), beside
ruckig's jerk-limited time-optimal trajectory under Table 4.2's linear limits. Part B
runs 6-DoF pose targets (0.3–0.5 m, 0.6–1 rad) re-planned every 10 ms against ruckig on
the tangent coordinates log(X0⁻¹ Xt).

    python diagrams/time_optimality.py [--out DIR]

``drake-lmpc study time-optimality`` with the same arguments: this script is that command.
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["study", "time-optimality", *sys.argv[1:]]))
