"""Thesis ch. 5, §5.3.5, Figs 5.5–5.7: one position-MPC horizon under zonotope and
polyhedral constraints.

A 4 s horizon (h = 100, T = 40 ms, P_T of 5.57, γ = 5T²/2) towards a target outside the
position box: Fig 5.5 zonotope (box) constraints from rest, Fig 5.6 with the initial
velocity (2, 1.3, 1) m/s, Fig 5.7 with a polyhedral velocity set.

    python diagrams/position_mpc_polytopes.py [--out DIR] [--seed N]

``drake-lmpc study position-mpc-polytopes`` with the same arguments: this script is that command.
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["study", "position-mpc-polytopes", *sys.argv[1:]]))
