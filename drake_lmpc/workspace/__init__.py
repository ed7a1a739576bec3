"""The workspace analyzer and its constraint sources (thesis §3.4, ch. 5)."""

from .analyzer import ANALYZER_STATUS_FIELDS, SCALING_FACTORS, WorkspaceAnalyzer, with_factors
from .base import ConstraintSource, Measurement
from .capacity import AccelerationCapacity, JerkCapacity, NonKernelTwistLimit, TwistCapacity
from .cartesian_limits import CartesianLimits
from .human import HumanVelocityModulation, modulated_velocity_bound, nearest_human_distance
from .polytopes import zonotope_generators, zonotope_hrep, zonotope_support, zonotope_vertices
from .reachable import ReachableSet
from .safety_box import SafetyBox
from .viability import (
    stopping_displacement,
    stopping_excursion,
    stopping_profile,
    viable_joint_limits,
)
from .viable import ViableReachableSet, ViableTwistCapacity, viable_velocity_box
from .walls import VirtualWall, VirtualWalls

__all__ = [
    "ANALYZER_STATUS_FIELDS",
    "SCALING_FACTORS",
    "AccelerationCapacity",
    "CartesianLimits",
    "ConstraintSource",
    "HumanVelocityModulation",
    "JerkCapacity",
    "Measurement",
    "NonKernelTwistLimit",
    "ReachableSet",
    "SafetyBox",
    "TwistCapacity",
    "ViableReachableSet",
    "ViableTwistCapacity",
    "VirtualWall",
    "VirtualWalls",
    "WorkspaceAnalyzer",
    "modulated_velocity_bound",
    "nearest_human_distance",
    "stopping_displacement",
    "stopping_excursion",
    "stopping_profile",
    "viable_joint_limits",
    "viable_velocity_box",
    "with_factors",
    "zonotope_generators",
    "zonotope_hrep",
    "zonotope_support",
    "zonotope_vertices",
]
