"""Thesis ch. 2, §2.5: linear pose propagation in a horizon with ME2.

Reproduces Table 2.1 (errors and time per step of ME2 against the exact product of
exponentials), Fig 2.10 (errors along two Panda end effector motions with a 300 ms
horizon reset to ground truth) and Fig 2.11 (average error against horizon length);
s(t) is the trapezoidal time-optimal profile of Fig 2.9.

    python diagrams/me2_horizon.py [--out DIR] [--horizon-ms N]

Same computation as ``drake-lmpc study me2``; see :mod:`drake_lmpc.studies.me2`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_lmpc.studies.me2 import run_me2_study


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/me2"), help="output folder")
    parser.add_argument("--horizon-ms", type=int, default=300, help="horizon at Δt = 1 ms")
    args = parser.parse_args()
    if args.horizon_ms < 1:
        parser.error(f"--horizon-ms must be >= 1, got {args.horizon_ms}")
    metrics = run_me2_study(args.out, horizon_steps=args.horizon_ms, dt=1e-3)
    print((args.out / "table.md").read_text())
    print(f"study took {metrics['runtime_s']:.1f} s; files in {args.out.resolve()}")


if __name__ == "__main__":
    main()
