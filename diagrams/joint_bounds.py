"""Thesis §5.4.6, Figs 5.11–5.12: joint-bounds aware planning (reachable set, R_q = 0.6 → 1).

    python diagrams/joint_bounds.py [--duration S] [--out DIR]

``drake-lmpc run joint-bounds`` with the same arguments: this script is that command,
served from the one scenario registry (:data:`drake_lmpc.runner.SCENARIOS`).
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", "joint-bounds", *sys.argv[1:]]))
