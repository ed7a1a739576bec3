"""A momentum-based disturbance observer: the joint torque the nominal model misses.

The controller's model says ``M q̈ = τ − b`` (4.1); a real arm obeys ``M q̈ = τ + τ_d − b``
with ``τ_d`` its friction, a payload the model does not know, mass errors and any push.
The generalized-momentum observer (De Luca, Mattone, ICRA 2005), with ``p = M q̇``,
``ṙ = K_O (τ_d − r)``, in discrete time:

    r_k = r_{k−1} + K_O [M (q̇_k − q̇_{k−1}) − Δt (τ_{k−d−1} − b + r_{k−1})]

so each joint's ``r`` follows ``τ_d`` through a first-order lag of time constant 1/K_O
(``ṗ − Ṁq̇ = M q̈`` over one period; M and b at the current state, an O(Δt) departure
from the period's start that vanishes at rest). The velocity is not differentiated on its
own: its noise reaches r scaled by K_O Δt, not by 1/Δt. ``τ_{k−d−1}`` is the torque that
acted over the period, ``d`` (``delay_periods``) periods after the one it was computed
for: 0 on the simulated station (on the nominal robot the estimate then stays under
0.04 N·m through the moving-target experiment's reach, against 0.2 N·m with d = 1); a
driver that low-passes the torque at 30 Hz lags by about 5 more.

The tracker plans with ``b − r̄`` (:func:`compensated`), ``r̄`` the estimate clipped to
``max_fraction·τ_M`` per joint: a friction offset or a sagging payload is taken out, while a
push beyond a few N·m is not fought by the observer (the arm stays as compliant to an
operator as the thesis's TSID). It never reads the simulated robot's parameters: it sees
only measured state and commanded torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..checks import check_fields
from ..robot import NQ, DynamicsSnapshot

__all__ = ["ObserverConfig", "compensated", "observer_step"]


@dataclass(frozen=True)
class ObserverConfig:
    """``gain`` K_O (1/s, > 0; the bandwidth of the estimate, rad/s); ``max_fraction`` (in
    (0, 1]): the estimate used is clipped to this share of each joint's torque limit τ_M;
    ``delay_periods`` (0 to 10): periods between a torque's computation and the period in
    which it acts, beyond the next."""

    gain: float = 20.0
    max_fraction: float = 0.1
    delay_periods: int = 0

    def __post_init__(self):
        check_fields(self, "observer.")
        if not (math.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"observer.gain must be finite and > 0 1/s, got {self.gain!r}")
        if not (math.isfinite(self.max_fraction) and 0 < self.max_fraction <= 1):
            raise ValueError(f"observer.max_fraction must be in (0, 1], got {self.max_fraction!r}")
        if not 0 <= self.delay_periods <= 10:
            raise ValueError(
                f"observer.delay_periods must be in [0, 10], got {self.delay_periods!r}"
            )


def observer_step(r, qd_prev, qd, M, b, tau_acted, gain: float, dt: float) -> np.ndarray:
    """``r_k`` from ``r_{k−1}`` (the module docstring's update), unclipped."""
    r = np.asarray(r, dtype=float)
    return r + gain * (M @ (np.asarray(qd) - qd_prev) - dt * (np.asarray(tau_acted) - b + r))


def compensated(s: DynamicsSnapshot, r_used) -> DynamicsSnapshot:
    """``s`` with the bias forces ``b − r̄``: the model the tracker plans with, q̈(τ) =
    M⁻¹(τ + r̄ − b)."""
    b = s.b - np.asarray(r_used, dtype=float).reshape(NQ)
    b.setflags(write=False)
    return replace(s, b=b)
