"""Thesis ch. 2, §2.5: linear pose propagation in a horizon with ME2.

Reproduces Table 2.1 (errors and time per step of ME2 against the exact product of
exponentials), Fig 2.10 (errors along two Panda end effector motions with a 300 ms
horizon reset to ground truth) and Fig 2.11 (average error against horizon length);
s(t) is the trapezoidal time-optimal profile of Fig 2.9.

    python diagrams/me2_horizon.py [--out DIR] [--horizon-ms N]

``drake-lmpc study me2`` with the same arguments: this script is that command.
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["study", "me2", *sys.argv[1:]]))
