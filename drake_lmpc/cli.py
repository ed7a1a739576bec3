"""The ``drake-lmpc`` command line.

``drake-lmpc COMMAND ...``; each command registers its own argparse subparser in one
``_add_*`` function and sets ``handler`` (called with the parsed arguments and the
parser, returns the exit status). Heavy imports (pydrake, the studies) happen inside the
handlers, so ``--help`` stays fast.

Commands:

- ``study me2 --out DIR [--horizon-ms N] [--limits {collaborative,franka}]``: the
  chapter-2 ME2 propagation study (Table 2.1, Figs 2.10–2.11).
- ``study time-optimality --out DIR [--distance M] [--duration-factor F] [--targets N]``:
  the re-planning MPCs against ruckig, 1-DoF (Fig 3.7) and 6-DoF pose targets.
- ``study position-mpc-polytopes --out DIR [--seed N]``: one position-MPC horizon under
  zonotope and polyhedral constraints (Figs 5.5–5.7).
- ``run moving-target --out DIR [--duration S] [--seed N] [--hold {force,grip}]``: the
  chapter-4 closed-loop experiment (§4.4, Fig 4.5) on the simulated Panda, headless, with
  a progress bar on stderr.
- ``run velocity-modulation | joint-bounds | joint-velocity-modulation --out DIR
  [--duration S]``: the workspace experiments of §3.4 (Fig 3.9) and §5.4.6–5.4.7
  (Figs 5.11–5.14).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["build_parser", "main"]

_LIMIT_CHOICES = ("collaborative", "franka")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be finite and > 0, got {text}")
    return value


def _output_dir(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Path:
    out = Path(args.out).resolve()
    if out.exists() and not out.is_dir():
        parser.error(f"--out {args.out}: exists and is not a directory")
    return out


def _run_study_me2(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.studies.me2 import LIMIT_PRESETS, run_me2_study

    out = Path(args.out).resolve()
    if out.exists() and not out.is_dir():
        parser.error(f"--out {args.out}: exists and is not a directory")
    dt = 1e-3  # the thesis's Δt; --horizon-ms is then the number of steps
    metrics = run_me2_study(
        out,
        horizon_steps=round(args.horizon_ms * 1e-3 / dt),
        dt=dt,
        limits=LIMIT_PRESETS[args.limits],
    )
    print(f"ME2 study ({metrics['horizon_ms']:g} ms horizon) written to {out}:")
    for name in ("metrics.json", "table.md", "errors.png", "horizon_sweep.png"):
        print(f"  {out / name}")
    for e in metrics["trajectories"]:
        lin, ang = e["linear_error_mm"], e["angular_error_deg"]
        print(
            f"  {e['name']}: ME2 linear error avg {lin['avg']:.2f} mm / max {lin['max']:.2f} mm, "
            f"angular avg {ang['avg']:.3f} deg / max {ang['max']:.3f} deg, "
            f"time {100 * e['relative_time']['me2']:.0f} % of exact"
        )
    return 0


def _run_study_time_optimality(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.studies.time_optimality import POSE_TARGETS, run_time_optimality

    out = _output_dir(args, parser)
    if args.duration_factor <= 1.0:
        parser.error(f"--duration-factor must be > 1, got {args.duration_factor}")
    if args.targets > len(POSE_TARGETS):
        parser.error(f"--targets must be at most {len(POSE_TARGETS)}, got {args.targets}")
    metrics = run_time_optimality(
        out,
        distance=args.distance,
        targets=POSE_TARGETS[: args.targets],
        duration_factor=args.duration_factor,
    )
    print(f"time-optimality study written to {out}:")
    for name in ("metrics.json", "fig_3_7.png", "pose_targets.png"):
        print(f"  {out / name}")

    def ratio(r):
        return "not settled" if r is None else f"{r:.3f}x ruckig"

    a = metrics["fig_3_7"]
    print(f"  Fig 3.7, {a['distance_m']:g} m along x, ruckig {a['ruckig']['duration_s']:.3f} s:")
    for name, r in a["runs"].items():
        print(
            f"    {name}: {ratio(r['ratio_to_ruckig'])}, "
            f"max violation {r['violation']['max_constrained']:.1e}"
        )
    for e in metrics["pose_targets"]["targets"]:
        runs = ", ".join(
            f"{name} {ratio(r['ratio_to_ruckig'])} (violation "
            f"{r['violation']['max_constrained']:.1e})"
            for name, r in e["runs"].items()
        )
        print(f"  {e['name']} ({e['displacement_m']:g} m, {e['rotation_rad']:g} rad): {runs}")
    return 0


def _run_study_position_polytopes(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.studies.position_polytopes import run_position_polytopes

    out = _output_dir(args, parser)
    metrics = run_position_polytopes(out, seed=args.seed)
    print(f"position-MPC polytope study written to {out}:")
    print(f"  {out / 'metrics.json'}")
    status = 0
    for s in metrics["scenarios"]:
        if s["status"] != "ok":
            print(f"  Fig {s['figure']} ({s['name']}): solve failed: {s['status']}")
            status = 1
            continue
        print(
            f"  {out / ('fig_' + s['figure'].replace('.', '_') + '.png')}: {s['description']}; "
            f"{1e3 * s['distance_to_nearest_point_m']:.2g} mm from the closest feasible point, "
            f"acceleration saturated at {100 * s['acceleration_saturated_fraction']:.0f} % "
            "of steps"
        )
    return status


def _add_study(commands) -> None:
    study = commands.add_parser(
        "study",
        help="reproduce a numerical study of the thesis",
        description="Reproduce a numerical study of the thesis and write its results.",
    )
    studies = study.add_subparsers(dest="study", metavar="STUDY", required=True)
    me2 = studies.add_parser(
        "me2",
        help="ME2 linear pose propagation in a horizon (Table 2.1, Figs 2.10-2.11)",
        description=(
            "Propagate two Panda end effector motions over receding horizons with the ME2 "
            "approximation (2.81), the closed-form dlog and the exact product of "
            "exponentials (2.82); write metrics.json, table.md, errors.png and "
            "horizon_sweep.png."
        ),
    )
    me2.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    me2.add_argument(
        "--horizon-ms",
        type=_positive_int,
        default=300,
        metavar="N",
        help="horizon length in ms, at a 1 ms step (default: 300, as in the thesis)",
    )
    me2.add_argument(
        "--limits",
        choices=_LIMIT_CHOICES,
        default="collaborative",
        help="Cartesian limits for s(t): the thesis's Table 4.2 (default) or the Franka "
        "manufacturer's Table 5.3",
    )
    me2.set_defaults(handler=_run_study_me2)

    topt = studies.add_parser(
        "time-optimality",
        help="re-planning MPCs against ruckig's time-optimal trajectories (Fig 3.7, 6-DoF)",
        description=(
            "Re-plan a 1-DoF motion along x with the velocity and acceleration MPCs (Fig "
            "3.7) and 6-DoF pose targets with the acceleration MPC (default and thesis "
            "configurations) under Table 4.2, against ruckig; write metrics.json, "
            "fig_3_7.png and pose_targets.png."
        ),
    )
    topt.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    topt.add_argument(
        "--distance",
        type=_positive_float,
        default=0.3,
        metavar="M",
        help="length of the 1-DoF motion in m (default: 0.3)",
    )
    topt.add_argument(
        "--duration-factor",
        type=_positive_float,
        default=3.0,
        metavar="F",
        help="run each simulation for F times ruckig's duration (default: 3)",
    )
    topt.add_argument(
        "--targets",
        type=_positive_int,
        default=3,
        metavar="N",
        help="use the first N of the 6-DoF pose targets (default: all 3)",
    )
    topt.set_defaults(handler=_run_study_time_optimality)

    poly = studies.add_parser(
        "position-mpc-polytopes",
        help="position MPC under zonotope and polyhedral constraints (Figs 5.5-5.7)",
        description=(
            "Solve one 4 s position-MPC horizon (h = 100, T = 40 ms) towards a target "
            "outside the position box in three scenarios: zonotope constraints from rest, "
            "with an initial velocity, and a polyhedral velocity set; write metrics.json "
            "and fig_5_5.png, fig_5_6.png, fig_5_7.png."
        ),
    )
    poly.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    poly.add_argument(
        "--seed",
        type=int,
        default=3,
        metavar="N",
        help="seed of the random velocity polytope of Fig 5.7 (default: 3)",
    )
    poly.set_defaults(handler=_run_study_position_polytopes)


def _run_moving_target(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.scenarios.moving_target import (
        MovingTargetScenario,
        run_moving_target,
        text_progress,
    )

    out = _output_dir(args, parser)
    full = MovingTargetScenario().duration_s
    duration = args.duration
    if duration is not None and duration > full:
        print(
            f"--duration {duration:g} s is longer than the experiment; running its {full:g} s",
            file=sys.stderr,
        )
        duration = None
    total = full if duration is None else duration
    metrics = run_moving_target(
        out,
        duration=duration,
        seed=args.seed,
        progress=text_progress(total, sys.stderr),
        scenario=MovingTargetScenario(hold_model=args.hold),
    )
    print(
        f"moving-target experiment ({metrics['duration_s']:g} s simulated, seed "
        f"{metrics['seed']}, hold model {args.hold}, realtime factor "
        f"{metrics['realtime_factor']:.2f}, {metrics['runtime_s']:.0f} s wall) written to {out}:"
    )
    for name in ("metrics.json", "fig_4_5.png", "fig_4_5_static.png"):
        print(f"  {out / name}")
    for p in metrics["phases"]:
        tr = p.get("tracking_error_mm_outside_hold", p["tracking_error_mm"])
        where = " outside the hold" if "tracking_error_mm_outside_hold" in p else ""
        print(
            f"  {p['name']} ({p['start_s']:g}-{p['end_s']:g} s): tracking error{where} max "
            f"{tr['max']:.3g} mm / mean {tr['mean']:.3g} mm, final target error "
            f"{p['final_target_error_mm']:.3g} mm / {p['final_target_error_rad']:.3g} rad, "
            f"planned-limit excess {p['planned_limit_violation']:.1e}, torque ratio "
            f"{p['max_torque_ratio']:.2f}, MPC failures {p['mpc_failures']}"
        )
    aims = metrics["aims"]
    missed = [k for k, v in aims.items() if k != "all_met" and not v["met"]]
    print("  aims: " + ("all met" if not missed else "missed: " + ", ".join(missed)))
    return 0


def _add_run(commands) -> None:
    run = commands.add_parser(
        "run",
        help="run a closed-loop experiment of the thesis in simulation",
        description="Simulate a closed-loop experiment of the thesis (headless) and write "
        "its results.",
    )
    experiments = run.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    moving = experiments.add_parser(
        "moving-target",
        help="reach a static, a slowly moving and an operator-held brick (section 4.4, Fig 4.5)",
        description=(
            "The chapter-4 experiment: the cascade (MPC h = 5, T = 150 ms, Table 4.2; TSID, "
            "Table 4.1) drives the simulated Panda from home to a static brick, a slowly "
            "moving brick, and a brick moved by an operator who holds the robot for 2 s; "
            "write metrics.json, fig_4_5.png and fig_4_5_static.png."
        ),
    )
    moving.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
    moving.add_argument(
        "--duration",
        type=_positive_float,
        default=None,
        metavar="S",
        help="simulate only the first S seconds, cutting the phases in order (default: all 24 s)",
    )
    moving.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="N",
        help="seed of the operator's random path (default: 0)",
    )
    moving.add_argument(
        "--hold",
        choices=("force", "grip"),
        default="force",
        help="how the operator holds the robot for 2 s: a prescribed 15 N force, ramped "
        "(default), or a hand gripping the end effector where it is (spring-damper, at most "
        "20 N)",
    )
    moving.set_defaults(handler=_run_moving_target)
    for name, (module, function, helptext) in _CH5_EXPERIMENTS.items():
        sub = experiments.add_parser(name, help=helptext, description=helptext)
        sub.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")
        sub.add_argument(
            "--duration",
            type=_positive_float,
            default=None,
            metavar="S",
            help="simulate only the first S seconds (default: the whole experiment)",
        )
        sub.set_defaults(handler=_run_experiment, experiment_module=module, function=function)


# name -> (module, function, help): the chapter-3 and chapter-5 workspace experiments
_CH5_EXPERIMENTS = {
    "velocity-modulation": (
        "drake_lmpc.scenarios.velocity_modulation",
        "run_velocity_modulation",
        "cycle through four poses while a human walks up to the robot and away; the twist "
        "bound follows (3.52) (section 3.4, Fig 3.9)",
    ),
    "joint-bounds": (
        "drake_lmpc.scenarios.joint_bounds",
        "run_joint_bounds",
        "motionless planning near the joint limits with and without the reachable set, and "
        "back and forth with R_q = 0.6 then 1 (section 5.4.6, Figs 5.11-5.12)",
    ),
    "joint-velocity-modulation": (
        "drake_lmpc.scenarios.joint_velocity_modulation",
        "run_joint_velocity_modulation",
        "back and forth with and without re-orientation while R_qd steps 1, 0.5, 0.25, 1 "
        "(section 5.4.7, Figs 5.13-5.14)",
    ),
}


def _run_experiment(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import importlib
    import json

    out = _output_dir(args, parser)
    run = getattr(importlib.import_module(args.experiment_module), args.function)
    metrics = run(out, duration=args.duration)
    print(f"{args.experiment} experiment written to {out}:")
    for path in sorted(out.glob("*")):
        print(f"  {path}")
    aims = metrics.get("aims")
    if isinstance(aims, dict):
        missed = [k for k, v in aims.items() if k != "all_met" and not _met(v)]
        print("  aims: " + ("all met" if not missed else "missed: " + ", ".join(missed)))
    else:
        print("  metrics: " + json.dumps({k: metrics[k] for k in list(metrics)[:4]}, default=str))
    return 0


def _met(v) -> bool:
    return bool(v.get("met", True)) if isinstance(v, dict) else bool(v)


def build_parser() -> argparse.ArgumentParser:
    """The ``drake-lmpc`` argument parser with every command registered."""
    parser = argparse.ArgumentParser(
        prog="drake-lmpc",
        description="Linear MPC on SE(3) for collaborative robots, on Drake.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_study(commands)
    _add_run(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``drake-lmpc`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    return args.handler(args, parser)


if __name__ == "__main__":
    sys.exit(main())
