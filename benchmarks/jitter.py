"""How often this machine takes a CPU away from a running program: a process pinned to
each CPU spins for ``--duration`` seconds reading the clock, first on each CPU alone, then
on all at once. A gap between two reads longer than a threshold is time the program did
not run (another task, the kernel, or, on a virtual machine, the host running something
else). A 1 kHz loop misses its period whenever such a gap, longer than its slack, falls on
its path: on the controller's CPU, or on the driver's and the hub's.

    python benchmarks/jitter.py --duration 20

Per CPU and threshold: gaps per second (and in the worst second) and the time lost.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

THRESHOLDS_MS = (0.1, 0.2, 0.5, 1.0)


def spin(duration: float, clock=time.perf_counter) -> list[tuple[float, float]]:
    """``(time into the run, gap)`` in seconds of every gap over the smallest threshold."""
    smallest = THRESHOLDS_MS[0] * 1e-3
    gaps = []
    start = last = clock()
    end = start + duration
    while last < end:
        now = clock()
        if now - last > smallest:
            gaps.append((now - start, now - last))
        last = now
    return gaps


def _spin_on(cpus: list[int], duration: float) -> dict[int, list]:
    """The gaps of one spinning process on each CPU of ``cpus``, all at once."""
    procs = {
        cpu: subprocess.Popen(
            [sys.executable, __file__, "--spin", str(cpu), "--duration", str(duration)],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        for cpu in cpus
    }
    out = {}
    for cpu, proc in procs.items():
        stdout, _ = proc.communicate(timeout=duration + 60)
        if proc.returncode != 0:
            raise RuntimeError(f"the spinner on CPU {cpu} failed ({proc.returncode})")
        out[cpu] = json.loads(stdout)
    return out


def summary(gaps, duration: float) -> dict[float, dict]:
    """Per threshold (ms): gaps per second, the most in one second, the time lost (ms)."""
    seconds = max(int(duration + 0.999), 1)
    out = {}
    for ms in THRESHOLDS_MS:
        over = [(t, g) for t, g in gaps if g > ms * 1e-3]
        per_second = [0] * seconds
        for t, _ in over:
            per_second[min(int(t), seconds - 1)] += 1
        out[ms] = {"per_s": len(over) / duration, "worst_s": max(per_second),
                   "lost_ms": 1e3 * sum(g for _, g in over)}  # fmt: skip
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="seconds per spin")
    parser.add_argument("--spin", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.spin is not None:  # one spinner, pinned to its CPU
        os.sched_setaffinity(0, {args.spin})
        import gc

        gc.disable()
        print(json.dumps(spin(args.duration)))
        return 0
    cpus = sorted(os.sched_getaffinity(0))
    results = {}
    phases = [(f"CPU {c} alone", [c]) for c in cpus] + [("all CPUs at once", cpus)]
    for phase, on in phases:
        for cpu, gaps in _spin_on(on, args.duration).items():
            key = f"{phase}: CPU {cpu}"
            results[key] = s = summary(gaps, args.duration)
            cells = "; ".join(
                f"> {ms:g} ms {v['per_s']:.2f}/s (worst second {v['worst_s']}, "
                f"{v['lost_ms']:.1f} ms lost)"
                for ms, v in s.items()
            )
            print(f"{key}: {cells}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
