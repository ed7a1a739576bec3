"""The robot a scenario runs on and its controller's tuning, fields every simulated
scenario shares.

A scenario dataclass that derives from :class:`OnRobot` has ``realism`` (the simulated
robot, :class:`~drake_lmpc.station.realism.Realism`; ideal by default: the controller's
own nominal model), ``observer`` (the TSID's disturbance observer, chapter-4 cascades
only: None turns it on exactly when the robot is not the nominal one) and ``mpc`` /
``tsid``: changes to the MPC and TSID configurations the scenario builds
(:class:`MpcChanges`, :class:`TsidChanges`; none by default). A configuration file sets
them as any field (``realism: lab``, ``realism.payload_kg: 1.2``, ``observer: false``,
``mpc.horizon_steps: 10``, ``tsid.gains.kp: 200``); ``drake-lmpc run SCENARIO --realism
NAME`` replaces the file's robot. :func:`on_robot` gives a run its cascade configuration
and the station's realism.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from drake_lmpc.config import Changes
from drake_lmpc.station.realism import Realism

__all__ = [
    "MpcChanges",
    "OnRobot",
    "TsidChanges",
    "observer_for",
    "on_robot",
    "source",
    "station_realism",
    "tuned",
]


class MpcChanges(Changes):
    """Changes to the scenario's :class:`~drake_lmpc.mpc.MpcConfig` (``horizon_steps``,
    ``step_duration``, ``v_max``, ``weights.pose``, ...)."""

    name = "mpc"

    @staticmethod
    def target() -> type:
        from drake_lmpc.mpc.config import MpcConfig

        return MpcConfig


class TsidChanges(Changes):
    """Changes to the scenario's :class:`~drake_lmpc.control.TsidConfig` (``gains.kp``,
    ``joint_lookahead``, ``solver.solver``, ...); chapter-4 cascades only."""

    name = "tsid"

    @staticmethod
    def target() -> type:
        from drake_lmpc.control.tsid import TsidConfig

        return TsidConfig


@dataclass(frozen=True)
class OnRobot:
    """``realism``: the simulated robot; ``observer``: the TSID's disturbance observer
    (True, False, or None: on off the nominal robot); ``mpc``, ``tsid``: changes to the
    controller's configurations (:func:`tuned`)."""

    realism: Realism = field(default_factory=Realism)
    observer: bool | None = None
    mpc: MpcChanges = field(default_factory=MpcChanges)
    tsid: TsidChanges = field(default_factory=TsidChanges)


def station_realism(s: OnRobot) -> Realism | None:
    """The station's realism: None (the nominal station, number for number) when ideal."""
    return None if s.realism.is_ideal else s.realism


def tuned(cfg, s: OnRobot):
    """``cfg`` (a cascade configuration) with ``s.mpc`` applied to its MPC and ``s.tsid``
    to its TSID; a ``ValueError`` names a change that does not fit (a TSID change for the
    chapter-3 cascade, which has none)."""
    for name, cls in (("mpc", MpcChanges), ("tsid", TsidChanges)):
        if not isinstance(getattr(s, name), cls):
            raise ValueError(f"{name} must be {cls.__name__}, got {getattr(s, name)!r}")
    if s.mpc:
        cfg = replace(cfg, mpc=s.mpc.apply(cfg.mpc))
    if s.tsid:
        if not hasattr(cfg, "tsid"):
            raise ValueError("tsid: the chapter-3 cascade has no TSID (its IK and joint gains "
                             "are not tuned from a configuration file)")  # fmt: skip
        cfg = replace(cfg, tsid=s.tsid.apply(cfg.tsid))
    return cfg


def source(label: str, changes: Changes, *fields: str) -> str:
    """``label`` (where the values of ``fields`` come from, e.g. "Table 4.2"), or, when
    ``changes`` set any of them, that label with what the configuration changed."""
    hit = [p for p, _ in changes.items if p in fields or p.split(".")[0] in fields]
    return label if not hit else f"{label}, {', '.join(hit)} changed by the configuration"


def observer_for(cfg, s: OnRobot, nominal: bool):
    """The chapter-4 ``cfg``, tuned by ``s`` (:func:`tuned`), with the observer
    ``s.observer`` asks for; with None, on when ``cfg`` already has one or the robot is not
    ``nominal``. Other configurations (the chapter-3 cascade has no TSID) come back tuned."""
    from drake_lmpc.control import ObserverConfig
    from drake_lmpc.diagram import CascadeConfig

    cfg = tuned(cfg, s)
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
