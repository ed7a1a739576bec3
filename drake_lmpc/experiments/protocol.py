"""What a scenario module provides, so that one registry line (``runner.SCENARIOS``)
serves ``drake-lmpc list``, ``run`` and ``graph`` and the ``diagrams/`` scripts:

- a scenario dataclass (what a YAML configuration file fills in);
- ``run_experiment(out, s, duration, progress, meshcat, realtime, options) -> metrics``:
  simulate ``s`` into the folder ``out`` (``metrics.json`` and the figures) and return the
  metrics; ``duration`` (s, or None for all of it) shortens the run, ``progress`` takes
  the simulated time, ``meshcat`` is drawn into, ``options`` holds the scenario's own CLI
  options (``seed``, ``hold``, ``cascade``, ``station``, ...) and ``figures`` (False: write
  no figure, as a sweep's runs do);
- ``experiment_diagram(s, options) -> Diagram``: the diagram ``drake-lmpc graph`` draws,
  built from the same configuration functions the run uses;
- ``simulated_seconds(s, duration) -> float``: how many seconds a run simulates (the
  progress bar's total, and whether ``--duration`` shortened it).

A run's ``diagram.svg`` is not drawn from ``experiment_diagram`` but from the diagrams
the run itself simulated (:func:`drake_lmpc.runs.simulated_diagrams`).
"""

from __future__ import annotations

__all__ = ["cascade_diagram", "plain_run", "span"]


def span(full: float, duration: float | None) -> float:
    """The simulated seconds of a run of at most ``duration`` (None: ``full``)."""
    return full if duration is None else min(float(duration), full)


def plain_run(run):
    """``run_experiment`` for a scenario whose ``run(out, *, duration, progress, scenario,
    meshcat, figures)`` takes no CLI options of its own."""

    def run_experiment(out, s, duration, progress, meshcat, realtime, options) -> dict:
        return run(out, duration=duration, progress=progress, scenario=s, meshcat=meshcat,
                   figures=options.get("figures", True))  # fmt: skip

    return run_experiment


def cascade_diagram(config, velocity: bool = False):
    """``experiment_diagram`` for a scenario whose runs build ``build_cascade(config(s))``
    (``velocity``: ``build_velocity_cascade``, the ch. 3 cascade) on its robot
    (:func:`~drake_lmpc.experiments.robot.on_robot`)."""

    def experiment_diagram(s, options):
        from drake_lmpc.diagram import build_cascade, build_velocity_cascade
        from drake_lmpc.experiments.robot import on_robot

        cfg, realism = on_robot(config(s), s)
        return (build_velocity_cascade if velocity else build_cascade)(cfg, realism=realism)

    return experiment_diagram
