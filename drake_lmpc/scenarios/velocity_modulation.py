"""The chapter-3 experiment: velocity modulation by a human's distance (thesis §3.4, Fig 3.9).

The Panda cycles through four preset poses (:data:`VelocityModulationScenario.poses`,
0.19–0.30 m apart, rotations of 0.2–0.36 rad from the home TCP orientation), each
requested for ``target_period_s`` (4 s) whether it was reached or not, as the thesis does
("periodically requesting the robot to move to a different pose"). Meanwhile a simulated
human (one point, :class:`ApproachingHuman`) walks towards the end effector and away
twice: from 2 m to 0.1 m (inside d_m = 0.2 m), stays there, and back, along a quintic
(rest-to-rest) profile with a peak walking speed of about 1 m/s.

The distance d_h modulates the MPC's twist box through
:class:`~drake_lmpc.workspace.human.HumanVelocityModulation` (3.52). d_m, d_M and V_m are
those of (3.53). V_M is, by default, the MPC's own twist bounds (Table 4.2: 0.2 m/s,
0.8 rad/s) rather than (3.53)'s 1 m/s and 1.5 rad/s: the MPC bounds the twist by both
boxes, so with (3.53)'s V_M the modulated bound would only bite below ≈ 0.36 m and the
shaded bound of Fig 3.9 would be mostly the MPC's own; scaled, the bound is the modulation
over the whole ramp d_m..d_M, which is what Fig 3.9 shows. ``v_max_source="thesis"`` keeps
(3.53)'s values (the effective bound is then ``min(u_M(d), v_max)``, which the metrics use).

The human's point is placed at ``p_ee + d(t)·u`` (``u`` horizontal, from the operator's
side of the table), reading the end-effector position from the simulator's context each
input period: the distance the analyzer measures is the prescribed ``d(t)`` however the
robot moves, as with the laser of Fig 3.8 that measures the operator's distance directly.

Metrics (``metrics.json``):

- ``max_twist_to_bound_ratio``: per body-twist component, the largest ``|v_des,i|/b_i``
  with ``b`` the effective bound at the time the plan being followed was computed;
  ``raw`` over every sample, ``excluding_deceleration_transient`` without the samples in
  which the MPC's relaxation was active for that component (the measured twist at the
  solve already broke the new bound, so the plan must return at the acceleration limit,
  :func:`drake_lmpc.mpc.constraints.recoverable`) and the planned twist was not growing;
  ``transient_peak_deceleration_ratio``: how close to ``a_max`` those returns decelerate.
- ``max_actual_twist_to_bound_ratio``: the same for the robot's twist (the plant's own on
  a station with a noisy sensor; the relaxation is judged from the twist the controller
  measured), against the bound at that time (``raw``) and excluding the plan's
  transients extended by ``tracking_lag_s`` (the twist follows the plan with a small lag).
- ``max_speed_while_human_within_dm``: largest ‖v‖ (m/s) while d_h ≤ d_m, ``raw`` and
  ``after_braking`` (excluding the first ``braking_s`` = 0.2 s after each entry: the time
  to brake from 0.2 m/s at 2 m/s²).
- ``planned_limit_violation``: largest ``|y|/y_max − 1`` of the planned twists (vs the
  MPC's static box), accelerations and jerks over all horizons, as in
  :mod:`drake_lmpc.scenarios.moving_target`; ≤ 0 (within ``violation_tolerance``) is none.
- ``targets``: per request, the pose, when it was requested and whether (when) the end
  effector came within 2 mm and 0.01 rad of it.

Cascades. ``"ch3"`` is Fig 3.9 as captioned: the velocity MPC with h = 10 steps of
Δh = 30 ms (T = 300 ms) re-planned at 50 Hz, and the velocity IK at 1 kHz. The default is
the ch. 4 cascade (acceleration MPC, h = 5 of 0.15 s, TSID under the torque limits): it
meets the same aims, keeps the lowest speed while the human is within d_m (0.017 m/s
against 0.018 for ch3; aim 0.02) and bounds the jerk, which the ch. 3 MPC does not (3.49);
its planned twist exceeds a bound that has just fallen for longer (the jerk-bounded
return), which the metrics set apart as the deceleration transient. Both reach the four
poses within 0.1 s of each other.

Figure ``fig_3_9.png``: (a) target error, linear and angular components (3.54); (b) the
body twist, linear and angular, with the modulated bound shaded red; (c) the human
distance with d_m and d_M.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from drake_lmpc import lie
from drake_lmpc.config import require_positive
from drake_lmpc.experiments.metrics import (
    VIOLATION_TOL,
    horizon_arrays,
    judge,
    limit_excess,
)
from drake_lmpc.experiments.poses import pose, smootherstep
from drake_lmpc.experiments.protocol import span
from drake_lmpc.experiments.robot import OnRobot, on_robot
from drake_lmpc.scenarios.velocity_modulation_figures import plot_fig_3_9

__all__ = [
    "CASCADES",
    "ApproachingHuman",
    "TargetCycle",
    "VelocityModulationScenario",
    "build_for",
    "human_modulation",
    "human_distance",
    "run_velocity_modulation",
]

CASCADES = ("ch4", "ch3")
CAPTION_HORIZON = (10, 0.03)  # Fig 3.9's caption: h = 10, Δh = 30 ms (T = 300 ms), 50 Hz
V_MAX_SOURCES = ("mpc", "thesis")

AIMS = {
    "max_twist_to_bound_ratio_excluding_transient": 1.0,
    "max_speed_while_human_within_dm_after_braking": 0.02,
    "planned_acceleration_violation": 0.0,
    "planned_jerk_violation": 0.0,
}


@dataclass(frozen=True)
class VelocityModulationScenario(OnRobot):
    """Targets, the human's walk and the modulation (see the module doc).

    Positions in the world (the Panda base frame) in m; rotations are world rotation
    vectors applied to the home TCP orientation (``R = exp(φ) R_home``).
    """

    poses: tuple = (
        ((0.45, 0.15, 0.35), (0.20, 0.0, 0.30)),
        ((0.45, -0.15, 0.35), (-0.20, 0.0, -0.30)),
        ((0.55, -0.05, 0.50), (0.0, 0.25, 0.0)),
        ((0.32, 0.05, 0.55), (0.0, -0.20, 0.15)),
    )
    target_period_s: float = 4.0
    # the human: far, walk in, stay, walk out; repeated ``approaches`` times, then far
    d_far: float = 2.0
    d_near: float = 0.1
    far_s: float = 2.0
    walk_s: float = 3.6  # 1.9 m rest to rest: peak 1.875·1.9/3.6 ≈ 0.99 m/s
    near_s: float = 2.0
    approaches: int = 2
    direction: tuple = (1.0, 0.0, 0.0)  # from the end effector towards the human
    constant_distance: float | None = None  # a human standing still at this distance
    # (3.52)-(3.53); V_M from the MPC's own bounds unless v_max_source == "thesis"
    d_m: float = 0.2
    d_M: float = 1.0
    V_m: tuple = (0.01, 0.01)
    v_max_source: str = "mpc"
    thesis_V_M: tuple = (1.0, 1.5)
    # metrics
    braking_s: float = 0.2
    tracking_lag_s: float = 0.05
    reach_tol_m: float = 2e-3
    reach_tol_rad: float = 0.01

    def __post_init__(self):
        if self.v_max_source not in V_MAX_SOURCES:
            raise ValueError(f"v_max_source must be one of {V_MAX_SOURCES}")
        require_positive(self, "target_period_s", "walk_s", "near_s", "far_s")
        if not 0 <= self.d_near < self.d_far:
            raise ValueError("need 0 <= d_near < d_far")
        if not (0 < self.d_m < self.d_M < math.inf):
            raise ValueError(f"need 0 < d_m < d_M (m), got d_m={self.d_m!r}, d_M={self.d_M!r}")
        for name in ("V_m", "thesis_V_M"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) and x > 0 for x in v):
                raise ValueError(f"{name} must be (linear, angular) bounds > 0, got {v!r}")
        if not (isinstance(self.approaches, int) and self.approaches >= 0):
            raise ValueError(f"approaches must be an integer >= 0, got {self.approaches!r}")
        for name in ("braking_s", "tracking_lag_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        require_positive(self, "reach_tol_m", "reach_tol_rad")
        u = np.asarray(self.direction, dtype=float)
        if u.shape != (3,) or not np.isfinite(u).all() or np.linalg.norm(u) < 1e-9:
            raise ValueError(f"direction must be a non-zero 3-vector, got {self.direction!r}")
        if self.constant_distance is not None and not (
            math.isfinite(self.constant_distance) and self.constant_distance >= 0
        ):
            raise ValueError(
                f"constant_distance must be None or >= 0 m, got {self.constant_distance!r}"
            )
        if not self.poses:
            raise ValueError("poses must hold at least one (position, rotation) pair")

    @property
    def cycle_s(self) -> float:
        return self.far_s + 2 * self.walk_s + self.near_s

    @property
    def duration_s(self) -> float:
        return self.approaches * self.cycle_s + self.far_s

    def distance(self, t: float) -> float:
        """The prescribed human distance d(t) (m)."""
        if self.constant_distance is not None:
            return float(self.constant_distance)
        k, u = divmod(t, self.cycle_s)
        if k >= self.approaches:
            return self.d_far
        span = self.d_far - self.d_near
        if u < self.far_s:
            return self.d_far
        u -= self.far_s
        if u < self.walk_s:
            return self.d_far - span * smootherstep(u / self.walk_s)
        u -= self.walk_s
        if u < self.near_s:
            return self.d_near
        u -= self.near_s
        return self.d_near + span * smootherstep(u / self.walk_s)


def human_distance(scenario: VelocityModulationScenario, t) -> np.ndarray:
    return np.array([scenario.distance(float(x)) for x in np.atleast_1d(t)])


class TargetCycle:
    """The target pose: ``poses[k mod 4]`` during ``[k·P, (k+1)·P)``; a ``RigidTransform``
    from ``__call__(t)``, a 4×4 array from ``pose(t)``."""

    def __init__(self, X_home, scenario: VelocityModulationScenario):
        from pydrake.math import RigidTransform

        self._rigid = RigidTransform
        self.scenario = scenario
        R_home = lie.as_pose(X_home, "X_home")[:3, :3]
        self.poses = [pose(p, lie.so3_exp(phi) @ R_home) for p, phi in scenario.poses]

    def index(self, t: float) -> int:
        return int(t // self.scenario.target_period_s)

    def pose(self, t: float) -> np.ndarray:
        return self.poses[self.index(t) % len(self.poses)]

    def __call__(self, t: float):
        return self._rigid(self.pose(t))


class ApproachingHuman:
    """The human point ``p_ee(t) + d(t)·u`` for the ``human_positions`` input; reads the
    end-effector pose from ``diagram``'s output in ``context`` (the simulator's)."""

    def __init__(self, scenario: VelocityModulationScenario, diagram, context):
        self._s = scenario
        u = np.asarray(scenario.direction, dtype=float)
        self._u = u / np.linalg.norm(u)
        self._port = diagram.GetOutputPort("ee_pose")
        self._context = context

    def __call__(self, t: float) -> np.ndarray:
        p = self._port.Eval(self._context).translation()
        return p + self._s.distance(t) * self._u


def human_modulation(s: VelocityModulationScenario, v_max):
    """The scenario's (3.52) source: d_m, d_M, V_m and V_M (the thesis's or the MPC's box)."""
    from drake_lmpc.workspace.human import HumanVelocityModulation

    if s.v_max_source == "thesis":
        V_M = s.thesis_V_M
    else:
        vm = np.asarray(v_max, dtype=float)
        V_M = tuple(float(x) for x in vm)
    return HumanVelocityModulation(d_m=s.d_m, d_M=s.d_M, V_m=s.V_m, V_M=V_M)


def build_for(cascade: str, modulation, meshcat=None, robot: OnRobot | None = None):
    """``(config, diagram)`` of the ``"ch4"`` or ``"ch3"`` cascade with ``modulation``, on
    the scenario's ``robot`` (default: the nominal one)."""
    from drake_lmpc.diagram import (
        CascadeConfig,
        VelocityCascadeConfig,
        build_cascade,
        build_velocity_cascade,
    )
    from drake_lmpc.presets import chapter3_mpc

    robot = robot if robot is not None else OnRobot()
    if cascade == "ch4":
        cfg, realism = on_robot(CascadeConfig(workspace_sources=(modulation,), max_humans=1), robot)
        return cfg, build_cascade(cfg, meshcat=meshcat, realism=realism)
    h, step = CAPTION_HORIZON
    mpc = chapter3_mpc().replace(horizon_steps=h, step_duration=step)
    cfg, realism = on_robot(VelocityCascadeConfig(mpc=mpc, workspace_sources=(modulation,),
                                                  max_humans=1), robot)  # fmt: skip
    return cfg, build_velocity_cascade(cfg, meshcat=meshcat, realism=realism)


# --------------------------------------------------------------------------- metrics


def _ratio_summary(r: np.ndarray) -> list:
    return [float(x) for x in (r.max(axis=0) if r.size else np.zeros(6))]


def _episodes(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` index runs where ``mask`` holds."""
    m = np.concatenate(([False], mask, [False])).astype(int)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def velocity_metrics(log, s: VelocityModulationScenario, modulation, mpc_config) -> dict:
    """The twist-vs-bound, speed-inside-d_m and planned-limit metrics of a run."""
    from drake_lmpc.mpc import STATUS_FIELDS

    c = mpc_config
    t = log.t
    v_max = np.asarray(c.v_max, dtype=float)
    a_max = np.asarray(c.a_max, dtype=float)
    d = human_distance(s, t)
    bound_now = np.minimum(modulation.bound(d[:, None]), v_max)
    # the plan followed at t was computed at t − horizon_age: the bound (and the measured
    # twist the MPC saw) then
    age = log.mpc_status[:, STATUS_FIELDS.index("horizon_age")]
    i_solve = np.clip(np.searchsorted(t, t - age - 1e-9), 0, len(t) - 1)
    bound_plan = bound_now[i_solve]
    v0 = log.v_measured[i_solve]
    ratio = np.abs(log.v_des) / bound_plan
    over = ratio > 1.0 + VIOLATION_TOL
    relaxed = np.abs(v0) > bound_plan * (1.0 + VIOLATION_TOL)
    not_growing = np.sign(log.v_des) * log.a_des <= 1e-9
    transient = over & relaxed & not_growing
    decel = -np.sign(log.v_des) * log.a_des / a_max
    dec_ratio = [
        float(decel[transient[:, i], i].max()) if transient[:, i].any() else None for i in range(6)
    ]
    excl = np.where(transient, 0.0, ratio)
    # the robot's twist: against the bound now; excluding the transients widened by a lag
    actual = np.abs(log.v) / bound_now
    lag = max(int(round(s.tracking_lag_s / max(np.median(np.diff(t)), 1e-6))), 0)
    widened = transient.copy()
    for i in range(6):
        for a, b in _episodes(transient[:, i]):
            widened[a : min(b + lag, len(t)), i] = True
    actual_excl = np.where(widened, 0.0, actual)
    # speed inside d_m
    speed = np.linalg.norm(log.v[:, :3], axis=1)
    inside = d <= s.d_m
    after = np.zeros_like(inside)
    entries = []
    for a, b in _episodes(inside):
        entries.append([float(t[a]), float(t[b - 1])])
        after[a:b] = t[a:b] >= t[a] + s.braking_s
    hz = horizon_arrays(log)
    violation = {
        "velocity": limit_excess(hz["twists"][:, 1:], c.v_max),
        "acceleration": limit_excess(hz["acc"][:, :-1], c.a_max),
        "jerk": limit_excess(hz["jerks"][:, :-1], c.j_max),
    }
    fails = log.mpc_status[:, STATUS_FIELDS.index("total_failures")]
    return {
        "max_twist_to_bound_ratio": {
            "raw": _ratio_summary(ratio),
            "excluding_deceleration_transient": _ratio_summary(excl),
            "transient_samples": [int(x) for x in transient.sum(axis=0)],
            "transient_peak_deceleration_ratio": dec_ratio,
            "over_bound_samples_not_transient": [int(x) for x in (over & ~transient).sum(axis=0)],
        },
        "max_actual_twist_to_bound_ratio": {
            "raw": _ratio_summary(actual),
            "excluding_deceleration_transient": _ratio_summary(actual_excl),
        },
        "max_speed_while_human_within_dm": {
            "raw": float(speed[inside].max()) if inside.any() else None,
            "after_braking": float(speed[after].max()) if after.any() else None,
            "max_angular_rate_after_braking": (
                float(np.linalg.norm(log.v[after, 3:], axis=1).max()) if after.any() else None
            ),
            "within_dm_windows_s": entries,
            "braking_s": s.braking_s,
        },
        "planned_limit_violation": max(violation["acceleration"], violation["jerk"]),
        "planned_limit_violation_by_kind": violation,
        "mpc_failures": int(fails[-1]) if fails.size else 0,
        "_arrays": {"d": d, "bound_plan": bound_plan, "bound_now": bound_now},
    }


def target_metrics(log, targets: TargetCycle, s: VelocityModulationScenario) -> list[dict]:
    el, ea = log.target_error()
    t = log.t
    # one request per run of the logged target (the input changes one step after k·P)
    changed = np.any(np.abs(np.diff(log.X_target, axis=0)) > 1e-12, axis=(1, 2))
    idx = np.concatenate(([0], np.cumsum(changed))) + targets.index(t[0])
    out = []
    for k in np.unique(idx):
        m = idx == k
        ok = (el[m] <= s.reach_tol_m) & (ea[m] <= s.reach_tol_rad)
        tk = t[m]
        out.append(
            {
                "request": int(k),
                "pose": int(k % len(targets.poses)),
                "requested_at_s": float(tk[0]),
                "reached": bool(ok.any()),
                "reached_at_s": float(tk[np.argmax(ok)]) if ok.any() else None,
                "final_error_mm": float(1e3 * el[m][-1]),
                "final_error_rad": float(ea[m][-1]),
                "human_min_distance_m": float(human_distance(s, tk).min()),
            }
        )
    return out


def _aims(vm: dict) -> dict:
    def mx(x):
        return max(x) if isinstance(x, list) else x

    values = {
        "max_twist_to_bound_ratio_excluding_transient": mx(
            vm["max_twist_to_bound_ratio"]["excluding_deceleration_transient"]
        ),
        "max_speed_while_human_within_dm_after_braking": vm["max_speed_while_human_within_dm"][
            "after_braking"
        ],
        "planned_acceleration_violation": vm["planned_limit_violation_by_kind"]["acceleration"],
        "planned_jerk_violation": vm["planned_limit_violation_by_kind"]["jerk"],
    }
    slack = {
        "max_twist_to_bound_ratio_excluding_transient": VIOLATION_TOL,
        "planned_acceleration_violation": VIOLATION_TOL,
        "planned_jerk_violation": VIOLATION_TOL,
    }
    return judge(values, AIMS, slack)


# --------------------------------------------------------------------------- the run


def run_velocity_modulation(
    out_dir,
    *,
    duration: float | None = None,
    seed: int = 0,
    cascade: str = "ch4",
    progress: Callable[[float], None] | None = None,
    scenario: VelocityModulationScenario | None = None,
    meshcat=None,
    figures: bool = True,
) -> dict:
    """Simulate the §3.4 experiment and write ``metrics.json`` and ``fig_3_9.png`` to
    ``out_dir``; return the metrics.

    ``duration`` (s) shortens the run (default: the whole scenario, two approaches);
    ``seed`` is recorded only (the scenario is deterministic); ``cascade``: ``"ch4"``
    (acceleration MPC + TSID at 1 kHz, default) or ``"ch3"`` (velocity MPC at 50 Hz + IK,
    with Fig 3.9's horizon: :data:`CAPTION_HORIZON`);
    ``progress`` is called with the simulated time (e.g.
    ``experiments.progress.text_progress``); ``meshcat`` (a ``pydrake.geometry.Meshcat``)
    draws the run.
    """
    from pydrake.systems.analysis import Simulator

    from drake_lmpc.mpc import MpcConfig
    from drake_lmpc.robot import HOME_Q, PandaKinematics
    from drake_lmpc.runs import simulate

    if cascade not in CASCADES:
        raise ValueError(f"cascade must be one of {CASCADES}, got {cascade!r}")
    s = scenario if scenario is not None else VelocityModulationScenario()
    if duration is None:
        total = s.duration_s
    elif isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0:
        total = float(duration)
    else:
        raise ValueError(f"duration must be finite and > 0 seconds, got {duration!r}")
    started = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    modulation = human_modulation(s, MpcConfig().v_max)
    cfg, diagram = build_for(cascade, modulation, meshcat, s)
    X_home = PandaKinematics().ee_pose(HOME_Q).GetAsMatrix4()
    targets = TargetCycle(X_home, s)
    sim = Simulator(diagram)
    human = ApproachingHuman(s, diagram, sim.get_mutable_context())
    log = simulate(diagram, total, targets, humans=human, simulator=sim, progress=progress)

    vm = velocity_metrics(log, s, modulation, cfg.mpc)
    arrays = vm.pop("_arrays")
    tm = target_metrics(log, targets, s)
    c = cfg.mpc
    metrics = {
        "experiment": "velocity-modulation",
        "thesis": "section 3.4, Fig 3.9 (velocity modulation, (3.52)-(3.53))",
        "cascade": cascade,
        "duration_s": total,
        "seed": int(seed),
        "realtime_factor": float(log.realtime_factor),
        "simulation_wall_time_s": float(log.wall_time),
        **vm,
        "targets_requested": len(tm),
        "targets_reached": int(sum(e["reached"] for e in tm)),
        "targets": tm,
        "violation_tolerance": VIOLATION_TOL,
        "aims": _aims(vm),
        "modulation": {
            "d_m": float(modulation.d_m),
            "d_M": float(modulation.d_M),
            "V_m": [float(x) for x in modulation.V_m],
            "V_M": [float(x) for x in modulation.V_M],
            "V_M_source": (
                "(3.53): 1 m/s, 1.5 rad/s; effective bound min(u_M(d), v_max)"
                if s.v_max_source == "thesis"
                else "the MPC's own twist bounds (Table 4.2), so the modulated bound is the "
                "effective one over d_m..d_M; (3.53)'s V_M (1 m/s, 1.5 rad/s) is above them "
                "and would bite only below ~0.36 m"
            ),
            "distance": "Euclidean, end effector to the human point (see human.py)",
        },
        "mpc": {
            "horizon_steps": c.horizon_steps,
            "step_duration_s": c.step_duration,
            "period_s": cfg.mpc_period,
            "v_max": [float(x) for x in np.asarray(c.v_max)],
            "a_max": [float(x) for x in np.asarray(c.a_max)],
            "j_max": None if c.j_max is None else [float(x) for x in np.asarray(c.j_max)],
            "solver": c.solver.solver,
        },
        "scenario": asdict(s),
    }
    if figures:
        plot_fig_3_9(out / "fig_3_9.png", log, arrays, s, cascade)
    metrics["runtime_s"] = time.perf_counter() - started
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


# --------------------------------------------------------------------------- the protocol


def run_experiment(out, s, duration, progress, meshcat, realtime, options) -> dict:
    """:func:`run_velocity_modulation` with the CLI's ``cascade`` option."""
    return run_velocity_modulation(
        out,
        duration=duration,
        cascade=options.get("cascade") or "ch4",
        progress=progress,
        scenario=s,
        meshcat=meshcat,
        figures=options.get("figures", True),
    )


def experiment_diagram(s, options):
    from drake_lmpc.mpc import MpcConfig

    return build_for(options.get("cascade") or "ch4", human_modulation(s, MpcConfig().v_max),
                     robot=s)[1]  # fmt: skip


def simulated_seconds(s, duration) -> float:
    return span(s.duration_s, duration)
