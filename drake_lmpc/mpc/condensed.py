"""The condensed (reduced) linear MPC of §4.3.1, in plain numpy.

For ``x_{k+1} = A x_k + B u_k`` over ``h`` steps the stacked future states are
``X̄ = Â U + B̂ x0`` (4.37–4.38), with ``Â`` block lower-triangular (``A^{k−j} B``) and
``B̂ = [A; A²; …; A^h]``. Substituting into the weighted target distance (4.39) gives a QP
over ``U`` alone:

    min ½ Uᵀ H U + fᵀ U,   H = 2(Âᵀ P̄ Â + R̄),   f = 2 Âᵀ P̄ (B̂ x0 − X̄_t)

and every constraint on a state channel at step k (4.40, 4.43), on an input (4.41) or on
the input rate (u_{k+1} − u_k)/T (4.42) becomes rows of ``lo <= G U <= hi``.

The stage cost may instead integrate the error over the horizon (:meth:`CondensedQp.
integral_cost`): inside interval k the model gives ``x(t_k + s) = A_k(s) x_k + B_k(s) u_k``,
affine in U, so the integral is again ½UᵀHU + fᵀU (+ const.), evaluated exactly by
Gauss–Legendre nodes when the integrand is a polynomial of degree <= 5.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..arrays import equal
from .constraints import Polyhedron

__all__ = ["GAUSS_LEGENDRE_3", "Channel", "CondensedQp", "prediction_matrices"]

# nodes and weights on [0, 1]: exact for polynomials of degree <= 5; the squared error
# of a trajectory quadratic in time (held accelerations) is a quartic
GAUSS_LEGENDRE_3 = (
    np.array([0.5 - np.sqrt(15.0) / 10.0, 0.5, 0.5 + np.sqrt(15.0) / 10.0]),
    np.array([5.0, 8.0, 5.0]) / 18.0,
)


def prediction_matrices(A, B, h: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(Â, B̂)`` of (4.37): ``X̄ = Â U + B̂ x0``, with ``X̄ = [x_1; …; x_h]``.

    ``A``, ``B`` are one pair (time-invariant, with ``h`` steps) or sequences of ``h`` pairs
    ``(A_k, B_k)`` (time-varying, e.g. a first step shorter than the others); the blocks
    are then ``Φ(k, j+1) B_j`` with ``Φ(k, j) = A_{k−1} ⋯ A_j``.
    """
    if isinstance(A, np.ndarray) and A.ndim == 2:
        As, Bs = [A] * h, [B] * h
    else:
        As, Bs = list(A), list(B)
    h = len(As)
    nx, nu = Bs[0].shape
    eye = np.eye(nx)
    if np.array_equal(np.asarray(As), np.broadcast_to(eye, (h, nx, nx))):
        # A = I (the ch. 3 MPC, 3.50): x_{k+1} = x0 + Σ_{j<=k} B_j u_j, block (k, j) = B_j
        low = np.tri(h)[:, None, :, None]  # (k, ·, j, ·): j <= k
        A_hat = (low * np.asarray(Bs).transpose(1, 0, 2)[None]).reshape(h * nx, h * nu)
        return A_hat, np.tile(eye, (h, 1))
    A_hat = np.zeros((h * nx, h * nu))
    B_hat = np.zeros((h * nx, nx))
    # row block k is x_{k+1} = A_k x_k + B_k u_k, unrolled from block k − 1 in place
    B_hat[:nx] = As[0]
    A_hat[:nx, :nu] = Bs[0]
    for k in range(1, h):
        rows, prev = slice(k * nx, (k + 1) * nx), slice((k - 1) * nx, k * nx)
        B_hat[rows] = As[k] @ B_hat[prev]
        A_hat[rows, : k * nu] = As[k] @ A_hat[prev, : k * nu]
        A_hat[rows, k * nu : (k + 1) * nu] = Bs[k]
    return A_hat, B_hat


def double_integrator(s: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``A = [I, sI; 0, I]``, ``B = [s²/2·I; sI]``: n coordinates under an acceleration held
    for ``s`` seconds (4.45–4.46, 4.53 with dlog = I, 5.38–5.41)."""
    I = np.eye(n)
    return np.block([[I, s * I], [np.zeros((n, n)), I]]), np.vstack((0.5 * s * s * I, s * I))


@dataclass(frozen=True)
class Channel:
    """Where a named MPC variable lives: a slice of the state (steps 1..h), the input
    (steps 0..h−1), or the input rate (steps 0..h−2, plus the first step against the
    previously applied input when one is given)."""

    kind: str  # "state" | "input" | "rate"
    rows: slice | None = None  # for "state": which state components

    def __post_init__(self):
        if self.kind not in ("state", "input", "rate"):
            raise ValueError(f"unknown channel kind {self.kind!r}")


class CondensedQp:
    """Builds ``H, f, G, lo, hi`` of the condensed MPC for the current ``x0``.

    The prediction matrices are cached and rebuilt only when ``A`` or ``B`` change, so an
    MPC whose linearisation is constant (the ch. 4 lift at the current pose) pays for them
    once; they are built when first read, so one whose cost and rows do not read them
    (the ch. 3 MPC with its Kronecker cost and input rows) does not pay for them at all.
    """

    def __init__(self, nx: int, nu: int, durations, channels: Mapping[str, Channel]):
        durations = np.asarray(durations, dtype=float)
        self.nx, self.nu, self.h = nx, nu, durations.shape[0]
        self.durations = durations
        # (u_{k+1} − u_k) / τ_k: the interpolated input (4.58) changes over interval k
        self._rate_dt = durations[:-1]
        self.channels = dict(channels)
        self._AB_key = None
        self._AB = None  # the (A, B) of set_dynamics
        self._prediction = None  # (Â, B̂) of _AB, once read
        self._H_key = None
        self._H = None
        # revisions for the solver (qp.DaqpQp): each changes exactly when the H that
        # cost()/integral_cost() return, or the G that stack() returns, is a new matrix
        self.hessian_revision = 0
        self.rows_revision = 0
        self._map_cache: dict = {}
        self._box_block = None  # (boxes, key, G, lo, hi, K, scale) of box_rows
        self._no_input = np.zeros(nu)
        self._free_states = None  # (B̂, x0, B̂ x0) of the last solve
        self._stack_refs = None
        self._stack = None

    # ---------------------------------------------------------------- dynamics and cost
    def set_dynamics(self, A, B) -> None:
        """One ``(A, B)`` for every step, or sequences of ``h`` matrices each."""
        A, B = np.array(A, dtype=float), np.array(B, dtype=float)  # copies: kept for later
        key = (A.tobytes(), B.tobytes())
        if key != self._AB_key:
            self._AB = (A, B)
            self._prediction = None
            self._AB_key = key
            self._H_key = None

    @property
    def A_hat(self) -> np.ndarray | None:
        """``Â`` of (4.37) for the dynamics of :meth:`set_dynamics` (None before it)."""
        return self._predicted()[0]

    @property
    def B_hat(self) -> np.ndarray | None:
        """``B̂`` of (4.37), as :attr:`A_hat`."""
        return self._predicted()[1]

    def _predicted(self):
        if self._prediction is None:
            if self._AB is None:
                return None, None
            self._prediction = prediction_matrices(*self._AB, self.h)
        return self._prediction

    def cost(self, x0, X_target, P_diag, R_diag) -> tuple[np.ndarray, np.ndarray]:
        """``H, f`` of ½UᵀHU + fᵀU for the weighted target distance (4.39)."""
        key = ("knots", self._AB_key, P_diag.tobytes(), R_diag.tobytes())
        if key != self._H_key:
            AtP = self.A_hat.T * P_diag
            self._AtP = AtP
            self._H = 2.0 * (AtP @ self.A_hat + np.diag(R_diag))
            self._H.setflags(write=False)  # held by the solver for this revision
            self._H_key = key
            self.hessian_revision += 1
        f = 2.0 * self._AtP @ (self.B_hat @ x0 - X_target)
        return self._H, f

    def integral_cost(
        self, x0, X_target, stage, terminal, R_diag, substep, quadrature=GAUSS_LEGENDRE_3
    ) -> tuple[np.ndarray, np.ndarray]:
        """``H, f`` of ½UᵀHU + fᵀU for

            (h / t_h) ∫₀^{t_h} ‖x(t) − x_t‖²_stage dt + ‖x_h − x_t‖²_terminal + ‖U‖²_R

        with ``x(t_k + s) = A_k(s) x_k + B_k(s) u_k`` inside interval k, ``(A_k(s), B_k(s))
        = substep(k, s)`` (the model's own dynamics over a part s of the interval), and
        ``x_t`` the target of knot k+1 (``X_target`` block k). ``stage``, ``terminal``:
        diagonals (nx,); the terminal term is the knot formulation's P_T.
        """
        h, nx, nu = self.h, self.nx, self.nu
        key = ("integral", self._AB_key, stage.tobytes(), terminal.tobytes(), R_diag.tobytes())
        if key != self._H_key:
            nodes, weights = quadrature
            q = len(nodes)
            rho = h / float(self.durations.sum())
            A_hat = self.A_hat.reshape(h, nx, h * nu)
            B_hat = self.B_hat.reshape(h, nx, nx)
            S = np.zeros((h * q, nx, h * nu))  # node state: S U + S0 x0
            S0 = np.zeros((h * q, nx, nx))
            w = np.zeros(h * q)
            for k, tau in enumerate(self.durations):
                Mk = np.zeros((nx, h * nu)) if k == 0 else A_hat[k - 1]
                Nk = np.eye(nx) if k == 0 else B_hat[k - 1]
                for j in range(q):
                    i = k * q + j
                    As, Bs = substep(k, nodes[j] * tau)
                    S[i] = As @ Mk
                    S[i][:, k * nu : (k + 1) * nu] += Bs
                    S0[i] = As @ Nk
                    w[i] = rho * weights[j] * tau
            WS = S * (w[:, None, None] * stage[None, :, None])
            A_h = A_hat[-1]
            AtP_h = A_h.T * terminal
            self._H = 2.0 * (
                np.einsum("nia,nib->ab", WS, S) + AtP_h @ A_h + np.diag(np.tile(R_diag, h))
            )
            # f = F_x x0 − Σ_k F_k x_t,k: the node terms summed once, per interval for x_t
            F_x = 2.0 * (np.einsum("nia,nij->aj", WS, S0) + AtP_h @ B_hat[-1])
            F_t = 2.0 * WS.reshape(h, q, nx, h * nu).sum(axis=1).transpose(0, 2, 1)
            F_t[-1] += 2.0 * AtP_h
            # Σ_k F_k x_t,k as one product with the stacked targets
            F_t = np.ascontiguousarray(F_t.transpose(1, 0, 2).reshape(h * nu, h * nx))
            self._integral = (F_x, F_t)
            self._H.setflags(write=False)  # held by the solver for this revision
            self._H_key = key
            self.hessian_revision += 1
        F_x, F_t = self._integral
        targets = np.asarray(X_target, dtype=float).reshape(h * nx)
        return self._H, _linear_term(F_x, F_t, np.asarray(x0, dtype=float), targets)

    def predict(self, x0, U) -> np.ndarray:
        """``X̄`` as an (h, nx) array."""
        return (self.A_hat @ U + self.B_hat @ x0).reshape(self.h, self.nx)

    # ---------------------------------------------------------------- constraints
    def _maps(self, name: str, first: bool, dt0: float) -> np.ndarray:
        """``M`` (n_steps, dim, h·nu): U → the constrained variable at each step (cached)."""
        key = (name, first, dt0, self._AB_key if self.channels[name].kind == "state" else None)
        M = self._map_cache.get(key)
        if M is not None:
            return M
        ch = self.channels[name]
        h, nu = self.h, self.nu
        if ch.kind == "state":
            M = self.A_hat.reshape(h, self.nx, h * nu)[:, ch.rows, :].copy()
        elif ch.kind == "input":
            M = np.zeros((h, nu, h * nu))
            for k in range(h):
                M[k, :, k * nu : (k + 1) * nu] = np.eye(nu)
        else:
            M = np.zeros((h - 1 + first, nu, h * nu))
            eye = np.eye(nu)
            i = 0
            if first:
                M[0, :, :nu] = eye / dt0
                i = 1
            for k in range(h - 1):
                M[i + k, :, k * nu : (k + 1) * nu] = -eye / self._rate_dt[k]
                M[i + k, :, (k + 1) * nu : (k + 2) * nu] = eye / self._rate_dt[k]
        if len(self._map_cache) > 32:
            self._map_cache.clear()
        self._map_cache[key] = M
        return M

    def _offsets(self, name: str, x0, u_prev, dt0) -> np.ndarray:
        """``c`` (n_steps, dim): the constrained variable's part that does not depend on U."""
        ch = self.channels[name]
        if ch.kind == "state":
            # B̂ x0 once per solve: pose and twist rows both need it
            memo = self._free_states
            if memo is None or memo[0] is not self.B_hat or not equal(memo[1], x0):
                x0 = np.array(x0, dtype=float)
                memo = self._free_states = (
                    self.B_hat,
                    x0,
                    (self.B_hat @ x0).reshape(self.h, self.nx),
                )
            return memo[2][:, ch.rows]
        n = self.h if ch.kind == "input" else self.h - 1 + (u_prev is not None)
        c = np.zeros((n, self.nu))
        if ch.kind == "rate" and u_prev is not None:
            c[0] = -np.asarray(u_prev, dtype=float) / dt0
        return c

    def rows(self, name: str, sets, x0, u_prev=None, first_rate_dt: float | None = None, keep=None):
        """``(G, lo, hi, scale)``: unit-norm rows ``lo <= G U <= hi`` (row norms ``scale``)
        for one polyhedron at every step or one per step. A pair of the polyhedron
        (``Polyhedron.pairs``) is one row with both bounds, every other row has
        ``lo = −inf``; rows without a finite bound are dropped, and with ``keep``
        ((rows,) for every step, or (n_steps, rows), for the one polyhedron) those it
        marks False (a pair goes when both its rows do).

        The first rate step is ``(u_0 − u_prev)/first_rate_dt``: with ``first_rate_dt`` the
        time since ``u_prev`` was applied, it bounds the rate of the input actually executed.
        Unit-norm rows make solver tolerances mean the same for every constraint, whatever
        its variable's units. The configuration's fixed boxes have their own cached block,
        :meth:`box_rows`.
        """
        ch = self.channels[name]
        first = ch.kind == "rate" and u_prev is not None
        dt0 = float(self.durations[0] if first_rate_dt is None else first_rate_dt)
        M = self._maps(name, first, dt0 if first else 0.0)
        n_steps, dim = M.shape[0], M.shape[1]
        if n_steps == 0:
            empty = np.zeros(0)
            return np.zeros((0, self.h * self.nu)), empty, empty, empty
        c = self._offsets(name, x0, u_prev, dt0)
        if isinstance(sets, tuple):
            if len(sets) != n_steps:
                raise ValueError(
                    f"constraint on {name!r}: expected {n_steps} per-step polyhedra, "
                    f"got {len(sets)}"
                )
            blocks = []
            for k, P in enumerate(sets):
                if P.dim != dim:
                    raise ValueError(f"constraint on {name!r} step {k} must be {dim}-D")
                every = np.ones((1, P.num_facets), dtype=bool)
                blocks.append(
                    _split(_mapped_rows(P.C, P.d, P.pairs, M[k : k + 1], c[k : k + 1], every))
                )
            return tuple(np.concatenate(part) for part in zip(*blocks, strict=True))
        P: Polyhedron = sets
        if P.dim != dim:
            raise ValueError(f"constraint on {name!r} must be {dim}-D, got {P.dim}-D")
        if keep is None:
            keep = np.ones((1, P.num_facets), dtype=bool)
        elif keep.shape == (P.num_facets,):  # the same rows at every step
            keep = keep[None, :]
        elif keep.shape != (n_steps, P.num_facets):
            raise ValueError(
                f"constraint on {name!r}: keep must be ({P.num_facets},) or "
                f"({n_steps}, {P.num_facets}), got {keep.shape}"
            )
        return _split(_mapped_rows(P.C, P.d, P.pairs, M, c, keep))

    def box_rows(self, boxes, x0, u_prev=None, first_rate_dt=None, implied=None):
        """The :meth:`rows` of every polyhedron of ``boxes`` (the configuration's fixed
        sets: a ConstraintSet of single polyhedra), stacked in their order. Their matrix
        and the linear map K from (x0, u_prev) to the bounds' offsets are built once per
        ``boxes`` object, dynamics and first rate step; a tick then moves every bound
        with one product, lo − K z, hi − K z. ``implied(name, first)``: None, or which
        steps of that box the other boxes imply (a bool per step; their rows are left out:
        they can never bind)."""
        dt0 = float(self.durations[0] if first_rate_dt is None else first_rate_dt)
        first = u_prev is not None
        # the dynamics reach only the rows of a state's box (not the ch. 3 MPC's boxes on
        # its input and its rate, which stay the same while dlog changes every solve)
        on_states = any(self.channels[name].kind == "state" for name, _ in boxes.items())
        key = (first, dt0, self._AB_key if on_states else None, implied)
        block = self._box_block
        if block is None or block[0] is not boxes or block[1] != key:
            block = self._box_block = (boxes, key, *self._box_map(boxes, first, dt0, implied))
        _, _, G, lo, hi, K, scale = block
        u = np.asarray(u_prev, dtype=float) if first else self._no_input
        moved = _moved_bounds(K, np.asarray(x0, dtype=float), u, lo, hi)
        return G, moved[0], moved[1], scale

    def _box_map(self, boxes, first: bool, dt0: float, implied=None):
        """``(G, lo, hi, K, scale)`` of :meth:`box_rows`, divided by the row norms."""
        h, nx, nu = self.h, self.nx, self.nu
        B_steps = self.B_hat.reshape(h, nx, nx)
        Gs, los, his, Ks = [], [], [], []
        for name, P in boxes.items():
            if isinstance(P, tuple):
                raise ValueError(f"box_rows: {name!r} must be one polyhedron, not per step")
            ch = self.channels[name]
            rate_first = ch.kind == "rate" and first
            M = self._maps(name, rate_first, dt0 if rate_first else 0.0)
            A, low, up, live = _two_sided(P)
            if not live.all():
                A, low, up = A[live], low[live], up[live]
            n_steps = M.shape[0]
            K = np.zeros((n_steps, A.shape[0], nx + nu))  # offsets A c_k of _offsets
            if ch.kind == "state":
                K[:, :, :nx] = np.matmul(A, B_steps[:, ch.rows, :])
            elif rate_first:
                K[0, :, nx:] = -A / dt0
            steps = np.ones(n_steps, dtype=bool)
            if implied is not None and (mask := implied(name, rate_first)) is not None:
                steps = ~np.asarray(mask, dtype=bool).reshape(n_steps)
            n_kept = int(steps.sum())
            Gs.append(np.matmul(A, M[steps]).reshape(-1, h * nu))
            los.append(np.tile(low, n_kept))
            his.append(np.tile(up, n_kept))
            Ks.append(K[steps].reshape(-1, nx + nu))
        if not Gs:
            empty = np.zeros(0)
            return np.zeros((0, h * nu)), empty, empty, np.zeros((0, nx + nu)), empty
        G, K = np.concatenate(Gs), np.concatenate(Ks)
        scale = np.sqrt(np.einsum("ij,ij->i", G, G))
        scale[scale == 0.0] = 1.0
        G = G / scale[:, None]
        G.setflags(write=False)
        lo, hi = np.concatenate(los) / scale, np.concatenate(his) / scale
        return G, lo, hi, K / scale[:, None], scale

    def binding_rows(
        self, name: str, P: Polyhedron, x0, u_prev, first_rate_dt, bounds, W
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`rows` of the rows of ``P`` that can bind, in one compiled call: those
        that hold on the box ``bounds = (u, l, symmetric)`` of the same variable (or
        ``None``) or, at step k, on the enclosure ``|y| <= W[k]`` (or ``W = None``) are
        left out (``CondensedMpc._binding`` gives the same mask)."""
        ch = self.channels.get(name)
        if ch is None:
            raise ValueError(
                f"this MPC has no variable {name!r}; it constrains {sorted(self.channels)}"
            )
        first = ch.kind == "rate" and u_prev is not None
        dt0 = float(self.durations[0] if first_rate_dt is None else first_rate_dt)
        M = self._maps(name, first, dt0 if first else 0.0)
        if P.dim != M.shape[1]:
            raise ValueError(f"constraint on {name!r} must be {M.shape[1]}-D, got {P.dim}-D")
        if M.shape[0] == 0 or P.num_facets == 0:
            empty = np.zeros(0)
            return np.zeros((0, self.h * self.nu)), empty, empty, empty
        if W is not None and W.shape != (M.shape[0], P.dim):
            raise ValueError(
                f"constraint on {name!r}: the enclosure must be ({M.shape[0]}, {P.dim}), "
                f"got {W.shape}"
            )
        c = self._offsets(name, x0, u_prev, dt0)
        return _split(_binding_rows(P.C, P.d, P.pairs, M, c, *reach_arguments(bounds, W)), False)

    def constraints(self, items, x0, u_prev=None, first_rate_dt: float | None = None):
        """Stack every ``(name, sets)`` or ``(name, sets, keep)`` (see :meth:`rows`) into
        unit-norm rows ``lo <= G U <= hi`` and their norms: ``(G, lo, hi, scale)``."""
        blocks = []
        for name, sets, *keep in items:
            if name not in self.channels:
                raise ValueError(
                    f"this MPC has no variable {name!r}; it constrains {sorted(self.channels)}"
                )
            blocks.append(
                self.rows(name, sets, x0, u_prev, first_rate_dt, keep[0] if keep else None)
            )
        return self.stack(blocks)

    def stack(self, blocks) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The ``(G, lo, hi, scale)`` blocks of :meth:`rows` as one."""
        if not blocks:
            empty = np.zeros(0)
            return np.zeros((0, self.h * self.nu)), empty, empty, empty
        Gs, los, his, scales = zip(*blocks, strict=True)
        # the very same row blocks as last time (cached boxes, no new polyhedra): reuse the
        # stack; the blocks are held by _stack_refs, so identity cannot be a reused address
        refs = self._stack_refs
        same = refs is not None and len(refs) == len(Gs)
        if not (same and all(a is b for a, b in zip(refs, Gs, strict=True))):
            G = np.concatenate(Gs)  # every block is (rows, h·nu): no vstack wrapper needed
            G.setflags(write=False)  # held by the solver for this revision
            self._stack = (G, np.concatenate(scales))
            self._stack_refs = Gs
            self.rows_revision += 1
        return self._stack[0], np.concatenate(los), np.concatenate(his), self._stack[1]


def _two_sided(P: Polyhedron):
    """``(A, low, up, live)``: the rows of ``P`` as ``low <= A y <= up``, one per pair
    (``Polyhedron.pairs``) and one per other row (``low = −inf``); ``live`` marks the rows
    with a finite bound. (:func:`_mapped_rows` does the same row by row.)"""
    return _two_sided_rows(P.C, P.d, P.pairs)


def _two_sided_rows(C, d, p: int):
    """:func:`_two_sided` of the rows ``C y <= d`` with ``p`` pairs."""
    A = np.concatenate((C[:p], C[2 * p :]))
    up = np.concatenate((d[:p], d[2 * p :]))
    low = np.concatenate((-d[p : 2 * p], np.full(C.shape[0] - 2 * p, -np.inf)))
    return A, low, up, np.isfinite(up) | np.isfinite(low)


def mapped_rows(C, d, pairs: int, M, c, keep) -> np.ndarray:
    """``[G | lo | hi | scale]`` of a polyhedron ``C y <= d`` with ``pairs`` two-sided rows
    at the steps of ``y_k = M_k U + c_k``, in numpy products: the rows of
    :func:`_two_sided` that ``keep`` (1 or n_steps, rows) marks and that have a finite
    bound, each mapped through ``M_k``, its bounds moved by ``c_k``, made unit-norm
    (``scale`` the norm). The readable twin of the compiled :func:`_mapped_rows`."""
    A, low, up, live = _two_sided_rows(C, d, pairs)
    marked = np.concatenate(
        (keep[:, :pairs] | keep[:, pairs : 2 * pairs], keep[:, 2 * pairs :]), axis=1
    )
    n_steps, width = M.shape[0], M.shape[2]
    marked = np.broadcast_to(marked, (n_steps, marked.shape[1]))
    out = []
    for k in range(n_steps):
        for r in np.flatnonzero(marked[k] & live):
            g, off = A[r] @ M[k], A[r] @ c[k]
            norm = float(np.linalg.norm(g)) or 1.0
            out.append(np.concatenate((g / norm, [(low[r] - off) / norm, (up[r] - off) / norm,
                                                  norm])))  # fmt: skip
    return np.array(out) if out else np.zeros((0, width + 3))


@njit(cache=True)
def _mapped_rows(C, d, pairs, M, c, keep):
    """``[G | lo | hi | scale]`` (:func:`_split`) of :meth:`CondensedQp.rows` for one
    polyhedron ``C y <= d``
    with ``pairs`` two-sided rows, at the steps of ``M`` (n_steps, dim, h·nu) and ``c``
    (n_steps, dim), keeping the rows that ``keep`` (1 or n_steps, rows) marks at each step
    (a pair when either of its rows is marked) and that have a finite bound. Step-major,
    each step's pairs first, then its one-sided rows: the order of :func:`_two_sided`.

    One compiled call: at 1 kHz the numpy version's cost is its number of calls."""
    n_steps, dim, width = M.shape
    m = C.shape[0]
    n_two = m - pairs  # two-sided rows: one per pair, then the rest
    src = np.empty(n_two, dtype=np.int64)
    up = np.empty(n_two)
    low = np.empty(n_two)
    for r in range(n_two):
        i = r if r < pairs else r + pairs
        src[r] = i
        up[r] = d[i]
        low[r] = -d[pairs + r] if r < pairs else -np.inf
    use = np.zeros((n_steps, n_two), dtype=np.bool_)
    count = 0
    for k in range(n_steps):
        kk = k if keep.shape[0] > 1 else 0
        for r in range(n_two):
            marked = keep[kk, src[r]] or (r < pairs and keep[kk, pairs + r])
            if marked and (math.isfinite(up[r]) or math.isfinite(low[r])):
                use[k, r] = True
                count += 1
    # one array [G | lo | hi | scale]: each array a compiled call returns costs a boxing
    out = np.zeros((count, width + 3))
    row = 0
    for k in range(n_steps):
        for r in range(n_two):
            if not use[k, r]:
                continue
            i = src[r]
            off = 0.0
            for j in range(dim):
                a = C[i, j]
                if a != 0.0:
                    off += a * c[k, j]
                    for col in range(width):
                        out[row, col] += a * M[k, j, col]
            norm = 0.0
            for col in range(width):
                norm += out[row, col] * out[row, col]
            norm = math.sqrt(norm)
            if norm == 0.0:
                norm = 1.0
            for col in range(width):
                out[row, col] /= norm
            out[row, width] = (low[r] - off) / norm
            out[row, width + 1] = (up[r] - off) / norm
            out[row, width + 2] = norm
            row += 1
    return out


# empty, so nothing can change them; writable like the enclosures of _enclosures() and read-
# only like the boxes' bounds, so that the kernels see one array type per argument
_NO_ENCLOSURE = np.zeros((0, 0))
_NO_BOX = np.zeros(0)
_NO_BOX.setflags(write=False)


def reach_arguments(bounds, W):
    """``(u, l, box, W)`` for :func:`_binding_mask` from a box ``(u, l, symmetric)`` or
    None, and an enclosure (n_steps, dim) or None."""
    if bounds is None:
        u = lo = _NO_BOX
        box = 0
    else:
        u, lo, symmetric = bounds
        box = 1 if symmetric else 2
    return u, lo, box, _NO_ENCLOSURE if W is None else W


def binding_mask(C, d, u, lo, box: int, W):
    """The pruning rule of :func:`_binding` in numpy products: row i of ``C y <= d`` can
    bind only where its support over the box, ``Σ_j |C_ij| u_j`` (``box`` 1, symmetric) or
    ``Σ_j max(C_ij u_j, C_ij l_j)`` (2; a zero coefficient counts 0), and over step k's
    enclosure, ``Σ_j W_kj |C_ij|``, exceed ``d_i`` (less 1e-12 relative); ``box`` 0: no
    box. The readable twin of the compiled :func:`_binding_mask` (the tests compare them)."""
    C, d = np.asarray(C, dtype=float), np.asarray(d, dtype=float)
    with np.errstate(invalid="ignore"):  # inf − inf: a row without a finite bound
        slack = d - 1e-12 * np.maximum(1.0, np.abs(d))
        if box == 0:
            by_box = np.ones(C.shape[0], dtype=bool)
        elif box == 1:
            by_box = np.abs(C) @ u > slack
        else:
            support = np.where(C != 0.0, np.maximum(C * u, C * lo), 0.0)
            by_box = support.sum(axis=1) > slack
        keep = by_box[None, :]
        if W.shape[0]:
            keep = keep & (W @ np.abs(C).T > slack[None, :])
    return keep, int(keep.sum())


@njit(cache=True)
def _binding_mask(C, d, u, lo, box, W):
    """The mask of :func:`_binding`, (n_steps or 1, rows), and how many it marks.
    ``box``: 0 none, 1 symmetric (finite, l = −u), 2 any (a 0·inf product counts 0)."""
    m, n = C.shape
    steps = W.shape[0]
    keep = np.ones((max(steps, 1), m), dtype=np.bool_)
    count = 0
    for i in range(m):
        # NaN for d = +inf: such a row binds nowhere (it has no finite bound)
        slack = d[i] - 1e-12 * max(1.0, abs(d[i]))
        by_box = True
        if box:
            reach = 0.0
            for j in range(n):
                a = C[i, j]
                if box == 1:
                    reach += abs(a) * u[j]
                elif a != 0.0:
                    reach += max(a * u[j], a * lo[j])
            by_box = reach > slack
        if steps == 0:
            keep[0, i] = by_box
            count += by_box
            continue
        for k in range(steps):
            reach = 0.0
            for j in range(n):
                reach += W[k, j] * abs(C[i, j])
            keep[k, i] = by_box and reach > slack
            count += keep[k, i]
    return keep, count


def moved_bounds(K, x0, u, lo, hi) -> np.ndarray:
    """``[lo − K z; hi − K z]`` with ``z = [x0; u]``: the numpy twin of the compiled
    :func:`_moved_bounds` (a box's bounds moved by its rows' affine part)."""
    off = np.asarray(K, dtype=float) @ np.concatenate((x0, u))
    return np.stack((lo - off, hi - off))


def linear_term(F_x, F_t, x0, targets) -> np.ndarray:
    """``f = F_x x0 − F_t x_t`` of the integral cost: the numpy twin of the compiled
    :func:`_linear_term`."""
    return F_x @ x0 - F_t @ targets


@njit(cache=True)
def _moved_bounds(K, x0, u, lo, hi):
    """``[lo − K z; hi − K z]`` (2, m) with ``z = [x0; u]``: :meth:`CondensedQp.box_rows`'s
    bounds in one compiled call."""
    n = x0.shape[0]
    out = np.empty((2, lo.shape[0]))
    for i in range(lo.shape[0]):
        off = 0.0
        for j in range(n):
            off += K[i, j] * x0[j]
        for j in range(u.shape[0]):
            off += K[i, n + j] * u[j]
        out[0, i] = lo[i] - off
        out[1, i] = hi[i] - off
    return out


@njit(cache=True)
def _linear_term(F_x, F_t, x0, targets):
    """``f = F_x x0 − F_t x_t`` of :meth:`CondensedQp.integral_cost` in one compiled call
    (two BLAS products and a difference cost more at these sizes, once a tick)."""
    f = np.empty(F_x.shape[0])
    for a in range(F_x.shape[0]):
        s = 0.0
        for j in range(F_x.shape[1]):
            s += F_x[a, j] * x0[j]
        for b in range(F_t.shape[1]):
            s -= F_t[a, b] * targets[b]
        f[a] = s
    return f


def _split(out: np.ndarray, contiguous: bool = True):
    """``(G, lo, hi, scale)`` of a :func:`_mapped_rows` array; ``G`` a view of it unless
    ``contiguous`` (stacking copies it anyway)."""
    w = out.shape[1] - 3
    G = np.ascontiguousarray(out[:, :w]) if contiguous else out[:, :w]
    return G, out[:, w], out[:, w + 1], out[:, w + 2]


@njit(cache=True)
def _binding_rows(C, d, pairs, M, c, u, lo, box, W):
    """:func:`_mapped_rows` of the rows :func:`_binding_mask` keeps, in one call."""
    keep, _ = _binding_mask(C, d, u, lo, box, W)
    return _mapped_rows(C, d, pairs, M, c, keep)


def binding_rows(C, d, pairs: int, M, c, u, lo, box: int, W) -> np.ndarray:
    """:func:`mapped_rows` of the rows :func:`binding_mask` keeps: the readable twin of the
    compiled :func:`_binding_rows`."""
    return mapped_rows(C, d, pairs, M, c, binding_mask(C, d, u, lo, box, W)[0])
