"""The robot a scenario runs on, one pair of fields every simulated scenario shares.

A scenario dataclass that derives from :class:`OnRobot` has ``realism`` (the simulated
robot, :class:`~drake_lmpc.station.realism.Realism`; ideal by default: the controller's
own nominal model) and ``observer`` (the TSID's disturbance observer, chapter-4 cascades
only: None turns it on exactly when the robot is not the nominal one). A configuration
file sets them as any field (``realism: lab``, ``realism.payload_kg: 1.2``,
``observer: false``); ``drake-lmpc run SCENARIO --realism NAME`` replaces the file's robot.
:func:`on_robot` gives a run its cascade configuration and the station's realism.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from drake_lmpc.station.realism import Realism

__all__ = ["OnRobot", "observer_for", "on_robot", "station_realism"]


@dataclass(frozen=True)
class OnRobot:
    """``realism``: the simulated robot; ``observer``: the TSID's disturbance observer
    (True, False, or None: on off the nominal robot)."""

    realism: Realism = field(default_factory=Realism)
    observer: bool | None = None


def station_realism(s: OnRobot) -> Realism | None:
    """The station's realism: None (the nominal station, number for number) when ideal."""
    return None if s.realism.is_ideal else s.realism


def observer_for(cfg, s: OnRobot, nominal: bool):
    """The chapter-4 ``cfg`` with the observer ``s.observer`` asks for; with None, on when
    ``cfg`` already has one or the robot is not ``nominal``. Other configurations (the
    chapter-3 cascade has no TSID) come back as they are."""
    from drake_lmpc.control import ObserverConfig
    from drake_lmpc.diagram import CascadeConfig

    if not isinstance(cfg, CascadeConfig):
        return cfg
    on = s.observer
    if on is None:
        on = cfg.tsid.observer is not None or not nominal
    observer = (cfg.tsid.observer or ObserverConfig()) if on else None
    return replace(cfg, tsid=replace(cfg.tsid, observer=observer))


def on_robot(cfg, s: OnRobot):
    """``(config, realism)`` of a run of ``s`` on the simulated station: ``cfg`` with its
    observer (:func:`observer_for`) and the station's realism (:func:`station_realism`),
    for ``build_cascade(config, realism=realism)``."""
    return observer_for(cfg, s, s.realism.is_ideal), station_realism(s)
