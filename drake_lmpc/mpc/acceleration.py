"""The acceleration-based MPC in the tangent space of SE(3) (ch. 4, 4.45–4.57; ch. 5, 5.58–5.63).

State ``x = [ξ; v]`` (lifted pose, body twist), input ``u = v̇``. Lifting at the current pose,
ψ(X) = log(X0⁻¹ X) (4.47), makes ξ0 = 0 and ``dlog(ξ0) = I``, so

    A = [I, T·I; 0, I],   B = [T²/2·I; T·I]                                  (4.53)

are constant and the condensed Hessian is built once. The target is ``x_t = [ψ(X_t); 0]``
(4.56). By default the stage cost integrates the error (4.55) over the horizon along the
planned trajectory ``ξ(t_k + s) = ξ_k + s v_k + s²/2 u_k`` rather than sampling it at the
knots (``MpcWeights.stage_cost``). Boxes on the twist (steps 1..h), acceleration (0..h−1)
and jerk ``(u_{k+1} − u_k)/T`` (4.42; the first step against the previously applied acceleration)
come from the configuration; polyhedra on ``pose``, ``twist``, ``acceleration`` and
``jerk`` come from a :class:`ConstraintSet` expressed in the body frame at X0.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit

from .. import lie
from ..arrays import exceeds
from .base import CondensedMpc, finite_vector, symmetric_box
from .condensed import Channel, double_integrator
from .config import MpcConfig
from .constraints import ConstraintSet, Polyhedron, recoverable
from .horizon import Horizon

__all__ = ["AccelerationMPC"]

# fractions of the full-deceleration return tried when that return is infeasible
_GENTLER_RETURNS = (0.5, 0.2, 0.05)


class AccelerationMPC(CondensedMpc):
    """``AccelerationMPC(config).solve(X, v, X_target) -> Horizon``."""

    nx, nu = 12, 6
    channels = {
        "pose": Channel("state", slice(0, 6)),
        "twist": Channel("state", slice(6, 12)),
        "acceleration": Channel("input"),
        "jerk": Channel("rate"),
    }

    def __init__(self, config: MpcConfig | None = None):
        super().__init__(config if config is not None else MpcConfig())
        tau = self.config.step_durations
        self._A, self._B = zip(*(double_integrator(t, 6) for t in tau), strict=True)
        c = self.config
        self._boxes = ConstraintSet(
            twist=symmetric_box(c.v_max),
            acceleration=symmetric_box(c.a_max),
            jerk=symmetric_box(c.j_max),
        )
        self._phi_hint: np.ndarray | None = None
        self._pose_reach: np.ndarray | None = None
        self._implied: dict = {}  # _implied_box_steps, per (first, name)
        self._jerk_reach = None  # (ā, the enclosure of the later jerk steps, both stacked)

    def _box_sets(self) -> ConstraintSet:
        return self._boxes

    def _implied_box_steps(self, name: str, first: bool):
        """The jerk box between knots: (u_{k+1} − u_k)/τ_k is within 2ā/τ_k (see
        :meth:`_enclosures`), so where that is inside j_max for every component the step
        needs no rows. The first step of a re-plan (from u_prev, over dt_0) always has them."""
        c = self.config
        if name != "jerk" or c.a_max is None or c.j_max is None:
            return None
        key = (first, "jerk")
        mask = self._implied.get(key)
        if mask is None:
            abar = c.a_max + c.solver.feasibility_tol * np.maximum(1.0, c.a_max)
            later = (2.0 * abar / c.step_durations[:-1, None] < c.j_max).all(axis=1)
            mask = np.concatenate(([False], later)) if first else later
            mask.setflags(write=False)
            self._implied[key] = mask
        return mask

    def _enclosures(self, x0, u_prev=None, first_rate_dt=None) -> dict[str, np.ndarray]:
        """The lifted pose from the twist box (never relaxed, see :meth:`_recoverable_twist`):
        ξ0 = 0 and ξ̇ = v, with v linear over each interval (4.53), v_0 the measured twist
        and |v_k| <= v_max at the knots 1..h, so

            |ξ_k| <= τ_0 (|v_0| + v̄)/2 + v̄ (t_k − τ_0),   k = 1..h,

        and the jerk from the acceleration box: the first step (u_0 − u_prev)/dt_0 of
        (4.42) within (ā + |u_prev|)/dt_0, every later one (u_{k+1} − u_k)/τ_k within
        2ā/τ_k, far inside j_max for knots τ_k apart (only the first step, re-planned every
        control period, is a real jerk bound). v̄, ā are v_max, a_max widened by the
        solver's feasibility tolerance (a solution is accepted that far outside its box).
        Far from a workspace or joint bound the reachable set, the safety box and the walls
        then cost the QP no rows, nor does the jerk capacity past the first step."""
        c = self.config
        out = {}
        tol = c.solver.feasibility_tol
        if c.v_max is not None:
            if self._pose_reach is None:  # v̄ (t_k − τ_0/2): the part the measured twist leaves
                vbar = c.v_max + tol * np.maximum(1.0, c.v_max)
                t = c.knot_times[1:, None]
                self._pose_reach = vbar * (t - 0.5 * c.step_durations[0])
            out["pose"] = _pose_enclosure(self._pose_reach, 0.5 * c.step_durations[0], x0)
        if c.a_max is not None:
            if self._jerk_reach is None:  # ā and the steps between knots: the config's
                abar = c.a_max + tol * np.maximum(1.0, c.a_max)
                later = 2.0 * abar / c.step_durations[:-1, None]  # (h − 1, 6)
                self._jerk_reach = abar, later, np.vstack((abar, later))
            abar, later, stacked = self._jerk_reach
            if u_prev is None:
                out["jerk"] = later
            else:
                dt0 = c.step_durations[0] if first_rate_dt is None else first_rate_dt
                out["jerk"] = _jerk_enclosure(stacked, abar, u_prev, dt0)
        return out

    def _recoverable_twist(self, v, a_prev, rate_dt, constraints, rate: float = 1.0):
        """A twist set from ``constraints`` that the measured twist breaks (a velocity bound
        lowered for a human) becomes a bounded-deceleration return.

        The configuration's own twist box is not relaxed: a measured twist beyond the
        robot's Cartesian limits means an external force is acting, the solve fails, and
        the system keeps tracking its last valid plan (§4.5), whose TSID servo resists the
        push instead of re-planning from a runaway state.

        By knot k a twist component can have dropped by ``r₀τ₀ + a_max(t_k − τ₀)``: over the
        first interval the held acceleration is within ``j_max·rate_dt`` of ``a_prev``, so
        ``r₀ = j_max·rate_dt − sign(v)·a_prev`` (more than j_max·rate_dt when the robot is
        already braking, negative when it still accelerates outwards), afterwards it may
        take any value in its box. Re-planned every tick from the measured twist, this
        forces the deceleration to ramp up at j_max until a_max. ``rate`` ∈ (0, 1] scales
        the braking that schedule asks for: the sets of the constraint set (an acceleration
        capacity) may not allow braking at a_max in every direction, and gentler returns
        (down to 5 % of it) are then tried (see :meth:`solve`). Every one still brings the
        twist back into the set; none lets a set that no twist satisfies pass.
        """
        c = self.config
        if c.a_max is None or constraints is None or not isinstance(constraints.twist, Polyhedron):
            return constraints
        P = constraints.twist
        if not exceeds(P.C, v, P.d):  # the measured twist is inside: nothing to relax
            return constraints
        tau = c.step_durations
        # over the first interval u_0 is within j_max·rate_dt of a_prev: component i can drop
        # towards zero at j_max·rate_dt − sign(v_i)·a_prev_i (more if it already decelerates)
        if c.j_max is None or a_prev is None:
            r0 = np.full(6, np.inf)
        else:
            dt0 = rate_dt if rate_dt is not None else tau[0]
            r0 = c.j_max * dt0 - np.sign(v) * a_prev
        r0 = np.clip(r0, -c.a_max, c.a_max)
        t = c.knot_times[1:]
        # a gentler return (rate < 1) asks for less braking, never for less than the
        # outward drift the applied acceleration and the jerk bound force (r0 < 0)
        r0 = np.where(r0 > 0.0, rate * r0, r0)
        decrease = r0 * tau[0] + rate * c.a_max * (t - tau[0])[:, None]
        tw = recoverable(constraints.twist, v, decrease)
        if tw is not constraints.twist:
            constraints = dataclasses.replace(constraints, twist=tw)
        return constraints

    def _substep(self, k: int, s: float):
        """(4.53) over ``s`` seconds: the acceleration held, ``dlog = I`` at ξ0 = 0."""
        return double_integrator(s, 6)

    def lift_target(self, X, X_target) -> np.ndarray:
        """ψ(X_t) = log(X⁻¹ X_t), on the rotation branch of the previous solve near |φ| = π."""
        return lie.se3_log_near(
            lie.se3_inverse(lie.as_pose(X, "X")) @ lie.as_pose(X_target, "X_target"),
            self._phi_hint,
        )

    def solve(
        self,
        X,
        v,
        X_target,
        a_prev=None,
        constraints: ConstraintSet | None = None,
        elapsed: float | None = None,
        rate_dt: float | None = None,
    ) -> Horizon:
        """Plan from pose ``X`` with body twist ``v`` towards ``X_target``.

        ``a_prev``: the acceleration applied last (bounds the first jerk step if
        ``config.jerk_from_executed``; the relaxed twist bound below counts on it either way);
        ``elapsed``: seconds since the previous solve, to shift its solution as the warm
        start (default: one step); ``rate_dt``: seconds since ``a_prev`` was applied, the
        duration of the first jerk step (default: ``elapsed``). A twist bound the measured
        twist already breaks is relaxed to a full-deceleration return
        (:func:`~drake_lmpc.mpc.constraints.recoverable`). A failed solve returns a Horizon
        with ``status`` set and no motion planned; callers keep their previous plan (see
        TangentSpaceMPC).
        """
        X0 = lie.as_pose(X, "X")
        Xt = lie.as_pose(X_target, "X_target")
        v = finite_vector("v", v, 6)
        if a_prev is not None:
            a_prev = finite_vector("a_prev", a_prev, 6)
        return self._solve(X0, v, Xt, a_prev, constraints, elapsed, rate_dt)

    def _solve(self, X0, v, Xt, a_prev, constraints, elapsed, rate_dt) -> Horizon:
        """:meth:`solve` for validated inputs: 4×4 poses, finite 6-vectors (``a_prev``
        may be None); TangentSpaceMPC checks its input ports itself."""
        xi_t = lie._se3_log_near(lie._between(X0, Xt), self._phi_hint)
        x0, X_goal = _lifted_problem(v, xi_t, self.config.horizon_steps)
        rate_dt = elapsed if rate_dt is None else rate_dt
        if constraints is not None:
            self._validate(constraints)  # once: the relaxed sets below keep its shapes
        given = constraints
        constraints = self._recoverable_twist(v, a_prev, rate_dt, given)
        # the first jerk step runs over the time since a_prev was applied: re-planned every
        # control period, the executed acceleration then changes by at most j_max·rate_dt
        # (a row (4.42) does not have: without it, u_prev is None and only knots are rated)
        u_prev = a_prev if self.config.jerk_from_executed else None
        qp_args = (self._A, self._B, x0, X_goal)
        out = self._solve_qp(
            *qp_args, constraints, u_prev, elapsed, first_rate_dt=rate_dt, validated=True
        )
        # a relaxed twist set whose return at full deceleration the other sets (an
        # acceleration capacity) make infeasible: return more gently, still never outwards
        spent = out.solve_time
        for rate in _GENTLER_RETURNS if constraints is not given else ():
            if out.U is not None:
                break
            gentler = self._recoverable_twist(v, a_prev, rate_dt, given, rate)
            out = self._solve_qp(
                *qp_args, gentler, u_prev, elapsed, first_rate_dt=rate_dt, validated=True
            )
            spent += out.solve_time
        out.solve_time = spent
        times = self.config.knot_times
        if out.U is None:
            return Horizon.holding(times, X0, v, out.status, out.solve_time)
        self._phi_hint = xi_t[3:].copy()
        qp = self._qp
        states, acc, jerks = _knot_views(
            _knots(qp.A_hat, qp.B_hat, x0, out.U, self.config.step_durations), x0.shape[0]
        )
        hz = Horizon(  # retracted X0 exp(ξ_k) (4.50) when the poses are read
            times,
            None,
            states[:, 6:],
            acc,
            jerks,
            "ok",
            out.solve_time,
            self.config.acceleration_interpolation,
            out.solver,
            origin=X0,
            lifted=states[:, :6],
        )
        r, p, y = states[1, 3:6].tolist()  # floats: cheaper than a dot product here
        if r * r + p * p + y * y < np.pi**2:
            hz.set_first_delta(states[1, :6])  # δ_0 = log(exp(ξ_1)) = ξ_1: no log needed
        return hz


@njit(cache=True)
def _pose_enclosure(reach, half_tau0, x0):
    """``reach + (τ_0/2)|v_0|`` row by row (``v_0 = x0[6:]``): :meth:`AccelerationMPC.
    _enclosures`'s pose half-widths in one compiled call."""
    W = np.empty_like(reach)
    for k in range(reach.shape[0]):
        for i in range(reach.shape[1]):
            W[k, i] = reach[k, i] + half_tau0 * abs(x0[6 + i])
    return W


def pose_enclosure(reach, half_tau0: float, x0) -> np.ndarray:
    """``reach + (τ_0/2)|v_0|`` with ``v_0 = x0[6:]`` broadcast over the rows: the readable
    twin of the compiled :func:`_pose_enclosure`."""
    return reach + half_tau0 * np.abs(x0[6:])


@njit(cache=True)
def _jerk_enclosure(stacked, abar, u_prev, dt0):
    """``stacked`` with its first row ``(ā + |u_prev|)/dt_0`` (the first jerk step)."""
    W = stacked.copy()
    for i in range(W.shape[1]):
        W[0, i] = (abar[i] + abs(u_prev[i])) / dt0
    return W


def jerk_enclosure(stacked, abar, u_prev, dt0: float) -> np.ndarray:
    """``stacked`` with its first row replaced by ``(ā + |u_prev|)/dt_0``: the readable twin
    of the compiled :func:`_jerk_enclosure`."""
    return np.vstack(((abar + np.abs(u_prev)) / dt0, stacked[1:]))


@njit(cache=True)
def _lifted_problem(v, xi_t, h):
    """``(x0, X_goal)`` of the lifted problem: the state ``[ξ0 = 0; v]`` and the target
    state ``[ξ_t; 0]`` at each of the ``h`` knots, stacked (one compiled call)."""
    out = np.zeros(12 * (h + 1))
    for i in range(6):
        out[6 + i] = v[i]
        for k in range(h):
            out[12 * (k + 1) + i] = xi_t[i]
    return out[:12], out[12:]


def lifted_problem(v, xi_t, h: int) -> tuple[np.ndarray, np.ndarray]:
    """``x0 = [0; v]`` and ``X_goal = [ξ_t; 0]`` tiled over the ``h`` knots: the readable
    twin of the compiled :func:`_lifted_problem`."""
    return np.concatenate((np.zeros(6), v)), np.tile(np.concatenate((xi_t, np.zeros(6))), h)


def _knot_views(packed: np.ndarray, nx: int):
    """``(states, acc, jerks)``: views of :func:`_knots`'s rows ``[x | u | jerk]``."""
    nu = (packed.shape[1] - nx) // 2
    return packed[:, :nx], packed[:, nx : nx + nu], packed[:-1, nx + nu :]


def knots(A_hat, B_hat, x0, U, tau) -> np.ndarray:
    """The plan at the knots in numpy products: the states ``[x0; Â U + B̂ x0]``, the
    accelerations ``u_0 .. u_{h−1}`` with the last one held, and the jerks
    ``(u_{k+1} − u_k)/τ_k`` (zero in the last row). The readable twin of the compiled
    :func:`_knots`."""
    h, nx = tau.shape[0], x0.shape[0]
    nu = U.shape[0] // h
    states = np.vstack((x0, (A_hat @ U + B_hat @ x0).reshape(h, nx)))
    acc = np.vstack((U.reshape(h, nu), U[-nu:]))
    jerks = np.vstack((np.diff(acc, axis=0) / tau[:, None], np.zeros(nu)))
    return np.hstack((states, acc, jerks))


@njit(cache=True)
def _knots(A_hat, B_hat, x0, U, tau):
    """The plan at the knots in one compiled call, as one (h + 1, nx + 2 nu) array (one
    boxed return; :func:`_knot_views` splits it): the states [x0; Â U + B̂ x0], the
    accelerations u_0..u_{h−1} with the last one held and the jerks (u_{k+1} − u_k)/τ_k
    (h rows; the last row's jerk columns are zero and not part of the plan)."""
    h = tau.shape[0]
    nx = x0.shape[0]
    nu = U.shape[0] // h
    out = np.zeros((h + 1, nx + 2 * nu))
    out[0, :nx] = x0
    for r in range(h * nx):
        s = 0.0
        for j in range(U.shape[0]):
            s += A_hat[r, j] * U[j]
        for j in range(nx):
            s += B_hat[r, j] * x0[j]
        out[1 + r // nx, r % nx] = s
    for k in range(h):
        for i in range(nu):
            out[k, nx + i] = U[k * nu + i]
    out[h, nx : nx + nu] = out[h - 1, nx : nx + nu]
    for k in range(h):
        for i in range(nu):
            out[k, nx + nu + i] = (out[k + 1, nx + i] - out[k, nx + i]) / tau[k]
    return out
