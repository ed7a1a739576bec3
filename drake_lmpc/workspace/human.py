"""Velocity modulation by the distance to the nearest human (3.52–3.53).

Each component i of the twist bound ``u_M`` ([v; ω], body frame) is a piecewise-linear
function of the distance ``d_h`` between the end effector and the human:

    u_M,i(d_h) = V_m,i                                   d_h ≤ d_m
               = max(V_m,i, (d_h − d_m)/(d_M − d_m)·V_M,i)   d_m < d_h < d_M        (3.52)
               = V_M,i                                   d_h ≥ d_M

with the values of (3.53) as defaults: d_m = 0.2 m, d_M = 1 m, V_m = 0.01 m/s and
0.01 rad/s, V_M = 1 m/s and 1.5 rad/s.

Two deliberate deviations from the printed text:

- The printed middle branch ``(d_h − d_m)/(d_M − d_m)·V_M`` falls to 0 just above d_m,
  below the value V_m it takes for d_h ≤ d_m; the bound is floored at V_m so it is
  continuous and never lower than when the human is closer.
- The thesis writes ``d_h = ‖p_ee − p_h‖²``, a squared norm, which would make d_m = 0.2 m
  mean a distance of 0.45 m; the thesis describes d_h as the (laser-measured) distance, so
  the Euclidean distance is used.

The thesis bounds the body twist component-wise (Fig. 3.9), which is the MPC's own twist
variable, so the box needs no change of frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..checks import check_fields
from ..mpc.constraints import ConstraintSet, Polyhedron
from .base import Measurement

__all__ = ["HumanVelocityModulation", "modulated_velocity_bound", "nearest_human_distance",
           "velocity_bound_3_52"]  # fmt: skip


def modulated_velocity_bound(d, d_m: float, d_M: float, V_m, V_M) -> np.ndarray:
    """(3.52) with the V_m floor: the bound for distance ``d`` (numpy broadcasting between
    ``d`` and ``V_m``/``V_M``; for a batch of distances pass ``d[:, None]``). A NaN
    distance gives NaN."""
    d, V_m, V_M = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (d, V_m, V_M)))
    out = _bounds(d.ravel(), V_m.ravel(), V_M.ravel(), float(d_m), float(d_M))
    return out.reshape(d.shape)


def velocity_bound_3_52(d, d_m: float, d_M: float, V_m, V_M) -> np.ndarray:
    """(3.52) in numpy products: V_m within d_m, V_M beyond d_M, the ramp
    ``(d − d_m)/(d_M − d_m) · V_M`` floored at V_m between; a NaN distance gives NaN. The
    readable twin of the compiled :func:`_bound` that :func:`modulated_velocity_bound`
    calls (the tests compare the two)."""
    d, V_m, V_M = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (d, V_m, V_M)))
    ramp = np.maximum(V_m, (d - d_m) / (d_M - d_m) * V_M)
    out = np.where(d <= d_m, V_m, np.where(d >= d_M, V_M, ramp))
    return np.where(np.isnan(d), np.nan, out)


@njit(cache=True)
def _bound(d, d_m, d_M, v_m, v_M):
    """One component of (3.52) at distance ``d``: the formula every caller shares."""
    if d != d:
        return np.nan
    if d <= d_m:
        return v_m
    if d >= d_M:
        return v_M
    return max(v_m, (d - d_m) / (d_M - d_m) * v_M)


@njit(cache=True)
def _bounds(d, V_m, V_M, d_m, d_M):
    """:func:`_bound` entry by entry of equally long arrays."""
    out = np.empty(d.shape[0])
    for i in range(d.shape[0]):
        out[i] = _bound(d[i], d_m, d_M, V_m[i], V_M[i])
    return out


def nearest_human_distance(p, humans) -> float:
    """Euclidean distance from the point ``p`` (3,) to the nearest of ``humans`` (k×3);
    ``inf`` when there is none."""
    humans = np.asarray(humans, dtype=float).reshape(-1, 3)
    if humans.shape[0] == 0:
        return np.inf
    return _nearest(np.asarray(p, dtype=float), humans)


@njit(cache=True)
def _nearest(p, humans) -> float:
    """min_j ‖humans_j − p‖ (a NaN anywhere gives NaN, as np.min would)."""
    best = np.inf
    for j in range(humans.shape[0]):
        r0, r1, r2 = humans[j, 0] - p[0], humans[j, 1] - p[1], humans[j, 2] - p[2]
        s = r0 * r0 + r1 * r1 + r2 * r2
        if s != s:
            return np.nan
        best = min(best, s)
    return math.sqrt(best)


@njit(cache=True)
def _modulated_box(X, humans, d_m, d_M, V_m, V_M):
    """``(d, [b; b])``: the distance from the end effector of ``X`` to the nearest of
    ``humans`` (k×3, ``inf`` for none, NaN for a NaN) and the offsets of the box ``|u| <= b``
    with ``b`` the bound (3.52) at that distance, in one compiled call (the analyzer's, every
    tick; :func:`modulated_velocity_bound` is the same :func:`_bound` for any batch)."""
    p = np.empty(3)
    for i in range(3):
        p[i] = X[i, 3]
    d = _nearest(p, humans)
    out = np.empty(12)
    for i in range(6):
        out[i] = out[6 + i] = _bound(d, d_m, d_M, V_m[i], V_M[i])
    return d, out


_BOX_ROWS = np.vstack((np.eye(6), -np.eye(6)))
_BOX_ROWS.setflags(write=False)


def _six_vector(name: str, value) -> np.ndarray:
    # a scalar applies to all six components, a pair is (linear, angular)
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(6, arr[0])
    elif arr.size == 2:
        arr = np.repeat(arr, 3)
    if arr.shape != (6,) or not np.isfinite(arr).all() or (arr <= 0).any():
        raise ValueError(
            f"HumanVelocityModulation.{name} must be positive and finite: a scalar, "
            f"(linear, angular) or a 6-vector, got {value!r}"
        )
    return arr


@dataclass(frozen=True, eq=False)
class HumanVelocityModulation:
    """A symmetric box on the body twist shrinking as the nearest human comes close (3.52).

    ``V_m``, ``V_M``: a scalar, ``(linear, angular)`` or a 6-vector ``[v; ω]``. A human
    whose position is unknown (a NaN in the measurement) may be anywhere, so the bound is
    the slowest, V_m.
    """

    d_m: float = 0.2
    d_M: float = 1.0
    V_m: object = (0.01, 0.01)
    V_M: object = (1.0, 1.5)
    name: str = "human_velocity_modulation"

    def __post_init__(self):
        check_fields(self, "HumanVelocityModulation.")
        d_m, d_M = float(self.d_m), float(self.d_M)
        if not (np.isfinite(d_m) and np.isfinite(d_M) and 0 < d_m < d_M):
            raise ValueError(f"HumanVelocityModulation: need 0 < d_m < d_M, got {d_m}, {d_M}")
        V_m, V_M = _six_vector("V_m", self.V_m), _six_vector("V_M", self.V_M)
        if (V_m > V_M).any():
            raise ValueError(f"HumanVelocityModulation: need V_m <= V_M, got {V_m}, {V_M}")
        for f, v in (("d_m", d_m), ("d_M", d_M), ("V_m", V_m), ("V_M", V_M)):
            object.__setattr__(self, f, v)

    def bound(self, d: float) -> np.ndarray:
        """The twist bound [v; ω] (6,) at distance ``d`` (3.52)."""
        return modulated_velocity_bound(d, self.d_m, self.d_M, self.V_m, self.V_M)

    def distance(self, m: Measurement) -> float:
        """d_h: from the end-effector position to the nearest human (world frame)."""
        return nearest_human_distance(m.X[:3, 3], m.humans)

    def constraints(self, m: Measurement) -> ConstraintSet:
        # one Polyhedron (not per-step sets) so that the MPC can relax it into a bounded
        # deceleration when the measured twist already breaks it (mpc.constraints.recoverable)
        X = np.asarray(m.X, dtype=float)
        if X.shape != (4, 4):
            raise ValueError(f"HumanVelocityModulation: the pose must be 4x4, got {X.shape}")
        humans = np.asarray(m.humans, dtype=float).reshape(-1, 3)
        d, offsets = _modulated_box(X, humans, self.d_m, self.d_M, self.V_m, self.V_M)
        if math.isnan(d):  # a human whose position is unknown may be anywhere: V_m
            offsets = np.concatenate((self.V_m, self.V_m))
        # V_m, V_M are checked positive and finite, and so are the offsets
        P = Polyhedron._of_valid(_BOX_ROWS, offsets, 6)
        return ConstraintSet._of_valid(twist=P)
