"""Dense QP backends shared by the MPC, TSID and IK solvers (temporary re-export)."""

from .mpc.config import SolverSettings
from .mpc.qp import QpResult, make_backend

__all__ = ["QpResult", "SolverSettings", "make_backend"]
