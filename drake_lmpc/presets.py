"""The thesis's controller configurations, by chapter: what every cascade, scenario and
study starts from.

- :func:`chapter3_mpc`: §3.4, the velocity MPC (h = 15 steps of 5 ms, re-planned at 50 Hz);
- :func:`chapter4_mpc`: §4.4, the acceleration MPC (h = 5, T = 150 ms, Table 4.2 limits);
- :func:`chapter4_tsid`: App. D with Table 4.1's gains, posture target home;
- :func:`chapter5_mpc`: §5.4, the acceleration MPC with Table 5.3's Cartesian limits and
  T = 100 ms (Table 5.2).

The 1 kHz loop solves with DAQP: OSQP through ``MathematicalProgram`` takes about 0.2 ms
per TSID solve and leaves no time for the MPC in one tick.
"""

from __future__ import annotations

from dataclasses import replace

from .control import TsidConfig
from .mpc import MpcConfig, SolverSettings
from .robot import FRANKA_LIMITS, HOME_Q

__all__ = ["chapter3_mpc", "chapter4_mpc", "chapter4_tsid", "chapter5_mpc"]


def chapter3_mpc() -> MpcConfig:
    """§3.4: a 75 ms horizon of 15 steps of 5 ms, no jerk bound, DAQP."""
    return MpcConfig(
        horizon_steps=15,
        step_duration=5e-3,
        first_step_fraction=1.0,
        j_max=None,
        solver=SolverSettings(solver="daqp"),
    )


def chapter4_mpc() -> MpcConfig:
    """§4.4: h = 5, T = 150 ms, Table 4.2's limits, DAQP."""
    return MpcConfig(solver=SolverSettings(solver="daqp"))


def chapter4_tsid() -> TsidConfig:
    """App. D with Table 4.1's gains and the home posture; DAQP (about 30 µs a solve) with
    OSQP as its fallback."""
    return TsidConfig(
        q_reg=HOME_Q,
        solver=SolverSettings(solver="daqp", eps_abs=1e-7, eps_rel=1e-7, fallback="osqp"),
    )


def chapter5_mpc() -> MpcConfig:
    """:func:`chapter4_mpc` with Table 5.3's Cartesian limits and T = 100 ms (Table 5.2)."""
    L = FRANKA_LIMITS
    return replace(
        chapter4_mpc(), step_duration=0.1, v_max=L.v_max6, a_max=L.a_max6, j_max=L.j_max6
    )
