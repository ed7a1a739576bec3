"""Thesis ch. 4, §4.4, Fig 4.5: online re-planning at the control rate towards a brick.

The chapter-4 cascade (TangentSpaceMPC, h = 5, T = 150 ms, Table 4.2 → TSIDController,
Table 4.1 → the simulated Panda at 1 kHz) starts at home and reaches a static brick, a
slowly moving brick and a brick moved by an operator who holds the robot for 2 s.

    python diagrams/moving_target.py [--duration S] [--seed N] [--hold {force,grip}] [--out DIR]

``drake-lmpc run moving-target`` with the same arguments: this script is that command,
served from the one scenario registry (:data:`drake_lmpc.runner.SCENARIOS`).
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", "moving-target", *sys.argv[1:]]))
