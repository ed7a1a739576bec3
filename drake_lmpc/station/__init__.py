"""Stations: what a controller drives through its robot-facing ports (``state`` out of
the station, ``torque`` into it). :func:`build_sim_station` is the simulated Panda;
:mod:`drake_lmpc.station.lcm` the Franka LCM bridge to a driver (the real one, or
:mod:`drake_lmpc.station.driver_sim`); :mod:`drake_lmpc.station.hub` carries LCM between
processes on one machine without a multicast group; :mod:`drake_lmpc.station.realism` makes
the simulated Panda depart from the nominal one as a real one does (``Realism``)."""

from .realism import REALISM_PRESETS, Realism, realism_preset
from .sim import ExternalWrenchApplier, build_sim_station

__all__ = [
    "REALISM_PRESETS",
    "ExternalWrenchApplier",
    "Realism",
    "build_sim_station",
    "realism_preset",
]
