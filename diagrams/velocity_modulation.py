"""Thesis ch. 3, §3.4, Fig 3.9: velocity modulation by the distance to a human.

The Panda cycles through four preset poses (one every 4 s) while a human walks from 2 m
to inside d_m = 0.2 m of the end effector and back, twice; the MPC's twist box follows
(3.52) with d_m, d_M, V_m of (3.53) and V_M the MPC's own bounds. Default: the chapter-4
cascade (acceleration MPC + TSID at 1 kHz); ``--cascade ch3`` uses the velocity MPC at
50 Hz + IK.

    python diagrams/velocity_modulation.py [--duration S] [--cascade {ch4,ch3}] [--out DIR]

``drake-lmpc run velocity-modulation`` with the same arguments: this script is that command,
served from the one scenario registry (:data:`drake_lmpc.runner.SCENARIOS`).
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", "velocity-modulation", *sys.argv[1:]]))
