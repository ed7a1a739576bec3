"""One place for what every ``drake-lmpc run`` does around a scenario.

:data:`SCENARIOS` names each runnable scenario, its one-line summary, the thesis figure
it reproduces, its scenario dataclass (what a YAML configuration file fills in, see
:mod:`drake_lmpc.config`), the function that runs it and the function that builds its
diagram. :func:`run_scenario` then does the per-run plumbing:

1. the output directory: checked before the run and filled only when the run is complete
   (:func:`drake_lmpc.results.staged_output`);
2. a Meshcat (:func:`drake_lmpc.viz.make_meshcat`; live if the caller passes one) with a
   recording started (:func:`drake_lmpc.viz.start_recording`), handed to the scenario,
   which passes it to ``build_cascade``/``build_velocity_cascade``;
3. a progress bar on stderr once a run has taken :data:`PROGRESS_MIN_S` wall seconds
   (shorter runs print only its final line), and pacing at ``realtime`` × real time
   (the simulator's progress callback waits for the wall clock);
4. after the run: ``replay.html`` (:func:`drake_lmpc.viz.write_replay`), the graph of
   each diagram the run simulated (:func:`drake_lmpc.runs.simulated_diagrams`, in order:
   ``diagram.svg``, ``diagram_2.svg``, ...; :func:`write_graph` renders
   ``Diagram.GetGraphvizString()`` with Graphviz ``dot``, or writes the ``.dot`` text
   without it) and a ``run`` entry added to the metrics the scenario returned (the
   scenario name, the thesis figure, the configuration file and every scenario field,
   the diagrams drawn, the files written).

Everything here imports pydrake and the scenarios lazily, so that ``drake-lmpc list``
stays fast.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from .results import staged_output

__all__ = [
    "PROGRESS_MIN_S",
    "SCENARIOS",
    "GraphvizError",
    "RunResult",
    "ScenarioSpec",
    "build_diagram",
    "paced",
    "run_scenario",
    "scenario_defaults",
    "write_graph",
]

PROGRESS_MIN_S = 2.0  # wall seconds after which a run's progress bar starts drawing
GRAPH_FORMATS = ("dot", "svg", "png")


def _resolve(ref: str):
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class ScenarioSpec:
    """A runnable scenario: ``run(out, scenario, duration, progress, meshcat, realtime,
    options) -> metrics`` and ``diagram(scenario, options) -> Diagram``; ``dataclass`` is
    ``"module:Class"``, resolved on use; ``simulated(scenario, duration)`` the simulated
    seconds a run takes (for the progress bar); ``variable_length``: tuple fields of the
    dataclass whose length a configuration file may change."""

    name: str
    summary: str
    figure: str
    dataclass: str
    run: Callable
    diagram: Callable
    simulated: Callable
    variable_length: tuple = ()
    options: tuple = field(default=())  # names of scenario-specific CLI options
    entry: str = ""  # "module:function" that runs the scenario itself, for scripts

    @property
    def entry_point(self) -> tuple[str, str]:
        module, _, function = self.entry.partition(":")
        return module, function

    @property
    def scenario_class(self):
        return _resolve(self.dataclass)


# --------------------------------------------------------------------------- run functions


def _cut(full: float, duration: float | None) -> float:
    return full if duration is None else min(float(duration), full)


def _run_moving_target(out, s, duration, progress, meshcat, realtime, options):
    from drake_lmpc.scenarios.moving_target import run_moving_target

    if options.get("hold"):
        s = dataclasses.replace(s, hold_model=options["hold"])
    if duration is not None and duration >= s.duration_s:
        duration = None
    return run_moving_target(
        out,
        duration=duration,
        seed=options.get("seed", 0),
        progress=progress,
        scenario=s,
        meshcat=meshcat,
        station=station_options(options),
    )


def station_options(options: dict):
    """The run's :class:`~drake_lmpc.diagram.StationOptions` from the CLI's ``station``,
    ``lcm_url`` and ``driver_sim`` options."""
    from drake_lmpc.diagram import StationOptions

    kind = options.get("station") or "sim"
    if kind == "sim":
        return StationOptions()
    return StationOptions(
        kind="lcm", lcm_url=options.get("lcm_url"), driver_sim=bool(options.get("driver_sim"))
    )


def _run_velocity_modulation(out, s, duration, progress, meshcat, realtime, options):
    from drake_lmpc.scenarios.velocity_modulation import run_velocity_modulation

    return run_velocity_modulation(
        out,
        duration=duration,
        cascade=options.get("cascade") or "ch4",
        progress=progress,
        scenario=s,
        meshcat=meshcat,
    )


def _run_plain(ref: str):
    def run(out, s, duration, progress, meshcat, realtime, options):
        return _resolve(ref)(out, duration=duration, progress=progress, scenario=s, meshcat=meshcat)

    return run


def _run_interactive(out, s, duration, progress, meshcat, realtime, options):
    from drake_lmpc.scenarios.interactive import run_session

    return run_session(out, s, duration=duration, meshcat=meshcat, realtime=realtime)


def _run_polytopes(out, s, duration, progress, meshcat, realtime, options):
    from drake_lmpc.scenarios.position_mpc_polytopes import run_position_mpc_polytopes

    if duration is not None:
        print(
            "position-mpc-polytopes plans one 4 s horizon; --duration does not apply",
            file=sys.stderr,
        )
    return run_position_mpc_polytopes(out, scenario=s, meshcat=meshcat)


# --------------------------------------------------------------------------- diagrams


def _ch4(config_fn):
    def build(s, options):
        from drake_lmpc.diagram import build_cascade

        return build_cascade(config_fn(s, options))

    return build


def _moving_target_diagram(s, options):
    from drake_lmpc.diagram import CascadeConfig, build_cascade, build_lcm_cascade

    if station_options(options).kind == "lcm":  # drawn on an in-process bus
        from pydrake.lcm import DrakeLcm

        return build_lcm_cascade(CascadeConfig(), DrakeLcm("memq://"))
    return build_cascade(CascadeConfig())


def _velocity_modulation_diagram(s, options):
    from drake_lmpc.mpc import MpcConfig
    from drake_lmpc.scenarios.velocity_modulation import build_for, human_modulation

    return build_for(options.get("cascade") or "ch4", human_modulation(s, MpcConfig().v_max))[1]


def _joint_bounds_config(s, options):
    from drake_lmpc.scenarios.joint_bounds import cascade_config

    return cascade_config(s)


def _capacity_config(s, options):
    from drake_lmpc.scenarios.joint_velocity_modulation import cascade_config

    return cascade_config(s)


def _polytopes_config(s, options):
    """No diagram runs (one horizon is solved): the ch. 5 cascade whose analyzer would
    supply such polytopes, for ``drake-lmpc graph``."""
    from drake_lmpc.diagram import CascadeConfig
    from drake_lmpc.presets import chapter5_mpc
    from drake_lmpc.workspace import AccelerationCapacity, TwistCapacity

    return CascadeConfig(
        mpc=chapter5_mpc(), workspace_sources=(TwistCapacity(), AccelerationCapacity())
    )


def _back_and_forth_config(s, options):
    from drake_lmpc.scenarios.back_and_forth import cascade_config

    return cascade_config(s)


def _velocity_cascade_diagram(s, options):
    from drake_lmpc.diagram import build_velocity_cascade
    from drake_lmpc.scenarios.velocity_cascade import cascade_config

    return build_velocity_cascade(cascade_config(s))


def _interactive_diagram(s, options):
    from drake_lmpc import viz
    from drake_lmpc.scenarios.interactive import build_session

    return build_session(s, viz.make_meshcat())


# --------------------------------------------------------------------------- the registry


SCENARIOS: dict[str, ScenarioSpec] = {
    spec.name: spec
    for spec in (
        ScenarioSpec(
            "moving-target",
            "reach a static, a slowly moving and an operator-held brick (ch. 4 cascade)",
            "§4.4, Fig 4.5",
            "drake_lmpc.scenarios.moving_target:MovingTargetScenario",
            _run_moving_target,
            _moving_target_diagram,
            lambda s, d: _cut(s.duration_s, d),
            options=("seed", "hold", "station", "lcm_url", "driver_sim"),
            entry="drake_lmpc.scenarios.moving_target:run_moving_target",
        ),
        ScenarioSpec(
            "velocity-modulation",
            "four target poses while a human walks up and away; the twist bound follows (3.52)",
            "§3.4, Fig 3.9",
            "drake_lmpc.scenarios.velocity_modulation:VelocityModulationScenario",
            _run_velocity_modulation,
            _velocity_modulation_diagram,
            lambda s, d: _cut(s.duration_s, d),
            variable_length=("poses", "V_m", "thesis_V_M"),
            options=("cascade",),
            entry="drake_lmpc.scenarios.velocity_modulation:run_velocity_modulation",
        ),
        ScenarioSpec(
            "joint-bounds",
            "motionless planning near the joint limits, back and forth with R_q = 0.6 then 1",
            "§5.4.6, Figs 5.11-5.12",
            "drake_lmpc.scenarios.joint_bounds:JointBoundsScenario",
            _run_plain("drake_lmpc.scenarios.joint_bounds:run_joint_bounds"),
            _ch4(_joint_bounds_config),
            lambda s, d: _cut(s.duration_s, d),
            variable_length=("stage1_targets", "stage2_targets"),
            entry="drake_lmpc.scenarios.joint_bounds:run_joint_bounds",
        ),
        ScenarioSpec(
            "joint-velocity-modulation",
            "back and forth with and without re-orientation, and a moving target, while R_qd "
            "steps 1, 0.5, 0.25, 1",
            "§5.4.7, Figs 5.13-5.16",
            "drake_lmpc.scenarios.joint_velocity_modulation:JointVelocityModulationScenario",
            _run_plain(
                "drake_lmpc.scenarios.joint_velocity_modulation:run_joint_velocity_modulation"
            ),
            _ch4(_capacity_config),
            lambda s, d: _cut(s.duration_s, d) * len(s.variants),
            variable_length=("factors", "variants"),
            entry="drake_lmpc.scenarios.joint_velocity_modulation:run_joint_velocity_modulation",
        ),
        ScenarioSpec(
            "back-and-forth",
            "the ch. 4 cascade back and forth between two poses, with and without "
            "re-orientation: reach times, final errors, peak twist vs bounds",
            "§5.4.7, Fig 5.13",
            "drake_lmpc.scenarios.back_and_forth:BackAndForthScenario",
            _run_plain("drake_lmpc.scenarios.back_and_forth:run_back_and_forth"),
            _ch4(_back_and_forth_config),
            lambda s, d: _cut(s.duration_s, d) * len(s.variants),
            variable_length=("variants",),
            entry="drake_lmpc.scenarios.back_and_forth:run_back_and_forth",
        ),
        ScenarioSpec(
            "velocity-cascade",
            "the ch. 3 cascade (velocity MPC at 50 Hz + DiffIK at 1 kHz) reaching a "
            "sequence of targets",
            "§3.4, Figs 3.5-3.6",
            "drake_lmpc.scenarios.velocity_cascade:VelocityCascadeScenario",
            _run_plain("drake_lmpc.scenarios.velocity_cascade:run_velocity_cascade"),
            _velocity_cascade_diagram,
            lambda s, d: _cut(s.duration_s, d),
            variable_length=("targets",),
            entry="drake_lmpc.scenarios.velocity_cascade:run_velocity_cascade",
        ),
        ScenarioSpec(
            "position-mpc-polytopes",
            "one position-MPC horizon under zonotope and polyhedral constraints",
            "§5.3.5, Figs 5.5-5.7",
            "drake_lmpc.scenarios.position_mpc_polytopes:PositionPolytopesScenario",
            _run_polytopes,
            _ch4(_polytopes_config),
            lambda s, d: 0.0,
            entry="drake_lmpc.scenarios.position_mpc_polytopes:run_position_mpc_polytopes",
        ),
        ScenarioSpec(
            "interactive",
            "live Meshcat session: sliders for the target, R_q, R_qd, a velocity scale and a human",
            "ch. 4-5 cascade (Figs 5.3-5.4 drawn live)",
            "drake_lmpc.scenarios.interactive:InteractiveScenario",
            _run_interactive,
            _interactive_diagram,
            lambda s, d: 0.0,  # paced by run_interactive itself
            entry="drake_lmpc.scenarios.interactive:run_session",
        ),
    )
}


def _spec(name: str) -> ScenarioSpec:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(
            f"unknown scenario {name!r}; choose one of: {', '.join(SCENARIOS)}"
        ) from None


def scenario_defaults(name: str, config_file=None):
    """The scenario dataclass of ``name``, from ``config_file`` (YAML) if given."""
    from drake_lmpc.config import load_scenario

    spec = _spec(name)
    cls = spec.scenario_class
    if config_file is None:
        return cls()
    return load_scenario(cls, config_file, variable_length=spec.variable_length)


def build_diagram(name: str, scenario=None, options=None):
    """The Drake ``Diagram`` that scenario ``name`` simulates (for ``position-mpc-polytopes``,
    which solves one horizon outside a Diagram: the ch. 5 cascade whose WorkspaceAnalyzer
    supplies such polytopes to the MPC)."""
    spec = _spec(name)
    s = scenario if scenario is not None else spec.scenario_class()
    return spec.diagram(s, dict(options or {}))


# --------------------------------------------------------------------------- graphs


class GraphvizError(RuntimeError):
    """Graphviz's ``dot`` is missing or failed."""


def write_graph(diagram, path, fmt: str | None = None) -> Path:
    """``diagram.GetGraphvizString()`` to ``path``: the dot text (``fmt="dot"``) or
    rendered by Graphviz ``dot -Tsvg`` / ``-Tpng``; ``fmt`` defaults to the suffix."""
    path = Path(path)
    fmt = fmt or path.suffix.lstrip(".").lower() or "svg"
    if fmt not in GRAPH_FORMATS:
        raise ValueError(f"format must be one of {GRAPH_FORMATS}, got {fmt!r}")
    text = diagram.GetGraphvizString()
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "dot":
        path.write_text(text)
        return path
    dot = shutil.which("dot")
    if dot is None:
        raise GraphvizError(
            "Graphviz `dot` is not on PATH (Debian/Ubuntu: apt-get install graphviz); "
            "--format dot writes the graph text without it"
        )
    proc = subprocess.run([dot, f"-T{fmt}"], input=text.encode(), capture_output=True)
    if proc.returncode != 0:
        raise GraphvizError(f"dot -T{fmt} failed: {proc.stderr.decode(errors='replace')}")
    path.write_bytes(proc.stdout)
    return path


# --------------------------------------------------------------------------- runs


def _after(progress: Callable[[float], None], total: float, delay: float = PROGRESS_MIN_S):
    """``progress`` silenced for the first ``delay`` wall seconds, except its final call."""
    start = time.perf_counter()

    def fn(t: float) -> None:
        if t >= total - 1e-9 or time.perf_counter() - start >= delay:
            progress(t)

    return fn


def paced(progress: Callable[[float], None] | None, realtime: float | None):
    """A progress callback that also holds the simulation to ``realtime`` × real time
    (``None`` or 0: as fast as possible) by sleeping until the wall clock catches up."""
    if not realtime:
        return progress
    clock: dict = {}  # the wall time at simulated time 0, set by the first call

    def fn(t: float) -> None:
        now = time.perf_counter()
        start = clock.setdefault("start", now - t / realtime)
        ahead = t / realtime - (now - start)
        if ahead > 0:
            time.sleep(ahead)
        if progress is not None:
            progress(t)

    return fn


@dataclass
class RunResult:
    """What a run left: its metrics (as written) and the files in the output directory."""

    name: str
    out: Path
    metrics: dict
    files: list
    warnings: list


def run_scenario(
    name: str,
    out,
    *,
    scenario=None,
    config_file=None,
    duration: float | None = None,
    meshcat=None,
    realtime: float | None = None,
    options: dict | None = None,
    progress_stream=None,
) -> RunResult:
    """Run scenario ``name`` into ``out`` with the plumbing of the module doc; ``out`` is
    checked first and gets the run's files only once it is complete
    (:func:`~drake_lmpc.results.staged_output`, which raises ``ResultsError``).

    ``scenario``: the dataclass (default: from ``config_file``, else the defaults);
    ``meshcat``: a live Meshcat to draw into (default: a headless one, for the replay);
    ``options``: the scenario-specific CLI options (``seed``, ``hold``, ``cascade``)."""
    from drake_lmpc import viz
    from drake_lmpc.experiments.progress import text_progress
    from drake_lmpc.runs import simulated_diagrams

    spec = _spec(name)
    opts = dict(options or {})
    s = scenario if scenario is not None else scenario_defaults(name, config_file)
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0 seconds, got {duration!r}")
    if realtime is not None and not (math.isfinite(realtime) and realtime >= 0):
        raise ValueError(f"realtime must be finite and >= 0, got {realtime!r}")
    out = Path(out).resolve()
    stream = sys.stderr if progress_stream is None else progress_stream

    with staged_output(out, name) as tmp:
        m = meshcat if meshcat is not None else viz.make_meshcat()
        viz.start_recording(m)
        total = spec.simulated(s, duration)
        bar = _after(text_progress(total, stream), total) if total > 0 else None
        paced_here = name != "interactive" and opts.get("station", "sim") != "lcm"
        progress = paced(bar, realtime if paced_here else None)
        started = time.perf_counter()
        with simulated_diagrams() as diagrams:
            metrics = spec.run(tmp, s, duration, progress, m, realtime, opts)
        wall = time.perf_counter() - started
        if not isinstance(metrics, dict):
            raise TypeError(f"scenario {name!r} returned {type(metrics).__name__}, not metrics")

        warnings = []
        viz.write_replay(m, tmp / "replay.html")
        graphs, no_dot = [], None
        for k, diagram in enumerate(diagrams):  # the diagrams that ran, in order
            stem = "diagram" if k == 0 else f"diagram_{k + 1}"
            try:
                path = write_graph(diagram, tmp / f"{stem}.svg", "svg")
            except GraphvizError as e:
                path, no_dot = write_graph(diagram, tmp / f"{stem}.dot", "dot"), e
            graphs.append({"file": path.name, "diagram": diagram.get_name()})
        if no_dot is not None:
            warnings.append(f"diagram.svg not written ({no_dot}); wrote diagram.dot instead")

        metrics_path = tmp / "metrics.json"
        files = sorted(p.name for p in tmp.iterdir() if p.is_file())
        metrics["run"] = {
            "scenario": name,
            "thesis_figure": spec.figure,
            "config_file": None if config_file is None else str(Path(config_file).resolve()),
            "scenario_config": dataclasses.asdict(s),
            "duration_arg_s": duration,
            "realtime": realtime,
            "options": opts,
            "wall_time_s": wall,
            "diagrams": graphs,
            "files": files,
        }
        metrics_path.write_text(json.dumps(metrics, indent=2, default=str) + "\n")
    return RunResult(name, out, metrics, [out / f for f in files], warnings)
