"""The planned horizon and its interpolation in time (4.58–4.59)."""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np
from numba import njit
from pydrake.math import RigidTransform

from .. import lie
from ..arrays import all_zero

__all__ = ["Horizon", "PositionHorizon"]


def _lerp_index(times, t: float) -> tuple[int, float]:
    """Knot index k and α ∈ [0, 1] with t = t_k + α (t_{k+1} − t_k), clamped to the horizon.
    ``times``: a sorted sequence (a list is fastest: this runs several times per tick)."""
    if t <= times[0]:
        return 0, 0.0
    if t >= times[-1]:
        return len(times) - 2, 1.0
    k = bisect.bisect_right(times, t) - 1
    return k, (t - times[k]) / (times[k + 1] - times[k])


@njit(cache=True)
def _lerp_rows(A, k, alpha):
    """``A[k] + α (A[k+1] − A[k])`` in one call (it runs for every sampled output)."""
    out = np.empty(A.shape[1])
    for i in range(A.shape[1]):
        out[i] = A[k, i] + alpha * (A[k + 1, i] - A[k, i])
    return out


def lerp_rows(A, k: int, alpha: float) -> np.ndarray:
    """``A[k] + α (A[k+1] − A[k])`` on whole rows: the readable twin of the compiled
    :func:`_lerp_rows`."""
    return A[k] + alpha * (A[k + 1] - A[k])


class Horizon:
    """A pose trajectory planned over ``h`` steps of duration ``T``.

    ``times`` (h+1,) are seconds after the solve; ``poses`` (h+1, 4, 4) world poses of the
    end effector; ``twists`` (h+1, 6) body twists ``[v; ω]``; ``accelerations`` (h+1, 6) the
    planned spatial accelerations at the knots (the last knot holds the last input);
    ``jerks`` (h, 6) ``(v̇_{k+1} − v̇_k)/T``. ``status`` is ``"ok"`` for a solved plan.

    A planner may pass, instead of ``poses``, the lifted knots ``lifted`` (h+1, 6) with
    their ``origin`` X0: the poses ``X0 exp(ξ_k)`` (4.50) are then retracted only when
    read. A re-planning loop samples only the first interval of each horizon, so most
    horizons never retract more than their first knot. Instances are immutable.
    """

    __slots__ = (
        "times",
        "twists",
        "accelerations",
        "jerks",
        "status",
        "solve_time",
        "acceleration_interpolation",
        "solver",
        "_poses",
        "_origin",
        "_lifted",
        "_deltas",
        "_knots",
        "_lifted_at_origin",
    )

    def __init__(
        self,
        times: np.ndarray,
        poses: np.ndarray | None,
        twists: np.ndarray,
        accelerations: np.ndarray,
        jerks: np.ndarray,
        status: str = "ok",
        solve_time: float = 0.0,
        acceleration_interpolation: str = "hold",
        solver: str = "",
        *,
        origin: np.ndarray | None = None,
        lifted: np.ndarray | None = None,
    ):
        if acceleration_interpolation not in ("hold", "linear"):
            raise ValueError(
                "acceleration_interpolation must be 'hold' or 'linear', "
                f"got {acceleration_interpolation!r}"
            )
        n = times.shape[0]
        if poses is None:
            if origin is None or lifted is None:
                raise ValueError("Horizon: give poses, or origin and lifted")
            if origin.shape != (4, 4) or lifted.shape != (n, 6):
                raise ValueError("Horizon: origin must be 4x4 and lifted (n, 6), one per knot")
            origin = origin.copy()  # frozen below: not the caller's array
        elif poses.shape != (n, 4, 4):
            raise ValueError("Horizon: poses must have one row per knot time")
        if twists.shape != (n, 6):
            raise ValueError("Horizon: twists must have one row per knot time")
        arrays = (times, poses, twists, accelerations, jerks, origin, lifted)
        for a in arrays:
            if a is not None:
                a.setflags(write=False)
        set_ = object.__setattr__
        set_(self, "times", times)
        set_(self, "twists", twists)
        set_(self, "accelerations", accelerations)
        set_(self, "jerks", jerks)
        set_(self, "status", status)
        set_(self, "solve_time", solve_time)
        set_(self, "acceleration_interpolation", acceleration_interpolation)
        set_(self, "solver", solver)
        set_(self, "_poses", poses)
        set_(self, "_origin", origin)
        set_(self, "_lifted", lifted)
        # δ_k of (4.59), computed when an interval is first sampled
        set_(self, "_deltas", [None] * (n - 1))
        set_(self, "_knots", times.tolist())
        # ξ_0 = 0 (the acceleration MPC lifts at its first knot): the first pose is X0
        set_(self, "_lifted_at_origin", lifted is not None and all_zero(lifted[0]))

    @classmethod
    def holding(
        cls,
        times: np.ndarray,
        X: np.ndarray,
        v: np.ndarray,
        status: str,
        solve_time: float = 0.0,
        acceleration_interpolation: str = "hold",
    ) -> Horizon:
        """Every knot at pose ``X`` with twist ``v``, no acceleration: the standstill a
        planner starts from, or what a failed solve reports (``status`` says which)."""
        n = times.shape[0]
        return cls(
            times,
            np.repeat(np.asarray(X, dtype=float)[None], n, 0),
            np.repeat(np.asarray(v, dtype=float)[None], n, 0),
            np.zeros((n, 6)),
            np.zeros((n - 1, 6)),
            status,
            solve_time,
            acceleration_interpolation,
        )

    def __setattr__(self, name, value):
        raise AttributeError(f"Horizon is immutable (cannot set {name!r})")

    @property
    def poses(self) -> np.ndarray:
        """(h+1, 4, 4) world poses of the knots."""
        if self._poses is None:
            poses = self._origin @ lie.se3_exp_batch(self._lifted)  # retract (4.50)
            poses.setflags(write=False)
            object.__setattr__(self, "_poses", poses)
        return self._poses

    def _pose(self, k: int) -> np.ndarray:
        if self._poses is not None:
            return self._poses[k]
        xi = self._lifted[k]
        if k == 0 and self._lifted_at_origin:  # a plan lifted at its first knot: X0 itself
            return self._origin
        return self._origin @ lie._se3_exp(xi)

    def set_first_delta(self, delta: np.ndarray) -> None:
        """Give δ_0 when the planner knows it (lifted at the first knot, δ_0 = ξ_1)."""
        self._deltas[0] = np.asarray(delta, dtype=float)

    def _delta(self, k: int) -> np.ndarray:
        d = self._deltas[k]
        if d is None:
            d = lie._se3_log(lie._between(self._pose(k), self._pose(k + 1)))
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
        k, alpha = _lerp_index(self._knots, t)
        return lie._times_exp(self._pose(k), self._delta(k), alpha)

    def sample_twist(self, t: float) -> np.ndarray:
        """The twist of :meth:`sample` alone (4.58)."""
        k, alpha = _lerp_index(self._knots, t)
        return _lerp_rows(self.twists, k, alpha)

    def sample_acceleration(self, t: float, interpolation: str | None = None) -> np.ndarray:
        """The acceleration of :meth:`sample` alone (``interpolation`` overrides the
        horizon's own ``"hold"``/``"linear"``)."""
        k, alpha = _lerp_index(self._knots, t)
        if (interpolation or self.acceleration_interpolation) == "linear":
            return _lerp_rows(self.accelerations, k, alpha)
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
