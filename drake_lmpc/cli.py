"""The ``drake-lmpc`` command line.

``drake-lmpc COMMAND ...``; each command registers its own argparse subparser in one
``_add_*`` function and sets ``handler`` (called with the parsed arguments and the
parser, returns the exit status). Heavy imports (pydrake, the scenarios) happen inside
the handlers, so ``--help`` and ``list`` stay fast. The scenarios and the per-run
plumbing live in :mod:`drake_lmpc.runner`; configuration files in :mod:`drake_lmpc.config`.

Commands:

- ``list``: every scenario, one a line, with what it shows and its thesis figure.
- ``run SCENARIO [--duration S] [--meshcat] [--realtime R] [--config FILE] [--out DIR]``:
  simulate a scenario (headless unless ``--meshcat``; a progress bar on stderr) and write
  ``metrics.json``, its figures, ``diagram.svg`` and ``replay.html`` into ``DIR``
  (default ``results/SCENARIO``). ``--config`` is a YAML mapping of the scenario
  dataclass's fields; ``--realtime R`` paces the simulation at R × real time. Scenario
  options: ``moving-target --seed N --hold {force,grip}``, ``velocity-modulation
  --cascade {ch4,ch3}``.
- ``run moving-target --station lcm [--lcm-url URL] [--driver-sim] [--qd-margin S]
  [--cpus LIST] [--rt-priority N]``: the scenario's controller on the LCM station, against
  a Panda driver (the real one, or the simulated one in-process with ``--driver-sim``),
  paced by the wall clock, on the CPUs ``--cpus`` lists, under ``SCHED_FIFO`` at
  ``--rt-priority``; ``metrics.json`` gains the loop's ``"realtime"`` figures.
- ``sweep SCENARIO [--config BASE] --grid KEY=V1,V2,... [--grid ...] [--seeds N]
  [--workers K] [--ray [ADDRESS]] [--duration S] [--timeout S] [--artefacts] [--out DIR]``:
  many runs of a scenario, the product of the grids times the seeds
  (:mod:`drake_lmpc.sweep`), on local worker processes or Ray; ``runs.csv``,
  ``summary.md`` and a figure per axis into ``DIR`` (default ``results/sweep/SCENARIO``);
  the same command again resumes.
- ``driver-sim [--lcm-url URL] [--duration S] [--expire-sec S] [--low-pass-hz HZ]
  [--delay-ms MS] [--drop-rate P] [--seed N] [--no-limit-rate] [--json FILE]
  [--cpus LIST] [--rt-priority N]``: the simulated Panda driver as a program.
- ``lcm-hub [--host H] [--port P] [--cpus LIST] [--rt-priority N]``: a relay for LCM's ``tcpq://``
  transport, so that the controller and ``driver-sim`` talk between processes without a
  multicast group.
- ``graph SCENARIO [--format dot|svg|png] --out FILE [--config FILE]``: the scenario's
  Drake diagram, ``GetGraphvizString()`` as text or rendered by Graphviz ``dot``.
- ``bench [NAME] [--full] [-- ARGS]``: list the benchmarks of the source checkout's
  ``benchmarks/`` or run one (quick settings unless ``--full`` or ARGS).
- ``study me2 --out DIR [--horizon-ms N] [--limits {collaborative,franka}]``: the
  chapter-2 ME2 propagation study (Table 2.1, Figs 2.10–2.11).
- ``study time-optimality --out DIR [--distance M] [--duration-factor F] [--targets N]``:
  the re-planning MPCs against ruckig, 1-DoF (Fig 3.7) and 6-DoF pose targets.
- ``study velocity-bound-step --out DIR``: successive horizons of the ch. 4 MPC while its
  linear twist bound steps down and back up mid-motion (Fig 4.3).
- ``study position-mpc-polytopes --out DIR [--seed N]``: one position-MPC horizon under
  zonotope and polyhedral constraints (Figs 5.5–5.7).
- ``study geodesic --out DIR``: the geodesic and a straight line in log(X) seen through
  the ch. 3 and ch. 4 lifts (Fig 3.3).
- ``study capacity-polytopes --out DIR``: the twist capacity and the reachable set at two
  configurations, drawn in 3-D (Figs 5.3–5.4).
- ``study viable-sets --out DIR``: the plain and the viable joint sets (5.95) on the same
  motion into a joint bound (§5.5's missing validation).
- ``study smooth-stopping --out DIR``: jerk-bounded stops from the thesis's initial
  states against ruckig's, and Table 5.6 (§5.5, App. E, Figs 5.17–5.21).

``--out DIR`` of ``run`` and ``study`` is checked before anything runs (a directory that
can be written, empty, new, or holding an earlier run of the same scenario or study) and
receives the run's files only when the run is complete (:mod:`drake_lmpc.results`): it
holds either the previous complete run or the new one.

Exit status (:data:`EXIT_CODES`): 0 the run is complete and met its aims (or has none, or
``--duration`` cut it short, when they are not judged; a sweep: every run finished), 1 it
is complete and missed an aim (a sweep: a run failed), 2 a usage, configuration or
``--out`` error (nothing ran), 130 interrupted (Ctrl-C;
``--out`` keeps what it had).
"""

from __future__ import annotations

import argparse
import json
import sys
from contextlib import contextmanager
from pathlib import Path

__all__ = ["EXIT_CODES", "build_parser", "main"]

EXIT_CODES = {"ok": 0, "aims_missed": 1, "usage": 2, "interrupted": 130}

_LIMIT_CHOICES = ("collaborative", "franka")
REALISM_CHOICES = ("ideal", "lab")  # station.realism.REALISM_PRESETS (not imported: --help)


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


@contextmanager
def _study_output(out: Path, study: str):
    """:func:`~drake_lmpc.results.staged_output` for ``study NAME``, whose metrics.json is
    stamped with the study's name (what a later run into the same folder checks)."""
    from drake_lmpc.results import staged_output

    name = f"study {study}"
    with staged_output(out, name) as tmp:
        yield tmp
        path = tmp / "metrics.json"
        metrics = json.loads(path.read_text())
        metrics["run"] = {"scenario": name}
        path.write_text(json.dumps(metrics, indent=2, default=str) + "\n")


def _run_study_me2(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.studies.me2 import run_me2_study
    from drake_lmpc.studies.me2_propagation import LIMIT_PRESETS

    out = Path(args.out).resolve()
    dt = 1e-3  # the thesis's Δt; --horizon-ms is then the number of steps
    with _study_output(out, "me2") as tmp:
        metrics = run_me2_study(
            tmp,
            horizon_steps=round(args.horizon_ms * 1e-3 / dt),
            dt=dt,
            limits=LIMIT_PRESETS[args.limits],
        )
    print(f"ME2 study ({metrics['horizon_ms']:g} ms horizon) written to {out}:")
    for name in ("metrics.json", "table.md", "time_scaling.png", "errors.png",
                 "horizon_sweep.png"):  # fmt: skip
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
    with _study_output(out, "time-optimality") as tmp:
        metrics = run_time_optimality(
            tmp,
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
    with _study_output(out, "position-mpc-polytopes") as tmp:
        metrics = run_position_polytopes(tmp, seed=args.seed)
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


def _run_study_robustness(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.studies.robustness import PAYLOAD_AIM_KG, run_robustness
    from drake_lmpc.sweep import default_jobs

    out = _output_dir(args, parser)
    jobs = args.jobs if args.jobs is not None else default_jobs()

    def progress(done, failed, remaining, eta):
        print(f"  {done}/{done + remaining} runs done ({failed} failed), ETA {eta:.0f} s",
              file=sys.stderr, flush=True)  # fmt: skip

    with _study_output(out, "robustness") as tmp:
        m = run_robustness(tmp, runs=args.runs, seed=args.seed, duration=args.duration,
                           jobs=jobs, progress=progress)  # fmt: skip
    print(f"robustness study ({args.runs} runs, {jobs} at a time) written to {out}:")
    for name in ("runs.csv", "summary.md", "metrics.json", "robustness.png"):
        print(f"  {out / name}")
    s = m["summary"]
    light = s["payload_at_most_1kg"]

    def g(v, spec=".3g"):
        return "-" if v is None else format(v, spec)

    print(f"  aims met in {s['aims_met']}/{args.runs} runs ({s['failed']} failed); with "
          f"payload <= {PAYLOAD_AIM_KG:g} kg: {light['aims_met']}/{light['runs']}")  # fmt: skip
    print(f"  worst: tracking {g(s['tracking_max_mm'])} mm, static final "
          f"{g(s['static_final_mm'])} mm / {g(s['static_final_rad'])} rad, q_dot ratio "
          f"{g(s['max_qd_ratio_unpushed'], '.3f')}, torque ratio "
          f"{g(s['max_tau_ratio'], '.3f')}")  # fmt: skip
    if s["failed"]:
        return EXIT_CODES["aims_missed"]
    if args.duration is not None:
        return 0  # shortened runs: aims not judged
    return 0 if light["aims_met"] == light["runs"] else EXIT_CODES["aims_missed"]


def _run_study_geodesic(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.studies.geodesic_paths import run_geodesic_study

    out = _output_dir(args, parser)
    with _study_output(out, "geodesic") as tmp:
        metrics = run_geodesic_study(tmp)
    _written("geodesic study", out, ("metrics.json", "fig_3_3.png"))
    for name, p in metrics["paths"].items():
        bends = ", ".join(f"{v:.2g} lifted at the {k.split('lift at the ')[1]}"
                          for k, v in p.items() if k.startswith("max_chord"))  # fmt: skip
        print(f"  {name}: {p['translation_m']:.3f} m, {p['rotation_rad']:.3f} rad travelled; "
              f"largest distance from a straight line: {bends}")  # fmt: skip
    return _checks_status(metrics)


def _run_study_smooth_stopping(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.studies.smooth_stopping import run_smooth_stopping_study

    out = _output_dir(args, parser)
    with _study_output(out, "smooth-stopping") as tmp:
        metrics = run_smooth_stopping_study(tmp)
    _written("smooth-stopping study", out, ("metrics.json", "table.md", "stopping.png"))
    for name, c in metrics["cases"].items():
        print(f"  {c['figure']} ({name}): v0 {c['qd0']:g}, a0 {c['qdd0']:g}: stages "
              f"{c['stages']}, {c['duration']:.3f} (ruckig {c['ruckig']['duration']:.3f}), "
              f"displacement {c['displacement']:.3f}, peak speed "
              f"{c['peak_speed']:.2f} v_M")  # fmt: skip
    return _checks_status(metrics)


def _run_study_bound_step(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.studies.bound_step import run_bound_step_study

    out = _output_dir(args, parser)
    with _study_output(out, "velocity-bound-step") as tmp:
        m = run_bound_step_study(tmp)
    _written("velocity-bound-step study", out, ("metrics.json", "fig_4_3.png"))
    b, c = m["bound"], m["covered_per_horizon_m"]
    print(f"  bound {b['v_max_m_s']:g} -> {b['v_low_m_s']:g} m/s at {b['t_down_s']:g} s: "
          f"within 5 % of it after {m['time_to_within_5_percent_of_the_new_bound_s']:.3f} s (model "
          f"{m['model_time_s']:.3f} s); a horizon covers {c['before']:.3f} m before, "
          f"{c['low_bound']:.4f} m under it; {m['failures']} failed solves")  # fmt: skip
    return _checks_status(m)


def _run_study_capacity_polytopes(args: argparse.Namespace, parser) -> int:
    from drake_lmpc.studies.capacity_polytopes import run_capacity_polytopes_study

    out = _output_dir(args, parser)
    with _study_output(out, "capacity-polytopes") as tmp:
        m = run_capacity_polytopes_study(tmp)
    _written("capacity-polytopes study", out,
             ("metrics.json", "fig_5_3.png", "fig_5_4.png", "fig_5_22.png"))  # fmt: skip
    for name, c in m["configurations"].items():
        tw, r = c["twist_translation"], c["reachable_translation"]
        print(f"  {name}: twist x 0.15 s {tw['volume']:.3g} m³ ({tw['facets']} facets), "
              f"reachable {r['volume']:.3g} m³, nearest facet "
              f"{r['nearest_facet']:.3g} m")  # fmt: skip
    return _checks_status(m)


def _run_study_viable_sets(args: argparse.Namespace, parser) -> int:
    from drake_lmpc.studies.viable_sets import run_viable_sets_study

    out = _output_dir(args, parser)
    with _study_output(out, "viable-sets") as tmp:
        m = run_viable_sets_study(tmp)
    _written("viable-sets study", out, ("metrics.json", "viable_sets.png"))
    for name, r in m["runs"].items():
        print(f"  {name} sets: joint {r['closest_joint']} within 1 mm of its bound at "
              f"{r['speed_within_1mm_rad_s']:.3f} rad/s; worst viability slack "
              f"{1e3 * r['worst_viability_slack_rad']:.3g} mrad; {r['mpc_failures']} MPC "
              "failures")  # fmt: skip
    return _checks_status(m)


# name: (what it shows, the thesis's reference), for the parsers' help and `list`
STUDIES = {
    "me2": ("ME2 linear pose propagation in a horizon", "§2.5, Table 2.1, Figs 2.9-2.11"),
    "time-optimality": ("re-planning MPCs against ruckig's time-optimal trajectories",
                        "Fig 3.7, 6-DoF targets"),  # fmt: skip
    "geodesic": ("the geodesic and a straight line in log(X), through both lifts",
                 "§3.3, Fig 3.3"),  # fmt: skip
    "velocity-bound-step": ("successive horizons while the twist bound steps down and up",
                            "§4.4, Fig 4.3 (a, b)"),  # fmt: skip
    "position-mpc-polytopes": ("position MPC under zonotope and polyhedral constraints",
                               "§5.3.5, Figs 5.5-5.7"),  # fmt: skip
    "capacity-polytopes": ("the twist capacity and the reachable set at two configurations, "
                           "in 3-D, and from the viable joint sets",
                           "§5.2, §5.5, Figs 5.3-5.4, 5.22"),  # fmt: skip
    "viable-sets": ("the plain and the viable joint sets on one motion into a joint bound",
                    "§5.5, (5.95), the validation it lacks"),  # fmt: skip
    "smooth-stopping": ("jerk-bounded stops of a joint against ruckig's; the stages by sign",
                        "§5.5, App. E, Figs 5.17-5.21, Table 5.6"),  # fmt: skip
    "robustness": ("moving-target over seeded draws of the lab robot (payload, friction, "
                   "delay, noise)", "§4.4, Fig 4.5 aims"),
}


def _plain_study(studies, name: str, handler, description: str) -> None:
    """``study NAME --out DIR``, a study without options of its own."""
    p = studies.add_parser(name, help=_study_help(name), description=description)
    _out_option(p, name)
    p.set_defaults(handler=handler)


def _written(what: str, out: Path, names) -> None:
    print(f"{what} written to {out}:")
    for name in names:
        print(f"  {out / name}")


def _checks_status(metrics: dict) -> int:
    """Print the study's failed checks; 1 if there are any, else 0."""
    failed = [k for k, ok in metrics["checks"].items() if not ok]
    for k in failed:
        print(f"  check failed: {k}")
    return 1 if failed else 0


def _study_help(name: str) -> str:
    summary, reference = STUDIES[name]
    return f"{summary} ({reference})"


def _add_study(commands) -> None:
    study = commands.add_parser(
        "study",
        help="reproduce a numerical study of the thesis",
        description="Reproduce a numerical study of the thesis and write its results.",
    )
    studies = study.add_subparsers(dest="study", metavar="STUDY", required=True)
    me2 = studies.add_parser(
        "me2",
        help=_study_help("me2"),
        description=(
            "Propagate two Panda end effector motions over receding horizons with the ME2 "
            "approximation (2.81), the closed-form dlog and the exact product of "
            "exponentials (2.82); write metrics.json, table.md, errors.png and "
            "horizon_sweep.png."
        ),
    )
    _out_option(me2, "me2")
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
        help=_study_help("time-optimality"),
        description=(
            "Re-plan a 1-DoF motion along x with the velocity and acceleration MPCs (Fig "
            "3.7) and 6-DoF pose targets with the acceleration MPC (default and thesis "
            "configurations) under Table 4.2, against ruckig; write metrics.json, "
            "fig_3_7.png and pose_targets.png."
        ),
    )
    _out_option(topt, "time-optimality")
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

    _plain_study(
        studies,
        "geodesic",
        _run_study_geodesic,
        (
            "Two paths between poses 0.71 m and 0.94 rad apart (the ME2 study's traj-1 "
            "displacement): the geodesic and the straight line in the identity's tangent "
            "space, mapped through the lift at the target (ch. 3) and at the current pose "
            "(ch. 4); write metrics.json and fig_3_3.png."
        ),
    )

    _plain_study(
        studies,
        "velocity-bound-step",
        _run_study_bound_step,
        (
            "A free-floating end effector sent 0.46 m and 0.4 rad away by the default "
            "acceleration MPC, re-planned every 10 ms, while its linear twist bound steps from "
            "0.2 to 0.05 m/s at 0.8 s and back at 1.8 s; write metrics.json and fig_4_3.png."
        ),
    )

    _plain_study(
        studies,
        "capacity-polytopes",
        _run_study_capacity_polytopes,
        (
            "The translational and rotational parts of the twist capacity (5.8) x 0.15 s and "
            "of the linearised reachable set (5.21), J x 0.15, at the home configuration, an "
            "arbitrary one and one near the joint limits, and both from the viable joint sets "
            "(5.95) near the limits; write metrics.json, fig_5_3.png, fig_5_4.png and "
            "fig_5_22.png."
        ),
    )

    _plain_study(
        studies,
        "viable-sets",
        _run_study_viable_sets,
        (
            "The ch. 4 cascade with Table 5.3's Cartesian limits sent past its shoulder's "
            "bound twice, with the plain sets (reachable set, twist capacity) and with the "
            "viable ones of (5.95): where a stop within the joint limits (5.3) no longer "
            "fits before the bound, the joint's speed at it, MPC failures; write "
            "metrics.json and viable_sets.png."
        ),
    )
    _plain_study(
        studies,
        "smooth-stopping",
        _run_study_smooth_stopping,
        (
            "The time-optimal jerk-bounded stop of one joint (App. E) from the initial states "
            "of Figs 5.17-5.21, in units of its limits, against ruckig's and a fixed-step "
            "integration; the stages by the signs of v0 and a0 (Table 5.6); the Panda's "
            "contraction (5.95); write metrics.json, table.md and stopping.png."
        ),
    )

    poly = studies.add_parser(
        "position-mpc-polytopes",
        help=_study_help("position-mpc-polytopes"),
        description=(
            "Solve one 4 s position-MPC horizon (h = 100, T = 40 ms) towards a target "
            "outside the position box in three scenarios: zonotope constraints from rest, "
            "with an initial velocity, and a polyhedral velocity set; write metrics.json "
            "and fig_5_5.png, fig_5_6.png, fig_5_7.png."
        ),
    )
    _out_option(poly, "position-mpc-polytopes")
    poly.add_argument(
        "--seed",
        type=int,
        default=3,
        metavar="N",
        help="seed of the random velocity polytope of Fig 5.7 (default: 3)",
    )
    poly.set_defaults(handler=_run_study_position_polytopes)

    rob = studies.add_parser(
        "robustness",
        help=_study_help("robustness"),
        description=(
            "Run the moving-target experiment once per seeded draw of the simulated lab "
            "robot (payload 0-1.5 kg, friction x0.7-1.3, delay 0-2 ms, noise on/off), the "
            "runs side by side on this machine's cores (a sweep); write runs.csv (a row a "
            "run), summary.md, metrics.json, robustness.png and each run's own folder under "
            "runs/."
        ),
    )
    _out_option(rob, "robustness")
    rob.add_argument("--runs", type=_positive_int, default=16, metavar="N",
                     help="number of draws (default: 16)")  # fmt: skip
    rob.add_argument("--seed", type=int, default=0, metavar="N",
                     help="seed of the draws (default: 0)")  # fmt: skip
    rob.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                     help="simulate only the first S seconds of each run (its aims are "
                     "then not judged)")  # fmt: skip
    rob.add_argument("--jobs", type=_positive_int, default=None, metavar="N",
                     help="runs at a time (default: one a core)")  # fmt: skip
    rob.set_defaults(handler=_run_study_robustness)


def _out_option(parser: argparse.ArgumentParser, study: str) -> None:
    default = Path("results/study") / study
    parser.add_argument(
        "--out", type=Path, default=default, metavar="DIR",
        help=f"output directory (default: {default})",
    )  # fmt: skip


# --------------------------------------------------------------------------- run


def _nonnegative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not (value >= 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"must be finite and >= 0, got {text}")
    return value


def _print_moving_target(metrics: dict) -> None:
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


def _print_requests(name: str, summary: dict) -> None:
    def fmt(v, spec):
        return "-" if v is None else format(v, spec)

    print(
        f"  {name}: reached {summary['reached']}/{summary['requests']} targets, slowest in "
        f"{fmt(summary['max_reach_time_s'], '.3g')} s, worst final error "
        f"{fmt(summary['max_final_error_mm'], '.3g')} mm / "
        f"{fmt(summary['max_final_error_rad'], '.3g')} rad, peak twist / bound "
        f"{fmt(summary['peak_twist_ratio'], '.3f')} (planned "
        f"{fmt(summary['peak_planned_twist_ratio'], '.3f')})"
    )


def _print_summary(name: str, metrics: dict) -> bool:
    """Print the run's summary; whether it met its aims (True when it has none)."""
    if name == "moving-target":
        _print_moving_target(metrics)
    elif name == "back-and-forth":
        for variant, v in metrics["variants"].items():
            _print_requests(variant, v["summary"])
    elif name == "velocity-cascade":
        _print_requests("targets", metrics["summary"])
    aims = metrics.get("aims")
    if isinstance(aims, dict):
        missed = [k for k, v in aims.items() if k != "all_met" and not _met(v)]
        print("  aims: " + ("all met" if not missed else "missed: " + ", ".join(missed)))
        return not missed
    return True


def _met(v) -> bool:
    return bool(v.get("met", True)) if isinstance(v, dict) else bool(v)


def _wait_for_viewer(meshcat) -> None:
    """Keep a live Meshcat open after the run until the user presses Enter (on a terminal)."""
    if not sys.stdin.isatty():
        return
    try:
        input(f"Meshcat still at {meshcat.web_url()}; press Enter to quit. ")
    except (EOFError, KeyboardInterrupt):
        pass


def _run_scenario(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.config import ConfigError
    from drake_lmpc.runner import SCENARIOS, run_scenario, scenario_defaults

    name = args.scenario
    spec = SCENARIOS[name]
    out = Path(args.out if args.out is not None else Path("results") / name).resolve()
    if out.exists() and not out.is_dir():
        parser.error(f"--out {args.out}: exists and is not a directory")
    try:
        scenario = scenario_defaults(name, args.config)
    except ConfigError as e:
        print(f"drake-lmpc run {name}: --config {e}", file=sys.stderr)
        return 2
    options = {k: getattr(args, k) for k in spec.options if getattr(args, k, None) is not None}
    lcm_only = ("lcm_url", "driver_sim", "qd_margin")
    if options.get("station") != "lcm" and any(k in options for k in lcm_only):
        parser.error("--lcm-url, --driver-sim and --qd-margin need --station lcm")
    if "qd_margin" in options:
        from drake_lmpc.station.lcm import LcmStationConfig

        try:
            LcmStationConfig(qd_margin=options["qd_margin"])
        except ValueError as e:
            parser.error(f"--qd-margin: {e}")
    if options.get("station") == "lcm" and "realism" in options and "driver_sim" not in options:
        parser.error("--realism is the simulated robot's: with --station lcm it needs "
                     "--driver-sim")  # fmt: skip
    if getattr(args, "cpus", None) is not None:
        if options.get("station") != "lcm":
            parser.error("--cpus needs --station lcm")
        _pin(args.cpus, parser)
    if getattr(args, "rt_priority", None) is not None:
        if options.get("station") != "lcm":
            parser.error("--rt-priority needs --station lcm")
        if options.get("driver_sim"):
            parser.error("--rt-priority is for a driver elsewhere: the in-process simulated "
                         "driver (--driver-sim) spins between the loop's periods on its "
                         "thread, which under SCHED_FIFO the kernel throttles; run "
                         "drake-lmpc driver-sim as a program instead")  # fmt: skip
        _realtime(args.rt_priority, parser)
    meshcat = None
    if args.meshcat or name == "interactive":
        from drake_lmpc.viz import make_meshcat

        meshcat = make_meshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    if name == "moving-target" and args.duration is not None:
        if args.duration > scenario.duration_s:
            print(
                f"--duration {args.duration:g} s is longer than the experiment; running its "
                f"{scenario.duration_s:g} s",
                file=sys.stderr,
            )
    result = run_scenario(
        name,
        out,
        scenario=scenario,
        config_file=args.config,
        duration=args.duration,
        meshcat=meshcat,
        realtime=args.realtime,
        options=options,
    )
    m = result.metrics
    extra = ""
    if m.get("realtime_factor") is not None:
        extra = f", realtime factor {m['realtime_factor']:.2f}"
    print(
        f"{name} ({spec.figure}; {m['run']['wall_time_s']:.0f} s wall{extra}) written to "
        f"{result.out}:"
    )
    for path in result.files:
        print(f"  {path}")
    for w in result.warnings:
        print(f"warning: {w}", file=sys.stderr)
    met = _print_summary(name, m)
    shortened = spec.simulated(scenario, args.duration) < spec.simulated(scenario, None)
    if shortened and not met:
        print("  (--duration cut the experiment short: its aims are not judged)")
    if args.meshcat and meshcat is not None:
        _wait_for_viewer(meshcat)
    return EXIT_CODES["ok"] if met or shortened else EXIT_CODES["aims_missed"]


def _add_run(commands) -> None:
    from drake_lmpc.runner import SCENARIOS

    run = commands.add_parser(
        "run",
        help="run a scenario of the thesis in simulation",
        description="Simulate a scenario of the thesis (headless unless --meshcat) and write "
        "metrics.json, its figures, diagram.svg and replay.html into --out.",
    )
    experiments = run.add_subparsers(dest="scenario", metavar="SCENARIO", required=True)
    for name, spec in SCENARIOS.items():
        sub = experiments.add_parser(
            name,
            help=f"{spec.summary} ({spec.figure})",
            description=f"{spec.summary} ({spec.figure}). Configure it with --config FILE: a "
            f"YAML mapping of {spec.dataclass} fields.",
        )
        sub.add_argument(
            "--out",
            type=Path,
            default=None,
            metavar="DIR",
            help=f"output directory (default: results/{name})",
        )
        sub.add_argument(
            "--duration",
            type=_positive_float,
            default=None,
            metavar="S",
            help="simulate only the first S seconds (default: the whole scenario)",
        )
        sub.add_argument(
            "--config",
            type=Path,
            default=None,
            metavar="FILE",
            help="YAML file of scenario fields; unknown keys, wrong types and out-of-range "
            "values are refused",
        )
        sub.add_argument(
            "--meshcat",
            action="store_true",
            help="draw into a live Meshcat (its URL is printed) and keep it open at the end",
        )
        sub.add_argument(
            "--realtime",
            type=_nonnegative_float,
            default=None,
            metavar="R",
            help="pace the simulation at R x real time (default: as fast as possible; "
            "interactive: 1)",
        )
        if "seed" in spec.options:
            sub.add_argument(
                "--seed",
                type=int,
                default=None,
                metavar="N",
                help="seed of the operator's random path (default: 0)",
            )
        if "hold" in spec.options:
            sub.add_argument(
                "--hold",
                choices=("force", "grip"),
                default=None,
                help="how the operator holds the robot for 2 s: a prescribed 15 N force, "
                "ramped (the default), or a hand gripping the end effector where it is "
                "(spring-damper, at most 20 N); overrides hold_model of --config",
            )
        if "cascade" in spec.options:
            sub.add_argument(
                "--cascade",
                choices=("ch4", "ch3"),
                default=None,
                help="ch4: acceleration MPC + TSID at 1 kHz (default); ch3: velocity MPC at "
                "50 Hz + IK",
            )
        if "station" in spec.options:
            sub.add_argument(
                "--station",
                choices=("sim", "lcm"),
                default=None,
                help="sim: the in-process plant (default); lcm: a Panda driver on LCM "
                "(lcmt_panda_status / lcmt_panda_command, torque mode), paced by the wall "
                "clock: the real driver on a lab network, or the simulated one with "
                "--driver-sim",
            )
            sub.add_argument(
                "--lcm-url",
                default=None,
                metavar="URL",
                help="LCM URL of --station lcm (default: LCM's own, or memq:// with "
                "--driver-sim)",
            )
            sub.add_argument(
                "--driver-sim",
                action="store_true",
                default=None,
                help="with --station lcm: run the simulated Panda driver in this process, on "
                "an in-process memq:// bus (the scenario's push reaches its plant)",
            )
            sub.add_argument(
                "--qd-margin",
                type=float,
                default=None,
                metavar="SHARE",
                help="with --station lcm: the share of q̇_max the tracker keeps off, in "
                "[0, 0.5) (default 0.02; LcmStationConfig.qd_margin)",
            )
            sub.add_argument(
                "--cpus",
                default=None,
                metavar="LIST",
                help="with --station lcm: run this process on these CPUs only (Linux), e.g. a "
                "core of its own for the real-time loop: 0, 1,3 or 2-3 (default: any)",
            )
            sub.add_argument(
                "--rt-priority",
                type=int,
                default=None,
                metavar="N",
                help="with --station lcm: run this process under SCHED_FIFO at priority N "
                "(Linux; needs OPENBLAS_NUM_THREADS=1 and the right to, e.g. root or "
                "ulimit -r) so that no other task on its CPU delays the loop",
            )
        if "realism" in spec.options:
            sub.add_argument(
                "--realism",
                choices=REALISM_CHOICES,
                default=None,
                help="the simulated robot: ideal (the nominal Panda, default) or lab "
                "(friction, an unknown payload, mass spread, actuation lag, sensor noise)",
            )
        module, function = spec.entry_point
        sub.set_defaults(handler=_run_scenario, experiment_module=module, function=function)


# --------------------------------------------------------------------------- list, graph


def _list(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.runner import SCENARIOS

    width = max(len(n) for n in (*SCENARIOS, *(f"study {s}" for s in STUDIES)))
    for name, spec in SCENARIOS.items():
        print(f"{name:<{width}}  {spec.summary} [{spec.figure}]")
    for name, (summary, reference) in STUDIES.items():
        print(f"{'study ' + name:<{width}}  {summary} [{reference}]")
    return 0


def _add_list(commands) -> None:
    p = commands.add_parser(
        "list",
        help="list the scenarios of 'run' and 'graph', and the studies",
        description="List every scenario, then every study, one a line: name, what it "
        "shows, thesis reference.",
    )
    p.set_defaults(handler=_list)


def _graph(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.config import ConfigError
    from drake_lmpc.runner import GraphvizError, build_diagram, scenario_defaults, write_graph

    try:
        scenario = scenario_defaults(args.scenario, args.config)
    except ConfigError as e:
        print(f"drake-lmpc graph {args.scenario}: --config {e}", file=sys.stderr)
        return 2
    try:
        path = write_graph(build_diagram(args.scenario, scenario), args.out, args.format)
    except GraphvizError as e:
        print(f"drake-lmpc graph: {e}", file=sys.stderr)
        return 1
    print(f"{args.scenario} diagram ({args.format or path.suffix.lstrip('.')}) written to {path}")
    return 0


def _add_graph(commands) -> None:
    from drake_lmpc.runner import GRAPH_FORMATS, SCENARIOS

    p = commands.add_parser(
        "graph",
        help="write a scenario's Drake diagram as Graphviz dot, SVG or PNG",
        description="Build the diagram that a scenario simulates and write "
        "Diagram.GetGraphvizString(), as dot text or rendered by Graphviz's dot.",
    )
    p.add_argument("scenario", choices=list(SCENARIOS), metavar="SCENARIO")
    p.add_argument(
        "--format",
        choices=GRAPH_FORMATS,
        default=None,
        help="dot (text), svg or png (need Graphviz's dot); default: from --out's suffix",
    )
    p.add_argument("--out", required=True, type=Path, metavar="FILE", help="output file")
    p.add_argument("--config", type=Path, default=None, metavar="FILE", help="scenario YAML")
    p.set_defaults(handler=_graph)


# --------------------------------------------------------------------------- bench

# name -> the quick settings `drake-lmpc bench NAME` passes (--full: the script's defaults)
BENCHMARKS = {
    "mpc_solve": ["--quick"],
    "closed_loop": [
        "--duration",
        "0.5",
        "--repeats",
        "1",
        "--backends",
        "daqp",
        "--tsid-backends",
        "daqp",
    ],
    "polytopes": ["--calls", "300"],
    "soak": ["--minutes", "0.5"],
    "realtime": ["--duration", "5", "--only-default"],
    "sweep": ["--repeats", "1", "--runs-seconds", "0.5"],
    "jitter": ["--duration", "2"],
}


def _benchmarks_dir() -> Path | None:
    """``benchmarks/`` of the source checkout: next to the package, or in the current
    directory (it is not installed with the wheel)."""
    here = Path(__file__).resolve().parent.parent / "benchmarks"
    for d in (here, Path.cwd() / "benchmarks"):
        if all((d / f"{n}.py").is_file() for n in BENCHMARKS):
            return d
    return None


def _doc_line(path: Path) -> str:
    import ast

    doc = ast.get_docstring(ast.parse(path.read_text())) or ""
    return doc.strip().splitlines()[0] if doc.strip() else ""


def _bench(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    import subprocess

    d = _benchmarks_dir()
    if d is None:
        print(
            "drake-lmpc bench: benchmarks/ not found; it ships with the source checkout, not "
            "the installed package: run from a clone of the repository (its root or with the "
            "package installed from it in editable mode, pip install -e .)",
            file=sys.stderr,
        )
        return 2
    if args.name is None:
        width = max(len(n) for n in BENCHMARKS)
        for name in BENCHMARKS:
            print(f"{name:<{width}}  {_doc_line(d / f'{name}.py')}")
        print(f"(scripts in {d}; drake-lmpc bench NAME runs one with quick settings)")
        return 0
    extra = list(args.extra)
    if extra[:1] == ["--"]:
        extra = extra[1:]
    cmd = [sys.executable, str(d / f"{args.name}.py")]
    cmd += extra if args.full or extra else BENCHMARKS[args.name]
    print("running " + " ".join(cmd), file=sys.stderr, flush=True)
    return subprocess.run(cmd).returncode


def _add_bench(commands) -> None:
    p = commands.add_parser(
        "bench",
        help="list the benchmarks, or run one (quick settings by default)",
        description="Run benchmarks/NAME.py from the source checkout with quick settings "
        f"({'; '.join(f'{n}: ' + ' '.join(a) for n, a in BENCHMARKS.items())}); --full uses "
        "the script's own defaults and arguments after NAME are passed to it instead. "
        "Without NAME, list them.",
    )
    p.add_argument("name", nargs="?", choices=list(BENCHMARKS), metavar="NAME")
    p.add_argument("--full", action="store_true", help="the benchmark's full default run")
    p.add_argument("extra", nargs=argparse.REMAINDER, help="arguments for the benchmark")
    p.set_defaults(handler=_bench)


# --------------------------------------------------------------------------- sweep


def _sweep(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.config import ConfigError, load_mapping
    from drake_lmpc.sweep import LocalEngine, RayEngine, SweepError, SweepPlan, parse_axis, sweep

    name = args.scenario
    out = Path(args.out if args.out is not None else Path("results/sweep") / name).resolve()
    try:
        axes = tuple(parse_axis(g) for g in args.grid)
        base = load_mapping(args.config) if args.config is not None else {}
        plan = SweepPlan(name, axes, seeds=args.seeds, base=base,
                         config_file=None if args.config is None else str(args.config),
                         duration=args.duration, artefacts=args.artefacts,
                         timeout=args.timeout)  # fmt: skip
        points = plan.validate()
    except ConfigError as e:
        print(f"drake-lmpc sweep {name}: {e}", file=sys.stderr)
        return EXIT_CODES["usage"]
    except ValueError as e:
        parser.error(str(e))
    if args.ray is not None:
        engine = RayEngine(address=args.ray or None, workers=args.workers)
        where = f"Ray ({args.ray or 'a local instance'})"
    else:
        engine = LocalEngine(args.workers)
        where = f"{engine.workers} local worker(s)"
    shape = " x ".join(str(len(a.values)) for a in axes) or "1"
    print(f"sweep {name}: {len(points)} runs ({shape} x {args.seeds} seed(s)) on {where} "
          f"into {out}", file=sys.stderr, flush=True)  # fmt: skip
    tty = sys.stderr.isatty()

    def progress(done, failed, remaining, eta):
        m, s = divmod(round(eta), 60)
        line = (f"  {done} done, {failed} failed, {remaining} remaining, ETA "
                f"{m:d}:{s:02d}")  # fmt: skip
        print(("\r" + line) if tty else line, end="" if tty and remaining else "\n",
              file=sys.stderr, flush=True)  # fmt: skip

    try:
        r = sweep(plan, out, engine, progress)
    except SweepError as e:
        print(f"drake-lmpc sweep: {e}", file=sys.stderr)
        return EXIT_CODES["usage"]
    failed = [x for x in r["records"] if x["status"] != "ok"]
    print(f"sweep {name}: {r['points']} runs, {r['points'] - len(failed)} ok ({r['ran']} run "
          f"now, {r['kept']} kept from before), {len(failed)} failed; written to "
          f"{out}:")  # fmt: skip
    for f in ("runs.csv", "summary.md", *sorted(p.name for p in out.glob("sweep_*.png"))):
        print(f"  {out / f}")
    for x in failed[:5]:
        print(f"  failed: {x['id']} {x['values']} seed {x['seed']}: {x['error']}")
    return EXIT_CODES["aims_missed"] if failed else EXIT_CODES["ok"]


def _add_sweep(commands) -> None:
    from drake_lmpc.runner import SCENARIOS
    from drake_lmpc.sweep import NOT_SWEPT

    p = commands.add_parser(
        "sweep",
        help="many runs of a scenario over a grid of configuration values and seeds",
        description="Run a scenario at every point of the product of the --grid axes times "
        "the seeds, each an ordinary run of its own configuration, on local worker processes "
        "(one a core) or Ray; write runs.csv (a row a run), summary.md, a figure per axis "
        "and each run's metrics.json under runs/. Running the same command again on the "
        "same --out keeps the finished runs and runs the missing or failed ones.",
    )
    p.add_argument("scenario", choices=[n for n in SCENARIOS if n not in NOT_SWEPT],
                   metavar="SCENARIO")  # fmt: skip
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="the base configuration (YAML, as for run --config)")  # fmt: skip
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="an axis: a dotted key of the configuration and its values, read as "
                   "YAML (e.g. mpc.horizon_steps=5,10 realism.payload_kg=0,0.5 "
                   "tsid.gains.kp=100,150); repeat for more axes")  # fmt: skip
    p.add_argument("--seeds", type=_positive_int, default=1, metavar="N",
                   help="seeds 0..N-1 per grid point: the run's --seed where the scenario has "
                   "one, and realism.seed (default: 1)")  # fmt: skip
    p.add_argument("--workers", type=_positive_int, default=None, metavar="K",
                   help="runs at a time (default: one a core; with --ray: the local "
                   "instance's CPUs)")  # fmt: skip
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run as Ray tasks: alone, on a local Ray instance (this machine's "
                   "loopback only); with ADDRESS (HOST:PORT or auto), on that cluster. Needs "
                   'pip install "drake-lmpc[ray]"')  # fmt: skip
    p.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                   help="simulate only the first S seconds of each run")  # fmt: skip
    p.add_argument("--timeout", type=_positive_float, default=None, metavar="S",
                   help="a run that takes longer than S wall seconds is recorded as failed")
    p.add_argument("--artefacts", action="store_true",
                   help="each run also writes its replay.html, diagram and figures (large)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (default: results/sweep/SCENARIO)")  # fmt: skip
    p.set_defaults(handler=_sweep)


# --------------------------------------------------------------------------- driver-sim


def _stop_on_sigterm() -> None:
    """SIGTERM stops a long-running command as Ctrl-C does: with its report. (A program
    started in the background of a script has SIGINT ignored, so SIGTERM is how another
    program stops it.)"""
    import signal

    def stop(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)


def _pin(cpus: str, parser: argparse.ArgumentParser) -> list[int]:
    """This process on the CPUs of ``--cpus`` (a usage error names the machine's CPUs)."""
    from drake_lmpc.station.cpus import pin_cpus

    try:
        return pin_cpus(cpus, "--cpus")
    except ValueError as e:
        parser.error(str(e))


def _realtime(priority: int, parser: argparse.ArgumentParser) -> str:
    """This process under SCHED_FIFO at ``--rt-priority`` (a usage error says why not)."""
    from drake_lmpc.station.cpus import set_realtime_priority

    try:
        return set_realtime_priority(priority, "--rt-priority")
    except ValueError as e:
        parser.error(str(e))


_RT_PRIORITY_HELP = (
    "run under SCHED_FIFO at priority N (Linux; needs OPENBLAS_NUM_THREADS=1 and the right "
    "to, e.g. root or ulimit -r)"
)


def _driver_sim(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from pydrake.lcm import DrakeLcm

    from drake_lmpc.station.driver_sim import DriverSimConfig, run_driver

    try:
        config = DriverSimConfig(
            expire_sec=args.expire_sec,
            low_pass_hz=None if args.low_pass_hz == 0 else args.low_pass_hz,
            delay_periods=round(args.delay_ms),
            drop_rate=args.drop_rate,
            seed=args.seed,
            limit_rate=not args.no_limit_rate,
        )
    except ValueError as e:
        parser.error(str(e))
    if args.cpus is not None:
        _pin(args.cpus, parser)
    if args.rt_priority is not None:
        _realtime(args.rt_priority, parser)
    url = args.lcm_url if args.lcm_url is not None else ""
    print(
        f"driver-sim: a simulated Panda on {url or 'LCM default URL'}, status on "
        f"{config.status_channel}, commands on {config.command_channel} (torque mode), 1 kHz; "
        "Ctrl-C to stop",
        file=sys.stderr,
        flush=True,
    )
    # SIGTERM and Ctrl-C end the run at a period's boundary: an exception raised by a
    # handler in the middle of a period could land inside a compiled call (numba turns it
    # into a SystemError, and the report would be lost)
    import signal
    import threading

    stopped = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stopped.set())
    driver = run_driver(DrakeLcm(url), config, duration=args.duration, stop=stopped.is_set)
    from drake_lmpc.station.cpus import allowed_cpus, scheduling

    r = {**driver.report(), "cpus": allowed_cpus(), "scheduling": scheduling()}
    if args.json is not None:
        args.json.write_text(json.dumps(r, indent=2) + "\n")
    print(
        f"driver-sim: {r['cycles']} periods, {r['commands']} commands, command success rate "
        f"{r['command_success_rate']:.4f}, {r['expired_cycles']} expired, {r['reflexes']} "
        f"reflexes{': ' + '; '.join(r['reflex_reasons']) if r['reflex_reasons'] else ''}"
    )
    return EXIT_CODES["ok"]


def _add_driver_sim(commands) -> None:
    p = commands.add_parser(
        "driver-sim",
        help="a simulated Panda driver on the LCM channels of Drake's Franka driver",
        description="Run a simulated Panda (MultibodyPlant) that speaks what Drake's Franka "
        "driver speaks in torque mode: lcmt_panda_command in, lcmt_panda_status out at 1 kHz "
        "in real time; it adds gravity itself, drops commands older than --expire-sec, "
        "low-passes the torque, limits its rate as libfranka does (or, with "
        "--no-limit-rate, goes into reflex on a torque-rate excess).",
    )
    p.add_argument("--lcm-url", default=None, metavar="URL", help="LCM URL (default: LCM's)")
    p.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C)")  # fmt: skip
    p.add_argument("--expire-sec", type=_positive_float, default=0.1, metavar="S",
                   help="drop commands older than S (default 0.1, as the driver)")  # fmt: skip
    p.add_argument("--low-pass-hz", type=_nonnegative_float, default=30.0, metavar="HZ",
                   help="low-pass cutoff of the commanded torque, 0: off (default 30)")  # fmt: skip
    p.add_argument("--delay-ms", type=_nonnegative_float, default=0.0, metavar="MS",
                   help="one-way delay added on both channels, whole ms (default 0)")  # fmt: skip
    p.add_argument("--drop-rate", type=_nonnegative_float, default=0.0, metavar="P",
                   help="share of messages lost on each channel (default 0)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the losses (default 0)")
    p.add_argument("--no-limit-rate", action="store_true",
                   help="no libfranka rate limiting (the real driver has it in torque mode): "
                   "a torque-rate excess is then a reflex")  # fmt: skip
    p.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="write the driver's report (its counters) to FILE at the end")  # fmt: skip
    p.add_argument("--cpus", default=None, metavar="LIST",
                   help="run on these CPUs only (Linux), e.g. another core than the "
                   "controller's: 1, 1,3 or 2-3 (default: any)")  # fmt: skip
    p.add_argument("--rt-priority", type=int, default=None, metavar="N", help=_RT_PRIORITY_HELP)
    p.set_defaults(handler=_driver_sim)


# --------------------------------------------------------------------------- lcm-hub


def _lcm_hub(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    from drake_lmpc.station.hub import LcmHub

    if args.cpus is not None:
        _pin(args.cpus, parser)
    if args.rt_priority is not None:
        _realtime(args.rt_priority, parser)
    try:
        hub = LcmHub(args.host, args.port)
    except OSError as e:
        parser.error(f"--host/--port: cannot listen on {args.host}:{args.port}: {e}")
    print(f"lcm-hub: {hub.url} (LCM URL of the processes to join); Ctrl-C to stop",
          file=sys.stderr, flush=True)  # fmt: skip
    _stop_on_sigterm()
    try:
        hub.serve(args.duration)
    except KeyboardInterrupt:  # how it is stopped
        pass
    finally:
        hub.close()
    print(f"lcm-hub: {hub.relayed} messages relayed")
    return EXIT_CODES["ok"]


def _add_lcm_hub(commands) -> None:
    p = commands.add_parser(
        "lcm-hub",
        help="a relay for LCM's tcpq:// transport (LCM between processes, no multicast)",
        description="Relay LCM messages between the processes that join tcpq://HOST:PORT "
        "(LCM's TCP transport), e.g. the controller and driver-sim on one machine without "
        "a multicast group.",
    )
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1, this machine only)")  # fmt: skip
    p.add_argument("--port", type=int, default=7700, help="TCP port (default 7700, LCM's)")
    p.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                   help="stop after S seconds (default: run until Ctrl-C)")  # fmt: skip
    p.add_argument("--cpus", default=None, metavar="LIST",
                   help="run on these CPUs only (Linux), e.g. the driver's: 1, 1,3 or 2-3 "
                   "(default: any)")  # fmt: skip
    p.add_argument("--rt-priority", type=int, default=None, metavar="N", help=_RT_PRIORITY_HELP)
    p.set_defaults(handler=_lcm_hub)


def build_parser() -> argparse.ArgumentParser:
    """The ``drake-lmpc`` argument parser with every command registered."""
    parser = argparse.ArgumentParser(
        prog="drake-lmpc",
        description="Linear MPC on SE(3) for collaborative robots, on Drake.",
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_list(commands)
    _add_run(commands)
    _add_graph(commands)
    _add_bench(commands)
    _add_study(commands)
    _add_sweep(commands)
    _add_driver_sim(commands)
    _add_lcm_hub(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``drake-lmpc`` console script; returns the exit status."""
    from drake_lmpc.results import ResultsError

    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return args.handler(args, parser)
    except ResultsError as e:
        print(f"drake-lmpc: --out {e}", file=sys.stderr)
        return EXIT_CODES["usage"]
    except KeyboardInterrupt:
        out = getattr(args, "out", None)
        kept = f"; {out} keeps what it had" if out is not None else ""
        print(f"\ndrake-lmpc: interrupted{kept}", file=sys.stderr)
        return EXIT_CODES["interrupted"]


if __name__ == "__main__":
    sys.exit(main())
