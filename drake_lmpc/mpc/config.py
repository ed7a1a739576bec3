"""MPC configuration: horizon, Cartesian limits, weights and solver settings, validated on entry.

Limits are 6-vectors in the thesis's ``[linear; angular]`` order; the defaults are the
chapter-4 experiment's Table 4.2 (v 0.2 m/s / 0.8 rad/s, v̇ 2 m/s² / 5 rad/s²,
v̈ 1000 m/s³ / 3000 rad/s³) with ``h = 5``, ``T = 150 ms``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..checks import check_fields
from ..qp import SolverSettings

__all__ = [
    "MpcConfig",
    "MpcWeights",
    "SolverSettings",
    "TABLE_4_2_A_MAX",
    "TABLE_4_2_J_MAX",
    "TABLE_4_2_V_MAX",
]

TABLE_4_2_V_MAX = (0.2, 0.2, 0.2, 0.8, 0.8, 0.8)
TABLE_4_2_A_MAX = (2.0, 2.0, 2.0, 5.0, 5.0, 5.0)
TABLE_4_2_J_MAX = (1000.0, 1000.0, 1000.0, 3000.0, 3000.0, 3000.0)

STAGE_COSTS = ("integral", "knots")
# The condensed QP has h·6 dense variables: h = 100 takes about 0.1 s per warm solve on
# these machines (1.3 s cold), h = 500 about 100 s, which looks like a hang.
MAX_HORIZON_STEPS = 100
MAX_FIRST_STEP = 100.0  # first_step_fraction: a first input held up to 100 steps


def _positive_vector(name: str, value, n: int = 6, allow_none: bool = True):
    if value is None:
        if allow_none:
            return None
        raise ValueError(f"{name} is required")
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or a {n}-vector, got shape {arr.shape}")
    if not np.isfinite(arr).all() or (arr <= 0).any():
        raise ValueError(f"{name} must be finite and > 0 in every component, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _nonnegative_vector(name: str, value, n: int):
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or a {n}-vector, got shape {arr.shape}")
    if not np.isfinite(arr).all() or (arr < 0).any():
        raise ValueError(f"{name} must be finite and >= 0 in every component, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class MpcWeights:
    """Diagonal weights of the condensed cost (4.29–4.32, 4.39).

    ``pose``/``twist`` weight the state error over the horizon (the stage cost),
    ``terminal_pose``/``terminal_twist`` at step h (P_T), ``input`` is γ on every input
    (R = γI). Each is a scalar or a 6-vector ``[linear; angular]``.

    ``stage_cost`` says where the stage weights look at the state:

    - ``"integral"`` (default): the squared error integrated over the whole horizon along
      the model's own trajectory between the knots, ``(h / t_h) ∫₀^{t_h} ‖x(t) − x_t‖²_P dt``.
      With held accelerations ``x(t_k + s) = A(s) x_k + B(s) u_k`` is quadratic in ``s``, so
      the integrand is a quartic per interval and 3-point Gauss–Legendre integrates it
      exactly; ``h / t_h`` (one over the mean step) makes a constant error cost what it
      costs at the knots. A plan can no longer hide an excursion past the target between
      two knots, and every interval counts by its duration (at the knots, the short first
      interval weighs as much as a whole step).
    - ``"knots"``: the error at the knots 1..h−1 only (4.29–4.30), the thesis's.

    The terminal weights apply at knot h in both.
    """

    pose: object = 1.0
    twist: object = 0.0
    terminal_pose: object = 1.0
    terminal_twist: object = 0.1
    input: object = 1e-6
    stage_cost: str = "integral"

    def __post_init__(self):
        check_fields(self, "weights.")
        for name in ("pose", "twist", "terminal_pose", "terminal_twist", "input"):
            object.__setattr__(
                self, name, _nonnegative_vector(f"weights.{name}", getattr(self, name), 6)
            )
        if not (self.input > 0).all():
            raise ValueError("weights.input (γ) must be > 0 so the QP is strictly convex")
        if self.stage_cost not in STAGE_COSTS:
            raise ValueError(
                f"weights.stage_cost must be one of {STAGE_COSTS}, got {self.stage_cost!r}"
            )

    @classmethod
    def thesis(cls, step_duration: float) -> MpcWeights:
        """The thesis's weights, for reproduction: P_k = I (4.30) at the knots, P_T =
        diag(I, T·I) with w_T = 1 and γ = 10⁻² T/2 (Table 5.2)."""
        T = float(step_duration)
        return cls(
            pose=1.0,
            twist=1.0,
            terminal_pose=1.0,
            terminal_twist=T,
            input=1e-2 * T / 2,
            stage_cost="knots",
        )

    def as_dict(self) -> dict:
        out = {
            k: getattr(self, k).tolist()
            for k in ("pose", "twist", "terminal_pose", "terminal_twist", "input")
        }
        out["stage_cost"] = self.stage_cost
        return out


@dataclass(frozen=True, eq=False)
class MpcConfig:
    """Horizon, limits, weights and solver of a tangent-space MPC.

    ``v_max``, ``a_max``, ``j_max``: symmetric boxes on the body twist, spatial acceleration
    and jerk (4.41–4.42), scalars or 6-vectors ``[linear; angular]``; ``None`` drops the box.

    ``first_step_fraction`` scales the first interval (τ_0 = f·T). On the thesis's uniform
    grid (f = 1) the twist bound at the first knot, T away, caps how fast the plan may
    accelerate towards it, so the twist approaches its bound only exponentially with time
    constant T; a short first interval lets re-planning saturate the bounds. f > 1 plans
    for a caller that holds the first input longer than T: one that executes u_0 for its
    re-planning period P (a velocity controller sent the first twist) sets f = P/T, or
    the plan assumes a change at T that never happens and re-planning circles the target
    instead of settling on it (see :class:`~drake_lmpc.mpc.velocity.VelocityMPC`). ``"hold"``
    executes each interval's acceleration as planned (4.45–4.46); ``"linear"`` is (4.58).

    ``jerk_from_executed`` adds a jerk row that (4.42) does not have: the first planned
    acceleration against the one being executed, (u_0 − a_prev)/dt_0 within j_max, so that
    re-planning never makes the executed acceleration jump; (4.42) bounds the jerk between
    the horizon's knots only. :meth:`thesis` restores the thesis's grid, weights,
    interpolation and jerk rows.
    """

    horizon_steps: int = 5
    step_duration: float = 0.15
    first_step_fraction: float = 1.0 / 3.0
    acceleration_interpolation: str = "hold"
    jerk_from_executed: bool = True
    v_max: object = TABLE_4_2_V_MAX
    a_max: object = TABLE_4_2_A_MAX
    j_max: object = TABLE_4_2_J_MAX
    weights: MpcWeights = field(default_factory=MpcWeights)
    solver: SolverSettings = field(default_factory=SolverSettings)

    def __post_init__(self):
        check_fields(self, "")
        h = self.horizon_steps
        if isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1:
            raise ValueError(f"horizon_steps must be an integer >= 1, got {h!r}")
        if h > MAX_HORIZON_STEPS:
            raise ValueError(
                f"horizon_steps must be at most {MAX_HORIZON_STEPS} (the dense condensed QP "
                f"of h = 100 already takes about 0.1 s a solve), got {h!r}"
            )
        object.__setattr__(self, "horizon_steps", int(h))
        T = self.step_duration
        if not isinstance(T, (int, float)) or not math.isfinite(T) or T <= 0:
            raise ValueError(f"step_duration must be finite and > 0 (seconds), got {T!r}")
        object.__setattr__(self, "step_duration", float(T))
        f = self.first_step_fraction
        if not isinstance(f, (int, float)) or not math.isfinite(f) or not 0 < f <= MAX_FIRST_STEP:
            raise ValueError(f"first_step_fraction must be in (0, {MAX_FIRST_STEP:g}], got {f!r}")
        object.__setattr__(self, "first_step_fraction", float(f))
        for name in ("v_max", "a_max", "j_max"):
            object.__setattr__(self, name, _positive_vector(name, getattr(self, name)))
        if self.acceleration_interpolation not in ("hold", "linear"):
            raise ValueError(
                "acceleration_interpolation must be 'hold' or 'linear', "
                f"got {self.acceleration_interpolation!r}"
            )
        if not isinstance(self.weights, MpcWeights):
            raise ValueError(f"weights must be MpcWeights, got {type(self.weights).__name__}")
        tau = np.full(self.horizon_steps, self.step_duration)
        tau[0] *= self.first_step_fraction
        knots = np.concatenate(([0.0], np.cumsum(tau)))
        tau.setflags(write=False)
        knots.setflags(write=False)
        object.__setattr__(self, "_grid", (tau, knots))
        if not isinstance(self.solver, SolverSettings):
            raise ValueError(f"solver must be SolverSettings, got {type(self.solver).__name__}")

    @property
    def step_durations(self) -> np.ndarray:
        """τ_k of every horizon interval: ``step_duration``, the first one scaled by
        ``first_step_fraction`` (read-only)."""
        return self._grid[0]

    @property
    def knot_times(self) -> np.ndarray:
        """t_0 = 0, t_1, …, t_h: seconds after the solve (read-only)."""
        return self._grid[1]

    @property
    def horizon_duration(self) -> float:
        return float(self.knot_times[-1])

    def with_thesis_weights(self) -> MpcConfig:
        """This configuration with :meth:`MpcWeights.thesis` (Table 5.2)."""
        return replace(self, weights=MpcWeights.thesis(self.step_duration))

    @classmethod
    def thesis(cls, horizon_steps: int = 5, step_duration: float = 0.15, **kw) -> MpcConfig:
        """The thesis's formulation taken literally: uniform grid, weights of (4.30)/Table 5.2,
        accelerations interpolated by (4.58), jerk rows between knots only (4.42). Defaults
        are the ch. 4 experiment's."""
        return cls(
            horizon_steps=horizon_steps,
            step_duration=step_duration,
            first_step_fraction=1.0,
            acceleration_interpolation="linear",
            jerk_from_executed=False,
            weights=MpcWeights.thesis(step_duration),
            **kw,
        )

    def replace(self, **changes) -> MpcConfig:
        return replace(self, **changes)
