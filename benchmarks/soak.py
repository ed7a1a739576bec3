"""Soak: the default ch. 4 cascade for many simulated minutes, the target jumping to a seeded
random pose every few seconds, recorded in bounded-memory mode (a row every 0.1 s, no
horizons kept): prints the run's extremes (joint velocity and torque against their
limits, torque rate, non-finite steps), the targets reached and the process's RSS at the
start, after the first minute and at the end, and writes them as JSON with --json.

    python benchmarks/soak.py --minutes 10 --seed 0
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def rss_mb() -> float:
    """The process's resident set size (MB), from /proc."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def targets(seed: int, count: int):
    """``count`` seeded end-effector poses in front of the Panda, gripper down."""
    from pydrake.math import RigidTransform, RollPitchYaw

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        p = rng.uniform([0.3, -0.3, 0.2], [0.6, 0.3, 0.6])
        rpy = RollPitchYaw(np.pi + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3),
                           rng.uniform(-0.6, 0.6))  # fmt: skip
        out.append(RigidTransform(rpy, p))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="simulated minutes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--period", type=float, default=2.0, help="seconds between jumps")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    if not (args.minutes > 0 and args.period > 0):
        parser.error("--minutes and --period must be > 0")

    from drake_lmpc.diagram import build_cascade
    from drake_lmpc.runs import simulate

    duration = 60.0 * args.minutes
    poses = targets(args.seed, int(duration / args.period) + 1)
    diagram = build_cascade()
    rss = {"start_mb": rss_mb()}

    def target(t):
        return poses[min(int(t / args.period), len(poses) - 1)]

    def progress(t):
        if "after_1_min_mb" not in rss and t >= min(60.0, duration):
            rss["after_1_min_mb"] = rss_mb()

    wall = time.perf_counter()
    log = simulate(diagram, duration, target, record_period=0.1, horizons="none",
                   progress=progress)  # fmt: skip
    wall = time.perf_counter() - wall
    rss["end_mb"] = rss_mb()
    # each target's final error, just before the next jump (1 row per 0.1 s)
    lin, ang = log.target_error()
    last = [i for i in range(1, len(log.t)) if int(log.t[i] / args.period) != int(
        log.t[i - 1] / args.period)]  # fmt: skip
    reached = [bool(lin[i - 1] < 1e-3 and ang[i - 1] < 1e-2) for i in last]
    s = log.summary
    result = {
        "simulated_s": duration,
        "wall_s": wall,
        "seed": args.seed,
        "targets": len(last),
        "targets_reached_within_1mm": int(sum(reached)),
        "rows_kept": len(log.t),
        "horizons_kept": len(log.horizons),
        "summary": s.as_dict(),
        "rss": rss,
        "rss_growth_after_1_min_mb": rss["end_mb"] - rss.get("after_1_min_mb", rss["start_mb"]),
    }
    print(f"soak: {duration:g} s simulated in {wall:.0f} s wall, seed {args.seed}")
    print(f"  steps {s.steps}, non-finite {s.nonfinite_steps}; max |qd|/qd_max "
          f"{s.max_qd_ratio:.3f}, max |tau|/tau_max {s.max_tau_ratio:.3f}, max torque rate "
          f"{s.max_tau_rate:.0f} N·m/s")  # fmt: skip
    print(f"  targets reached to 1 mm / 0.01 rad before the next jump: {sum(reached)} of "
          f"{len(last)}")  # fmt: skip
    print(f"  RSS {rss['start_mb']:.0f} MB at start, {rss.get('after_1_min_mb', float('nan')):.0f}"
          f" MB after 1 min, {rss['end_mb']:.0f} MB at the end; {len(log.t)} rows kept")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
