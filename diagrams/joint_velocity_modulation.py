"""Thesis §5.4.7, Figs 5.13–5.14: back and forth while R_q̇ steps 1 → 0.5 → 0.25 → 1.

    python diagrams/joint_velocity_modulation.py [--duration S] [--out DIR]

``drake-lmpc run joint-velocity-modulation`` with the same arguments: this script is that command,
served from the one scenario registry (:data:`drake_lmpc.runner.SCENARIOS`).
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", "joint-velocity-modulation", *sys.argv[1:]]))
