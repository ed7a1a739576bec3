"""The planned horizon and its interpolation in time (4.58–4.59)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform

from .. import lie

__all__ = ["Horizon", "PositionHorizon"]


def _lerp_index(times: np.ndarray, t: float) -> tuple[int, float]:
    """Knot index k and α ∈ [0, 1] with t = t_k + α (t_{k+1} − t_k), clamped to the horizon."""
    if t <= times[0]:
        return 0, 0.0
    if t >= times[-1]:
        return len(times) - 2, 1.0
    k = int(np.searchsorted(times, t, side="right")) - 1
    return k, (t - times[k]) / (times[k + 1] - times[k])


@dataclass(frozen=True, eq=False)
class Horizon:
    """A pose trajectory planned over ``h`` steps of duration ``T``.

    ``times`` (h+1,) are seconds after the solve; ``poses`` (h+1, 4, 4) world poses of the
    end effector; ``twists`` (h+1, 6) body twists ``[v; ω]``; ``accelerations`` (h+1, 6) the
    planned spatial accelerations at the knots (the last knot holds the last input);
    ``jerks`` (h, 6) ``(v̇_{k+1} − v̇_k)/T``. ``status`` is ``"ok"`` for a solved plan.
    """

    times: np.ndarray
    poses: np.ndarray
    twists: np.ndarray
    accelerations: np.ndarray
    jerks: np.ndarray
    status: str = "ok"
    solve_time: float = 0.0
    acceleration_interpolation: str = "hold"
    solver: str = ""

    def __post_init__(self):
        if self.acceleration_interpolation not in ("hold", "linear"):
            raise ValueError(
                "acceleration_interpolation must be 'hold' or 'linear', "
                f"got {self.acceleration_interpolation!r}"
            )
        n = self.times.shape[0]
        if self.poses.shape != (n, 4, 4) or self.twists.shape != (n, 6):
            raise ValueError("Horizon: poses and twists must have one row per knot time")
        for a in (self.times, self.poses, self.twists, self.accelerations, self.jerks):
            a.setflags(write=False)
        # δ_k of (4.59), computed when an interval is first sampled: a re-planning loop
        # samples only the first interval of each horizon
        object.__setattr__(self, "_deltas", [None] * (n - 1))

    def set_first_delta(self, delta: np.ndarray) -> None:
        """Give δ_0 when the planner knows it (lifted at the first knot, δ_0 = ξ_1)."""
        self._deltas[0] = np.asarray(delta, dtype=float)

    def _delta(self, k: int) -> np.ndarray:
        d = self._deltas[k]
        if d is None:
            d = lie._se3_log(lie._inv(self.poses[k]) @ self.poses[k + 1])
            self._deltas[k] = d
        return d

    def __deepcopy__(self, memo):
        # immutable: Drake's abstract state copies values by deepcopy, so share instead
        return self

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def steps(self) -> int:
        return self.times.shape[0] - 1

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def sample_pose(self, t: float) -> np.ndarray:
        """``X(t) = X_k exp(α δ_k)`` with ``δ_k = log(X_k⁻¹ X_{k+1})`` (4.59), as 4×4."""
        k, alpha = _lerp_index(self.times, t)
        return self.poses[k] @ lie._se3_exp(alpha * self._delta(k))

    def sample_twist(self, t: float) -> np.ndarray:
        """The twist of :meth:`sample` alone (4.58)."""
        k, alpha = _lerp_index(self.times, t)
        return self.twists[k] + alpha * (self.twists[k + 1] - self.twists[k])

    def sample_acceleration(self, t: float, interpolation: str | None = None) -> np.ndarray:
        """The acceleration of :meth:`sample` alone (``interpolation`` overrides the
        horizon's own ``"hold"``/``"linear"``)."""
        k, alpha = _lerp_index(self.times, t)
        if (interpolation or self.acceleration_interpolation) == "linear":
            return self.accelerations[k] + alpha * (
                self.accelerations[k + 1] - self.accelerations[k]
            )
        return self.accelerations[k + 1] if alpha >= 1.0 else self.accelerations[k]

    def sample(self, t: float) -> tuple[RigidTransform, np.ndarray, np.ndarray]:
        """``(X, v, v̇)`` at ``t`` seconds after the solve; before 0 the first knot, past the
        end the last knot.

        The pose follows (4.59) and the twist (4.58). The acceleration is held over each
        interval (``"hold"``, the model the plan was optimised with, 4.45–4.46, under which
        the lerp of the twist is exact) or interpolated linearly (``"linear"``, 4.58).
        """
        return (
            RigidTransform(self.sample_pose(t)),
            self.sample_twist(t),
            self.sample_acceleration(t),
        )


@dataclass(frozen=True, eq=False)
class PositionHorizon:
    """A position trajectory (5.38–5.41): ``positions``/``velocities`` (h+1, 3),
    ``accelerations`` (h+1, 3) with the last knot holding the last input, ``jerks`` (h, 3)."""

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    jerks: np.ndarray
    status: str = "ok"
    solve_time: float = 0.0
    solver: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k, alpha = _lerp_index(self.times, t)
        out = []
        for y in (self.positions, self.velocities, self.accelerations):
            out.append(y[k] + alpha * (y[k + 1] - y[k]))
        return tuple(out)
