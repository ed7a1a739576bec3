"""Real-time figures of a controller on the LCM station against the simulated Panda driver,
both in this process on a memq:// bus, paced by the wall clock at 1 kHz: per control
cycle, the latency from a status message's arrival to the publication of its command
(median, p99, p99.9, max), deadline misses, the driver's command success rate and
reflexes, and what recording costs per tick. The default ch. 4 cascade and the ch. 5
cascade with every set active, one after the other, each after an unpaced warm-up.

    python benchmarks/realtime.py --duration 60

Aims (issue: the path to the real robot): success rate >= 0.999, latency median <= 0.4 ms,
p99 <= 0.8 ms, p99.9 <= 1 ms, no reflex in 60 s, for the default cascade.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np


def targets(seed: int, count: int):
    from pydrake.math import RigidTransform, RollPitchYaw

    rng = np.random.default_rng(seed)
    return [
        RigidTransform(
            RollPitchYaw(np.pi + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3),
                         rng.uniform(-0.6, 0.6)),  # fmt: skip
            rng.uniform([0.3, -0.3, 0.2], [0.6, 0.3, 0.6]),
        )
        for _ in range(count)
    ]


def configs():
    from closed_loop import chapter5_sources  # the closed-loop benchmark's ch. 5 sets

    from drake_lmpc.diagram import CascadeConfig

    return {"default ch. 4": CascadeConfig(),
            "ch. 5, every set": CascadeConfig(workspace_sources=chapter5_sources())}  # fmt: skip


def run(config, duration: float, paced: bool, record_period: float, seed: int):
    from drake_lmpc.diagram import StationOptions, build_run
    from drake_lmpc.runs import simulate

    st = StationOptions(kind="lcm", driver_sim=True, paced=paced)
    diagram, bridge = build_run(config, st)
    poses = targets(seed, int(duration / 2.0) + 2)
    humans = np.array([2.0, 0.0, 0.5])  # nobody within d_M: the bound is V_M
    log = simulate(
        diagram,
        duration,
        lambda t: poses[int(t / 2.0)],
        humans=humans if diagram.HasInputPort("human_positions") else None,
        bridge=bridge,
        record_period=record_period,
        horizons="none",
    )
    return log


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per cascade")
    parser.add_argument("--record-period", type=float, default=0.01,
                        help="seconds between recorded rows (default 0.01)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only-default", action="store_true")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    shared = bool(sysconfig.get_config_var("Py_ENABLE_SHARED"))
    print(f"{platform.python_implementation()} {platform.python_version()} "
          f"({'shared' if shared else 'static'} libpython), {sys.executable}")  # fmt: skip
    results = {}
    for name, config in configs().items():
        if args.only_default and name != "default ch. 4":
            continue
        run(config, 1.0, paced=False, record_period=args.record_period, seed=args.seed)
        started = time.perf_counter()
        log = run(config, args.duration, True, args.record_period, args.seed)
        wall = time.perf_counter() - started
        r = log.realtime
        lat = r["latency_ms"]
        steps = max(log.summary.steps, 1)
        record_us = 1e6 * log.summary.record_s / steps
        results[name] = {**{k: v for k, v in r.items() if k != "driver"},
                         "record_us_per_step": record_us, "wall_s": wall,
                         "max_qd_ratio": log.summary.max_qd_ratio}  # fmt: skip
        print(
            f"{name}: {args.duration:g} s in {wall:.1f} s wall; latency ms median "
            f"{lat['median']:.3f}, p99 {lat['p99']:.3f}, p99.9 {lat['p999']:.3f}, max "
            f"{lat['max']:.3f}; deadline misses {r['deadline_misses']}, command success rate "
            f"{r['command_success_rate']:.5f}, reflexes {r['reflexes']}; recording "
            f"{record_us:.1f} µs per tick; max |qd|/qd_max {log.summary.max_qd_ratio:.4f}"
        )
    print("Aims (default ch. 4): success rate >= 0.999, latency median <= 0.4 ms, "
          "p99 <= 0.8 ms, p99.9 <= 1 ms, no reflex")  # fmt: skip
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
