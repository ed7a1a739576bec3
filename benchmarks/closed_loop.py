"""Real-time factor of the ch. 4 cascade and where each tick's time goes.

    python benchmarks/closed_loop.py [--duration S] [--backends daqp,osqp,...]
                                     [--tsid-backends daqp,osqp] [--repeats N] [--json FILE]

For each MPC backend (with the TSID on DAQP, the cascade's default), for each further TSID
backend, and for the MPC re-planned at 100 Hz instead of 1 kHz, the cascade of
``drake_lmpc.diagram.build_cascade`` runs headless from home towards a target 0.3 m and
0.5 rad away; plant, MPC and TSID at 1 kHz, twice: once with nothing instrumented, for
the real-time factor, and once with the blocks' Python callbacks timed by wrapping their
methods (before the diagram is built, since Drake binds them then), for the breakdown;
the timers cost a few percent of the tick, which the ``timed`` column shows. The
plant's own step is measured in a plant-only diagram driven by a constant torque; what is
left of the wall time is the systems framework (events, port evaluation, Python↔C++).
Two last runs add every chapter-5 constraint set (capacities, reachable set, safety box,
wall, human modulation) to time the WorkspaceAnalyzer (and each of its sources) and the
larger QP, with the MPC (and so the analyzer, which it reads) at 1 kHz and at 100 Hz. Each
configuration runs ``--repeats`` times, interleaved with the others, and its median run
is shown. The target of the closed-loop issue: real-time factor >= 1.0 with the MPC at
1 kHz."""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from contextlib import contextmanager

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_lmpc.control import systems as control_systems
from drake_lmpc.diagram import CascadeConfig, ExternalWrenchApplier, build_cascade
from drake_lmpc.mpc import SolverSettings, TangentSpaceMPC
from drake_lmpc.mpc.condensed import CondensedQp
from drake_lmpc.qp import DaqpQp
from drake_lmpc.robot import HOME_Q, NQ, PandaDynamics, PandaKinematics, add_panda
from drake_lmpc.workspace import WorkspaceAnalyzer

BLOCKS = {
    "mpc": [(TangentSpaceMPC, "_update")],
    "tsid": [(control_systems.TSIDController, "_update")],
    "analyzer": [(WorkspaceAnalyzer, "_calc_constraints")],
    "sensor": [
        (control_systems.EndEffectorSensor, "_calc_pose"),
        (control_systems.EndEffectorSensor, "_calc_twist"),
    ],
    "wrench": [(ExternalWrenchApplier, "_calc")],
}


@contextmanager
def timed_blocks(sources=()):
    """Wrap each block's callbacks, and the ``constraints`` method of each workspace source
    class; yields {block or source class name: [seconds per call]}."""
    blocks = dict(BLOCKS)
    for src in sources:
        blocks.setdefault(f"source:{type(src).__name__}", [(type(src), "constraints")])
    calls = {name: [] for name in blocks}
    originals = []
    for name, methods in blocks.items():
        for cls, attr in methods:
            fn = getattr(cls, attr)
            originals.append((cls, attr, fn))

            def wrapped(self, *args, _fn=fn, _bucket=calls[name]):
                t0 = time.perf_counter()
                try:
                    return _fn(self, *args)
                finally:
                    _bucket.append(time.perf_counter() - t0)

            setattr(cls, attr, wrapped)
    try:
        yield calls
    finally:
        for cls, attr, fn in originals:
            setattr(cls, attr, fn)


@contextmanager
def qp_rows():
    """Record the number of (two-sided) rows of every MPC QP; yields the list."""
    rows = []
    original = CondensedQp.stack  # every QP's rows go through it

    def counted(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        rows.append(out[0].shape[0])
        return out

    CondensedQp.stack = counted
    try:
        yield rows
    finally:
        CondensedQp.stack = original


@contextmanager
def daqp_calls():
    """Count, per QP (the TSID's has NQ variables, the MPC's more), the DAQP backend's
    solves and those that called DAQP itself (the others had their last working set
    verified); yields {"mpc"|"tsid": [solves, DAQP calls]}."""
    counts = {"mpc": [0, 0], "tsid": [0, 0]}
    solve, solve_model = DaqpQp.solve, DaqpQp._solve_model

    def which(G):
        return "tsid" if G.shape[1] == NQ else "mpc"

    def counted_solve(self, H, f, G, *args, **kwargs):
        counts[which(G)][0] += 1
        return solve(self, H, f, G, *args, **kwargs)

    def counted_model(self, H, f, G, *args):
        counts[which(G)][1] += 1
        return solve_model(self, H, f, G, *args)

    DaqpQp.solve, DaqpQp._solve_model = counted_solve, counted_model
    try:
        yield counts
    finally:
        DaqpQp.solve, DaqpQp._solve_model = solve, solve_model


def target_pose() -> RigidTransform:
    X0 = PandaKinematics().ee_pose(HOME_Q)
    return X0.multiply(RigidTransform(RollPitchYaw(0.3, -0.2, 0.3), [0.15, 0.2, -0.15]))


def chapter5_sources() -> tuple:
    """Every chapter-5 set at once: twist/acceleration/jerk capacities, the reachable set,
    a safety box, a virtual wall and the human modulation (a human 1.5 m away)."""
    from drake_lmpc.workspace import (
        AccelerationCapacity,
        HumanVelocityModulation,
        JerkCapacity,
        ReachableSet,
        SafetyBox,
        TwistCapacity,
        VirtualWall,
    )

    return (
        TwistCapacity(),
        AccelerationCapacity(),
        JerkCapacity(),
        ReachableSet(),
        SafetyBox([-0.2, -0.6, 0.05], [0.8, 0.6, 0.9]),
        VirtualWall([0.0, 1.0, 0.0], 0.5),
        HumanVelocityModulation(),
    )


def _cascade_config(solver: str, mpc_period: float, sources, tsid_solver: str) -> CascadeConfig:
    base = CascadeConfig()
    return CascadeConfig(
        mpc=base.mpc.replace(solver=SolverSettings(solver=solver, fallback=None)),
        tsid=dataclasses.replace(
            base.tsid, solver=dataclasses.replace(base.tsid.solver, solver=tsid_solver)
        ),
        mpc_period=mpc_period,
        workspace_sources=sources,
    )


def _simulate(config: CascadeConfig, duration: float, before_advance=lambda: None):
    """Build, initialise, run ``duration`` s from home towards the target; ``(wall seconds,
    MPC failures)``. ``before_advance`` runs after initialisation (to reset counters)."""
    diagram = build_cascade(config)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.GetInputPort("target_pose").FixValue(ctx, target_pose())
    diagram.GetInputPort("external_wrench").FixValue(ctx, np.zeros(6))
    diagram.GetInputPort("human_positions").FixValue(ctx, np.array([1.5, 0.0, 0.5]))
    sim.Initialize()
    before_advance()
    t0 = time.perf_counter()
    sim.AdvanceTo(duration)
    wall = time.perf_counter() - t0
    return wall, float(diagram.GetOutputPort("mpc_status").Eval(ctx)[3])


def realtime_run(
    solver: str, mpc_period: float, duration: float, sources=(), tsid_solver: str = "daqp"
) -> dict:
    """The real-time factor of one run with nothing instrumented (the target's figure)."""
    config = _cascade_config(solver, mpc_period, sources, tsid_solver)
    wall, failures = _simulate(config, duration)
    return {
        "realtime_factor": duration / wall,
        "tick_ms": 1e3 * wall / (duration / 1e-3),
        "mpc_failures": failures,
    }


def run_cascade(
    solver: str, mpc_period: float, duration: float, sources=(), tsid_solver: str = "daqp"
) -> dict:
    """One run with every block's callbacks (and each workspace source) timed: where the
    tick goes. The timers cost a few percent of the tick: :func:`realtime_run` gives the
    real-time factor."""
    config = _cascade_config(solver, mpc_period, sources, tsid_solver)
    with timed_blocks(sources) as calls, qp_rows() as rows, daqp_calls() as daqp:

        def reset():
            for bucket in calls.values():
                bucket.clear()
            rows.clear()
            for c in daqp.values():
                c[:] = [0, 0]

        wall, failures = _simulate(config, duration, reset)
    ticks = duration / 1e-3
    per_source = {
        name.split(":", 1)[1]: 1e3 * sum(calls.pop(name)) / ticks
        for name in [n for n in calls if n.startswith("source:")]
    }
    per_tick = {name: sum(v) / ticks for name, v in calls.items()}
    # the MPC's update evaluates its input ports, i.e. the sensor and the analyzer run
    # inside it: report the MPC's own share
    per_tick["mpc"] -= per_tick["analyzer"] + per_tick["sensor"]
    medians = {name: (statistics.median(v) if v else 0.0) for name, v in calls.items()}
    return {
        "solver": solver + (" + ch5 sets" if sources else ""),
        "tsid_solver": tsid_solver,
        "mpc_rate_hz": round(1.0 / mpc_period),
        "duration_s": duration,
        "wall_s": wall,
        "realtime_factor": duration / wall,
        "tick_ms": 1e3 * wall / ticks,
        "per_tick_ms": {k: 1e3 * v for k, v in per_tick.items()},
        "analyzer_sources_ms": per_source,
        "median_call_ms": {k: 1e3 * v for k, v in medians.items()},
        "mpc_failures": failures,
        "qp_rows_median": float(statistics.median(rows)) if rows else 0.0,
        "daqp_solves_and_calls": {k: list(v) for k, v in daqp.items()},
    }


def interpreter() -> str:
    """The Python running this, and whether its libpython is a shared library (a build
    with ``--enable-shared`` and without profile-guided optimisation, pyenv's default,
    runs this loop about 10 % slower here than Debian's statically linked, PGO/LTO
    ``/usr/bin/python3``: see the README)."""
    try:
        with open("/proc/self/maps") as f:
            shared = "libpython" in f.read()
        linkage = "libpython shared" if shared else "libpython linked in"
    except OSError:
        linkage = "libpython linkage unknown"
    return f"python {sys.version.split()[0]}, {sys.executable}, {linkage}"


def plant_step_ms(duration: float) -> float:
    """The discrete plant alone (same model, 1 ms step), driven by a gravity torque."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 1e-3)
    model = add_panda(plant)
    plant.Finalize()
    plant.SetDefaultPositions(model.model_instance, HOME_Q)
    tau = -PandaDynamics().snapshot(HOME_Q, np.zeros(7)).tau_g
    src = builder.AddSystem(ConstantVectorSource(tau))
    builder.Connect(src.get_output_port(), plant.get_actuation_input_port())
    sim = Simulator(builder.Build())
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(duration)
    return 1e3 * (time.perf_counter() - t0) / (duration / 1e-3)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per run")
    ap.add_argument(
        "--backends", default="daqp,osqp,osqp-persistent,clarabel", help="MPC QP backends"
    )
    ap.add_argument(
        "--tsid-backends",
        default="daqp,osqp",
        help="TSID QP backends: the first with every MPC backend (daqp: the cascade's "
        "default), the others with the first MPC backend",
    )
    ap.add_argument(
        "--repeats", type=int, default=3, help="runs per configuration (the median is shown)"
    )
    ap.add_argument("--json", help="also write the results to this file")
    args = ap.parse_args(argv)
    if not args.duration > 0:
        ap.error(f"--duration must be > 0, got {args.duration}")
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    tsids = [b.strip() for b in args.tsid_backends.split(",") if b.strip()]

    plant_ms = plant_step_ms(args.duration)
    pairs = [(b, tsids[0], 1e-3, ()) for b in backends]
    pairs += [(backends[0], t, 1e-3, ()) for t in tsids[1:]]
    # the cascade's default pair with the MPC at 100 Hz and with every ch. 5 set
    pairs.append((backends[0], tsids[0], 1e-2, ()))
    pairs.append((backends[0], tsids[0], 1e-3, chapter5_sources()))
    pairs.append((backends[0], tsids[0], 1e-2, chapter5_sources()))
    # the machines are shared and noisy: interleave the repeats, keep each median run
    # compiled kernels loaded from the cache and first solves done, outside any figure
    realtime_run(backends[0], 1e-3, min(args.duration, 0.05), chapter5_sources(), tsids[0])
    # each repeat: one run with nothing instrumented (its real-time factor is the one
    # reported) and one with the block timers (the breakdown, and its own tick)
    trials = [[] for _ in pairs]
    for _ in range(args.repeats):
        for i, (b, t, period, sources) in enumerate(pairs):
            plain = realtime_run(b, period, args.duration, sources, tsid_solver=t)
            timed = run_cascade(b, period, args.duration, sources, tsid_solver=t)
            timed["timed_tick_ms"] = timed["tick_ms"]
            plain["mpc_failures"] = max(plain["mpc_failures"], timed["mpc_failures"])
            trials[i].append(timed | plain)
    runs = [
        sorted(rs, key=lambda r: r["realtime_factor"])[len(rs) // 2] | {"repeats": len(rs)}
        for rs in trials
    ]
    for r in runs:
        r["per_tick_ms"]["plant"] = plant_ms
        blocks = sum(r["per_tick_ms"].values())
        r["per_tick_ms"]["framework"] = max(r["timed_tick_ms"] - blocks, 0.0)

    cols = ["mpc", "tsid", "analyzer", "sensor", "wrench", "plant", "framework"]
    print(
        f"ch. 4 cascade, {args.duration:g} s simulated, plant/TSID at 1 kHz, median of "
        f"{args.repeats} interleaved runs ({interpreter()})"
    )
    print("rows: median two-sided rows of the MPC's QP; RTF and tick: a run with nothing")
    print("instrumented; timed: the tick of a run with the block timers, whose breakdown")
    print("follows, ms per 1 ms tick (block totals / ticks; the MPC column excludes the")
    print("sensor and analyzer evaluations its update triggers):")
    header = f"{'MPC backend':<22}{'TSID':<7}{'MPC Hz':>7}{'rows':>6}{'RTF':>7}{'tick':>8}"
    header += f"{'timed':>8}" + "".join(f"{c:>10}" for c in cols)
    print(header)
    for r in runs:
        row = f"{r['solver']:<22}{r['tsid_solver']:<7}{r['mpc_rate_hz']:>7}"
        row += f"{r['qp_rows_median']:>6.0f}"
        row += f"{r['realtime_factor']:>7.2f}"
        row += f"{r['tick_ms']:>8.3f}{r['timed_tick_ms']:>8.3f}"
        row += "".join(f"{r['per_tick_ms'][c]:>10.3f}" for c in cols)
        if r["mpc_failures"]:
            row += f"  ({r['mpc_failures']:.0f} MPC failures)"
        print(row)
    for r in runs:
        if r["analyzer_sources_ms"] and r["mpc_rate_hz"] == 1000:
            parts = ", ".join(f"{k} {v:.3f}" for k, v in r["analyzer_sources_ms"].items())
            print(f"analyzer per source, ms per tick (MPC at 1 kHz): {parts}")
    for r in runs:
        if r["analyzer_sources_ms"] and r["mpc_rate_hz"] == 1000:
            parts = [
                f"{k.upper()} {calls} of {n}"
                for k, (n, calls) in r["daqp_solves_and_calls"].items()
                if n
            ]
            if parts:
                print(
                    "DAQP called (ch. 5 sets, MPC at 1 kHz; the other solves verified the "
                    f"last working set): {', '.join(parts)}"
                )
    # the closed-loop issue's target, for the default cascade and with every ch. 5 set
    for label, with_sets in (("default cascade", False), ("every ch. 5 set", True)):
        rtfs = [
            r["realtime_factor"]
            for r in runs
            if r["mpc_rate_hz"] == 1000 and bool(r["analyzer_sources_ms"]) is with_sets
        ]
        if rtfs:
            best = max(rtfs)
            print(
                f"target real-time factor >= 1.0 with the MPC at 1 kHz, {label}: best "
                f"{best:.2f} -> {'met' if best >= 1.0 else 'not met'}"
            )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"plant_step_ms": plant_ms, "runs": runs}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
