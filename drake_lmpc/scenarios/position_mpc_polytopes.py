"""The position-MPC polytope study as a run (thesis §5.3.5, Figs 5.5–5.7).

:func:`run_position_mpc_polytopes` runs :func:`drake_lmpc.studies.position_polytopes.
run_position_polytopes` (one 4 s horizon, h = 100, T = 40 ms, per scenario: zonotope
constraints from rest, with the initial velocity (2, 1.3, 1) m/s, and a polyhedral
velocity set) and, given a Meshcat, draws the position box (5.42) and animates each
planned horizon: a sphere per scenario moving along its planned positions at the
horizon's own times, with the path as a polyline. There is no robot in this study: the
horizon is one QP solved outside a Diagram.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PositionPolytopesScenario", "draw_horizons", "run_position_mpc_polytopes"]

_COLORS = ((0.9, 0.3, 0.1), (0.1, 0.5, 0.9), (0.2, 0.7, 0.2))


@dataclass(frozen=True)
class PositionPolytopesScenario:
    """``seed``: the random velocity polytope of Fig 5.7."""

    seed: int = 3

    def __post_init__(self):
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")


def draw_horizons(meshcat, seed: int, root: str = "/drake_lmpc/position_mpc") -> None:
    """The position box and each scenario's planned horizon, animated in time."""
    from pydrake.geometry import Box, Rgba, Sphere
    from pydrake.math import RigidTransform

    from drake_lmpc.studies.position_polytopes import (
        POSITION_BOUND,
        position_mpc_config,
        scenarios,
        solve_scenario,
    )

    b = 2 * POSITION_BOUND
    meshcat.SetObject(f"{root}/position_box", Box(b, b, b), Rgba(0.5, 0.5, 0.5, 0.12))
    cfg = position_mpc_config()
    for sc, (r, g, bl) in zip(scenarios(seed), _COLORS, strict=True):
        hz, _ = solve_scenario(sc, cfg)
        if not hz.ok:
            continue
        path = f"{root}/fig_{sc.figure.replace('.', '_')}"
        P = np.asarray(hz.positions, dtype=float)
        meshcat.SetLine(f"{path}/path", P.T, 2.0, Rgba(r, g, bl, 1.0))
        meshcat.SetObject(f"{path}/point", Sphere(0.08), Rgba(r, g, bl, 1.0))
        target = np.asarray(sc.target, dtype=float)
        meshcat.SetObject(f"{path}/target", Sphere(0.05), Rgba(r, g, bl, 0.4))
        meshcat.SetTransform(f"{path}/target", RigidTransform(target))
        for t, p in zip(hz.times, P, strict=True):
            meshcat.SetTransform(f"{path}/point", RigidTransform(p), float(t))


def run_position_mpc_polytopes(out_dir, *, scenario=None, meshcat=None) -> dict:
    """Write the study's ``metrics.json`` and ``fig_5_5.png`` … ``fig_5_7.png`` to
    ``out_dir`` (and draw the horizons in ``meshcat``); return the metrics."""
    from drake_lmpc.studies.position_polytopes import run_position_polytopes

    s = scenario if scenario is not None else PositionPolytopesScenario()
    metrics = run_position_polytopes(out_dir, seed=s.seed)
    if meshcat is not None:
        draw_horizons(meshcat, s.seed)
    return metrics


# --------------------------------------------------------------------------- the protocol


def run_experiment(out, s, duration, progress, meshcat, realtime, options) -> dict:
    """:func:`run_position_mpc_polytopes`: one horizon, so ``duration`` does not apply."""
    import sys

    if duration is not None:
        print(
            "position-mpc-polytopes plans one 4 s horizon; --duration does not apply",
            file=sys.stderr,
        )
    return run_position_mpc_polytopes(out, scenario=s, meshcat=meshcat)


def experiment_diagram(s, options):
    """No diagram runs (one horizon is solved): the ch. 5 cascade whose analyzer would
    supply such polytopes."""
    from drake_lmpc.diagram import CascadeConfig, build_cascade
    from drake_lmpc.presets import chapter5_mpc
    from drake_lmpc.workspace import AccelerationCapacity, TwistCapacity

    sources = (TwistCapacity(), AccelerationCapacity())
    return build_cascade(CascadeConfig(mpc=chapter5_mpc(), workspace_sources=sources))


def simulated_seconds(s, duration) -> float:
    return 0.0
