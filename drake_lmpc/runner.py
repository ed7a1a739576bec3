"""One place for what every ``drake-lmpc run`` does around a scenario.

:data:`SCENARIOS` is the registry, one line a scenario: its name, one-line summary and
thesis figure, and the module that provides it (its dataclass, what a YAML configuration
file fills in, see :mod:`drake_lmpc.config`, and the functions of
:mod:`drake_lmpc.experiments.protocol`). Adding a scenario is one module and one line
here. :func:`run_scenario` then does the per-run plumbing:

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
from dataclasses import dataclass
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
    "with_robot",
    "write_graph",
]

PROGRESS_MIN_S = 2.0  # wall seconds after which a run's progress bar starts drawing
GRAPH_FORMATS = ("dot", "svg", "png")


def _lazy(module: str, name: str) -> Callable:
    """``module.name``, imported when first called (``drake-lmpc list`` imports no scenario)."""

    def call(*args, **kwargs):
        return getattr(importlib.import_module(module), name)(*args, **kwargs)

    return call


@dataclass(frozen=True)
class ScenarioSpec:
    """One registry line: the scenario's name, summary and thesis figure, its ``module``
    (which provides :mod:`drake_lmpc.experiments.protocol`), its dataclass's name, the tuple
    fields a configuration file may resize (``variable_length``) and its own CLI
    ``options``. ``run``, ``diagram`` and ``simulated`` default to the module's
    ``run_experiment``, ``experiment_diagram`` and ``simulated_seconds``."""

    name: str
    summary: str
    figure: str
    module: str
    dataclass: str
    variable_length: tuple = ()
    options: tuple = ()  # names of scenario-specific CLI options
    entry: str = ""  # the module's own function that runs the scenario, for scripts
    run: Callable | None = None
    diagram: Callable | None = None
    simulated: Callable | None = None

    def __post_init__(self):
        for attr, name in (("run", "run_experiment"), ("diagram", "experiment_diagram"),
                           ("simulated", "simulated_seconds")):  # fmt: skip
            if getattr(self, attr) is None:
                object.__setattr__(self, attr, _lazy(self.module, name))

    @property
    def entry_point(self) -> tuple[str, str]:
        return self.module, self.entry

    @property
    def scenario_class(self):
        return getattr(importlib.import_module(self.module), self.dataclass)


SCENARIOS: dict[str, ScenarioSpec] = {
    spec.name: spec
    for spec in (
        ScenarioSpec(
            "moving-target",
            "reach a static, a slowly moving and an operator-held brick (ch. 4 cascade)",
            "§4.4, Fig 4.5",
            "drake_lmpc.scenarios.moving_target",
            "MovingTargetScenario",
            options=("seed", "hold", "station", "lcm_url", "driver_sim", "qd_margin",
                     "realism"),
            entry="run_moving_target",
        ),
        ScenarioSpec(
            "velocity-modulation",
            "four target poses while a human walks up and away; the twist bound follows (3.52)",
            "§3.4, Fig 3.9",
            "drake_lmpc.scenarios.velocity_modulation",
            "VelocityModulationScenario",
            ("poses", "V_m", "thesis_V_M"),
            ("cascade", "realism"),
            "run_velocity_modulation",
        ),
        ScenarioSpec(
            "joint-bounds",
            "motionless planning near the joint limits, back and forth with R_q = 0.6 then 1",
            "§5.4.6, Figs 5.11-5.12",
            "drake_lmpc.scenarios.joint_bounds",
            "JointBoundsScenario",
            ("stage1_targets", "stage2_targets"),
            ("realism",),
            entry="run_joint_bounds",
        ),
        ScenarioSpec(
            "joint-velocity-modulation",
            "back and forth with and without re-orientation, and a moving target, while R_qd "
            "steps 1, 0.5, 0.25, 1",
            "§5.4.7, Figs 5.13-5.16",
            "drake_lmpc.scenarios.joint_velocity_modulation",
            "JointVelocityModulationScenario",
            ("factors", "variants"),
            ("realism",),
            entry="run_joint_velocity_modulation",
        ),
        ScenarioSpec(
            "back-and-forth",
            "the ch. 4 cascade back and forth between two poses, with and without "
            "re-orientation: reach times, final errors, peak twist vs bounds",
            "§5.4.7, Fig 5.13",
            "drake_lmpc.scenarios.back_and_forth",
            "BackAndForthScenario",
            ("variants",),
            ("realism",),
            entry="run_back_and_forth",
        ),
        ScenarioSpec(
            "velocity-cascade",
            "the ch. 3 cascade (velocity MPC at 50 Hz + DiffIK at 1 kHz) reaching a "
            "sequence of targets",
            "§3.4, Figs 3.5-3.6",
            "drake_lmpc.scenarios.velocity_cascade",
            "VelocityCascadeScenario",
            ("targets",),
            ("realism",),
            entry="run_velocity_cascade",
        ),
        ScenarioSpec(
            "position-mpc-polytopes",
            "one position-MPC horizon under zonotope and polyhedral constraints",
            "§5.3.5, Figs 5.5-5.7",
            "drake_lmpc.scenarios.position_mpc_polytopes",
            "PositionPolytopesScenario",
            entry="run_position_mpc_polytopes",
        ),
        ScenarioSpec(
            "interactive",
            "live Meshcat session: sliders for the target, R_q, R_qd, a velocity scale and a human",
            "ch. 4-5 cascade (Figs 5.3-5.4 drawn live)",
            "drake_lmpc.scenarios.interactive",
            "InteractiveScenario",
            options=("realism",),
            entry="run_session",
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


def with_robot(s, options: dict):
    """``s`` with the CLI's ``realism`` option (a preset's name), which replaces the robot
    of its configuration file (:class:`~drake_lmpc.experiments.robot.OnRobot`)."""
    if not options.get("realism"):
        return s
    from drake_lmpc.station.realism import realism_preset

    return dataclasses.replace(s, realism=realism_preset(options["realism"]))


def _robot_record(s):
    """The simulated robot's record (every value, the preset) for a scenario that has one."""
    from drake_lmpc.experiments.robot import OnRobot
    from drake_lmpc.station.realism import realism_record

    if not isinstance(s, OnRobot):
        return None
    return realism_record(s.realism)


def build_diagram(name: str, scenario=None, options=None):
    """The Drake ``Diagram`` that scenario ``name`` simulates (for ``position-mpc-polytopes``,
    which solves one horizon outside a Diagram: the ch. 5 cascade whose WorkspaceAnalyzer
    supplies such polytopes to the MPC)."""
    spec = _spec(name)
    s = scenario if scenario is not None else spec.scenario_class()
    return spec.diagram(with_robot(s, dict(options or {})), dict(options or {}))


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
    artefacts: bool = True,
) -> RunResult:
    """Run scenario ``name`` into ``out`` with the plumbing of the module doc; ``out`` is
    checked first and gets the run's files only once it is complete
    (:func:`~drake_lmpc.results.staged_output`, which raises ``ResultsError``).

    ``scenario``: the dataclass (default: from ``config_file``, else the defaults);
    ``meshcat``: a live Meshcat to draw into (default: a headless one, for the replay);
    ``options``: the scenario-specific CLI options (``seed``, ``hold``, ``cascade``);
    ``artefacts``: False writes ``metrics.json`` only (no replay, graphs or figures: a
    sweep's runs)."""
    from drake_lmpc import viz
    from drake_lmpc.experiments.progress import text_progress
    from drake_lmpc.runs import simulated_diagrams

    spec = _spec(name)
    opts = dict(options or {})
    if not artefacts:
        opts["figures"] = False
    s = scenario if scenario is not None else scenario_defaults(name, config_file)
    s = with_robot(s, opts)
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0 seconds, got {duration!r}")
    if realtime is not None and not (math.isfinite(realtime) and realtime >= 0):
        raise ValueError(f"realtime must be finite and >= 0, got {realtime!r}")
    out = Path(out).resolve()
    stream = sys.stderr if progress_stream is None else progress_stream

    with staged_output(out, name) as tmp:
        m = meshcat if meshcat is not None or not artefacts else viz.make_meshcat()
        if m is not None:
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
        if m is not None:
            viz.write_replay(m, tmp / "replay.html")
        graphs, no_dot = [], None
        for k, diagram in enumerate(diagrams if artefacts else ()):  # in order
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
            "realism": _robot_record(s),
            "duration_arg_s": duration,
            "realtime": realtime,
            "options": opts,
            "wall_time_s": wall,
            "diagrams": graphs,
            "files": files,
        }
        metrics_path.write_text(json.dumps(metrics, indent=2, default=str) + "\n")
    return RunResult(name, out, metrics, [out / f for f in files], warnings)
