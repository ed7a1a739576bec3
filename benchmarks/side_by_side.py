"""The chapter-5 loop's tick, this checkout against another commit, run side by side.

    python benchmarks/side_by_side.py REF [--rounds N] [--duration S] [--ref-python PY]

The machines are shared and their speed drifts by tens of percent within minutes, so two
codes are only comparable when they run at the same time. Each round runs the cascade of
``closed_loop.py`` with every chapter-5 set (MPC at 1 kHz, both QPs on DAQP, no block
timers) once in this checkout and once in a temporary worktree of REF, one process pinned
to each core (``taskset``), the cores swapped every round. It prints each round's ticks and
their ratio (REF's tick over this checkout's: above 1 means this code is faster) and the
median ratio. REF's ``benchmarks/closed_loop.py`` must define ``chapter5_sources`` and
``target_pose`` (commits from 2c934ca on do). ``--ref-python`` runs REF under another
interpreter (a virtual environment's ``python`` with this project's dependencies): with
REF = HEAD on a clean checkout, the ratio is the two interpreters', on the same code.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent

# runs in the checkout given as the working directory; prints the tick in milliseconds
TICK = """
import sys, time
sys.path.insert(0, "benchmarks")
import numpy as np
from pydrake.systems.analysis import Simulator
import closed_loop as cl
from drake_lmpc.diagram import CascadeConfig, build_cascade
from drake_lmpc.mpc import SolverSettings
base = CascadeConfig()
config = CascadeConfig(
    mpc=base.mpc.replace(solver=SolverSettings(solver="daqp", fallback=None)),
    workspace_sources=cl.chapter5_sources(),
)
diagram = build_cascade(config)
sim = Simulator(diagram)
ctx = sim.get_mutable_context()
diagram.GetInputPort("target_pose").FixValue(ctx, cl.target_pose())
diagram.GetInputPort("external_wrench").FixValue(ctx, np.zeros(6))
diagram.GetInputPort("human_positions").FixValue(ctx, np.array([1.5, 0.0, 0.5]))
sim.Initialize()
sim.AdvanceTo(0.05)  # compiled kernels loaded, first solves done
duration = float(sys.argv[1])
t0 = time.perf_counter()
sim.AdvanceTo(0.05 + duration)
print(1e3 * (time.perf_counter() - t0) / (duration / 1e-3))
"""


def tick_processes(checkouts, cores, duration: float, pythons=None) -> list[float]:
    """Start one measurement per (checkout, core) at once, each under its interpreter
    (``pythons``, default this one for all); their ticks in ms."""
    pythons = pythons or [sys.executable] * len(checkouts)
    procs = [
        subprocess.Popen(
            ["taskset", "-c", str(core), python, "-c", TICK, str(duration)],
            cwd=checkout,
            env={**os.environ, "PYTHONPATH": str(checkout)},
            stdout=subprocess.PIPE,
            text=True,
        )
        for checkout, core, python in zip(checkouts, cores, pythons, strict=True)
    ]
    out = []
    for p in procs:
        stdout, _ = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"a measurement failed (exit {p.returncode})")
        out.append(float(stdout.strip().splitlines()[-1]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ref", help="the commit to compare with (e.g. 2c934ca)")
    ap.add_argument("--rounds", type=int, default=10, help="paired runs (default 10)")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per run")
    ap.add_argument(
        "--ref-python",
        default=sys.executable,
        help="the interpreter that runs REF (default: the one running this script)",
    )
    args = ap.parse_args(argv)
    if args.rounds < 1 or not args.duration > 0:
        ap.error("--rounds must be >= 1 and --duration > 0")
    if shutil.which("taskset") is None:
        ap.error("needs taskset (util-linux) to pin each run to a core")
    if shutil.which(args.ref_python) is None:
        ap.error(f"--ref-python: no interpreter at {args.ref_python!r}")
    pythons = [args.ref_python, sys.executable]
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "ref"
        subprocess.run(
            ["git", "-C", str(HERE), "worktree", "add", "--detach", "-q", str(other), args.ref],
            check=True,
        )
        try:
            tick_processes([other, HERE], [0, 1], 0.2, pythons)  # load each one's kernels
            ratios = []
            print(f"round  {args.ref} tick ms  this tick ms  ratio")
            for i in range(args.rounds):
                cores = [0, 1] if i % 2 else [1, 0]
                ref_ms, this_ms = tick_processes([other, HERE], cores, args.duration, pythons)
                ratios.append(ref_ms / this_ms)
                print(f"{i + 1:>5}  {ref_ms:>11.3f}  {this_ms:>12.3f}  {ratios[-1]:>5.3f}")
        finally:
            subprocess.run(
                ["git", "-C", str(HERE), "worktree", "remove", "--force", str(other)], check=False
            )
    under = "" if args.ref_python == sys.executable else f" (REF under {args.ref_python})"
    print(
        f"median ratio {statistics.median(ratios):.3f} over {len(ratios)} rounds "
        f"({min(ratios):.3f}-{max(ratios):.3f}): {args.ref}'s tick over this checkout's{under}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
