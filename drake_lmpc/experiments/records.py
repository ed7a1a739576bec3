"""Configuration records written into ``metrics.json``: plain lists and numbers, so a
run's file says which controller produced it."""

from __future__ import annotations

import numpy as np

__all__ = ["mpc_record", "vector"]


def vector(x) -> list[float] | None:
    """A limit or gain as a list of floats (None stays None)."""
    return None if x is None else [float(v) for v in np.atleast_1d(x)]


def mpc_record(config) -> dict:
    """An :class:`~drake_lmpc.mpc.MpcConfig`: horizon, limits, weights, solver."""
    return {
        "horizon_steps": config.horizon_steps,
        "step_duration_s": config.step_duration,
        "first_step_fraction": config.first_step_fraction,
        "horizon_duration_s": config.horizon_duration,
        "acceleration_interpolation": config.acceleration_interpolation,
        "v_max": vector(config.v_max),
        "a_max": vector(config.a_max),
        "j_max": vector(config.j_max),
        "weights": config.weights.as_dict(),
        "solver": config.solver.solver,
        "fallback": config.solver.fallback,
    }
