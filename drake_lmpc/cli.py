"""The ``drake-lmpc`` command line.

``drake-lmpc COMMAND ...``; each command registers its own argparse subparser in one
``_add_*`` function and sets ``handler`` (called with the parsed arguments and the
parser, returns the exit status). Heavy imports (pydrake, the studies) happen inside the
handlers, so ``--help`` stays fast.

Commands:

- ``study me2 --out DIR [--horizon-ms N] [--limits {collaborative,franka}]``: the
  chapter-2 ME2 propagation study (Table 2.1, Figs 2.10–2.11).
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


def build_parser() -> argparse.ArgumentParser:
    """The ``drake-lmpc`` argument parser with every command registered."""
    parser = argparse.ArgumentParser(
        prog="drake-lmpc",
        description="Linear MPC on SE(3) for collaborative robots, on Drake.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_study(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``drake-lmpc`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    return args.handler(args, parser)


if __name__ == "__main__":
    sys.exit(main())
