"""Shared machinery of the condensed MPCs: weights, boxes, warm start, solve, checks."""

from __future__ import annotations

from functools import cache

import numpy as np
from numba import njit

from ..arrays import all_finite
from .condensed import Channel, CondensedQp, _binding_mask, reach_arguments
from .config import MpcConfig
from .constraints import ConstraintSet, Polyhedron
from .qp import make_backend

__all__ = ["CondensedMpc", "SolveOutcome"]


class SolveOutcome:
    __slots__ = ("U", "status", "solve_time", "max_violation", "solver")

    def __init__(self, U, status, solve_time, max_violation, solver):
        self.U, self.status = U, status
        self.solve_time, self.max_violation = solve_time, max_violation
        self.solver = solver


class CondensedMpc:
    """Base of :class:`AccelerationMPC`, :class:`VelocityMPC` and :class:`PositionMPC`.

    Subclasses give the state/input sizes, the channels (which variable a constraint set
    names), the box constraints from the configuration and the per-solve dynamics.
    """

    nx: int
    nu: int
    channels: dict[str, Channel]

    def __init__(self, config: MpcConfig):
        if not isinstance(config, MpcConfig):
            raise TypeError(f"config must be an MpcConfig, got {type(config).__name__}")
        self.config = config
        h = config.horizon_steps
        self._qp = CondensedQp(self.nx, self.nu, config.step_durations, self.channels)
        self._backend = make_backend(h * self.nu, config.solver)
        fb = config.solver.fallback_settings
        self._fallback = make_backend(h * self.nu, fb) if fb is not None else None
        self._U_prev: np.ndarray | None = None
        self._weights = None
        self._shift_cache: dict = {}
        self._box_bounds: dict | None = None
        self._dims: dict | None = None  # each constrained variable's dimension

    # ------------------------------------------------------------- overridable pieces
    def _weight_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Diagonals of the stage weight P_k (nx), the terminal P_T (nx) and R_k (nu)."""
        w = self.config.weights
        stage = np.concatenate((w.pose, w.twist))
        terminal = np.concatenate((w.terminal_pose, w.terminal_twist))
        return stage, terminal, w.input

    def _substep(self, k: int, s: float) -> tuple[np.ndarray, np.ndarray]:
        """``(A_k(s), B_k(s))``: the model over the first ``s`` seconds of interval k,
        ``x(t_k + s) = A_k(s) x_k + B_k(s) u_k`` (for the integral stage cost)."""
        raise NotImplementedError(
            f"{type(self).__name__} has no sub-step model: use MpcWeights(stage_cost='knots')"
        )

    def _stage_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """Diagonals ``(P̄, R̄)`` of (4.29): the stage weights at steps 1..h−1, P_T at step h."""
        stage, terminal, r = self._weight_vectors()
        h = self.config.horizon_steps
        return np.concatenate([np.tile(stage, h - 1), terminal]), np.tile(r, h)

    def _cost(self, x0, X_target) -> tuple[np.ndarray, np.ndarray]:
        """``H, f`` of the QP for the configuration's ``weights.stage_cost`` (dynamics set)."""
        knots = self.config.weights.stage_cost == "knots"
        if self._weights is None:  # the configuration is immutable: build the weights once
            self._weights = self._stage_weights() if knots else self._weight_vectors()
        if knots:
            return self._qp.cost(x0, X_target, *self._weights)
        return self._qp.integral_cost(x0, X_target, *self._weights, self._substep)

    def _box_sets(self) -> ConstraintSet:
        return ConstraintSet()

    def _implied_box_steps(self, name: str, first: bool):
        """Which steps of the configuration's box on ``name`` its other boxes imply (a bool
        per step), or None: those rows can never bind and stay out of the QP. None here."""
        return None

    def _enclosures(self, x0, u_prev=None, first_rate_dt=None) -> dict[str, np.ndarray]:
        """``{variable: W}`` with ``W`` (n_steps, dim): half-widths about 0 that every
        solution the QP accepts keeps the variable within, step by step, because of the
        configuration's boxes (e.g. the pose, integrated from a bounded twist). Rows of a
        constraint set that hold on the whole enclosure are dropped (:func:`_binding`).
        None here; subclasses that know their dynamics say more."""
        return {}

    def _validate(self, constraints) -> None:
        """Each constrained variable exists in this MPC and has the right dimension."""
        if not isinstance(constraints, ConstraintSet):
            raise TypeError(
                f"constraints must be a ConstraintSet, got {type(constraints).__name__}"
            )
        dims = self._dims
        if dims is None:  # each variable's dimension, once
            dims = self._dims = {
                name: len(range(self.nx)[ch.rows]) if ch.kind == "state" else self.nu
                for name, ch in self.channels.items()
            }
        for name, sets in constraints.items():
            dim = dims.get(name)
            if dim is None:
                raise ValueError(
                    f"this MPC has no variable {name!r}; it constrains {sorted(self.channels)}"
                )
            for P in sets if isinstance(sets, tuple) else (sets,):
                if P.C.shape[1] != dim:
                    raise ValueError(f"constraint on {name!r} must be {dim}-D, got {P.dim}-D")

    # ------------------------------------------------------------- warm start
    def reset(self) -> None:
        """Forget the previous solution (the next solve starts cold)."""
        self._U_prev = None

    def _warm_start(self, elapsed: float | None) -> np.ndarray | None:
        """The previous input sequence shifted by ``elapsed`` seconds (default one step)."""
        if self._U_prev is None:
            return None
        h, nu = self.config.horizon_steps, self.nu
        U = self._U_prev.reshape(h, nu)
        if h == 1:
            return U.reshape(-1).copy()
        dt = self.config.step_durations[0] if elapsed is None else max(float(elapsed), 0.0)
        lerp = self._shift_cache.get(dt)
        if lerp is None:  # knot k of the new plan sits between knots i and i+1 of the old
            knots = self.config.knot_times[:-1]
            t = np.clip(knots + dt, knots[0], knots[-1])
            i = np.minimum(np.searchsorted(knots, t, side="right") - 1, h - 2)
            w = (t - knots[i]) / (knots[i + 1] - knots[i])
            # as one (h × h) matrix: the shifted sequence is one product
            lerp = np.zeros((h, h))
            lerp[np.arange(h), i] = 1.0 - w
            lerp[np.arange(h), i + 1] += w
            if len(self._shift_cache) > 16:
                self._shift_cache.clear()
            self._shift_cache[dt] = lerp
        return (lerp @ U).reshape(-1)

    # ------------------------------------------------------------- the solve
    def _solve_qp(
        self,
        A,
        B,
        x0,
        X_target,
        constraints,
        u_prev,
        elapsed,
        first_rate_dt=None,
        validated: bool = False,
    ) -> SolveOutcome:
        """``first_rate_dt``: the duration of the first rate step (u_0 − u_prev)/dt; ``None``
        for the first interval's duration. ``validated``: the caller already checked
        ``constraints`` (or derived them from a checked set)."""
        qp = self._qp
        qp.set_dynamics(A, B)
        H, f = self._cost(x0, X_target)
        # the configuration's boxes first, as they are (their rows are cached), then the
        # constraint set's polyhedra: the rows of both are stacked, i.e. intersected
        boxes = self._box_sets()
        blocks = [qp.box_rows(boxes, x0, u_prev, first_rate_dt, self._implied_box_steps)]
        if constraints is not None:
            if not validated:
                self._validate(constraints)
            if self._box_bounds is None:  # the configuration's boxes never change
                self._box_bounds = {n: _box_bounds(P) for n, P in boxes.items()}
            enclosures = self._enclosures(x0, u_prev, first_rate_dt)
            for name, sets in constraints.items():
                bounds = self._box_bounds.get(name)
                if isinstance(sets, tuple):  # one per step (a relaxed twist set)
                    sets = _prune(sets, bounds)
                    blocks.append(qp.rows(name, sets, x0, u_prev, first_rate_dt))
                    continue
                # rows that cannot bind stay out of the QP (:func:`_binding`)
                blocks.append(
                    qp.binding_rows(
                        name, sets, x0, u_prev, first_rate_dt, bounds, enclosures.get(name)
                    )
                )
        G, lo, hi, scale = qp.stack(blocks)
        # a backend that warm-starts from its own state (DAQP's working set) only needs to
        # know that there was a previous solution: the shift is for those that use values
        guess = self._U_prev
        if getattr(self._backend, "uses_guess_values", True):
            guess = self._warm_start(elapsed)
        settings = self.config.solver
        revisions = (qp.hessian_revision, qp.rows_revision)
        out = self._checked(self._backend, settings, H, f, G, lo, hi, guess, scale, revisions)
        if out.status != "ok" and self._fallback is not None:
            if getattr(self._fallback, "uses_guess_values", True):
                guess = self._warm_start(elapsed)
            second = self._checked(
                self._fallback, settings.fallback_settings, H, f, G, lo, hi, guess, scale,
                revisions,
            )  # fmt: skip
            second.solve_time += out.solve_time
            if second.status == "ok" or out.U is None:
                out = second
        if out.status == "ok":
            self._U_prev = out.U.copy()
        return out

    def _checked(
        self, backend, settings, H, f, G, lo, hi, guess, scale, revisions
    ) -> SolveOutcome:
        """Solve (tightened by the solver's margin) and verify against the true
        constraints: a solution outside them is a failure. The excess is measured in the
        constraint's own units, relative to max(1, |bound|)."""
        name = settings.solver
        margin = settings.margin
        lo_true, hi_true = lo, hi
        if margin:
            lo, hi = _tightened(lo, hi, margin)
        h_rev, g_rev = revisions  # which H and G these are (qp.DaqpQp)
        result = backend.solve(H, f, G, lo, hi, guess, hessian_revision=h_rev, rows_revision=g_rev)
        if not result.success:
            return SolveOutcome(None, result.status, result.solve_time, np.inf, name)
        U = result.x
        if not all_finite(U):
            return SolveOutcome(None, "non_finite_solution", result.solve_time, np.inf, name)
        violation = _violation(G, U, lo_true, hi_true, scale) if G.shape[0] else 0.0
        if violation > self.config.solver.feasibility_tol:
            return SolveOutcome(None, "constraint_violation", result.solve_time, violation, name)
        return SolveOutcome(U, "ok", result.solve_time, violation, name)


def tightened(lo, hi, margin):
    """``lo + margin``, ``hi − margin``, a pair closer than twice the margin pinned to its
    middle: the numpy twin of the compiled :func:`_tightened` (the solver's margin, for
    first-order solvers that stop within ~eps of their constraints)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    lo_t, hi_t = lo + margin, hi - margin
    crossed = lo_t > hi_t
    with np.errstate(invalid="ignore"):  # −inf + inf where a row is open: never crossed
        mid = 0.5 * (lo + hi)
    return np.where(crossed, mid, lo_t), np.where(crossed, mid, hi_t)


def constraint_violation(G, U, lo, hi, scale) -> float:
    """The largest excess of ``lo <= G U <= hi`` in each constraint's own units (``scale``:
    the norms of the unit rows), relative to max(1, |bound|); −inf for no rows or infinite
    bounds. The numpy twin of the compiled :func:`_violation`."""
    lo, hi, scale = (np.asarray(a, dtype=float) for a in (lo, hi, scale))
    gu = np.asarray(G, dtype=float) @ np.asarray(U, dtype=float)
    with np.errstate(invalid="ignore"):  # 0 · inf of a zero-norm row: not an excess
        above = (gu - hi) * scale / np.maximum(1.0, np.minimum(np.abs(hi * scale), 1e300))
        below = (lo - gu) * scale / np.maximum(1.0, np.minimum(np.abs(lo * scale), 1e300))
    both = np.concatenate((above, below))
    both = both[~np.isnan(both)]
    return float(both.max()) if both.size else -np.inf


@njit(cache=True)
def _tightened(lo, hi, margin):
    """``lo + margin``, ``hi − margin``; a pair closer than twice the margin (an
    equality) is pinned to its middle instead."""
    lo_t = lo + margin
    hi_t = hi - margin
    for i in range(lo.shape[0]):
        if lo_t[i] > hi_t[i]:
            lo_t[i] = hi_t[i] = 0.5 * (lo[i] + hi[i])
    return lo_t, hi_t


@njit(cache=True)
def _violation(G, U, lo, hi, scale):
    """The largest excess of ``lo <= G U <= hi`` in each constraint's own units (the rows
    are unit-norm, ``scale`` their norms), relative to max(1, |bound|): an infinite bound
    gives −inf, never NaN. Negative when every row holds strictly."""
    worst = -np.inf
    for i in range(G.shape[0]):
        gu = 0.0
        for j in range(G.shape[1]):
            gu += G[i, j] * U[j]
        s = scale[i]
        above = (gu - hi[i]) * s / max(1.0, min(abs(hi[i] * s), 1e300))
        below = (lo[i] - gu) * s / max(1.0, min(abs(lo[i] * s), 1e300))
        worst = max(worst, above, below)
    return worst


def _box_bounds(box) -> tuple[np.ndarray, np.ndarray, bool] | None:
    """``(upper, lower, symmetric)`` of a box ``[I; −I] y <= [u; −l]`` (``Polyhedron.box``),
    else None; ``symmetric``: finite with l = −u."""
    if not isinstance(box, Polyhedron):
        return None
    n = box.dim
    if box.num_facets != 2 * n or not np.array_equal(box.C, _box_rows(n)):
        return None
    u, lo = box.d[:n], -box.d[n:]
    lo.setflags(write=False)  # like u (a view of the box): one compiled signature for both
    return u, lo, bool(np.isfinite(u).all() and np.array_equal(u, -lo))


def _prune(sets, bounds: tuple[np.ndarray, np.ndarray, bool] | None):
    """``sets`` without the rows that the configuration's box ``bounds = (u, l, _)`` on the
    same variable already implies: a row c·y <= d holds on all of {l <= y <= u} when
    Σ_j max(c_j u_j, c_j l_j) <= d. The box is always in the QP, so the feasible set is
    unchanged; capacity polytopes larger than the Cartesian limits (the jerk set, most of
    the acceleration set) lose most of their rows. ``None`` when every row goes."""
    if bounds is None or sets is None:
        return sets
    if isinstance(sets, tuple):  # per step: keep the tuple's length
        return tuple(_prune(P, bounds) or _one_row(P) for P in sets)
    keep = _binding(sets, bounds, None)
    if keep is None:
        return sets
    if keep is False:
        return None
    return sets.select(keep)


def _binding(P: Polyhedron, bounds, W: np.ndarray | None):
    """Which rows of ``P`` can bind: ``None`` for all of them, ``False`` for none, else a
    mask, (rows,) or (n_steps, rows). A row c·y <= d cannot bind when it holds on all of

    - the configuration's box on the same variable, ``bounds = (u, l, symmetric)``
      (always in the QP; :func:`_prune`): Σ_j max(c_j u_j, c_j l_j) <= d, or
    - at step k, the box ``|y| <= W[k]`` that the variable cannot leave
      (:meth:`CondensedMpc._enclosures`), |c|·W[k] <= d.

    The feasible set is unchanged; capacity polytopes larger than the Cartesian limits
    and sets far out of reach cost the QP no rows."""
    if P.num_facets == 0:
        return None
    keep, count = _binding_mask(P.C, P.d, *reach_arguments(bounds, W))
    if count == 0:
        return False
    if count == keep.size:
        return None
    return keep[0] if W is None else keep


def _one_row(P: Polyhedron) -> Polyhedron:
    """A step whose whole set the box implies keeps its first row (redundant, harmless)."""
    return Polyhedron._of_valid(P.C[:1], P.d[:1])


@cache
def _box_rows(n: int) -> np.ndarray:
    eye = np.eye(n)
    rows = np.vstack((eye, -eye))
    rows.setflags(write=False)
    return rows


def symmetric_box(bound: np.ndarray | None) -> Polyhedron | None:
    return None if bound is None else Polyhedron.symmetric_box(bound)


def finite_vector(name: str, value, n: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a {n}-vector, got shape {arr.shape}")
    if not all_finite(arr):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr
