"""The velocity-based MPC in the tangent space of SE(3) (ch. 3, 3.46–3.50).

State ``x = ξ = ψ(X)`` lifted at the target, ψ(X) = log(X_t⁻¹ X) (3.45), so the target is
the origin; input ``u = ν`` (body twist). The linearisation at the initial pose gives

    A = I₆,   B = dlog(ξ_i)·Δt                                               (3.50)

with the closed-form dlog (:func:`lie.right_jacobian_inv`), re-evaluated every solve.
Twist bounds on ``u_k`` and twist-rate bounds ``(u_{k+1} − u_k)/Δt`` (3.49, the first step
against the measured twist) come from ``v_max`` and ``a_max``; ``j_max`` is not used.

Executing the plan. The plan assumes u_0 for τ_0 = f·Δt, then u_1, and so on. Re-planned
every P seconds, a caller either follows the plan, ``Horizon.sample(t)[1]`` at its own
rate (what ``TangentSpaceMPC`` and the ch. 3 cascade do), or holds u_0 for P and sets
``first_step_fraction = P/Δt``. Holding u_0 for P ≠ τ_0 executes a motion the plan did
not predict: with h = 15, Δt = 5 ms and u_0 held 20 ms, DAQP and Clarabel keep circling
the target a fraction of a millimetre away instead of settling (tests/test_mpc.py).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit

from .. import lie
from .base import CondensedMpc, finite_vector, symmetric_box
from .condensed import Channel
from .config import MpcConfig
from .constraints import ConstraintSet, Polyhedron, recoverable
from .horizon import Horizon

__all__ = ["VelocityMPC"]


class VelocityMPC(CondensedMpc):
    """``VelocityMPC(config).solve(X, v, X_target) -> Horizon`` (twists piecewise constant)."""

    nx, nu = 6, 6
    channels = {
        "pose": Channel("state", slice(0, 6)),
        "twist": Channel("input"),
        "acceleration": Channel("rate"),
    }

    def __init__(self, config: MpcConfig | None = None):
        super().__init__(config if config is not None else MpcConfig(step_duration=5e-3))
        c = self.config
        self._boxes = ConstraintSet(
            twist=symmetric_box(c.v_max), acceleration=symmetric_box(c.a_max)
        )
        self._phi_hint: np.ndarray | None = None
        self._grid_terms = self._time_grid()
        self._R_diag = np.ascontiguousarray(np.diag(self._grid_terms[4]))
        self._identities = np.broadcast_to(np.eye(6), (c.horizon_steps, 6, 6))  # A of (3.50)

    def _box_sets(self) -> ConstraintSet:
        return self._boxes

    def _weight_vectors(self):
        """(3.47): ‖X̄ − X̄_t‖² + γ‖U‖², the terminal pose weighted by ``terminal_pose``."""
        w = self.config.weights
        return w.pose, w.terminal_pose, w.input

    def _substep(self, k: int, s: float):
        """(3.50) over ``s`` seconds: the twist held, dlog of this solve."""
        return np.eye(6), self._dlog * s

    def _cost(self, x0, X_target):
        """The integral stage cost of :meth:`CondensedQp.integral_cost` from its structure:
        with A = I and B_k(s) = D·s (D = dlog, 3.50) the state inside the horizon is
        x0 + D (ℓ ⊗ I) U, ℓ_m the time u_m has acted, so every term is a Kronecker product
        of an (h×h) matrix of the time grid, fixed by the configuration, and a 6×6 one of
        D: ``kron(Λ, DᵀW D)``. The general quadrature is its readable twin (tests compare
        them); the knot cost is the base class's."""
        if self.config.weights.stage_cost == "knots":
            return super()._cost(x0, X_target)
        qp, D = self._qp, self._dlog
        key = ("kron", D.tobytes())
        if key != qp._H_key:
            stage, terminal, _ = self._weight_vectors()
            Lam, lam, _, tau, _ = self._grid_terms
            H, F_x = _kron_cost(Lam, tau, lam, self._R_diag, D, stage, terminal)
            H.setflags(write=False)
            qp._H, qp._integral, qp._H_key = H, (F_x, None), key
            qp.hessian_revision += 1
        F_x, F_t = qp._integral
        f = F_x @ np.asarray(x0, dtype=float)
        targets = np.asarray(X_target, dtype=float).reshape(-1)
        if targets.any():  # (this MPC's own target is the origin of its lift)
            if F_t is None:
                stage, terminal, _ = self._weight_vectors()
                _, _, per_k, tau, _ = self._grid_terms
                DtW, DtP = D.T * stage, D.T * terminal
                F_t = 2.0 * _kron(per_k, DtW)  # block (m, k): Σ_{nodes of k} w ℓ_m · DᵀW
                F_t[:, -6:] += 2.0 * _kron(tau[:, None], DtP)
                qp._integral = (F_x, F_t)
            f = f - F_t @ targets
        return qp._H, f

    def _time_grid(self):
        """``(Λ, λ, per_k, τ, R̄)``: Σ_i w_i ℓ_iℓ_iᵀ, Σ_i w_i ℓ_i, the latter per interval
        (h×h, column k), over the quadrature nodes i of
        :data:`~drake_lmpc.mpc.condensed.GAUSS_LEGENDRE_3`, the interval durations and the
        input weight's diagonal matrix: what the configuration fixes."""
        from .condensed import GAUSS_LEGENDRE_3

        nodes, weights = GAUSS_LEGENDRE_3
        tau = np.asarray(self.config.step_durations, dtype=float)
        h = tau.shape[0]
        rho = h / float(tau.sum())
        Lam, lam, per_k = np.zeros((h, h)), np.zeros(h), np.zeros((h, h))
        for k in range(h):
            for s, wq in zip(nodes, weights, strict=True):
                ell = np.concatenate((tau[:k], [s * tau[k]], np.zeros(h - k - 1)))
                w = rho * wq * tau[k]
                Lam += w * np.outer(ell, ell)
                lam += w * ell
                per_k[:, k] += w * ell
        R = np.diag(np.tile(self._weight_vectors()[2], h))
        return Lam, lam, per_k, tau, R

    def solve(
        self,
        X,
        v,
        X_target,
        constraints: ConstraintSet | None = None,
        elapsed: float | None = None,
        rate_dt: float | None = None,
        v_prev=None,
    ) -> Horizon:
        """Plan from ``X`` (current body twist ``v``) towards ``X_target``.

        ``elapsed`` shifts the previous solution as the warm start; ``rate_dt`` is the
        duration of the first twist-rate step ``(u_0 − v_prev)/rate_dt`` (default: the step
        duration, as in 3.49). ``v_prev`` is the twist commanded last (default: ``v``): the
        rate bound keeps the *command* smooth, and a measured twist that a lagging joint
        loop carries a little past the twist box must not make the plan infeasible. A
        caller that executes the new twist within one control period of the old one
        passes that period, so the commanded twist never jumps faster than ``a_max``.
        """
        X = lie.as_pose(X, "X")
        Xt = lie.as_pose(X_target, "X_target")
        v = finite_vector("v", v, 6)
        v_prev = None if v_prev is None else finite_vector("v_prev", v_prev, 6)
        return self._solve(X, v, Xt, constraints, elapsed, rate_dt, v_prev)

    def _solve(self, X, v, Xt, constraints, elapsed, rate_dt, v_prev) -> Horizon:
        """:meth:`solve` for validated inputs: 4×4 poses, finite 6-vectors (``v_prev``
        may be None); TangentSpaceMPC checks its input ports itself."""
        u_prev = v if v_prev is None else v_prev
        h = self.config.horizon_steps
        tau = self.config.step_durations
        xi0 = lie._se3_log_near(lie._between(Xt, X), self._phi_hint)  # both validated
        # a twist set of the constraint set that the commanded twist breaks (a bound
        # lowered for a human): return at the rate bound
        c = self.config
        if constraints is not None:
            self._validate(constraints)
            if c.a_max is not None and isinstance(constraints.twist, Polyhedron):
                dt0 = c.step_durations[0] if rate_dt is None else rate_dt
                steps = dt0 + c.knot_times[:-1, None]  # u_k: within a_max·(dt0 + t_k) of v
                tw = recoverable(constraints.twist, u_prev, c.a_max * steps)
                if tw is not constraints.twist:
                    constraints = dataclasses.replace(constraints, twist=tw)
        dlog = lie._right_jacobian_inv(xi0)  # ξ0 is a 6-vector of _se3_log_near
        self._dlog = dlog
        out = self._solve_qp(
            self._identities,
            dlog[None] * tau[:, None, None],
            xi0,
            np.zeros(6 * h),
            constraints,
            u_prev,
            elapsed,
            first_rate_dt=rate_dt,
            validated=True,  # checked above
        )
        times = self.config.knot_times
        if out.U is None:
            return Horizon.holding(times, X, v, out.status, out.solve_time)
        self._phi_hint = xi0[3:].copy()
        xis, twists, acc, jerks = _knots(xi0, out.U.reshape(h, 6), tau, dlog)
        return Horizon(  # retracted X_t exp(ξ_k) (3.51) when the poses are read
            times,
            None,
            twists,
            acc,
            jerks,
            "ok",
            out.solve_time,
            self.config.acceleration_interpolation,
            out.solver,
            origin=Xt,
            lifted=xis,
        )


def knots(xi0, U, tau, D):
    """``(ξ, twists, accelerations, jerks)`` at the knots of a plan ``U`` (h×6): (3.50)
    step by step, ξ_{k+1} = ξ_k + D τ_k u_k; the twist held after the horizon, the
    accelerations (u_{k+1} − u_k)/τ_k then zero, their differences over τ_k (numpy; the
    MPC uses the compiled twin :func:`_knots`)."""
    xis = xi0 + np.vstack((np.zeros(6), np.cumsum((U * tau[:, None]) @ D.T, axis=0)))
    twists = np.vstack((U, U[-1]))
    acc = np.vstack((np.diff(twists, axis=0) / tau[:, None], np.zeros(6)))
    jerks = np.diff(acc, axis=0) / tau[:, None]
    return xis, twists, acc, jerks


@njit(cache=True)
def _knots(xi0, U, tau, D):
    """:func:`knots` in one pass over the horizon."""
    h, n = U.shape
    xis, twists = np.empty((h + 1, n)), np.empty((h + 1, n))
    acc, jerks = np.zeros((h + 1, n)), np.empty((h, n))
    xis[0] = xi0
    for k in range(h):
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += D[i, j] * U[k, j]
            xis[k + 1, i] = xis[k, i] + tau[k] * s
            twists[k, i] = U[k, i]
    twists[h] = U[h - 1]
    for k in range(h):
        for i in range(n):
            acc[k, i] = (twists[k + 1, i] - twists[k, i]) / tau[k]
    for k in range(h):
        for i in range(n):
            jerks[k, i] = (acc[k + 1, i] - acc[k, i]) / tau[k]
    return xis, twists, acc, jerks


def kron_cost(Lam, tau, lam, R_diag, D, stage, terminal):
    """``H, F_x`` of :meth:`VelocityMPC._cost`: ``H = 2(kron(Λ, DᵀWD) + kron(ττᵀ, DᵀPD) +
    R)``, ``F_x = 2(kron(λ, DᵀW) + kron(τ, DᵀP))``, W and P the stage and terminal
    diagonals, R = diag(R_diag) (numpy; :func:`_kron_cost` is the compiled twin that the
    MPC uses, and a test compares them)."""
    DtW, DtP = D.T * stage, D.T * terminal
    H = 2.0 * (_kron(Lam, DtW @ D) + _kron(np.outer(tau, tau), DtP @ D) + np.diag(R_diag))
    F_x = 2.0 * (_kron(lam[:, None], DtW) + _kron(tau[:, None], DtP))
    return H, F_x


@njit(cache=True)
def _kron_cost(Lam, tau, lam, R_diag, D, stage, terminal):
    """:func:`kron_cost` in one pass over the entries of H and F_x."""
    h, n = Lam.shape[0], D.shape[0]
    DtW, DtP = np.empty((n, n)), np.empty((n, n))
    for i in range(n):
        for j in range(n):
            DtW[i, j] = D[j, i] * stage[j]
            DtP[i, j] = D[j, i] * terminal[j]
    M1, M2 = np.zeros((n, n)), np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            for k in range(n):
                M1[i, j] += DtW[i, k] * D[k, j]
                M2[i, j] += DtP[i, k] * D[k, j]
    H = np.empty((h * n, h * n))
    F_x = np.empty((h * n, n))
    for a in range(h):
        for b in range(h):
            lam_ab, tt = Lam[a, b], tau[a] * tau[b]
            for i in range(n):
                for j in range(n):
                    H[a * n + i, b * n + j] = 2.0 * (lam_ab * M1[i, j] + tt * M2[i, j])
        for i in range(n):
            H[a * n + i, a * n + i] += 2.0 * R_diag[a * n + i]
            for j in range(n):
                F_x[a * n + i, j] = 2.0 * (lam[a] * DtW[i, j] + tau[a] * DtP[i, j])
    return H, F_x


def _kron(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``np.kron`` of two 2-D arrays as one broadcast product (a tenth of its overhead)."""
    (m, n), (p, q) = A.shape, B.shape
    return (A[:, None, :, None] * B[None, :, None, :]).reshape(m * p, n * q)
