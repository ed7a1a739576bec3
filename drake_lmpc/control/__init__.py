"""Trackers of the MPC's plan: task-space inverse dynamics (App. D) and velocity IK (App. C)."""

from .diffik import DiffIkConfig, DiffIkSolver
from .observer import ObserverConfig
from .systems import (
    DIFFIK_STATUS_FIELDS,
    TSID_STATUS_FIELDS,
    DiffIKController,
    EndEffectorSensor,
    TSIDController,
)
from .tsid import TsidConfig, TsidGains, TsidSolver, desired_acceleration

__all__ = [
    "DIFFIK_STATUS_FIELDS",
    "DiffIKController",
    "DiffIkConfig",
    "DiffIkSolver",
    "EndEffectorSensor",
    "ObserverConfig",
    "TSID_STATUS_FIELDS",
    "TSIDController",
    "TsidConfig",
    "TsidGains",
    "TsidSolver",
    "desired_acceleration",
]
