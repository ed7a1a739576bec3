"""Viable joint limits from smooth (jerk-bounded) stopping trajectories (§5.5, App. E).

Under |q̈| ≤ a_M and |q⃛| ≤ j_M (5.3) a joint moving with (q̇0, q̈0) cannot stop at once:
the time-optimal stop is a bang-bang jerk profile with a trapezoidal acceleration (TAP,
Figs. 5.17–5.21) of at most three phases, each with constant jerk:

1. jerk −s·j_M, driving q̈ from q̈0 through 0 to the braking peak −s·a_p. Its part until
   q̈ = 0 is the *acceleration reversing* stage (E.2–E.8), present when q̇0 and q̈0 have
   the same sign (Table 5.6, "R"): it lasts t_R = |q̈0|/j_M and meanwhile the velocity
   still grows by Δq̇_R = q̈0|q̈0|/(2 j_M) (E.6–E.7) and the joint travels
   Δq_R = q̇0 t_R + q̈0 t_R²/2 − s j_M t_R³/6 (E.8; the thesis prints it with the
   opposite sign convention). The rest is the start of the *deceleration* stage (E.9–E.13).
2. q̈ held at −s·a_M (only when the peak would exceed a_M: the "full TAP" case E.22;
   otherwise the profile is triangular, E.20–E.21),
3. jerk +s·j_M, bringing q̈ and q̇ to zero together.

Here s is the sign of v̄ = q̇0 + q̈0|q̈0|/(2 j_M), the velocity left after ramping q̈ to zero
(the direction the joint must be braked in). With v = s q̇0, a = s q̈0 (so s v̄ ≥ 0) the
peak of the triangular profile solves v + (a² − 2a_p²)/(2 j_M) = 0:

    a_p = √(j_M v + a²/2),   triangular iff a_p ≤ a_M ⇔ v ≤ (2a_M² − a²)/(2 j_M)  (E.20)

else a_p = a_M and the hold lasts t_2 = (v + a²/(2 j_M) − a_M²/j_M)/a_M. A measured
|q̈0| > a_M braking in the right direction (a < −a_M) is first brought back to −a_M.

The displacement and velocity change (5.93–5.94) then contract the joint limits (5.95):
a state is viable when the whole stop stays in [q_m, q_M] and [q̇_m, q̇_M]. Two cases the
two-stage split of Table 5.6 does not name are handled by the same profile: when q̈0
opposes a small q̇0 (|q̇0| < q̈0²/(2 j_M)) the velocity reverses before the joint is at rest,
and the position excursion then peaks before the end (both extremes are used).

Using the contraction elsewhere: ``viable_joint_limits`` returns bounds on the *current*
joint position and velocity. A reachable set computed from ``[q_min, q_max]`` becomes
viable with ``dataclasses.replace(limits, q_min=q_min_v, q_max=q_max_v)``; a twist
capacity built on the symmetric ``qd_max`` can use ``min(qd_max_v, −qd_min_v)`` (the
symmetric box inside the contracted one) or the asymmetric box directly.
"""

from __future__ import annotations

import numpy as np

from ..robot import FRANKA_LIMITS, FrankaLimits

__all__ = ["stopping_displacement", "stopping_excursion", "stopping_profile", "viable_joint_limits"]


def _vectors(*arrays):
    out = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in arrays))
    return [np.atleast_1d(a).astype(float) for a in out]


def stopping_profile(qd0, qdd0, qdd_max, qddd_max) -> tuple[np.ndarray, np.ndarray]:
    """The time-optimal jerk-bounded stop per joint: phase durations and jerks, both (n, 3).

    Phases as in the module docstring; the acceleration is continuous, the jerk switches
    between ±j_M and 0."""
    v0, a0, A, J = _vectors(qd0, qdd0, qdd_max, qddd_max)
    if (A <= 0).any() or (J <= 0).any() or not np.isfinite(np.concatenate((A, J))).all():
        raise ValueError("stopping_profile: qdd_max and qddd_max must be positive and finite")
    if not (np.isfinite(v0).all() and np.isfinite(a0).all()):
        raise ValueError("stopping_profile: qd0 and qdd0 must be finite")
    v_bar = v0 + a0 * np.abs(a0) / (2 * J)
    s = np.where(v_bar >= 0, 1.0, -1.0)
    v, a = s * v0, s * a0  # the braking direction is −1 in this frame
    over = a < -A  # a measured acceleration beyond the limit, braking: back to −A first
    a_p = np.sqrt(np.maximum(J * v + 0.5 * a * a, 0.0))
    tap = a_p > A
    a_p = np.where(tap | over, A, a_p)
    t2 = np.where(tap, (v + a * a / (2 * J) - A * A / J) / A, 0.0)
    t2 = np.where(over, (v + a * np.abs(a) / (2 * J)) / A, t2)
    t1 = np.abs(a + a_p) / J
    j1 = np.where(over, J, -J)
    t3 = a_p / J
    durations = np.stack((t1, np.maximum(t2, 0.0), t3), axis=1)
    jerks = s[:, None] * np.stack((j1, np.zeros_like(J), J), axis=1)
    return durations, jerks


def _advance(q, v, a, j, t):
    """Exact integration of a constant jerk ``j`` over ``t``."""
    return (
        q + v * t + a * t * t / 2 + j * t**3 / 6,
        v + a * t + j * t * t / 2,
        a + j * t,
    )


def stopping_displacement(qd0, qdd0, qdd_max, qddd_max) -> tuple[np.ndarray, np.ndarray]:
    """``(Δq_stop, Δq̇_stop)`` per joint (5.93–5.94).

    ``Δq_stop``: the displacement until the joint is at rest (q̇ = q̈ = 0). ``Δq̇_stop``:
    the signed change from q̇0 to the extreme velocity of the stop, q̈0|q̈0|/(2 q⃛_max), i.e.
    Δq̇_R of the reversing stage (E.7) in the Table 5.6 "R" case; the deceleration stage
    only brings the velocity monotonically back to zero and so never widens its range."""
    v0, a0, _, J = _vectors(qd0, qdd0, qdd_max, qddd_max)
    durations, jerks = stopping_profile(qd0, qdd0, qdd_max, qddd_max)
    q, v, a = np.zeros_like(v0), v0, a0
    for k in range(3):
        q, v, a = _advance(q, v, a, jerks[:, k], durations[:, k])
    return q, a0 * np.abs(a0) / (2 * J)


def stopping_excursion(qd0, qdd0, qdd_max, qddd_max) -> tuple[np.ndarray, np.ndarray]:
    """The lowest and highest displacement along the stop, ``(lo ≤ 0, hi ≥ 0)`` per joint.

    Equal to ``(min(0, Δq_stop), max(0, Δq_stop))`` unless the velocity reverses during
    the first phase (q̈0 opposing a small q̇0), where the turning point is the extreme."""
    v0, a0, _, J = _vectors(qd0, qdd0, qdd_max, qddd_max)
    dq, _ = stopping_displacement(qd0, qdd0, qdd_max, qddd_max)
    durations, jerks = stopping_profile(qd0, qdd0, qdd_max, qddd_max)
    # in the braking frame (s = sign of the last phase's jerk) the velocity starts negative
    # only when it reverses; it crosses zero in phase 1 (jerk −J) at the first root of
    # v + a t − J t²/2 = 0
    s = np.sign(jerks[:, 2])
    v, a = s * v0, s * a0
    turn = v < 0
    tc = np.where(turn, (a - np.sqrt(np.maximum(a * a + 2 * J * v, 0.0))) / J, 0.0)
    tc = np.clip(tc, 0.0, durations[:, 0])
    qc, _, _ = _advance(np.zeros_like(v0), v0, a0, jerks[:, 0], tc)
    lo = np.minimum.reduce((np.zeros_like(dq), dq, qc))
    hi = np.maximum.reduce((np.zeros_like(dq), dq, qc))
    return lo, hi


def viable_joint_limits(
    q, qd, qdd, limits: FrankaLimits = FRANKA_LIMITS
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(q_min_v, q_max_v, qd_min_v, qd_max_v)``: the joint limits contracted so that the
    current state is viable (5.95): q ∈ [q_min_v, q_max_v] and q̇ ∈ [qd_min_v, qd_max_v]
    iff the smooth stop from (q̇, q̈) stays inside [q_min, q_max] and [−qd_max, qd_max].

    The bounds only ever shrink (a stop moving away from a limit does not widen it).
    ``q`` is only checked for shape: the contraction depends on the motion."""
    q, qd, qdd = (np.asarray(x, dtype=float).reshape(-1) for x in (q, qd, qdd))
    n = limits.q_max.shape[0]
    if q.shape != (n,) or qd.shape != (n,) or qdd.shape != (n,):
        raise ValueError(f"viable_joint_limits: q, qd, qdd must be {n}-vectors")
    lo, hi = stopping_excursion(qd, qdd, limits.qdd_max, limits.qddd_max)
    _, dqd = stopping_displacement(qd, qdd, limits.qdd_max, limits.qddd_max)
    return (
        limits.q_min - lo,
        limits.q_max - hi,
        -limits.qd_max - np.minimum(dqd, 0.0),
        limits.qd_max - np.maximum(dqd, 0.0),
    )
