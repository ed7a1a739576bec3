"""Stations: what a controller drives through its robot-facing ports (``state`` out of
the station, ``torque`` into it). :func:`build_sim_station` is the simulated Panda;
:mod:`drake_lmpc.station.lcm` the Franka LCM bridge to a driver (the real one, or
:mod:`drake_lmpc.station.driver_sim`); :mod:`drake_lmpc.station.hub` carries LCM between
processes on one machine without a multicast group."""

from .sim import ExternalWrenchApplier, build_sim_station

__all__ = ["ExternalWrenchApplier", "build_sim_station"]
