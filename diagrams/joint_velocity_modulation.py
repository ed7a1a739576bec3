"""Thesis §5.4.7, Figs 5.13–5.14: back and forth while R_q̇ steps 1 → 0.5 → 0.25 → 1.

    python diagrams/joint_velocity_modulation.py [--duration S] [--out DIR]

Writes ``fig_5_13_translation.png``, ``fig_5_14_reorientation.png``,
``fig_5_16_moving_target.png`` and ``metrics.json``;
see :mod:`drake_lmpc.scenarios.joint_velocity_modulation`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_lmpc.experiments.progress import text_progress
from drake_lmpc.scenarios.joint_velocity_modulation import (
    JointVelocityModulationScenario,
    run_joint_velocity_modulation,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/joint_velocity_modulation"))
    parser.add_argument("--duration", type=float, default=None, help="simulate only S seconds")
    args = parser.parse_args()
    s = JointVelocityModulationScenario()
    total = (args.duration or s.duration_s) * len(s.variants)
    m = run_joint_velocity_modulation(
        args.out, duration=args.duration, progress=text_progress(total)
    )
    for v, d in m["variants"].items():
        for seg in d["segments"]:
            print(
                f"{v} R_qd={seg['R_qd']:g}: non-kernel peak "
                f"{seg['peak_nonkernel_normalized_velocity']:.3f} (after transient "
                f"{seg['peak_nonkernel_normalized_velocity_after_transient']:.3f}), raw peak "
                f"{seg['peak_normalized_velocity']:.3f}"
            )
    print(f"figures in {args.out.resolve()}")


if __name__ == "__main__":
    main()
