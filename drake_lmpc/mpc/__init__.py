"""Linear MPC on SE(3) in the tangent space (ch. 3–5): formulation, horizons, the LeafSystem."""

from ..qp import SolverSettings
from .acceleration import AccelerationMPC
from .config import MpcConfig, MpcWeights
from .constraints import ConstraintSet, Polyhedron
from .horizon import Horizon, PositionHorizon
from .position import PositionMPC
from .system import GOALS, STATUS_FIELDS, TangentSpaceMPC
from .velocity import VelocityMPC

__all__ = [
    "AccelerationMPC",
    "ConstraintSet",
    "GOALS",
    "Horizon",
    "MpcConfig",
    "MpcWeights",
    "Polyhedron",
    "PositionHorizon",
    "PositionMPC",
    "STATUS_FIELDS",
    "SolverSettings",
    "TangentSpaceMPC",
    "VelocityMPC",
]
