"""Thesis §5.4.7, Fig 5.13: the ch. 4 cascade back and forth between two poses.

The Panda starts at home (pose A) and the target alternates B, A, B, A every 2 s, with B
0.3 m to the side and 0.1 m lower (``translation``) and also turned 0.6 rad about z
(``reorientation``); MPC h = 5, T = 100 ms, Table 5.3 limits; TSID, Table 4.1.

    python diagrams/back_and_forth.py [--duration S] [--config FILE] [--out DIR]

Both variants, each with its figure, metrics.json, diagram.svg and replay.html; a
configuration file with ``variants: [translation]`` runs one.

``drake-lmpc run back-and-forth`` with the same arguments: this script is that command,
served from the one scenario registry (:data:`drake_lmpc.runner.SCENARIOS`).
"""

import sys

from drake_lmpc.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", "back-and-forth", *sys.argv[1:]]))
