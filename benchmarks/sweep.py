"""Wall time of one sweep on 1 and K local workers and on a local Ray instance.

    python benchmarks/sweep.py [--runs-seconds S] [--workers K] [--repeats N] [--no-ray]
                               [--json FILE]

The sweep is 8 runs of moving-target on the lab robot, ``--runs-seconds`` simulated
seconds each (default 1): ``mpc.horizon_steps`` 3, 5 × ``tsid.gains.kp`` 100, 150 × 2 seeds.
Each repeat runs it, into a fresh folder, on 1 local worker, on ``--workers`` local workers
(default: one a core) and on a local Ray instance of as many CPUs (started and stopped
inside the timing, as ``drake-lmpc sweep --ray`` does), the three interleaved; the medians
and the spread over the repeats are printed, with the ratio K workers / 1 worker and what
Ray adds over the local engine. The sweep issue's aims on the 2-core machine: ratio <= 0.6,
Ray's addition <= 15 s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from drake_lmpc.sweep import LocalEngine, RayEngine, SweepPlan, default_jobs, parse_axis, sweep


def plan(seconds: float) -> SweepPlan:
    axes = (parse_axis("mpc.horizon_steps=3,5"), parse_axis("tsid.gains.kp=100,150"))
    return SweepPlan("moving-target", axes, seeds=2, base={"realism": "lab"}, duration=seconds)


def timed(p: SweepPlan, engine) -> dict:
    with tempfile.TemporaryDirectory(prefix="sweep-bench-") as d:
        started = time.perf_counter()
        r = sweep(p, Path(d) / "out", engine)
        wall = time.perf_counter() - started
    failed = sum(x["status"] != "ok" for x in r["records"])
    run_s = [x["wall_s"] for x in r["records"] if x["wall_s"] is not None]
    return {"wall_s": wall, "failed": failed, "run_wall_median_s": statistics.median(run_s),
            "startup_s": getattr(engine, "startup_s", None)}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs-seconds", type=float, default=1.0)
    ap.add_argument("--workers", type=int, default=default_jobs())
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-ray", action="store_true", help="leave the Ray engine out")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    p = plan(args.runs_seconds)
    engines = {"local x1": lambda: LocalEngine(1),
               f"local x{args.workers}": lambda: LocalEngine(args.workers)}  # fmt: skip
    if not args.no_ray:
        engines[f"ray x{args.workers}"] = lambda: RayEngine(workers=args.workers)
    results: dict = {name: [] for name in engines}
    for k in range(args.repeats):
        for name, make in engines.items():
            r = timed(p, make())
            results[name].append(r)
            print(f"repeat {k + 1}/{args.repeats} {name}: {r['wall_s']:.1f} s", file=sys.stderr,
                  flush=True)  # fmt: skip
    print(f"8 runs of moving-target (lab robot, {args.runs_seconds:g} s each), "
          f"{args.repeats} repeat(s), medians [min-max]:")  # fmt: skip
    med = {}
    for name, rs in results.items():
        walls = [r["wall_s"] for r in rs]
        med[name] = statistics.median(walls)
        extra = ""
        if rs[0]["startup_s"] is not None:
            extra = f", Ray start-up {statistics.median(r['startup_s'] for r in rs):.1f} s"
        print(f"  {name:<10} {med[name]:6.1f} s [{min(walls):.1f}-{max(walls):.1f}], a run "
              f"{statistics.median(r['run_wall_median_s'] for r in rs):.2f} s (median), "
              f"{sum(r['failed'] for r in rs)} failed{extra}")  # fmt: skip
    local = f"local x{args.workers}"
    ratio = med[local] / med["local x1"]
    print(f"  {local} / local x1: {ratio:.2f} (aim <= 0.6 at 2 workers)")
    if not args.no_ray:
        extra = med[f"ray x{args.workers}"] - med[local]
        print(f"  ray x{args.workers} - {local}: {extra:+.1f} s (aim <= 15 s)")
    per_core_hour = 3600 * 8 / (med[local] * args.workers)
    print(f"  runs per core-hour at {local}: {per_core_hour:.0f}")
    if args.json is not None:
        data = {"runs_seconds": args.runs_seconds, "workers": args.workers, "results": results}
        args.json.write_text(json.dumps(data, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
