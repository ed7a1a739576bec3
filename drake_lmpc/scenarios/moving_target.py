"""The chapter-4 experiment: online re-planning at the control rate (thesis §4.4, Figs 4.4–4.6).

The Panda starts at home (``HOME_Q``) and is asked to reach the grasp pose of a brick
whose pose it learns only as it is "sensed" (the target input, every 1 ms), in three
phases of increasing difficulty (Fig 4.4):

1. ``static``: a brick at rest on an uneven support, so its grasp pose has a non-trivial
   orientation (0.29 m and 0.58 rad from the home TCP pose). For the first
   ``switch_s`` seconds the target is the home pose; it then switches to the brick: the
   discontinuous target of Fig 4.5(a).
2. ``slow``: the brick is placed at a new starting pose (a second task switch, the robot
   being still at the first brick) and, one second later, while the robot is on its way,
   it is slid slowly along a smooth bowed curve (≤ 5 cm/s, ≤ 5 deg/s; quintic time
   scaling, so it starts and stops at rest) and left at rest for the last second.
3. ``operator_hold``: an operator picks the brick up and moves it along a smooth random
   path (seeded sum of sinusoids, peak 0.1 m/s and 0.3 rad/s, at most 0.15 m and 0.4 rad
   from where it was picked up; speeded up from and slowed down to rest), and holds the
   robot for 2 s (:data:`MovingTargetScenario.hold_model`):

   - ``"force"`` (default): a prescribed wrench, 15 N horizontally towards the operator,
     ramped on and off with raised cosines over 0.3 s so that it has no step;
   - ``"grip"``: the operator's hand grabs the end effector where it is and holds it
     there, a spring–damper (1 kN/m, 5 N·m/rad) saturated at 20 N and 2 N·m, with the same
     ramps.

The controller is the chapter-4 cascade as configured by default
(:func:`drake_lmpc.diagram.build_cascade`): MPC re-planned every 1 ms with h = 5,
T = 150 ms (a shortened first interval), Table 4.2 limits, DAQP; TSID with the gains of
Table 4.1. ``metrics.json`` records these values.

Metrics per phase (``metrics["phases"]``):

- ``tracking_error_*``: the end effector against the MPC's plan, ``X`` vs ``X_des``
  (Fig 4.5(b)); ``target_error``: against the target (Fig 4.5(a)); for the hold phase
  also outside the hold window (``*_outside_hold``), which the aims exclude;
- ``planned_limit_violation``: the largest ``|y|/y_max − 1`` over the horizons computed in
  the phase, of the planned twists (knots 1..h; knot 0 is the measured twist), the planned
  accelerations (4.41) and jerks (4.42); ≤ 0 means none (solutions within
  :data:`VIOLATION_TOL` of a bound are accepted by the MPC and count as none);
- ``executed_jerk_step_excess``: the same for the planned acceleration as the TSID receives
  it, differenced at 1 kHz. Each horizon bounds its first jerk step
  ``(v̇_0 − v̇_prev)/elapsed`` over the time since the horizon it replaces was computed, so
  after failed solves (elapsed > 1 ms) the reference may jump by more than ``j_max·Δt``
  in one control period; otherwise it is the first-step bound itself;
- ``max_torque_ratio``: the largest ``|τ_i|/τ_max,i`` (Table 5.4);
- ``mpc_failures``: failed MPC solves in the phase, after which the cascade follows the
  last successful horizon (§4.5);
- ``settled_at_s``: when the end effector last came within 2 mm and 0.01 rad of the target
  to stay there until the end of the phase.

The brick's path and the operator are the run's input signals
(:mod:`~drake_lmpc.scenarios.moving_target_signals`); the figures are drawn by
:mod:`~drake_lmpc.scenarios.moving_target_figures`.

Figures: ``fig_4_5.png`` (the whole run) and ``fig_4_5_static.png`` (the static phase,
Fig 4.5 proper): (a) target error, (b) tracking error, (c) planned and actual twist,
(d) planned acceleration, (e) planned jerk, linear components left and angular right,
bounds shaded.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from drake_lmpc.config import require_positive
from drake_lmpc.experiments.metrics import (
    VIOLATION_TOL,
    horizon_arrays,
    judge,
    limit_excess,
    settle_time,
    stats,
)
from drake_lmpc.experiments.protocol import span
from drake_lmpc.experiments.records import mpc_record, vector
from drake_lmpc.experiments.robot import OnRobot, observer_for, source, station_realism
from drake_lmpc.scenarios.moving_target_figures import plot_fig_4_5
from drake_lmpc.scenarios.moving_target_signals import BrickTrajectory, OperatorGrip, OperatorPush

__all__ = [
    "HOLD_MODELS",
    "PHASE_NAMES",
    "MovingTargetScenario",
    "Phase",
    "THESIS_HARDWARE",
    "hold_window_for",
    "phase_metrics",
    "phases_for",
    "run_moving_target",
]

PHASE_NAMES = ("static", "slow", "operator_hold")
HOLD_MODELS = ("force", "grip")

THESIS_HARDWARE = {
    "tracking_error_mm": {"max": 19.7, "mean": 4.0},
    "tracking_error_rad": {"max": 5.18e-2, "mean": 2.5e-3},
    "final_target_error_mm": 2.1,
    "final_target_error_rad": 10.4e-2,
    "source": "§4.4.2, Fig 4.5(b), static phase, on the Panda (hardware)",
}
"""What the thesis measured on the robot (static phase)."""

# aims in simulation (the brief of this experiment), and the tolerance below which a
# planned excess counts as none: the MPC accepts solutions within this of its bounds
AIMS = {
    "tracking_error_mm_outside_hold_max": 5.0,
    "tracking_error_mm_outside_hold_mean": 1.0,
    "planned_limit_violation": 0.0,
    "max_torque_ratio": 1.0,
    "static_final_target_error_mm": 2.0,
    "static_final_target_error_rad": 0.01,
    "mpc_failures_outside_hold": 0,
}


# --------------------------------------------------------------------------- phases


@dataclass(frozen=True)
class Phase:
    """One phase of the experiment, ``[start_s, end_s)`` in simulated seconds."""

    name: str
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


@dataclass(frozen=True)
class MovingTargetScenario(OnRobot):
    """Durations, brick poses and motions, and the operator's hold (see the module doc);
    the robot (:class:`~drake_lmpc.experiments.robot.OnRobot`).

    Positions are in the world (the Panda base frame, on the table top at z = 0), in m.
    Rotations are world rotation vectors applied to the home TCP orientation
    (``R = exp(φ) R_home``), so ``‖φ‖`` is the angle from the home orientation. Offsets
    named ``*_at_s`` are seconds into their phase.
    """

    static_s: float = 6.0
    slow_s: float = 8.0
    operator_s: float = 10.0
    switch_s: float = 0.5
    # phase 1: a brick on an uneven support, the gripper closing across its 6 cm edge
    static_position: tuple = (0.45, 0.17, 0.30)
    static_rotation: tuple = (0.15, 0.25, 0.50)
    # phase 2: new starting pose, then p(σ) = p0 + σΔ + sin(πσ) b, R(σ) = exp(σψ) R0
    slow_position: tuple = (0.47, -0.06, 0.26)
    slow_rotation: tuple = (-0.20, 0.10, -0.10)
    slow_displacement: tuple = (-0.03, 0.08, 0.03)
    slow_bow: tuple = (0.02, 0.02, 0.0)
    slow_turn: tuple = (0.05, -0.05, 0.25)
    slow_move_at_s: tuple = (1.0, 7.0)
    # phase 3: the operator's path
    operator_speed: float = 0.10  # m/s, peak of ‖ṗ‖
    operator_turn_rate: float = 0.30  # rad/s, peak of ‖ω‖
    operator_reach: float = 0.15  # m, largest ‖p − p_pick‖
    operator_turn: float = 0.40  # rad, largest angle from the picked-up orientation
    operator_frequencies: tuple = (0.6, 1.8)  # rad/s, range of the sinusoids
    operator_harmonics: int = 3  # sinusoids per coordinate
    operator_ramp_s: float = 1.0  # speeding up from and slowing down to rest
    operator_rest_s: float = 1.0  # the brick is at rest for this long at the end
    # the operator holds the robot
    hold_model: str = "force"
    hold_at_s: float = 4.0
    hold_s: float = 2.0
    hold_ramp_s: float = 0.3
    hold_force: tuple = (15.0, 0.0, 0.0)  # N, world: towards an operator in front (+x)
    grip_stiffness: float = 1000.0  # N/m
    grip_damping: float = 40.0  # N·s/m
    grip_rot_stiffness: float = 5.0  # N·m/rad
    grip_rot_damping: float = 0.2  # N·m·s/rad
    grip_max_force: float = 20.0  # N
    grip_max_torque: float = 2.0  # N·m

    def __post_init__(self):
        require_positive(self, "static_s", "slow_s", "operator_s", "hold_s", "hold_ramp_s")
        if not 0 <= self.switch_s < self.static_s:
            raise ValueError(f"switch_s must be in [0, static_s), got {self.switch_s!r}")
        if self.hold_model not in HOLD_MODELS:
            raise ValueError(f"hold_model must be one of {HOLD_MODELS}, got {self.hold_model!r}")
        if not (0 <= self.hold_at_s and self.hold_at_s + self.hold_s <= self.operator_s):
            raise ValueError("the hold window must lie within the operator_hold phase")
        if 2 * self.hold_ramp_s > self.hold_s:
            raise ValueError("hold_ramp_s must be at most half of hold_s")
        a, b = self.slow_move_at_s
        if not 0 <= a < b <= self.slow_s:
            raise ValueError(f"slow_move_at_s must be 0 <= a < b <= slow_s, got {(a, b)}")
        if 2 * self.operator_ramp_s + self.operator_rest_s > self.operator_s:
            raise ValueError("operator ramps and rest must fit in operator_s")
        require_positive(
            self,
            "operator_speed",
            "operator_turn_rate",
            "operator_reach",
            "operator_turn",
            "grip_stiffness",
            "grip_damping",
            "grip_rot_stiffness",
            "grip_rot_damping",
            "grip_max_force",
            "grip_max_torque",
        )
        for name in ("operator_ramp_s", "operator_rest_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not (isinstance(self.operator_harmonics, int) and self.operator_harmonics >= 1):
            raise ValueError(
                f"operator_harmonics must be an integer >= 1, got {self.operator_harmonics!r}"
            )
        lo, hi = self.operator_frequencies
        if not (0 < lo <= hi < math.inf):
            raise ValueError(
                f"operator_frequencies must be (low, high) rad/s with 0 < low <= high, "
                f"got {self.operator_frequencies!r}"
            )
        for name in ("static_position", "slow_position", "hold_force"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"{name} must be a finite 3-vector, got {getattr(self, name)!r}")

    @property
    def phases(self) -> tuple[Phase, ...]:
        ends = np.cumsum([self.static_s, self.slow_s, self.operator_s])
        starts = np.concatenate(([0.0], ends[:-1]))
        return tuple(
            Phase(n, float(s), float(e)) for n, s, e in zip(PHASE_NAMES, starts, ends, strict=True)
        )

    @property
    def duration_s(self) -> float:
        return self.static_s + self.slow_s + self.operator_s

    @property
    def hold_window(self) -> tuple[float, float]:
        """Absolute ``(start, end)`` of the hold (ramps included)."""
        t0 = self.static_s + self.slow_s + self.hold_at_s
        return (t0, t0 + self.hold_s)


def phases_for(
    duration: float | None = None, scenario: MovingTargetScenario | None = None
) -> tuple[Phase, ...]:
    """The phases of a run of ``duration`` seconds: phases in order, a phase that would
    start at or after ``duration`` dropped and the last one kept truncated at it.
    ``None`` (or a duration past the end) keeps the whole experiment."""
    s = scenario if scenario is not None else MovingTargetScenario()
    full = s.phases
    if duration is None:
        return full
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be finite and > 0 seconds, got {duration!r}")
    kept = [p for p in full if p.start_s < duration]
    last = kept[-1]
    kept[-1] = replace(last, end_s=min(last.end_s, float(duration)))
    return tuple(kept)


def hold_window_for(
    phases: Sequence[Phase], scenario: MovingTargetScenario
) -> tuple[float, float] | None:
    """The part of the hold window inside the run (``None`` if the run ends before it)."""
    a, b = scenario.hold_window
    end = phases[-1].end_s
    return None if a >= end else (a, min(b, end))


# --------------------------------------------------------------------------- metrics


def phase_metrics(
    log, phases: Sequence[Phase], mpc_config, hold_window=None, tau_max=None
) -> list[dict]:
    """Per-phase metrics of a :class:`~drake_lmpc.runs.RunLog` (see the module docstring).

    ``hold_window`` ``(a, b)`` adds ``*_outside_hold`` entries to the phase that contains
    it; ``tau_max`` defaults to the Franka's (Table 5.4).
    """
    from drake_lmpc.mpc import STATUS_FIELDS
    from drake_lmpc.robot import FRANKA_LIMITS

    lim = FRANKA_LIMITS
    tau_max = lim.tau_max if tau_max is None else np.asarray(tau_max)
    c = mpc_config
    t = log.t
    tl, ta = log.tracking_error()
    el, ea = log.target_error()
    hz = horizon_arrays(log)
    fails = log.mpc_status[:, STATUS_FIELDS.index("total_failures")]
    # the executed first jerk steps: a_des changes once per re-planning, between records
    jerk_steps = np.diff(log.a_des, axis=0) / np.diff(t)[:, None]
    out = []
    for i, ph in enumerate(phases):
        last = i == len(phases) - 1
        m = (t >= ph.start_s) & ((t <= ph.end_s) if last else (t < ph.end_s))
        idx = np.flatnonzero(m)
        if idx.size == 0:
            raise ValueError(f"phase {ph.name!r} holds no recorded sample")
        hm = (hz["t"] >= ph.start_s) & ((hz["t"] <= ph.end_s) if last else (hz["t"] < ph.end_s))
        jm = m[1:]
        violation = {
            "velocity": limit_excess(hz["twists"][hm][:, 1:], c.v_max),
            "acceleration": limit_excess(hz["acc"][hm][:, :-1], c.a_max),
            "jerk": limit_excess(hz["jerks"][hm][:, :-1], c.j_max),
        }
        before = fails[idx[0] - 1] if idx[0] > 0 else 0.0
        e = {
            "name": ph.name,
            "start_s": ph.start_s,
            "end_s": ph.end_s,
            "tracking_error_mm": stats(tl[m], 1e3),
            "tracking_error_rad": stats(ta[m]),
            "target_error_mm": stats(el[m], 1e3),
            "target_error_rad": stats(ea[m]),
            "final_target_error_mm": float(1e3 * el[idx[-1]]),
            "final_target_error_rad": float(ea[idx[-1]]),
            "settled_at_s": settle_time(t[m], el[m], ea[m], lin_tol=2e-3, ang_tol=0.01)[1],
            "planned_limit_violation": max(violation.values()),
            "planned_limit_violation_by_kind": violation,
            "executed_jerk_step_excess": limit_excess(jerk_steps[jm], c.j_max),
            "horizons": int(hm.sum()),
            "max_torque_ratio": float(np.max(np.abs(log.tau[m]) / tau_max)),
            "max_actual_twist_ratio": float(np.max(np.abs(log.v[m]) / np.asarray(c.v_max))),
            "min_joint_limit_margin_rad": float(
                np.min(np.minimum(log.q[m] - lim.q_min, lim.q_max - log.q[m]))
            ),
            "max_joint_velocity_ratio": float(np.max(np.abs(log.qd[m]) / lim.qd_max)),
            "mpc_failures": int(fails[idx[-1]] - before),
        }
        if hold_window is not None and ph.start_s <= hold_window[0] < ph.end_s:
            a, b = hold_window
            outside = m & ~((t >= a) & (t <= b))
            inside = m & (t >= a) & (t <= b)
            e["hold_window_s"] = [float(a), float(b)]
            e["tracking_error_mm_outside_hold"] = stats(tl[outside], 1e3)
            e["tracking_error_rad_outside_hold"] = stats(ta[outside])
            e["tracking_error_mm_during_hold"] = stats(tl[inside], 1e3)
            e["tracking_error_rad_during_hold"] = stats(ta[inside])
            e["executed_jerk_step_excess_outside_hold"] = limit_excess(
                jerk_steps[outside[1:]], c.j_max
            )
            ii = np.flatnonzero(inside)
            if ii.size:
                p0 = log.X[ii[0], :3, 3]
                e["hold_displacement_mm"] = float(
                    1e3 * np.linalg.norm(log.X[ii, :3, 3] - p0, axis=1).max()
                )
                e["mpc_failures_during_hold"] = int(
                    fails[ii[-1]] - (fails[ii[0] - 1] if ii[0] > 0 else 0.0)
                )
                e["max_actual_twist_ratio_during_hold"] = float(
                    np.max(np.abs(log.v[ii]) / np.asarray(c.v_max))
                )
        out.append(e)
    return out


def _outside_hold(log, hold_window) -> np.ndarray:
    if hold_window is None:
        return np.ones(log.t.shape, dtype=bool)
    a, b = hold_window
    return ~((log.t >= a) & (log.t <= b))


def _config_dict(config, s: MovingTargetScenario) -> dict:
    c, g, vec = config.mpc, config.tsid.gains, vector
    return {
        "time_step_s": config.time_step,
        "mpc_period_s": config.mpc_period,
        "q0": vec(config.q0),
        "mpc": {
            **mpc_record(c),
            "limits_source": source("Table 4.2", s.mpc, "v_max", "a_max", "j_max"),
        },
        "tsid": {
            "kp": vec(g.kp),
            "kd": vec(g.kd),
            "kq": vec(g.kq),
            "kqd": vec(g.kqd),
            "w_reg": g.w_reg,
            "gains_source": source("Table 4.1", s.tsid, "gains"),
            "q_reg": vec(config.tsid.q_reg),
            "posture_in_nullspace": config.tsid.posture_in_nullspace,
            "posture_in_acceleration": config.tsid.posture_in_acceleration,
            "joint_lookahead_s": config.tsid.joint_lookahead,
            "tau_max": vec(config.tsid.limits.tau_max),
            "observer": None if config.tsid.observer is None else asdict(config.tsid.observer),
        },
    }


def _aims(phases: list[dict], outside: dict) -> dict:
    """Each aim of :data:`AIMS` with the measured value and whether it is met."""
    values = {
        "tracking_error_mm_outside_hold_max": outside["max"],
        "tracking_error_mm_outside_hold_mean": outside["mean"],
        "planned_limit_violation": max(p["planned_limit_violation"] for p in phases),
        "max_torque_ratio": max(p["max_torque_ratio"] for p in phases),
    }
    static = next((p for p in phases if p["name"] == "static"), None)
    if static is not None:
        values["static_final_target_error_mm"] = static["final_target_error_mm"]
        values["static_final_target_error_rad"] = static["final_target_error_rad"]
    values["mpc_failures_outside_hold"] = sum(
        p["mpc_failures"] - p.get("mpc_failures_during_hold", 0) for p in phases
    )
    # a planned excess within the MPC's acceptance tolerance is no violation
    return judge(values, AIMS, {"planned_limit_violation": VIOLATION_TOL})


# --------------------------------------------------------------------------- the run


def cascade_config(s: MovingTargetScenario, station, config=None):
    """The run's :class:`~drake_lmpc.diagram.CascadeConfig`: ``config`` (default: the
    chapter-4 cascade) with the TSID's disturbance observer as ``s.observer`` asks
    (:func:`~drake_lmpc.experiments.robot.observer_for`; None: on when the ``station``'s
    robot is not the controller's nominal model, :attr:`StationOptions.nominal`)."""
    from drake_lmpc.diagram import CascadeConfig

    cfg = config if config is not None else CascadeConfig()
    return observer_for(cfg, s, station.nominal)


def run_moving_target(
    out_dir,
    *,
    duration: float | None = None,
    seed: int = 0,
    config=None,
    progress: Callable[[float], None] | None = None,
    scenario: MovingTargetScenario | None = None,
    meshcat=None,
    station=None,
    figures: bool = True,
) -> dict:
    """Simulate the §4.4 experiment and write ``metrics.json``, ``fig_4_5.png`` and
    ``fig_4_5_static.png`` to ``out_dir``; return the metrics. ``station``: a
    :class:`~drake_lmpc.diagram.StationOptions` (default: the in-process plant with the
    scenario's ``realism``); on the LCM station the metrics gain the loop's
    ``"realtime"`` figures.

    ``duration`` shortens the run (:func:`phases_for`); ``seed`` draws the operator's
    path; ``config`` is a :class:`~drake_lmpc.diagram.CascadeConfig` (default: the
    chapter-4 cascade), its observer set by :func:`cascade_config`; ``progress`` is called
    with the simulated time (e.g. ``experiments.progress.text_progress``); ``meshcat`` (a
    ``pydrake.geometry.Meshcat``) draws the run.
    """
    from pydrake.systems.analysis import Simulator

    from drake_lmpc.diagram import StationOptions, build_run
    from drake_lmpc.robot import HOME_Q, PandaKinematics
    from drake_lmpc.runs import simulate
    from drake_lmpc.station.realism import realism_record

    started = time.perf_counter()
    s = scenario if scenario is not None else MovingTargetScenario()
    st = station if station is not None else StationOptions(realism=station_realism(s))
    cfg = cascade_config(s, st, config)
    phases = phases_for(duration, s)
    total = phases[-1].end_s
    window = hold_window_for(phases, s)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    # the target before the switch, and the orientation the brick's are placed from
    X_home = PandaKinematics().ee_pose(HOME_Q).GetAsMatrix4()
    brick = BrickTrajectory(X_home, s, seed)
    diagram, bridge = build_run(cfg, st, meshcat)
    sim = Simulator(diagram)
    if s.hold_model == "grip":
        operator = OperatorGrip(s, diagram, sim.get_mutable_context())
    else:
        operator = OperatorPush(s)
    log = simulate(
        diagram, total, brick, wrench=operator, simulator=sim, progress=progress, bridge=bridge
    )

    per_phase = phase_metrics(log, phases, cfg.mpc, window, cfg.tsid.limits.tau_max)
    for ph, e in zip(phases, per_phase, strict=True):
        lin, ang = brick.speeds(ph.start_s, ph.end_s)
        e["target_peak_speed_m_s"] = lin
        e["target_peak_rate_rad_s"] = ang
    tl, ta = log.tracking_error()
    outside = _outside_hold(log, window)
    outside_mm = stats(tl[outside], 1e3)
    metrics = {
        "experiment": "moving-target",
        "thesis": "section 4.4, Figs 4.4-4.6 (Fig 4.5: the static phase)",
        "duration_s": float(total),
        "realtime_factor": float(log.realtime_factor),
        "simulation_wall_time_s": float(log.wall_time),
        "seed": int(seed),
        "phases": per_phase,
        "hold": {
            "model": s.hold_model,
            "window_s": None if window is None else [float(window[0]), float(window[1])],
            "peak_force_N": operator.peak_force,
            "peak_torque_Nm": operator.peak_torque,
        },
        "tracking_error_mm_outside_hold": outside_mm,
        # every plant step's extremes; "unpushed": away from the operator's hold
        "limits": log.summary.as_dict(),
        "tracking_error_rad_outside_hold": stats(ta[outside]),
        "mpc_failures": int(sum(p["mpc_failures"] for p in per_phase)),
        "violation_tolerance": VIOLATION_TOL,
        "aims": _aims(per_phase, outside_mm),
        "thesis_hardware": THESIS_HARDWARE,
        "station": {"kind": st.kind, "lcm_url": st.url if st.kind == "lcm" else None,
                    "driver_sim": st.driver_sim, "paced": st.paced,
                    "lcm": _lcm_record(st), "realism": realism_record(st.realism)},  # fmt: skip
        "config": _config_dict(cfg, s),
        "scenario": asdict(s),
        "poses": {
            "home": X_home.tolist(),
            "static_brick": brick.X_static.tolist(),
            "slow_start": brick.X_slow_start.tolist(),
            "slow_end": brick.X_slow_end.tolist(),
        },
    }
    if figures:
        plot_fig_4_5(out / "fig_4_5.png", log, phases, window, cfg.mpc, None, seed,
                     THESIS_HARDWARE)  # fmt: skip
        plot_fig_4_5(out / "fig_4_5_static.png", log, phases[:1], None, cfg.mpc, phases[0],
                     seed, THESIS_HARDWARE)  # fmt: skip
    if log.realtime is not None:
        metrics["realtime"] = log.realtime
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


# --------------------------------------------------------------------------- the protocol


def _lcm_record(st) -> dict | None:
    """The LCM station's config a run used (None on the simulated station)."""
    if st.kind != "lcm":
        return None
    from drake_lmpc.station.lcm import LcmStationConfig

    return asdict(st.lcm if st.lcm is not None else LcmStationConfig())


def station_options(options: dict, s: MovingTargetScenario):
    """The run's :class:`~drake_lmpc.diagram.StationOptions` from the CLI's ``station``,
    ``lcm_url``, ``driver_sim`` and ``qd_margin`` options, with the scenario's ``realism``."""
    from drake_lmpc.diagram import StationOptions
    from drake_lmpc.station.lcm import LcmStationConfig

    realism = station_realism(s)
    kind = options.get("station") or "sim"
    if kind == "sim":
        return StationOptions(realism=realism)
    lcm = None
    if options.get("qd_margin") is not None:
        lcm = LcmStationConfig(qd_margin=options["qd_margin"])
    return StationOptions(
        kind="lcm", lcm_url=options.get("lcm_url"), driver_sim=bool(options.get("driver_sim")),
        realism=realism, lcm=lcm,
    )  # fmt: skip


def run_experiment(out, s, duration, progress, meshcat, realtime, options) -> dict:
    """:func:`run_moving_target` from the CLI's options (``hold``, ``seed``, the station's;
    the runner has put ``realism`` into ``s``)."""
    if options.get("hold"):
        s = replace(s, hold_model=options["hold"])
    if duration is not None and duration >= s.duration_s:
        duration = None
    return run_moving_target(
        out,
        duration=duration,
        seed=options.get("seed", 0),
        progress=progress,
        scenario=s,
        meshcat=meshcat,
        station=station_options(options, s),
        figures=options.get("figures", True),
    )


def experiment_diagram(s, options):
    """The cascade a run builds, on the simulated station or, with ``station: lcm``, on the
    LCM station (drawn on an in-process bus)."""
    from drake_lmpc.diagram import build_cascade, build_lcm_cascade

    st = station_options(options, s)
    cfg = cascade_config(s, st)
    if st.kind == "lcm":
        from pydrake.lcm import DrakeLcm

        return build_lcm_cascade(cfg, DrakeLcm("memq://"))
    return build_cascade(cfg, realism=st.realism)


def simulated_seconds(s, duration) -> float:
    return span(s.duration_s, duration)
