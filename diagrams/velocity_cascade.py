"""Thesis ch. 3, §3.4 (the architecture of Figs 3.5–3.6): velocity MPC + differential IK.

The ch. 3 cascade: the velocity MPC (3.46–3.50; 15 steps of 5 ms, Table 4.2 bounds)
re-planned at 50 Hz, the velocity-level IK QP (App. C) at 1 kHz, its integrated joint
command tracked by Drake's ``InverseDynamicsController`` on the torque-controlled Panda;
the target steps through three poses, one every 3 s.

    python diagrams/velocity_cascade.py [--duration S] [--config FILE] [--out DIR]

A configuration file sets the MPC period (``mpc_period_s``), the targets and the hold
time.

``drake-lmpc run velocity-cascade`` with the same arguments: this script is that command,
served from the one scenario registry (:data:`drake_lmpc.runner.SCENARIOS`).
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", "velocity-cascade", *sys.argv[1:]]))
