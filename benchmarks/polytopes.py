"""Time of the exact zonotope H-representation, ``drake_lmpc.workspace.polytopes``.

    /work/venv/bin/python benchmarks/polytopes.py [--calls N] [--seed S]

The sets are the chapter-5 capacity polytopes of the Panda at random configurations within
the joint limits: the twist set {J q̇ : |q̇| <= q̇_max} (5.15, A = J 6 × 7, 42 facets) and
the translational velocity set {J_l q̇} (5.8, A = J_l 3 × 7: 26 facets, since at the TCP
joint 7 adds no linear velocity and joints 1–3 give coplanar columns). Every ``method``
of ``zonotope_hrep`` is timed side by side in one run, the calls interleaved round-robin
so that the load of the machine falls on all of them alike. Each call is timed on its own,
by the wall clock (``time.perf_counter``) and by the thread's CPU clock
(``time.thread_time``, which leaves out the time the OS gives to other processes):
median and 99th percentile in microseconds. The target is 0.1 ms for 6 × 7.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from drake_lmpc.robot import FRANKA_LIMITS, PandaKinematics
from drake_lmpc.workspace.polytopes import zonotope_hrep

METHODS = ("auto", "cofactor", "svd")


def jacobians(count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    kin = PandaKinematics()
    q = rng.uniform(FRANKA_LIMITS.q_min, FRANKA_LIMITS.q_max, size=(count, 7))
    return [kin.jacobian_body(qi) for qi in q]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=5000, help="calls per case and method")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    Js = jacobians(64, args.seed)
    hi = FRANKA_LIMITS.qd_max
    lo = -hi
    cases = {"6x7 (J)": Js, "3x7 (J_l)": [J[:3] for J in Js]}

    header = f"{'case':<10} {'facets':>6}  " + "  ".join(f"{m:>17}" for m in METHODS)
    rows = {"wall": [], "cpu": []}
    for name, As in cases.items():
        facets = {zonotope_hrep(A, lo, hi)[0].shape[0] for A in As}
        for A in As:  # warm the index caches; the variants must agree on the facet count
            counts = {zonotope_hrep(A, lo, hi, method=m)[0].shape[0] for m in METHODS}
            assert len(counts) == 1, counts
        wall = {m: np.empty(args.calls) for m in METHODS}
        cpu = {m: np.empty(args.calls) for m in METHODS}
        for i in range(args.calls):
            A = As[i % len(As)]
            for m in METHODS:
                c0 = time.thread_time()
                t0 = time.perf_counter()
                zonotope_hrep(A, lo, hi, method=m)
                wall[m][i] = time.perf_counter() - t0
                cpu[m][i] = time.thread_time() - c0
        count = "/".join(str(f) for f in sorted(facets))
        for clock, times in (("wall", wall), ("cpu", cpu)):
            cells = []
            for m in METHODS:
                t = times[m] * 1e6
                cells.append(f"{np.median(t):7.1f} / {np.percentile(t, 99):7.1f}")
            rows[clock].append(f"{name:<10} {count:>6}  " + "  ".join(f"{c:>17}" for c in cells))

    # A yardstick for the load of the machine: one bare SVD of a 6 × 7 Jacobian (the
    # "auto" method's only LAPACK call), timed the same way.
    svd = np.empty(args.calls)
    for i in range(args.calls):
        A = Js[i % len(Js)]
        t0 = time.perf_counter()
        np.linalg.svd(A, full_matrices=True)
        svd[i] = time.perf_counter() - t0
    svd *= 1e6

    print(f"zonotope_hrep, {args.calls} calls per cell, microseconds (median / p99)")
    svd_cell = f"{np.median(svd):.1f} / {np.percentile(svd, 99):.1f}"
    print(f"(yardstick: np.linalg.svd of a 6x7 J {svd_cell})")
    for clock, title in (("wall", "wall clock"), ("cpu", "thread CPU time")):
        print(f"\n{title}\n{header}")
        print("\n".join(rows[clock]))


if __name__ == "__main__":
    main()
