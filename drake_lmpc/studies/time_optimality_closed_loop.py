"""The re-planning closed loops of the time-optimality study (Fig 3.7, §3.4.2; §4.4).

The planners' configurations (:func:`velocity_mpc_config`, :func:`acceleration_mpc_configs`,
Table 4.2's boxes in :data:`LIMITS`) and a kinematic closed loop for each MPC on the 1 ms
grid (:func:`simulate_velocity_mpc`, :func:`simulate_acceleration_mpc`).

The acceleration MPCs' planned acceleration is integrated exactly on SE(3) at every 1 ms
substep, ``X ← X exp(Δt v + Δt²/2 a)``, ``v ← v + Δt a`` (the model 4.45–4.46 the plan
was made with).

The QPs are solved with DAQP (dense dual active set), the fastest backend here; Clarabel
is its fallback (``fallback_solves`` counts its use, ``failures`` the solves that failed
both, after which the previous plan is followed, as ``TangentSpaceMPC`` does).

Executed-rate bound. The first rate row of each MPC bounds ``(u_0 − u_prev)/rate_dt``.
At re-planning the applied signal jumps from the last value of the old plan to ``u_0``
between two 1 ms substeps, so we pass ``rate_dt = Δt`` (1 ms): the jump is then bounded
as the 1 kHz executed motion sees it (``elapsed``, the re-planning period, only shifts
the warm start). Bounding the jump over the re-planning period instead lets the velocity
MPC jump its twist by ``a_max · 20 ms`` in one substep (40 m/s² executed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drake_lmpc import lie
from drake_lmpc.experiments.metrics import limit_excess
from drake_lmpc.mpc import AccelerationMPC, MpcConfig, SolverSettings, VelocityMPC
from drake_lmpc.mpc.config import TABLE_4_2_A_MAX, TABLE_4_2_J_MAX, TABLE_4_2_V_MAX

__all__ = [
    "DAQP",
    "DT",
    "LIMITS",
    "ClosedLoopRun",
    "acceleration_mpc_configs",
    "simulate_acceleration_mpc",
    "simulate_velocity_mpc",
    "velocity_mpc_config",
]

DAQP = SolverSettings(solver="daqp")
"""DAQP for speed; Clarabel (the library default fallback) if it fails."""

LIMITS = {
    "v_max": np.array(TABLE_4_2_V_MAX),
    "a_max": np.array(TABLE_4_2_A_MAX),
    "j_max": np.array(TABLE_4_2_J_MAX),
}
"""Table 4.2, ``[linear; angular]``: v 0.2 m/s / 0.8 rad/s, v̇ 2 m/s² / 5 rad/s²,
v̈ 1000 m/s³ / 3000 rad/s³."""

DT = 1e-3  # the 1 kHz Cartesian state update of §3.4.2


# --------------------------------------------------------------------------- configs


def velocity_mpc_config(solver: SolverSettings = DAQP) -> MpcConfig:
    """Fig 3.7's velocity MPC: h = 15, T = 5 ms (75 ms), the thesis's uniform grid, twist
    and twist-rate boxes of Table 4.2 (3.49), cost (3.47) with the default γ."""
    return MpcConfig(
        horizon_steps=15,
        step_duration=5e-3,
        first_step_fraction=1.0,
        v_max=LIMITS["v_max"],
        a_max=LIMITS["a_max"],
        j_max=None,  # (3.49) has no jerk bound
        solver=solver,
    )


def acceleration_mpc_configs(solver: SolverSettings = DAQP) -> dict[str, MpcConfig]:
    """The acceleration MPC's library default (h = 5, T = 0.15 s) and the thesis's literal
    preset (:meth:`MpcConfig.thesis`), both with Table 4.2's boxes."""
    return {"default": MpcConfig(solver=solver), "thesis": MpcConfig.thesis(solver=solver)}


# --------------------------------------------------------------------------- closed loop


@dataclass(frozen=True, eq=False)
class ClosedLoopRun:
    """A kinematic re-planning run on the ``dt`` grid ``t_i = i·dt``, i = 0…N.

    ``poses`` (N+1, 4, 4) at t_i; ``twists`` (N+1, 6) the body twist at t_i (velocity
    MPC: the twist applied over [t_i, t_i+dt), the last one repeated; acceleration MPC:
    the state, linear in between); ``accelerations`` and ``jerks`` (N, 6) over
    [t_i, t_i+dt) (velocity MPC: finite differences of the applied twist; acceleration
    MPC: the applied acceleration and its finite difference), from rest.
    ``planned``: the largest ``|y|/y_max − 1`` over every planned horizon per quantity.
    """

    t: np.ndarray
    poses: np.ndarray
    twists: np.ndarray
    accelerations: np.ndarray
    jerks: np.ndarray
    planned: dict
    solves: int
    failures: int
    fallback_solves: int
    solve_times: np.ndarray  # QP time per solve (s)
    call_times: np.ndarray  # wall time of each MPC.solve call (s)


def _update(planned: dict, name: str, values, bound) -> None:
    if bound is not None:
        planned[name] = max(planned.get(name, -1.0), limit_excess(values, bound))


def simulate_velocity_mpc(
    mpc: VelocityMPC,
    X0,
    X_target,
    duration: float,
    *,
    replan_period: float = 0.02,
    dt: float = DT,
) -> ClosedLoopRun:
    """Re-plan every ``replan_period`` (Fig 3.7: 50 Hz) and apply the planned twist.

    At each substep the twist ``Horizon.sample(t − t_plan)`` is held over dt and the pose
    integrated exactly, ``X ← X exp(dt v)`` (3.41). The MPC is given the twist applied last,
    ``elapsed = replan_period`` and ``rate_dt = dt`` (see the module docstring).
    """
    cfg = mpc.config
    steps = _steps(duration, replan_period, dt)
    per_plan = round(replan_period / dt)
    X = np.array(X0, dtype=float)
    v_applied = np.zeros(6)
    poses, twists = [X.copy()], []
    planned: dict = {}
    solve_times, call_times = [], []
    failures = fallbacks = 0
    mpc.reset()
    hz, t_plan = None, 0.0
    for i in range(steps):
        if i % per_plan == 0:
            started = time.perf_counter()
            new = mpc.solve(X, v_applied, X_target, elapsed=replan_period, rate_dt=dt)
            call_times.append(time.perf_counter() - started)
            solve_times.append(new.solve_time)
            if new.ok:
                hz, t_plan = new, i * dt
                fallbacks += new.solver != cfg.solver.solver
                U = new.twists[:-1]
                _update(planned, "velocity", U, cfg.v_max)
                rates = np.vstack(
                    ((U[0] - v_applied) / dt, np.diff(U, axis=0) / cfg.step_durations[:-1, None])
                )
                _update(planned, "acceleration", rates, cfg.a_max)
            else:
                failures += 1
        v_applied = np.zeros(6) if hz is None else np.asarray(hz.sample(i * dt - t_plan)[1])
        X = X @ lie.se3_exp(dt * v_applied)
        poses.append(X.copy())
        twists.append(v_applied.copy())
    twists = np.array(twists)
    acc = np.diff(np.vstack((np.zeros(6), twists)), axis=0) / dt
    jerk = np.diff(np.vstack((np.zeros(6), acc)), axis=0) / dt
    return ClosedLoopRun(
        dt * np.arange(steps + 1),
        np.array(poses),
        np.vstack((twists, twists[-1:])),
        acc,
        jerk,
        planned,
        len(solve_times),
        failures,
        fallbacks,
        np.array(solve_times),
        np.array(call_times),
    )


def simulate_acceleration_mpc(
    mpc: AccelerationMPC,
    X0,
    X_target,
    duration: float,
    *,
    replan_period: float = 0.01,
    dt: float = DT,
    constraints: Callable | None = None,
    on_plan: Callable | None = None,
) -> ClosedLoopRun:
    """Re-plan every ``replan_period`` and integrate the planned acceleration exactly.

    At each substep ``a = Horizon.sample(t − t_plan)`` (held or interpolated by 4.58, as
    the configuration says) is held over dt: ``X ← X exp(dt v + dt²/2 a)``,
    ``v ← v + dt a`` (4.45–4.46). The MPC gets the measured twist, the acceleration applied
    last, ``elapsed = replan_period`` and ``rate_dt = dt`` (see the module docstring), and
    ``constraints(t)`` (a ``ConstraintSet`` or None) when given; ``on_plan(t, horizon,
    v, sets)`` is called with every successful plan.
    """
    cfg = mpc.config
    steps = _steps(duration, replan_period, dt)
    per_plan = round(replan_period / dt)
    X = np.array(X0, dtype=float)
    v = np.zeros(6)
    a = np.zeros(6)
    poses, twists, accs = [X.copy()], [v.copy()], []
    planned: dict = {}
    solve_times, call_times = [], []
    failures = fallbacks = 0
    mpc.reset()
    hz, t_plan = None, 0.0
    for i in range(steps):
        if i % per_plan == 0:
            started = time.perf_counter()
            sets = None if constraints is None else constraints(i * dt)
            new = mpc.solve(X, v, X_target, a_prev=a, constraints=sets, elapsed=replan_period,
                            rate_dt=dt)  # fmt: skip
            call_times.append(time.perf_counter() - started)
            solve_times.append(new.solve_time)
            if new.ok:
                hz, t_plan = new, i * dt
                if on_plan is not None:
                    on_plan(t_plan, new, v.copy(), sets)
                fallbacks += new.solver != cfg.solver.solver
                U = new.accelerations[:-1]
                _update(planned, "velocity", new.twists[1:], cfg.v_max)
                _update(planned, "acceleration", U, cfg.a_max)
                # the first rate row is the planner's only with jerk_from_executed
                first = [(U[0] - a) / dt] if cfg.jerk_from_executed else []
                rates = np.vstack((*first, new.jerks[:-1]))
                _update(planned, "jerk", rates, cfg.j_max)
            else:
                failures += 1
        a = np.zeros(6) if hz is None else np.asarray(hz.sample(i * dt - t_plan)[2])
        X = X @ lie.se3_exp(dt * v + 0.5 * dt * dt * a)
        v = v + dt * a
        poses.append(X.copy())
        twists.append(v.copy())
        accs.append(a.copy())
    accs = np.array(accs)
    jerk = np.diff(np.vstack((np.zeros(6), accs)), axis=0) / dt
    return ClosedLoopRun(
        dt * np.arange(steps + 1),
        np.array(poses),
        np.array(twists),
        accs,
        jerk,
        planned,
        len(solve_times),
        failures,
        fallbacks,
        np.array(solve_times),
        np.array(call_times),
    )


def _steps(duration: float, replan_period: float, dt: float) -> int:
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0, got {duration!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and > 0, got {dt!r}")
    per_plan = replan_period / dt
    if not (per_plan >= 1 and abs(per_plan - round(per_plan)) < 1e-9):
        raise ValueError(f"replan_period ({replan_period}) must be a multiple of dt ({dt})")
    return math.ceil(duration / dt - 1e-9)
