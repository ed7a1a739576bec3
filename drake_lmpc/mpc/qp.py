"""The shared QP backends (:mod:`drake_lmpc.qp`), as the MPC uses them."""

from ..qp import QpResult, SolverSettings, make_backend, solve_checked

__all__ = ["QpResult", "SolverSettings", "make_backend", "solve_checked"]
