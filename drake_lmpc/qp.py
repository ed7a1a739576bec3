"""Dense QP backends shared by the MPC, the TSID and the IK:
``min ½ uᵀHu + fᵀu  s.t.  lo <= G u <= hi``.

``DrakeQp`` is the default: one ``MathematicalProgram`` built once, its cost and linear
constraint updated in place every solve (``UpdateCoefficients``), solved by a Drake solver
(OSQP by default). ``DaqpQp`` hands the same matrices to DAQP, a dual active-set solver of
the qpOASES family, warm-started from the previous active set. ``OsqpPersistentQp`` keeps
one ``osqp`` workspace over the matrices' nonzero pattern and only refreshes its numbers
while that pattern holds. :func:`solve_checked` tries a backend and its fallback and keeps
only a solution that satisfies the constraints.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from scipy.linalg import blas, lapack

from .arrays import all_finite, equal
from .checks import check_fields
from .linalg import cholesky, gram, lower_inverse, spd_inverse

SOLVERS = ("osqp", "daqp", "osqp-persistent", "clarabel", "scs")


@dataclass(frozen=True)
class SolverSettings:
    """QP solver selection, OSQP's tolerances and limits, and a fallback solver.

    ``solver``: ``"osqp"`` (Drake ``MathematicalProgram`` + ``OsqpSolver``, default),
    ``"daqp"`` (dense dual active-set, the qpOASES family; the fastest here),
    ``"osqp-persistent"`` (one ``osqp`` workspace updated in place, warm-started in primal
    and dual), or another Drake solver (``"clarabel"``, ``"scs"``).

    ``fallback``: solver tried on the same QP when the first one fails or returns a
    solution outside its constraints (``None``: no second try). ADMM (OSQP) converges
    slowly on the degenerate vertex solutions that polytope constraints produce; the
    interior-point Clarabel (also through ``MathematicalProgram``) does not.
    """

    solver: str = "osqp"
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    # ADMM converges slowly on the degenerate vertices of polytope constraints: at 2,000
    # iterations 3 of the 150 h = 5 polytope QPs of benchmarks/mpc_solve.py were left
    # unsolved, at 10,000 none (tests/test_benchmarks.py replays them)
    max_iter: int = 10_000
    time_limit: float = 0.0  # seconds; 0 means no limit
    # Drake's bundled OSQP prints "Polishing not needed" whenever no constraint is active,
    # whatever its verbosity; solutions are verified against their constraints instead.
    polishing: bool = False
    # A returned solution whose constraint excess exceeds this (relative to max(1, |bound|))
    # is treated as a failure: the caller then keeps its last valid plan.
    feasibility_tol: float = 1e-6
    fallback: str | None = "clarabel"
    # First-order solvers (OSQP, SCS) stop within ~eps of the constraints, on either side;
    # they solve a problem tightened by this margin (in unit-row units, i.e. a distance
    # in the space of the inputs) so their answers land inside the true constraints.
    # None: 10·max(eps_abs, eps_rel) for them and 0 for the exact solvers.
    constraint_margin: float | None = None

    def __post_init__(self):
        check_fields(self, "solver.")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if self.fallback is not None and self.fallback not in SOLVERS:
            raise ValueError(
                f"solver.fallback must be None or one of {SOLVERS}, got {self.fallback!r}"
            )
        for name in ("eps_abs", "eps_rel", "feasibility_tol"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"solver.{name} must be finite and > 0, got {v}")
        if not (isinstance(self.max_iter, int) and self.max_iter >= 1):
            raise ValueError(f"solver.max_iter must be an integer >= 1, got {self.max_iter}")
        if not (math.isfinite(self.time_limit) and self.time_limit >= 0):
            raise ValueError(f"solver.time_limit must be finite and >= 0, got {self.time_limit}")
        m = self.constraint_margin
        if m is not None and not (isinstance(m, (int, float)) and math.isfinite(m) and m >= 0):
            raise ValueError(f"solver.constraint_margin must be None or finite >= 0, got {m!r}")

    @property
    def margin(self) -> float:
        if self.constraint_margin is not None:
            return self.constraint_margin
        if self.solver in ("osqp", "osqp-persistent", "scs"):
            return 10.0 * max(self.eps_abs, self.eps_rel)
        return 0.0

    @property
    def fallback_settings(self) -> SolverSettings | None:
        if self.fallback is None or self.fallback == self.solver:
            return None
        return replace(self, solver=self.fallback, fallback=None)


__all__ = ["QpResult", "SOLVERS", "SolverSettings", "make_backend", "solve_checked"]

# Bounds past this magnitude are "no bound" for the solvers that do not take inf.
_INF = 1e20


@dataclass
class QpResult:
    x: np.ndarray | None
    success: bool
    status: str
    solve_time: float


class DrakeQp:
    """A persistent ``MathematicalProgram`` over ``n`` variables, solved with a Drake solver."""

    def __init__(self, n: int, settings: SolverSettings):
        from pydrake.solvers import (
            ClarabelSolver,
            MathematicalProgram,
            OsqpSolver,
            ScsSolver,
            SolverOptions,
        )

        solver_cls = {"osqp": OsqpSolver, "clarabel": ClarabelSolver, "scs": ScsSolver}[
            settings.solver
        ]
        self._solver = solver_cls()
        if not self._solver.available() or not self._solver.enabled():
            raise RuntimeError(f"Drake's {settings.solver} solver is not available")
        self.prog = MathematicalProgram()
        self.u = self.prog.NewContinuousVariables(n, "u")
        self._cost = self.prog.AddQuadraticCost(np.eye(n), np.zeros(n), self.u, is_convex=True)
        self._constraint = None
        self._options = SolverOptions()
        sid = solver_cls.id()
        if settings.solver == "osqp":
            self._options.SetOption(sid, "eps_abs", settings.eps_abs)
            self._options.SetOption(sid, "eps_rel", settings.eps_rel)
            self._options.SetOption(sid, "max_iter", settings.max_iter)
            self._options.SetOption(sid, "polishing", int(settings.polishing))
            self._options.SetOption(sid, "verbose", 0)
            if settings.time_limit > 0:
                self._options.SetOption(sid, "time_limit", settings.time_limit)
        self._n = n

    def solve(self, H, f, G, lo, hi, guess=None, *, hessian_revision=None, rows_revision=None):
        """Solve; the revisions (see :class:`DaqpQp`) are not needed: the program takes the
        matrices every solve."""
        from pydrake.solvers import SolutionResult

        t0 = time.perf_counter()
        self._cost.evaluator().UpdateCoefficients(H, f, 0.0, True)
        if self._constraint is None:
            self._constraint = self.prog.AddLinearConstraint(G, lo, hi, self.u)
        else:
            self._constraint.evaluator().UpdateCoefficients(G, lo, hi)
        result = self._solver.Solve(self.prog, guess, self._options)
        dt = time.perf_counter() - t0
        status = result.get_solution_result()
        if not result.is_success():
            name = {
                SolutionResult.kInfeasibleConstraints: "infeasible",
                SolutionResult.kIterationLimit: "iteration_limit",
                SolutionResult.kDualInfeasible: "dual_infeasible",
            }.get(status, str(status).split(".")[-1])
            return QpResult(None, False, name, dt)
        # the program holds only u, in order: the raw decision vector is u (and far cheaper
        # to read than GetSolution on a variable array)
        return QpResult(np.array(result.get_x_val()), True, "ok", dt)


class DaqpQp:
    """DAQP on the dense matrices, warm-started from the previous active set.

    With a ``daqp`` that has ``daqp.Model``, one DAQP workspace is kept: while H and G are
    unchanged (the MPC's cost and its cached box rows) a solve only sends the new f and
    bounds, so DAQP neither refactorises H nor rebuilds its constraint transform (a
    solve of the h = 5 MPC drops from ~50 µs to ~8 µs), and it starts from the previous
    working set. New matrix values of the same shape are sent in place; a new shape sets
    the workspace up again. With an older ``daqp``, every solve sets DAQP up from the
    matrices and the last multipliers seed its working set (``dual_start``).
    Rows keep their meaning from tick to tick, so the active set moves little and DAQP
    needs a few iterations instead of one per active constraint. A failed warm solve is
    retried cold; ``guess=None`` (e.g. after ``reset()``) solves cold.

    The caller says what stays the same between solves: ``hessian_revision`` and
    ``rows_revision`` are numbers that change exactly when H (resp. G) changes (None: not
    known, compared by value). A matrix given with a revision must not be changed in place
    while that revision lasts. An H with a revision (the MPC's constant condensed cost) is
    solved in its Cholesky coordinates, factored once per revision: with H = L Lᵀ and
    u = L⁻ᵀ w the problem is min ½‖w‖² + (L⁻¹f)ᵀw s.t. lo <= (G L⁻ᵀ) w <= hi, DAQP's own
    least-distance form. DAQP transforms new rows with
    its H factor by plain loops; G L⁻ᵀ is one BLAS product, so changing rows every tick
    (the analyzer's sets) cost about a third less per solve. The returned u = L⁻ᵀ w.
    That holds for a *standing* H, one whose revision the last solve had too. A large H
    new at this solve (the ch. 3 MPC's, whose dlog changes at every re-plan) is put in the
    same coordinates at every solve by LAPACK and BLAS (``potrf``, then one ``trsm`` for
    G L⁻ᵀ): DAQP's own factorisation and transform of the same QP took about twice as
    long (``benchmarks/mpc_solve.py --mpc velocity`` prints the QP's time). A small new H
    (up to :attr:`VERIFY_NEW_H_UP_TO` variables) is sent as it is: DAQP refactors it,
    and leading rows of G that are rows of the identity go to DAQP as simple bounds on
    the variables, which it handles without transforming them.

    A warm solve first tries the last working set (the rows DAQP's multipliers marked
    active): the minimiser with those rows at their bounds, if it meets every KKT
    condition of the new QP (all rows within their bounds, every multiplier of its
    side's sign), is the solution, and DAQP is not called (:func:`_verified_optimum`). Re-
    planned every tick, the active set rarely changes, so most ticks need no DAQP call
    (``benchmarks/closed_loop.py`` prints how many did), and a verification costs a
    fraction of a call into daqp's binding. With an H new at this solve the check factors
    H itself: done for a small QP (up to :attr:`VERIFY_NEW_H_UP_TO` variables: the
    TSID's 7 torques), not for a large one, where it costs as much as DAQP's solve.
    """

    #: the largest QP whose warm solve is first verified with an H new at that solve
    VERIFY_NEW_H_UP_TO = 16

    #: warm starts use the last working set (or multipliers), not the guess's values:
    #: a guess only says that there was a previous solve
    uses_guess_values = False

    _EXIT = {
        1: "ok",
        2: "ok",
        -1: "infeasible",
        -2: "cycling",
        -3: "unbounded",
        -4: "iteration_limit",
        -5: "nonconvex",
        -6: "initial_infeasible",
    }

    def __init__(self, n: int, settings: SolverSettings):
        import daqp

        self._settings = settings
        self._lam: np.ndarray | None = None
        self._dual_start = True  # False once this daqp turns out not to take dual_start
        self._persistent = hasattr(daqp, "Model")
        self._model = None
        self._H = self._G = None
        self._H_rev = self._G_rev = None  # the revisions of the H and G the workspace holds
        self._Ri = None  # L⁻ᵀ while the workspace is in H's Cholesky coordinates
        self._simple = 0  # leading identity rows of G sent as simple bounds (plain workspace)
        self._seen_rev = None  # the H revision of the last solve
        self._W = None  # the rows active at the last solve (+1 upper, −1 lower bound)
        self._factored = False  # the workspace holds a new H's LAPACK coordinates

    # ---- one workspace (daqp.Model)
    def _setup(self, H, f, G, hi, lo, H_rev, G_rev, standing: bool):
        import daqp

        if not standing:
            self._Ri = None
        elif self._Ri is None or H_rev != self._H_rev:  # one factor per revision of H
            self._Ri = _cholesky_coordinates(H)
        self._simple = 0
        if self._Ri is not None:  # DAQP gets I, L⁻¹f and G L⁻ᵀ
            Hs, f, Gs = np.eye(H.shape[0]), self._Ri.T @ f, G @ self._Ri
        else:
            self._simple = _leading_identity_rows(G)
            Hs, Gs = _writable(H), _writable(np.ascontiguousarray(G[self._simple :]))
        self._model = daqp.Model()
        sense = np.zeros(G.shape[0], dtype=np.intc)
        flag = self._model.setup(Hs, f, Gs, hi, lo, sense)
        flag = flag[0] if isinstance(flag, tuple) else flag
        self._hold(H, H_rev, G, G_rev)
        return flag >= 0

    def _hold(self, H, H_rev, G, G_rev) -> None:
        """Keep what the workspace now holds: a matrix with a revision as it is (the caller
        keeps it unchanged), one without as a copy to compare the next one with."""
        if H is not None:
            self._H, self._H_rev = (H if H_rev is not None else H.copy()), H_rev
        if G is not None:
            self._G, self._G_rev = (G if G_rev is not None else G.copy()), G_rev

    def _solve_factored(self, H, f, G, hi, lo, warm: bool, G_rev):
        """``(x, exitflag, working set)`` for a large H new at this solve: H = L Lᵀ by
        LAPACK, DAQP sent ½‖w‖² + (L⁻¹f)ᵀw over the rows G L⁻ᵀ (one BLAS solve), u = L⁻ᵀ w.
        DAQP's own factorisation and row transform are plain loops, about twice as slow at
        the ch. 3 MPC's 90 variables; with H = I it does neither."""
        L = _lapack_cholesky(H)
        if L is None:
            self._model = None
            return None, -5, None  # not positive definite: DAQP's "nonconvex"
        A = blas.dtrsm(1.0, L, G.T, side=0, lower=1).T  # (L⁻¹ Gᵀ)ᵀ = G L⁻ᵀ, C-ordered
        fw = blas.dtrsv(L, f, lower=1)
        if warm and self._factored and self._model is not None and self._G.shape == G.shape:
            flag = self._model.update(f=fw, A=A, bupper=hi, blower=lo)
            if flag is not None and flag < 0:
                self._model = None
                return None, flag, None
        else:
            import daqp

            self._model, self._Ri, self._simple = daqp.Model(), None, 0
            sense = np.zeros(G.shape[0], dtype=np.intc)
            flag = self._model.setup(np.eye(H.shape[0]), fw, A, hi, lo, sense)
            if (flag[0] if isinstance(flag, tuple) else flag) < 0:
                self._model = None
                return None, -5, None
        self._factored = True
        self._hold(None, None, G, G_rev)
        w, _, exitflag, info = self._model.solve()
        if exitflag < 0:
            return None, exitflag, None
        x = blas.dtrsv(L, np.asarray(w, dtype=np.float64), lower=1, trans=1)
        return x, exitflag, _working_set(np.asarray(info["lam"], dtype=np.float64))

    def _solve_model(self, H, f, G, hi, lo, warm: bool, H_rev, G_rev, standing: bool):
        """``(x, exitflag, working set)`` from the workspace (the set None on failure);
        ``standing``: H is the last solve's (see the class doc)."""
        if not standing and H.shape[0] > self.VERIFY_NEW_H_UP_TO:
            return self._solve_factored(H, f, G, hi, lo, warm, G_rev)
        if self._factored:
            self._model, self._factored = None, False  # that workspace holds other coordinates
        same_shape = self._model is not None and self._G.shape == G.shape
        # a standing H in Cholesky coordinates, a new one in DAQP's own: a workspace in the
        # other ones, or in the coordinates of another H, needs a fresh setup
        if same_shape and standing != (self._Ri is not None):
            same_shape = False
        if self._Ri is not None and same_shape and H_rev != self._H_rev:
            same_shape = False
        rows_new = same_shape and _changed(G, G_rev, self._G, self._G_rev)
        if rows_new and self._Ri is None and _leading_identity_rows(G) != self._simple:
            same_shape = False  # other simple bounds: another problem shape
        if not (warm and same_shape):
            if not self._setup(H, f, G, hi, lo, H_rev, G_rev, standing):
                self._model = None
                return None, -5, None
        else:
            mats = {}
            if self._Ri is not None:
                f = self._Ri.T @ f
                if rows_new:
                    mats["A"] = G @ self._Ri
            else:
                if _changed(H, H_rev, self._H, self._H_rev):
                    mats["H"] = _writable(H)
                    self._hold(H, H_rev, None, None)
                if rows_new:
                    mats["A"] = _writable(np.ascontiguousarray(G[self._simple :]))
            if rows_new:
                self._hold(None, None, G, G_rev)
            flag = self._model.update(f=f, bupper=hi, blower=lo, **mats)
            if flag is not None and flag < 0:
                self._model = None
                return None, flag, None
        x, _, exitflag, info = self._model.solve()
        if exitflag < 0:
            return x, exitflag, None
        if self._Ri is not None:
            x = self._Ri @ x
        return x, exitflag, _working_set(np.asarray(info["lam"], dtype=np.float64))

    # ---- a fresh setup every solve (older daqp)
    def _solve_once(self, args, m, lam):
        import daqp

        sense = np.zeros(m, dtype=np.intc)
        if lam is not None and self._dual_start:
            try:
                return daqp.solve(*args, sense, dual_start=lam)
            except (TypeError, ValueError, KeyError):
                self._dual_start = False  # an older daqp: solve cold from now on
        return daqp.solve(*args, sense)

    def solve(self, H, f, G, lo, hi, guess=None, *, hessian_revision=None, rows_revision=None):
        """Solve (see the class doc for the revisions); returns a :class:`QpResult`."""
        t0 = time.perf_counter()
        H_rev, G_rev = hessian_revision, rows_revision
        m = G.shape[0]
        H, G, f = _float64(H), _float64(G), _float64(f)
        lo, hi = _clamped(_float64(lo), _float64(hi))  # DAQP takes ±1e20 for "none"
        if self._persistent:
            warm = guess is not None
            W = self._W
            standing = H_rev is not None and H_rev == self._seen_rev
            self._seen_rev = H_rev
            same_h = standing and self._Ri is not None and H_rev == self._H_rev
            if (warm and W is not None and W.shape[0] == m
                    and (same_h or H.shape[0] <= self.VERIFY_NEW_H_UP_TO)):  # fmt: skip
                # the last working set is most often still the optimal one: checked by its
                # KKT conditions in one compiled call, it needs no solver call at all
                Ri = self._Ri if same_h else _NO_FACTOR
                ok, x = _verified_optimum(H, Ri, f, G, lo, hi, W, _VERIFY_TOL)
                if ok:
                    return QpResult(x, True, "ok", time.perf_counter() - t0)
            args = (H, f, G, hi, lo)
            x, exitflag, self._W = self._solve_model(*args, warm, H_rev, G_rev, standing)
            if exitflag < 0 and warm:  # never worse than a cold start
                x, exitflag, self._W = self._solve_model(*args, False, H_rev, G_rev, standing)
        else:
            args = (_writable(H), f, _writable(G), hi, lo)
            lam = self._lam if guess is not None and self._lam is not None else None
            if lam is not None and lam.shape != (m,):
                lam = None
            x, _, exitflag, info = self._solve_once(args, m, lam)
            if exitflag < 0 and lam is not None:
                x, _, exitflag, info = self._solve_once(args, m, None)
            lam = info.get("lam") if isinstance(info, dict) else None
            self._lam = None if lam is None else np.array(lam, dtype=np.float64).reshape(-1)
        dt = time.perf_counter() - t0
        status = self._EXIT.get(int(exitflag), f"exitflag_{exitflag}")
        if status != "ok":
            self._lam = None
            self._W = None
            self._model = None  # the next solve starts from a fresh workspace
            return QpResult(None, False, status, dt)
        return QpResult(np.array(x, dtype=float), True, "ok", dt)


# a verified solution's rows may exceed their bounds by this (relative, per side): far
# inside what solve_checked and CondensedMpc._checked accept
_VERIFY_TOL = 1e-9
_NO_FACTOR = np.zeros((0, 0))


@njit(cache=True)
def _working_set(lam):
    """DAQP's active rows from its multipliers: +1 at the upper bound (λ > 0), −1 at the
    lower one (λ < 0), 0 inactive."""
    W = np.zeros(lam.shape[0], dtype=np.int8)
    for i in range(lam.shape[0]):
        if lam[i] > 0.0:
            W[i] = 1
        elif lam[i] < 0.0:
            W[i] = -1
    return W


@njit(cache=True)
def _leading_identity_rows(G) -> int:
    """How many of G's first rows are the rows of the identity in order (row i = e_i):
    the rows DAQP can take as simple bounds on the variables."""
    m, n = G.shape
    k = 0
    while k < min(m, n):
        for j in range(n):
            if G[k, j] != (1.0 if j == k else 0.0):
                return k
        k += 1
    return k


def leading_identity_rows(G) -> int:
    """The readable twin of the compiled :func:`_leading_identity_rows`."""
    G = np.asarray(G, dtype=float)
    eye, k = np.eye(G.shape[1]), 0
    while k < min(G.shape) and np.array_equal(G[k], eye[k]):
        k += 1
    return k


def working_set(lam) -> np.ndarray:
    """+1 where λ > 0, −1 where λ < 0, else 0 (NaN included), as int8: the readable twin of
    the compiled :func:`_working_set`."""
    return (np.greater(lam, 0.0).astype(np.int8) - np.less(lam, 0.0)).astype(np.int8)


@njit(cache=True)
def _verified_optimum(H, Ri, f, G, lo, hi, W, tol):
    """``(ok, u)``: the minimiser of ½uᵀHu + fᵀu with the rows that ``W`` marks held at
    their bounds, and whether it satisfies every KKT condition of the QP
    ``lo <= G u <= hi``: then it is the QP's solution, found without the solver.

    With ``H = L Lᵀ`` and ``Ri = L⁻ᵀ`` (factored here when ``Ri`` is empty) and the active
    rows ``A`` at bounds ``b``: ``Y = A Ri``, ``(Y Yᵀ) λ = −(b + Y Riᵀ f)``,
    ``u = −Ri (Riᵀ f + Yᵀ λ)``. It holds when every row is within its bounds (relative
    ``tol`` on each side) and every multiplier has its side's sign (a row with
    ``lo = hi`` takes either); a singular ``Y Yᵀ`` (dependent active rows) is not ok."""
    n = f.shape[0]
    m = G.shape[0]
    u = np.zeros(n)
    if Ri.shape[0] != n:
        ok, L = cholesky(H)
        if not ok:
            return False, u
        Ri = lower_inverse(L).T
    y0 = np.zeros(n)  # Riᵀ f (= L⁻¹ f)
    for j in range(n):
        s = 0.0
        for i in range(j + 1):
            s += Ri[i, j] * f[i]
        y0[j] = s
    k = 0
    for i in range(m):
        if W[i] != 0:
            k += 1
    rows = np.empty(k, dtype=np.int64)
    r = 0
    for i in range(m):
        if W[i] != 0:
            rows[r] = i
            r += 1
    Y = np.zeros((k, n))  # A Ri: the active rows in the coordinates w
    for a in range(k):
        g = G[rows[a]]
        for j in range(n):
            s = 0.0
            for i in range(j + 1):
                s += g[i] * Ri[i, j]
            Y[a, j] = s
    lam = np.zeros(k)
    if k:
        rhs = np.empty(k)
        for a in range(k):
            i = rows[a]
            b = hi[i] if W[i] > 0 else lo[i]
            s = 0.0
            for j in range(n):
                s += Y[a, j] * y0[j]
            rhs[a] = -(b + s)
        ok, S_inv = spd_inverse(gram(Y))  # (Y Yᵀ)⁻¹: k is a handful of rows
        if not ok:
            return False, u
        lam = S_inv @ rhs
        scale = 1.0
        for a in range(k):
            scale = max(scale, abs(lam[a]))
        for a in range(k):
            i = rows[a]
            if not lam[a] - lam[a] == 0.0:
                return False, u
            if lo[i] != hi[i] and W[i] * lam[a] < -1e-9 * scale:
                return False, u  # the row would rather leave its bound
    w = np.empty(n)
    for j in range(n):
        s = y0[j]
        for a in range(k):
            s += Y[a, j] * lam[a]
        w[j] = -s
    for i in range(n):
        s = 0.0
        for j in range(i, n):
            s += Ri[i, j] * w[j]
        if not s - s == 0.0:  # NaN or inf (data that is not finite): not a solution
            return False, u
        u[i] = s
    for i in range(m):
        s = 0.0
        for j in range(n):
            s += G[i, j] * u[j]
        if not (s - s == 0.0 and s <= hi[i] + tol * max(1.0, abs(hi[i]))):
            return False, u
        if not s >= lo[i] - tol * max(1.0, abs(lo[i])):  # written so that NaN fails
            return False, u
    return True, u


def verified_optimum(H, f, G, lo, hi, W, tol):
    """``(ok, u)`` of :func:`_verified_optimum` from the KKT system itself: with the rows
    ``A`` that ``W`` marks at their bounds ``b``, ``[H, Aᵀ; A, 0] [u; λ] = [−f; b]``; ok when
    H is positive definite, A has full row rank, every λ has its side's sign (either for
    ``lo = hi``; relative 1e-9) and ``lo <= G u <= hi`` within ``tol·max(1, |bound|)``. The
    readable twin of the compiled kernel (which works in H's Cholesky coordinates, given
    or factored there: a speed device, so not an argument here); ``u`` means nothing when
    not ok."""
    n, active = f.shape[0], np.flatnonzero(W)
    A, b = G[active], np.where(W > 0, hi, lo)[active]
    k = active.size
    if not (np.isfinite(H).all() and np.isfinite(A).all()) or np.linalg.eigvalsh(H)[0] <= 0:
        return False, np.zeros(n)
    if k and np.linalg.matrix_rank(A) < k:
        return False, np.zeros(n)
    K = np.block([[H, A.T], [A, np.zeros((k, k))]])
    with np.errstate(invalid="ignore"):
        sol = np.linalg.solve(K, np.concatenate((-f, b)))
        u, lam = sol[:n], sol[n:]
        scale = max(1.0, float(np.abs(lam).max(initial=0.0)))
        wrong_sign = (W[active] * lam < -1e-9 * scale) & (lo[active] != hi[active])
        Gu = G @ u
        inside = (Gu <= hi + tol * np.maximum(1.0, np.abs(hi))) & (
            Gu >= lo - tol * np.maximum(1.0, np.abs(lo))
        )
    ok = np.isfinite(sol).all() and not wrong_sign.any() and inside.all()
    return bool(ok), u


@njit(cache=True)
def _clamped_rows(lo, hi):
    """``[lo; hi]`` (2, m), each copied within ±_INF (an infinite bound becomes ±1e20):
    one array, so one boxed return."""
    out = np.empty((2, lo.shape[0]))
    out[0] = lo
    out[1] = hi
    for i in range(out.size):  # compared, so that a NaN stays NaN (np.clip's rule)
        v = out.flat[i]
        if v < -_INF:
            out.flat[i] = -_INF
        elif v > _INF:
            out.flat[i] = _INF
    return out


def clamped_rows(lo, hi) -> np.ndarray:
    """``[lo; hi]`` clipped to ±_INF (NaN kept): the readable twin of the compiled
    :func:`_clamped_rows`."""
    return np.clip(np.stack((lo, hi)).astype(float), -_INF, _INF)


def _clamped(lo, hi):
    """Copies of ``lo`` and ``hi`` within ±_INF, as contiguous rows of one array."""
    rows = _clamped_rows(lo, hi)
    return rows[0], rows[1]


def _float64(a) -> np.ndarray:
    """``a`` as a C-contiguous float64 array: ``a`` itself when it is one already (no
    copy of a matrix the workspace may hold by revision)."""
    if isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64)


def _cholesky_coordinates(H: np.ndarray) -> np.ndarray | None:
    """``L⁻ᵀ`` for ``H = L Lᵀ`` (u = L⁻ᵀ w turns ½uᵀHu into ½‖w‖²), or None when H is
    not positive definite (DAQP then sees H itself and reports it)."""
    if H.ndim != 2 or H.shape[0] != H.shape[1] or not np.isfinite(H).all():
        return None
    ok, L = cholesky(H)
    return lower_inverse(L).T if ok else None


def _lapack_cholesky(H: np.ndarray) -> np.ndarray | None:
    """The lower factor L of ``H = L Lᵀ`` (Fortran-ordered, LAPACK's ``potrf``), or None
    when H is not finite or not positive definite."""
    if not all_finite(H):
        return None
    L, info = lapack.dpotrf(H.T, lower=1, clean=1)  # H.T: the Fortran view of H, no copy
    return L if info == 0 else None


def _writable(a: np.ndarray) -> np.ndarray:
    """``a``, or a copy of it when it is read-only (the daqp binding takes writable buffers)."""
    return a if a.flags.writeable else a.copy()


def _changed(new: np.ndarray, rev, old: np.ndarray, old_rev) -> bool:
    """Whether a matrix sent to the solver differs from the one it holds: by revision when
    both have one (the caller's word), else by value (compiled: no temporary, stops at the
    first difference)."""
    if rev is not None and old_rev is not None and new.shape == old.shape:
        return rev != old_rev
    return not equal(new, old)


def _pattern_csc(M: np.ndarray, mask: np.ndarray):
    """``M`` as a CSC matrix storing exactly the entries of ``mask`` (zeros included), and
    the ``(rows, cols)`` of those entries in CSC order, to refresh its values in place."""
    import scipy.sparse as sp

    c, r = np.nonzero(mask.T)  # column-major: the CSC order of the stored values
    return sp.csc_matrix((M[r, c], (r, c)), shape=M.shape), (r, c)


class OsqpPersistentQp:
    """One ``osqp`` workspace: numbers refreshed in place while the pattern is unchanged.

    P (upper triangle of H) and A (G) store their structural nonzeros only: the condensed
    matrices are mostly zeros (block-triangular prediction, per-axis decoupling), and every
    stored entry costs in the KKT factorisation. The pattern only grows: a new nonzero
    outside it (or a new shape) sets the workspace up again on the union. Matrix values are
    sent, and the KKT matrix refactorised, only when they changed.
    """

    def __init__(self, n: int, settings: SolverSettings):
        import osqp  # noqa: F401

        self._settings = settings
        self._solver = None
        self._shape = None
        self._p_mask = self._a_mask = None

    def _setup(self, H, f, G, lo, hi):
        import osqp

        s = self._settings
        n = H.shape[0]
        p_mask = np.triu(H != 0.0) | np.eye(n, dtype=bool)
        a_mask = G != 0.0
        if self._p_mask is not None and self._p_mask.shape == p_mask.shape:
            p_mask |= self._p_mask
        if self._a_mask is not None and self._a_mask.shape == a_mask.shape:
            a_mask |= self._a_mask
        self._p_mask, self._a_mask = p_mask, a_mask
        P, self._p_idx = _pattern_csc(H, p_mask)
        A, self._a_idx = _pattern_csc(G, a_mask)
        self._solver = osqp.OSQP()
        self._solver.setup(
            P,
            f,
            A,
            lo,
            hi,
            verbose=False,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            polishing=s.polishing,
            warm_starting=True,
            **({"time_limit": s.time_limit} if s.time_limit > 0 else {}),
        )
        self._shape = G.shape
        self._H, self._G = H.copy(), G.copy()

    def solve(self, H, f, G, lo, hi, guess=None, *, hessian_revision=None, rows_revision=None):
        """Solve; new matrix values are found by comparing them with the held ones (the
        revisions of :class:`DaqpQp` are not used)."""
        t0 = time.perf_counter()
        lo = np.clip(lo, -_INF, _INF)
        hi = np.clip(hi, -_INF, _INF)
        if self._solver is None or G.shape != self._shape:
            self._setup(H, f, G, lo, hi)
        else:
            # new matrix values force a KKT refactorisation: only send them when they changed
            mats = {}
            H_new = not np.array_equal(H, self._H)
            G_new = not np.array_equal(G, self._G)
            if (H_new and np.triu(H)[~self._p_mask].any()) or (G_new and G[~self._a_mask].any()):
                self._setup(H, f, G, lo, hi)  # a nonzero outside the pattern
            else:
                if H_new:
                    pr, pc = self._p_idx
                    mats["Px"] = H[pr, pc]
                    self._H = H.copy()
                if G_new:
                    ar, ac = self._a_idx
                    mats["Ax"] = G[ar, ac]
                    self._G = G.copy()
                self._solver.update(q=f, l=lo, u=hi, **mats)
        if guess is not None:
            self._solver.warm_start(x=guess)
        res = self._solver.solve()
        dt = time.perf_counter() - t0
        if res.info.status_val not in (1, 2):  # solved, solved inaccurate
            return QpResult(None, False, str(res.info.status), dt)
        return QpResult(np.asarray(res.x, dtype=float), True, "ok", dt)


def make_backend(n: int, settings: SolverSettings):
    if settings.solver == "daqp":
        return DaqpQp(n, settings)
    if settings.solver == "osqp-persistent":
        return OsqpPersistentQp(n, settings)
    return DrakeQp(n, settings)


def solve_checked(backends, H, f, G, lo, hi, guess, tol: float):
    """Solve with each backend in turn until one returns a finite solution within
    ``lo − s <= G u <= hi + s``, ``s = tol·max(1, the row's finite |lo|, |hi|)``
    (:func:`within`).

    Returns ``(x or None, status, total solve time)``.
    """
    total, status = 0.0, "infeasible_bounds"
    if not _ordered(lo, hi):
        return None, status, total
    for backend in backends:
        if backend is None:
            continue
        r = backend.solve(H, f, G, lo, hi, guess)
        total += r.solve_time
        status = r.status
        if r.success:
            within = _within(G, r.x, lo, hi, tol)
            if within:
                return r.x, "ok", total
            status = "constraint_violation" if within is not None else "non_finite_solution"
    return None, status, total


@njit(cache=True)
def _ordered(lo, hi) -> bool:
    """Whether lo <= hi entry by entry (a NaN bound is not)."""
    for i in range(lo.shape[0]):
        if not lo[i] <= hi[i]:
            return False
    return True


def ordered(lo, hi) -> bool:
    """Whether ``lo <= hi`` everywhere (NaN is not): the readable twin of the compiled
    :func:`_ordered`."""
    return bool(np.all(np.less_equal(lo, hi)))


@njit(cache=True)
def _within(G, x, lo, hi, tol):
    """Whether ``lo − s <= G x <= hi + s`` row by row, ``s = tol·max(1, the row's finite
    |lo|, |hi|)`` (an infinite side bounds nothing, and scales nothing); None when ``x``
    is not finite."""
    for j in range(x.shape[0]):
        if not math.isfinite(x[j]):
            return None
    for i in range(G.shape[0]):
        gx = 0.0
        for j in range(G.shape[1]):
            gx += G[i, j] * x[j]
        scale = 1.0
        if math.isfinite(lo[i]):
            scale = max(scale, abs(lo[i]))
        if math.isfinite(hi[i]):
            scale = max(scale, abs(hi[i]))
        slack = tol * scale
        if not (gx - hi[i] <= slack and lo[i] - gx <= slack):
            return False
    return True


def within(G, x, lo, hi, tol):
    """``lo − s <= G x <= hi + s`` with ``s = tol·max(1, finite |lo|, |hi|)`` per row, None
    for a non-finite ``x``: the readable twin of the compiled :func:`_within`."""
    if not np.isfinite(x).all():
        return None
    Gx = G @ x
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    size = np.maximum(np.where(np.isfinite(lo), np.abs(lo), 0.0),
                      np.where(np.isfinite(hi), np.abs(hi), 0.0))  # fmt: skip
    slack = tol * np.maximum(1.0, size)
    with np.errstate(invalid="ignore"):  # a NaN bound compares False, as there
        return bool(((Gx - hi <= slack) & (lo - Gx <= slack)).all())
