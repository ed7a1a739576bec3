"""Dense QP backends for the condensed MPC: ``min ½ uᵀHu + fᵀu  s.t.  lo <= G u <= hi``.

``DrakeQp`` is the default: one ``MathematicalProgram`` built once, its cost and linear
constraint updated in place every solve (``UpdateCoefficients``), solved by a Drake solver
(OSQP by default). ``DaqpQp`` hands the same matrices to DAQP, a dual active-set solver of
the qpOASES family, warm-started from the previous active set. ``OsqpPersistentQp`` keeps
one ``osqp`` workspace over the matrices' nonzero pattern and only refreshes its numbers
while that pattern holds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .config import SolverSettings

__all__ = ["QpResult", "make_backend"]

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

    def solve(self, H, f, G, lo, hi, guess=None) -> QpResult:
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
    """DAQP on the dense matrices, warm-started from the previous solve's active set.

    No DAQP model is kept (every solve sets DAQP up again from the dense matrices), but
    the multipliers of the last solution are: when the caller passes a warm start (``guess``)
    and the constraint count is unchanged, they seed DAQP's working set (``dual_start``).
    Rows of the condensed QP keep their meaning from tick to tick, so the active set moves
    little and DAQP needs a few iterations instead of one per active constraint. A failed
    warm-started solve is retried cold; ``guess=None`` (e.g. after ``reset()``) solves cold.
    """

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
        import daqp  # noqa: F401  - fail at construction, not at the first tick

        self._settings = settings
        self._lam: np.ndarray | None = None
        self._dual_start = True  # False once this daqp turns out not to take dual_start

    def _solve(self, args, m, lam):
        import daqp

        sense = np.zeros(m, dtype=np.intc)
        if lam is not None and self._dual_start:
            try:
                return daqp.solve(*args, sense, dual_start=lam)
            except (TypeError, ValueError, KeyError):
                self._dual_start = False  # an older daqp: solve cold from now on
        return daqp.solve(*args, sense)

    def solve(self, H, f, G, lo, hi, guess=None) -> QpResult:
        t0 = time.perf_counter()
        m = G.shape[0]
        args = (
            np.ascontiguousarray(H, dtype=np.float64),
            np.ascontiguousarray(f, dtype=np.float64),
            np.ascontiguousarray(G, dtype=np.float64),
            np.clip(hi, -_INF, _INF).astype(np.float64),
            np.clip(lo, -_INF, _INF).astype(np.float64),
        )
        lam = self._lam if guess is not None and self._lam is not None else None
        if lam is not None and lam.shape != (m,):
            lam = None
        x, _, exitflag, info = self._solve(args, m, lam)
        if exitflag < 0 and lam is not None:  # never worse than a cold start
            x, _, exitflag, info = self._solve(args, m, None)
        dt = time.perf_counter() - t0
        status = self._EXIT.get(int(exitflag), f"exitflag_{exitflag}")
        if status != "ok":
            self._lam = None
            return QpResult(None, False, status, dt)
        lam = info.get("lam") if isinstance(info, dict) else None
        self._lam = None if lam is None else np.array(lam, dtype=np.float64).reshape(-1)
        return QpResult(np.asarray(x, dtype=float), True, "ok", dt)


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

    def solve(self, H, f, G, lo, hi, guess=None) -> QpResult:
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
