"""Solve-time distributions of the acceleration MPC's QP backends in closed-loop re-planning.

    python benchmarks/mpc_solve.py [--quick] [--steps N] [--json FILE]
    python benchmarks/mpc_solve.py --mpc velocity [--steps N] [--backends ...] [--json FILE]

A free-floating end effector starts at rest at the identity and is re-planned towards a
target every 10 ms by :class:`AccelerationMPC`; between solves the held planned acceleration
is integrated on SE(3) at 1 ms substeps. One reference run (DAQP) records every solve's
inputs (X, v, a_prev, constraints); each backend is then replayed on exactly those inputs,
so every backend solves the same sequence of QPs (each with its own warm start).

Horizons h ∈ {5, 10, 20, 50, 100}: T = 0.15 s for h = 5 and T = 0.75 s / h above, so the
horizon covers ≈ 0.75 s for every h (the first interval is ``first_step_fraction`` · T, the
default configuration's). Two constraint configurations:

* ``box+jerk``: the Table 4.2 boxes on twist, acceleration and jerk (the defaults);
* ``polytopes``: in addition a 42-facet polytope on the twist and one on the acceleration at
  every step: the exact H-representation of the zonotope {J x : |x| <= q̇_max} (q̈_max for
  the acceleration) of the Panda's body Jacobian, along a joint path through three
  configurations, scaled per block (linear / angular) to Table 4.2 magnitudes.

Per backend and configuration it reports the median, p99 and max of the QP time
(``Horizon.solve_time``: inside the backend, fallback included) and of the ``solve()`` wall
time (also building the condensed matrices and the Horizon), failures, and the ratio of
medians to DAQP. Each (configuration, backend) cell has a wall-clock budget: slow cells stop
early, on the first ticks of the run, and the table says so.

``--mpc velocity``: the ch. 3 velocity MPC instead (h = 15, T = 5 ms, Table 4.2's twist
and twist-rate boxes, its default integral cost), re-planned every 20 ms while the plan's
twist is followed at 1 ms, from rest to a target 0.3 m and 0.36 rad away; the ticks
while it moves (dlog, hence the QP's Hessian, changes at every one) are replayed warm (in
sequence, each backend's warm start) and cold (``reset()`` before each solve). Its DAQP
backend factors each new H with LAPACK: ``OPENBLAS_NUM_THREADS=1`` (one BLAS thread, as a
real-time loop on a CPU of its own would run) was 0.05-0.07 ms faster per solve than
OpenBLAS's default here, side by side.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import gc
import itertools
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from drake_lmpc import lie
from drake_lmpc.mpc import AccelerationMPC, ConstraintSet, MpcConfig, Polyhedron, SolverSettings
from drake_lmpc.mpc.config import TABLE_4_2_A_MAX, TABLE_4_2_V_MAX
from drake_lmpc.mpc.constraints import paired_rows
from drake_lmpc.robot import FRANKA_LIMITS, PandaKinematics

HORIZONS = (5, 10, 20, 50, 100)
HORIZON_DURATION = 0.75  # seconds: h = 5 with T = 0.15 s, the Table 4.2 experiment
PERIOD = 0.01  # re-planning period
SUBSTEP = 1e-3  # integration substep
TARGET = RigidTransform(RollPitchYaw(0.4, -0.3, 0.5), [0.2, -0.15, 0.15])

# name -> solver settings; "osqp+clarabel" is the default configuration
BACKENDS = {
    "osqp": SolverSettings(solver="osqp", fallback=None),
    "osqp+clarabel": SolverSettings(),
    "osqp-persistent": SolverSettings(solver="osqp-persistent", fallback=None),
    "daqp": SolverSettings(solver="daqp", fallback=None),
    "clarabel": SolverSettings(solver="clarabel", fallback=None),
}
DEFAULT_BACKEND = "osqp+clarabel"
REFERENCE = "daqp"
CONSTRAINTS = ("box+jerk", "polytopes")

# Thesis targets, h = 5 with polytopes (QP time): the default backend <= 1 ms, the fastest
# <= 0.2 ms (the thesis: 0.1 ms with qpOASES in C++).
TARGET_DEFAULT_S = 1e-3
TARGET_FASTEST_S = 0.2e-3

# Joint path of the polytopes: q_a -> q_b -> q_c, 0.75 s per segment, then held. Generic
# configurations (no exact zeros in J, so every 5 generators span a hyperplane).
Q_PATH = np.array(
    [
        [0.1, -0.6, 0.1, -2.2, 0.1, 1.6, 0.7],
        [0.5, -0.3, 0.3, -2.0, 0.2, 1.8, 0.5],
        [-0.4, 0.2, -0.3, -1.6, -0.3, 2.2, 1.0],
    ]
)
Q_SEGMENT = 0.75


# --------------------------------------------------------------------------- polytopes


def zonotope_hrep(J: np.ndarray, r: np.ndarray, rtol: float = 1e-9):
    """Exact H-representation ``C y <= d`` of the zonotope ``{J x : |x_i| <= r_i}``.

    In n-D with m generators each facet pair is parallel to n−1 of them: its normal spans the
    null space of those columns' transpose (the last left singular vector), its offset is the
    support ``Σ_i |c·J_i| r_i``. 6-D, 7 generators: C(7, 5) = 21 pairs, 42 facets. Subsets of
    rank < n−1 span no facet and are skipped.
    """
    n, m = J.shape
    normals = []
    for cols in itertools.combinations(range(m), n - 1):
        U, s, _ = np.linalg.svd(J[:, cols])
        if s[-1] <= rtol * max(s[0], 1.0):
            continue
        normals.append(U[:, -1])
    C = np.array(normals)
    C = np.vstack((C, -C))
    d = np.abs(C @ J) @ np.asarray(r, dtype=float)
    return C, d


class PolytopeSchedule:
    """Twist and acceleration zonotopes of the Panda along ``Q_PATH``, one per tick.

    The generators are scaled by one factor on the linear and one on the angular rows,
    fixed at the first configuration, so that the median axis support of each block equals
    its Table 4.2 bound: the box then cuts the zonotope along some axes, the zonotope the box
    along others and along every diagonal. If the current twist lies outside the twist
    polytope (the set moved with q), the violated offsets are raised to contain it, so the
    closed loop stays feasible (zero acceleration is then always admissible).
    """

    def __init__(self):
        self.kin = PandaKinematics()
        L = FRANKA_LIMITS
        self.qd_max = np.asarray(L.qd_max, dtype=float)
        self.qdd_max = np.asarray(L.qdd_max, dtype=float)
        J0 = self.kin.jacobian_body(Q_PATH[0])
        self.D_v = self._block_scale(J0, self.qd_max, np.asarray(TABLE_4_2_V_MAX))
        self.D_a = self._block_scale(J0, self.qdd_max, np.asarray(TABLE_4_2_A_MAX))
        self.raised = 0  # ticks at which the twist polytope was grown to contain v

    @staticmethod
    def _block_scale(J, r, bound):
        support = np.abs(J) @ r
        s_lin = bound[0] / np.median(support[:3])
        s_ang = bound[3] / np.median(support[3:])
        return np.array([s_lin] * 3 + [s_ang] * 3)

    @staticmethod
    def q_at(t: float) -> np.ndarray:
        s = min(max(t / Q_SEGMENT, 0.0), len(Q_PATH) - 1.0)
        k = min(int(s), len(Q_PATH) - 2)
        return Q_PATH[k] + (s - k) * (Q_PATH[k + 1] - Q_PATH[k])

    def at(self, t: float, v: np.ndarray) -> ConstraintSet:
        J = self.kin.jacobian_body(self.q_at(t))
        Cv, dv = zonotope_hrep(self.D_v[:, None] * J, self.qd_max)
        Ca, da = zonotope_hrep(self.D_a[:, None] * J, self.qdd_max)
        need = Cv @ v
        if (need > dv).any():
            dv = np.maximum(dv, need + 1e-6 * np.maximum(1.0, np.abs(dv)))
            self.raised += 1
        # zonotope rows are ± pairs: the MPC sends each pair as one two-sided row
        return ConstraintSet(
            twist=Polyhedron(Cv, dv, paired_rows(Cv)),
            acceleration=Polyhedron(Ca, da, paired_rows(Ca)),
        )


# --------------------------------------------------------------------------- closed loop


@dataclass
class Tick:
    X: np.ndarray
    v: np.ndarray
    a_prev: np.ndarray | None
    constraints: ConstraintSet | None
    elapsed: float | None


@dataclass
class Reference:
    ticks: list[Tick]
    failures: int
    final_position_error: float
    final_angle_error: float
    polytopes_raised: int = 0
    facets: tuple[int, int] = (0, 0)


def horizon_config(h: int) -> MpcConfig:
    T = 0.15 if h == 5 else HORIZON_DURATION / h
    return MpcConfig(horizon_steps=h, step_duration=T)


def reference_run(cfg: MpcConfig, kind: str, steps: int, budget: float = math.inf) -> Reference:
    """The closed loop with DAQP; records the inputs of every solve.

    Stops early (after at least two ticks) once ``budget`` wall-clock seconds are spent.
    """
    start = time.perf_counter()
    mpc = AccelerationMPC(cfg.replace(solver=BACKENDS[REFERENCE]))
    schedule = PolytopeSchedule() if kind == "polytopes" else None
    X, v, a_prev = np.eye(4), np.zeros(6), None
    plan, t_plan = None, 0.0
    ticks, failures, facets = [], 0, (0, 0)
    n_sub = round(PERIOD / SUBSTEP)
    for i in range(steps):
        cons = schedule.at(i * PERIOD, v) if schedule is not None else None
        if cons is not None:
            facets = (cons.twist.num_facets, cons.acceleration.num_facets)
        elapsed = None if i == 0 else PERIOD
        a_rec = None if a_prev is None else a_prev.copy()
        ticks.append(Tick(X.copy(), v.copy(), a_rec, cons, elapsed))
        hz = mpc.solve(X, v, TARGET, a_prev, cons, elapsed)
        if hz.ok:
            plan, t_plan = hz, 0.0
        else:
            failures += 1  # keep executing the last valid plan
        a = np.zeros(6)
        for k in range(n_sub):
            if plan is not None:
                # the held acceleration over this substep (sampled at its midpoint)
                _, _, a = plan.sample(t_plan + (k + 0.5) * SUBSTEP)
                a = np.asarray(a)
            X = X @ lie.se3_exp(SUBSTEP * v + 0.5 * SUBSTEP**2 * a)
            v = v + SUBSTEP * a
        t_plan += PERIOD
        a_prev = a.copy()
        if i >= 1 and time.perf_counter() - start > budget:
            break
    err = lie.se3_log(lie.se3_inverse(X) @ TARGET.GetAsMatrix4())
    return Reference(
        ticks,
        failures,
        float(np.linalg.norm(err[:3])),
        float(np.linalg.norm(err[3:])),
        schedule.raised if schedule is not None else 0,
        facets,
    )


# --------------------------------------------------------------------------- replay


@dataclass
class Cell:
    h: int
    T: float
    constraints: str
    backend: str
    n_vars: int
    n_rows: int
    ticks_planned: int
    qp: list[float] = field(default_factory=list)
    wall: list[float] = field(default_factory=list)
    failures: int = 0
    fallbacks: int = 0
    note: str = ""

    @property
    def ticks_run(self) -> int:
        return len(self.qp)

    def stats(self, which: str) -> dict:
        x = np.asarray(getattr(self, which))
        if x.size == 0:
            return {"median": math.nan, "p99": math.nan, "max": math.nan}
        return {
            "median": float(np.median(x)),
            "p99": float(np.percentile(x, 99)),
            "max": float(x.max()),
        }


def replay(cfg, name, ref: Reference, cell: Cell, budget: float, skip_after: float) -> None:
    """Solve every recorded tick with backend ``name`` until the cell's budget is spent."""
    settings = BACKENDS[name]
    try:
        mpc = AccelerationMPC(cfg.replace(solver=settings))
    except (ImportError, RuntimeError) as exc:
        cell.note = f"unavailable ({type(exc).__name__}: {exc})"
        return
    gc.collect()
    start = time.perf_counter()
    for tick in ref.ticks:
        t0 = time.perf_counter()
        hz = mpc.solve(tick.X, tick.v, TARGET, tick.a_prev, tick.constraints, tick.elapsed)
        wall = time.perf_counter() - t0
        cell.qp.append(hz.solve_time)
        cell.wall.append(wall)
        if not hz.ok:
            cell.failures += 1
        elif settings.fallback is not None and hz.solver == settings.fallback:
            cell.fallbacks += 1
        spent = time.perf_counter() - start
        if cell.ticks_run < cell.ticks_planned and (
            (cell.ticks_run == 1 and wall > skip_after) or spent > budget
        ):
            why = f"first solve {wall:.2g} s" if cell.ticks_run == 1 else f"budget {budget:g} s"
            cell.note = f"stopped after {cell.ticks_run}/{cell.ticks_planned} ticks ({why})"
            break


def warm_up(backends) -> None:
    """Untimed solves per backend on a small problem, with and without polytopes: loading
    the solver libraries and compiling the MPC's row kernels (numba, on first use) are
    once-per-process costs, not per-tick ones."""
    cfg = horizon_config(5)
    polytopes = PolytopeSchedule().at(0.0, np.zeros(6))
    for name in backends:
        try:
            mpc = AccelerationMPC(cfg.replace(solver=BACKENDS[name]))
        except (ImportError, RuntimeError):
            continue
        # each twice in a row: the second, warm solve of the same shape compiles the
        # DAQP backend's working-set check
        for cons in (None, None, polytopes, polytopes):
            mpc.solve(np.eye(4), np.zeros(6), TARGET, np.zeros(6), cons, PERIOD)


def qp_size(h: int, kind: str, facets: tuple[int, int]) -> tuple[int, int]:
    """Variables and two-sided constraint rows of the condensed QP (jerk rows with a_prev):
    one row per ± pair of a box or a zonotope."""
    rows = 6 * h + 6 * h + 6 * h  # twist, acceleration, jerk boxes
    if kind == "polytopes":
        rows += (facets[0] + facets[1]) // 2 * h
    return 6 * h, rows


# --------------------------------------------------------------------------- output


def fmt_ms(x: float) -> str:
    if not math.isfinite(x):
        return "-"
    ms = 1e3 * x
    return f"{ms:.3f}" if ms < 10 else f"{ms:.1f}" if ms < 1000 else f"{ms:.0f}"


def fmt_ratio(x: float) -> str:
    return "-" if not math.isfinite(x) else f"{x:.2f}" if x < 10 else f"{x:.0f}"


def table(cells: list[Cell]) -> str:
    header = (
        "h",
        "T [s]",
        "constraints",
        "vars×rows",
        "backend",
        "ticks",
        "QP med",
        "QP p99",
        "QP max",
        "wall med",
        "wall p99",
        "wall max",
        "fail",
        "QP/daqp",
        "wall/daqp",
    )
    rows, groups = [], []
    for _, group in itertools.groupby(cells, key=lambda c: (c.h, c.constraints)):
        group = list(group)
        ref = next((c for c in group if c.backend == REFERENCE and c.ticks_run), None)
        ref_qp = ref.stats("qp")["median"] if ref else math.nan
        ref_wall = ref.stats("wall")["median"] if ref else math.nan
        block = []
        for c in group:
            q, w = c.stats("qp"), c.stats("wall")
            ticks = f"{c.ticks_run}/{c.ticks_planned}" + ("*" if c.note else "")
            fail = str(c.failures) + (f" ({c.fallbacks} fb)" if c.fallbacks else "")
            block.append(
                (
                    str(c.h),
                    f"{c.T:.4g}",
                    c.constraints,
                    f"{c.n_vars}×{c.n_rows}",
                    c.backend,
                    ticks if c.ticks_run else "n/a*",
                    fmt_ms(q["median"]),
                    fmt_ms(q["p99"]),
                    fmt_ms(q["max"]),
                    fmt_ms(w["median"]),
                    fmt_ms(w["p99"]),
                    fmt_ms(w["max"]),
                    fail if c.ticks_run else "-",
                    fmt_ratio(q["median"] / ref_qp),
                    fmt_ratio(w["median"] / ref_wall),
                )
            )
        groups.append(len(rows))
        rows.extend(block)
    widths = [max(len(r[i]) for r in (header, *rows)) for i in range(len(header))]
    left = {2, 3, 4}

    def line(r):
        return "  ".join(
            s.ljust(widths[i]) if i in left else s.rjust(widths[i]) for i, s in enumerate(r)
        ).rstrip()

    out = [line(header), "-" * len(line(header))]
    for i, r in enumerate(rows):
        if i in groups and i:
            out.append("")
        out.append(line(r))
    return "\n".join(out)


def targets(cells: list[Cell]) -> list[tuple[str, bool | None, str]]:
    group = [c for c in cells if c.h == 5 and c.constraints == "polytopes" and c.ticks_run]
    if not group:
        return []
    out = []
    default = next((c for c in group if c.backend == DEFAULT_BACKEND), None)
    if default is not None:
        m = default.stats("qp")["median"]
        out.append(
            (
                f"h=5 polytopes, default backend ({DEFAULT_BACKEND}) QP median <= 1 ms",
                m <= TARGET_DEFAULT_S,
                f"{1e3 * m:.4f} ms (wall {1e3 * default.stats('wall')['median']:.3f} ms)",
            )
        )
    fastest = min(group, key=lambda c: c.stats("qp")["median"])
    m = fastest.stats("qp")["median"]
    out.append(
        (
            "h=5 polytopes, fastest backend QP median <= 0.2 ms (thesis: 0.1 ms, qpOASES C++)",
            m <= TARGET_FASTEST_S,
            f"{fastest.backend}: {1e3 * m:.4f} ms "
            f"(wall {1e3 * fastest.stats('wall')['median']:.3f} ms)",
        )
    )
    return out


# --------------------------------------------------------------------------- main


@contextlib.contextmanager
def c_stdout_silenced():
    """Send C-level stdout (OSQP prints "Polishing not needed" even with verbose off) to
    /dev/null; Python's prints are flushed before and after."""
    sys.stdout.flush()
    try:
        libc = ctypes.CDLL(None)
        fd = sys.__stdout__.fileno()
    except (OSError, AttributeError, ValueError):
        yield
        return
    libc.fflush(None)
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    try:
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


# --------------------------------------------------------------------------- velocity MPC

VELOCITY_PERIOD = 0.02  # the ch. 3 MPC's re-planning period (50 Hz)
VELOCITY_TARGET = RigidTransform(RollPitchYaw(0.2, -0.1, 0.3), [0.3, -0.1, 0.2])


def velocity_config(solver: SolverSettings) -> MpcConfig:
    """The ch. 3 planner of §3.4 (h = 15, T = 5 ms, uniform grid, no jerk bound)."""
    return MpcConfig(horizon_steps=15, step_duration=5e-3, first_step_fraction=1.0,
                     j_max=None, solver=solver)  # fmt: skip


def velocity_ticks(steps: int) -> list:
    """``(X, v)`` at every re-plan of a DAQP run, while it moves (until the twist is
    nearly zero), at most ``steps``."""
    from drake_lmpc.mpc import VelocityMPC

    mpc = VelocityMPC(velocity_config(BACKENDS["daqp"]))
    X, v, ticks = np.eye(4), np.zeros(6), []
    n_sub = round(VELOCITY_PERIOD / SUBSTEP)
    while len(ticks) < steps:
        hz = mpc.solve(X, v, VELOCITY_TARGET, elapsed=VELOCITY_PERIOD, rate_dt=SUBSTEP)
        if ticks and np.abs(v).max() < 1e-4:
            break
        ticks.append((X.copy(), v.copy()))
        for k in range(n_sub):
            v = np.asarray(hz.sample(k * SUBSTEP)[1])
            X = X @ lie.se3_exp(SUBSTEP * v)
    return ticks


def velocity_main(args) -> int:
    from drake_lmpc.mpc import VelocityMPC

    ticks = velocity_ticks(args.steps)
    print(f"Velocity MPC (ch. 3) solve times: h = 15, T = 5 ms, re-planned every "
          f"{1e3 * VELOCITY_PERIOD:g} ms; {len(ticks)} ticks while it moves (the QP's "
          "Hessian changes at each), replayed warm (in sequence) and cold (reset before "
          "each). Times in ms; QP = Horizon.solve_time, wall = the solve() call.")  # fmt: skip
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(f"Python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} "
          f"CPUs, load average {load:.2f} at start; BLAS threads (OPENBLAS_NUM_THREADS) "
          f"{os.environ.get('OPENBLAS_NUM_THREADS', 'unset: one per CPU')}\n")  # fmt: skip
    head = (f"{'backend':<16} {'mode':<5} {'QP med':>7} {'QP p99':>7} {'wall med':>9} "
            f"{'wall p99':>9} {'fail':>5}")  # fmt: skip
    print(head)
    print("-" * len(head))
    rows, results = [], {}
    for name in args.backends:
        try:
            mpc = VelocityMPC(velocity_config(BACKENDS[name]))
        except (ImportError, RuntimeError) as exc:
            print(f"{name:<16} unavailable ({type(exc).__name__}: {exc})")
            continue
        for mode in ("warm", "cold"):
            with c_stdout_silenced():
                mpc.solve(*ticks[0], VELOCITY_TARGET)  # load the solver, compile kernels
            mpc.reset()
            qp, wall, fails = [], [], 0
            for X, v in ticks:
                if mode == "cold":
                    mpc.reset()
                t0 = time.perf_counter()
                hz = mpc.solve(X, v, VELOCITY_TARGET, elapsed=VELOCITY_PERIOD,
                               rate_dt=SUBSTEP)  # fmt: skip
                wall.append(time.perf_counter() - t0)
                qp.append(hz.solve_time)
                fails += not hz.ok
            q, w = 1e3 * np.array(qp), 1e3 * np.array(wall)
            r = {"qp_median_ms": float(np.median(q)), "qp_p99_ms": float(np.percentile(q, 99)),
                 "wall_median_ms": float(np.median(w)),
                 "wall_p99_ms": float(np.percentile(w, 99)), "failures": fails}  # fmt: skip
            results[(name, mode)] = r
            rows.append({"backend": name, "mode": mode, **r})
            print(f"{name:<16} {mode:<5} {r['qp_median_ms']:7.3f} {r['qp_p99_ms']:7.3f} "
                  f"{r['wall_median_ms']:9.3f} {r['wall_p99_ms']:9.3f} {fails:5d}")  # fmt: skip
    print("\nAims (the velocity-MPC issue), wall medians:")
    for name, mode, aim in (("daqp", "warm", 0.5), ("osqp", "warm", 1.0)):
        r = results.get((name, mode))
        if r is not None:
            ok = r["wall_median_ms"] <= aim
            print(f"  [{'met' if ok else 'NOT met'}] {name} {mode} <= {aim:g} ms: "
                  f"{r['wall_median_ms']:.3f} ms")  # fmt: skip
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"mpc": "velocity", "ticks": len(ticks), "rows": rows}, fh, indent=2)
    return 0


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mpc", choices=("acceleration", "velocity"), default="acceleration",
                   help="which MPC to time (default: acceleration)")  # fmt: skip
    p.add_argument("--quick", action="store_true", help="short CI run (fewer ticks, budgets)")
    p.add_argument("--steps", type=int, default=None, help="closed-loop ticks (default 150)")
    p.add_argument("--json", metavar="FILE", help="write every cell's samples and stats")
    p.add_argument(
        "--horizons",
        default=None,
        help=f"comma-separated horizon lengths (default {','.join(map(str, HORIZONS))})",
    )
    p.add_argument(
        "--constraints",
        default=",".join(CONSTRAINTS),
        help=f"comma-separated subset of {','.join(CONSTRAINTS)}",
    )
    p.add_argument(
        "--backends",
        default=",".join(BACKENDS),
        help=f"comma-separated subset of {','.join(BACKENDS)}",
    )
    p.add_argument(
        "--budget",
        type=float,
        default=None,
        help="wall-clock seconds per (configuration, backend) cell (default 6, quick 0.4)",
    )
    args = p.parse_args(argv)
    args.steps = args.steps if args.steps is not None else (30 if args.quick else 150)
    if args.steps < 1:
        p.error("--steps must be >= 1")
    hs = args.horizons or ("5,10,20" if args.quick else ",".join(map(str, HORIZONS)))
    args.horizons = [int(x) for x in hs.split(",") if x]
    if any(h < 1 for h in args.horizons):
        p.error("--horizons must be >= 1")
    args.constraints = [x for x in args.constraints.split(",") if x]
    args.backends = [x for x in args.backends.split(",") if x]
    for x in args.constraints:
        if x not in CONSTRAINTS:
            p.error(f"unknown constraint configuration {x!r}")
    for x in args.backends:
        if x not in BACKENDS:
            p.error(f"unknown backend {x!r}")
    args.budget = args.budget if args.budget is not None else (0.4 if args.quick else 5.0)
    args.ref_budget = 4 * args.budget if args.quick else 3 * args.budget
    # a cell whose first (cold) solve alone takes this long stops there
    args.skip_after = min(args.budget / 2, 2.0)
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.mpc == "velocity":
        return velocity_main(args)
    t_start = time.perf_counter()
    print(
        f"Acceleration MPC solve times, closed-loop re-planning every {1e3 * PERIOD:g} ms for "
        f"{args.steps} ticks ({args.steps * PERIOD:g} s), substeps {1e3 * SUBSTEP:g} ms"
    )
    print(
        f"Step duration: T = 0.15 s for h = 5, T = {HORIZON_DURATION:g} s / h otherwise "
        f"(horizon ≈ {HORIZON_DURATION:g} s; first interval T/3)."
    )
    print(
        f"States from one {REFERENCE} reference run per configuration; every backend "
        "replays the same (X, v, a_prev, constraints), i.e. the same QPs."
    )
    print(
        "polytopes: Table 4.2 boxes + exact 42-facet zonotopes {J x : |x| <= q̇_max} "
        "(twist) and {J x : |x| <= q̈_max} (acceleration) of the Panda body Jacobian along "
        "a 3-configuration joint path, per-block scaled to Table 4.2 magnitudes."
    )
    print(
        "Times in ms. QP = Horizon.solve_time (inside the backend, fallback included); "
        "wall = the whole solve() call. 'fb' = solves the fallback answered."
    )
    print(
        f"Time caps: {args.budget:g} s per (configuration, backend) cell, {args.ref_budget:g} s "
        f"per reference run; a cell stops after its first solve if that took > "
        f"{args.skip_after:g} s, and is skipped if the same backend's median at a smaller h, "
        f"scaled by (h/h_prev)², exceeds that. '*' = stopped early (on the run's first ticks) "
        "or skipped: see the notes."
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(
        f"Python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
        f"{os.cpu_count()} CPUs, load average {load:.2f} at start (other processes add noise)"
    )
    print(flush=True)

    with c_stdout_silenced():
        warm_up(args.backends)
    cells: list[Cell] = []
    refs = {}
    slow: dict[tuple[str, str], tuple[int, float]] = {}  # (kind, backend) -> (h, s/solve)
    for h in args.horizons:
        cfg = horizon_config(h)
        for kind in args.constraints:
            t0 = time.perf_counter()
            with c_stdout_silenced():
                ref = reference_run(cfg, kind, args.steps, args.ref_budget)
            refs[(h, kind)] = ref
            n_ticks = len(ref.ticks)
            n_vars, n_rows = qp_size(h, kind, ref.facets)
            for name in args.backends:
                cell = Cell(h, cfg.step_duration, kind, name, n_vars, n_rows, n_ticks)
                cells.append(cell)
                prev = slow.get((kind, name))
                if prev is not None:
                    h0, per_solve = prev
                    predicted = per_solve * (h / h0) ** 2
                    if predicted > args.skip_after:
                        cell.note = (
                            f"skipped: {per_solve:.2g} s per solve at h={h0}, so about "
                            f"{predicted:.2g} s (×(h/{h0})²) or more here"
                        )
                        continue
                with c_stdout_silenced():
                    replay(cfg, name, ref, cell, args.budget, args.skip_after)
                if cell.ticks_run:
                    slow[(kind, name)] = (h, float(np.median(cell.wall)))
            print(
                f"  h={h:<3} {kind:<9} done in {time.perf_counter() - t0:5.1f} s; reference "
                + (
                    f"{n_ticks}/{args.steps} ticks (budget {args.ref_budget:g} s), "
                    if n_ticks < args.steps
                    else ""
                )
                + f"{ref.failures} failures, error at t = {n_ticks * PERIOD:.2f} s: "
                f"{1e3 * ref.final_position_error:.1f} mm / {ref.final_angle_error:.3f} rad"
                + (f"; facets {ref.facets}" if kind == "polytopes" else "")
                + (
                    f", twist polytope grown {ref.polytopes_raised}×"
                    if ref.polytopes_raised
                    else ""
                ),
                flush=True,
            )
    print()
    print(table(cells))
    notes = [c for c in cells if c.note]
    if notes:
        print("\nNotes:")
        for c in notes:
            print(f"  h={c.h} {c.constraints} {c.backend}: {c.note}")
    checks = targets(cells)
    if checks:
        print("\nThesis targets:")
        for text, ok, value in checks:
            print(f"  [{'met' if ok else 'NOT met'}] {text}: {value}")
    total = time.perf_counter() - t_start
    print(f"\nTotal run time {total:.1f} s")
    if args.json:
        data = {
            "steps": args.steps,
            "period": PERIOD,
            "substep": SUBSTEP,
            "budget_s": args.budget,
            "total_s": total,
            "cells": [
                {
                    "h": c.h,
                    "T": c.T,
                    "constraints": c.constraints,
                    "backend": c.backend,
                    "n_vars": c.n_vars,
                    "n_rows": c.n_rows,
                    "ticks_planned": c.ticks_planned,
                    "ticks_run": c.ticks_run,
                    "failures": c.failures,
                    "fallbacks": c.fallbacks,
                    "note": c.note,
                    "qp_s": c.stats("qp"),
                    "wall_s": c.stats("wall"),
                    "qp_samples_s": c.qp,
                    "wall_samples_s": c.wall,
                }
                for c in cells
            ],
            "references": [
                {
                    "h": h,
                    "constraints": kind,
                    "failures": r.failures,
                    "final_position_error_m": r.final_position_error,
                    "final_angle_error_rad": r.final_angle_error,
                    "facets": list(r.facets),
                    "twist_polytope_grown": r.polytopes_raised,
                }
                for (h, kind), r in refs.items()
            ],
            "targets": [{"target": t, "met": ok, "value": v} for t, ok, v in checks],
        }
        with open(args.json, "w") as fh:
            json.dump(data, fh, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
