"""The workspace analyzer and its constraint sources (thesis §3.4, ch. 5)."""

from .analyzer import WorkspaceAnalyzer
from .base import ConstraintSource, Measurement
from .cartesian_limits import CartesianLimits
from .polytopes import zonotope_generators, zonotope_hrep, zonotope_support, zonotope_vertices
from .safety_box import SafetyBox

__all__ = [
    "CartesianLimits",
    "ConstraintSource",
    "Measurement",
    "SafetyBox",
    "WorkspaceAnalyzer",
    "zonotope_generators",
    "zonotope_hrep",
    "zonotope_support",
    "zonotope_vertices",
]
