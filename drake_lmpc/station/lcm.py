"""The LCM station: the robot-facing ports of a controller (``state`` out, ``torque`` in)
on Drake's Franka driver's channels, in torque mode.

Status comes in through ``LcmSubscriberSystem`` + Drake's ``PandaStatusReceiver`` (the
C++ receiver, so the subscriber uses the C++ serializer) and, for its ``utime`` and
``robot_mode``, a second subscriber on the same channel (:class:`StatusHeaderSerializer`)
read by :class:`StatusWatchdog`.
Torque goes out as ``lcmt_panda_command`` through :class:`TorqueGuard`,
:class:`TorqueCommandSender` and ``LcmPublisherSystem``, with what the driver and
libfranka expect:

- torques without gravity: the robot compensates gravity itself in torque mode, so the
  guard removes the controller-side model's holding torque −τ_g(q);
- ``utime`` from the wall clock (the driver drops commands older than ``--expire_sec``
  by its own clock; Drake's ``PandaCommandSender`` stamps the context time, so this
  station builds the message itself);
- the first command is zero, the torque rate never exceeds τ̇_M (1000 N·m/s, Table 5.4),
  no value is non-finite or above τ_M.

The watchdog makes the station *ready* while a fresh status (newer than ``stale_after``)
reports ``kMove``. When it is not, the guard stops commanding motion: the published
torque ramps to zero within the rate limit (the robot's own gravity compensation then
holds it) and ``station_status`` says why; when fresh ``kMove`` status returns, the
published torque ramps back to the controller's, again within the rate limit, so a
resume never jumps. The ports of the station diagram (:func:`build_lcm_station`): input
``torque`` (7, gravity included); outputs ``state`` (14), ``torque_external`` (7, the
driver's estimate in Drake's sign convention), ``station_status``
(:data:`STATION_STATUS_FIELDS`) and ``torque_command`` (7, what is published).

The station has no clock of its own: a loop (:mod:`drake_lmpc.station.realtime`)
advances it one control period per status message and publishes the command at once.
Tests and CI use ``memq://`` only; on a lab network the URL is LCM's default.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass

import numpy as np
from drake import lcmt_panda_command, lcmt_panda_status
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.manipulation import PandaStatusReceiver
from pydrake.systems.framework import (
    BasicVector,
    Diagram,
    DiagramBuilder,
    LeafSystem,
    TriggerType,
)
from pydrake.systems.lcm import (
    LcmPublisherSystem,
    LcmSubscriberSystem,
    PySerializer,
    SerializerInterface,
)
from pydrake.systems.primitives import Gain, Multiplexer

from ..arrays import all_finite
from ..checks import check_fields
from ..robot import FRANKA_LIMITS, NQ, FrankaLimits, PandaDynamics

__all__ = [
    "LcmStationConfig",
    "ROBOT_MODES",
    "STATION_STATUS_FIELDS",
    "StatusWatchdog",
    "TorqueCommandSender",
    "TorqueGuard",
    "build_lcm_station",
]

#: ``lcmt_panda_status.robot_mode`` values by name.
ROBOT_MODES = {
    "kOther": lcmt_panda_status.kOther,
    "kIdle": lcmt_panda_status.kIdle,
    "kMove": lcmt_panda_status.kMove,
    "kGuiding": lcmt_panda_status.kGuiding,
    "kReflex": lcmt_panda_status.kReflex,
    "kUserStopped": lcmt_panda_status.kUserStopped,
    "kAutomaticErrorRecovery": lcmt_panda_status.kAutomaticErrorRecovery,
}

#: Entries of the station's ``station_status`` port.
STATION_STATUS_FIELDS = (
    "ready",  # 1 while a fresh status reports kMove: the controller's torque goes out
    "status_age",  # s since the last new status message (inf before the first)
    "robot_mode",  # the last status's robot_mode (-1 before the first)
    "not_ready_reason",  # 0 ready, 1 no status yet, 2 stale status, 3 robot not in kMove
    "messages",  # status messages received
    "stale_events",  # times the status went stale
    "mode_events",  # times the robot left kMove
)
_NONE_YET, _STALE, _NOT_MOVE = 1, 2, 3


@dataclass(frozen=True)
class LcmStationConfig:
    """Channels (the driver's defaults), the control period, ``stale_after``: a status
    older than this (a few periods) stops the motion, ``qd_margin``: the share of q̇_M
    the controller keeps off on a robot, and ``first_status_s``: how long the loop waits
    for the driver's first status before it gives up (nothing moves meanwhile; through
    ``lcm-hub`` on a loaded machine the subscription alone can take a second);
    ``posture_in_acceleration``: the tracker's posture PD acts as a joint acceleration
    (``TsidConfig.posture_in_acceleration``), so that its null space stays at rest behind
    the link's delay, which a late loop lengthens by whole periods. A command
    computed from a period's state acts from the next period on (libfranka's 1 kHz loop)
    and through the driver's low-pass, so an arm braked to just reach q̇_M passes it
    slightly, where the robot's reflex is."""

    status_channel: str = "PANDA_STATUS"
    command_channel: str = "PANDA_COMMAND"
    control_period: float = 1e-3
    stale_after: float = 5e-3
    qd_margin: float = 0.02
    first_status_s: float = 5.0
    posture_in_acceleration: bool = True

    def __post_init__(self):
        check_fields(self, "station.")
        for name in ("control_period", "stale_after", "first_status_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"station.{name} must be finite and > 0 seconds, got {v!r}")
        if self.stale_after < self.control_period:
            raise ValueError(
                f"station.stale_after ({self.stale_after}) must be >= control_period "
                f"({self.control_period})"
            )
        if not (isinstance(self.qd_margin, (int, float)) and 0.0 <= self.qd_margin < 0.5):
            raise ValueError(f"station.qd_margin must be in [0, 0.5), got {self.qd_margin!r}")
        for name in ("status_channel", "command_channel"):
            if not getattr(self, name):
                raise ValueError(f"station.{name} must not be empty")


class StatusHeader:
    """What the watchdog reads of an ``lcmt_panda_status``: ``utime``, ``robot_mode`` and
    the driver's ``control_command_success_rate``. Immutable, so the subscriber's state
    copies share it (a whole decoded message is deep-copied with every copy of the state:
    a millisecond per control period)."""

    __slots__ = ("utime", "robot_mode", "success_rate")

    def __init__(self, utime: int = 0, robot_mode: int = -1, success_rate: float = math.nan):
        self.utime, self.robot_mode = int(utime), int(robot_mode)
        self.success_rate = float(success_rate)

    def __deepcopy__(self, memo):
        return self

    def __copy__(self):
        return self


_FINGERPRINT = lcmt_panda_status._get_packed_fingerprint()


def status_header(data: bytes) -> StatusHeader:
    """The :class:`StatusHeader` of an encoded ``lcmt_panda_status``, read at its fields'
    offsets (a quarter of ``lcmt_panda_status.decode``'s time): the fingerprint (8 bytes),
    ``utime`` (int64), ``num_joints`` n (int32), eight arrays of n doubles, then
    ``control_command_success_rate`` (double) and ``robot_mode`` (int8), big-endian."""
    data = bytes(data)
    if data[:8] != _FINGERPRINT:
        raise ValueError("not an lcmt_panda_status message (its fingerprint differs)")
    utime, n = struct.unpack_from(">qi", data, 8)
    end = 20 + 64 * n
    if n < 0 or len(data) < end + 9:
        raise ValueError(f"a truncated lcmt_panda_status ({len(data)} bytes, {n} joints)")
    rate, mode = struct.unpack_from(">db", data, end)
    return StatusHeader(utime, mode, rate)


class StatusHeaderSerializer(SerializerInterface):
    """Decodes ``lcmt_panda_status`` into a :class:`StatusHeader` (subscribers only)."""

    def __init__(self):
        SerializerInterface.__init__(self)

    def CreateDefaultValue(self):
        return AbstractValue.Make(StatusHeader())

    def Deserialize(self, buffer, abstract_value):
        abstract_value.set_value(status_header(buffer))

    def Serialize(self, abstract_value):
        raise NotImplementedError("StatusHeaderSerializer only decodes")


class StatusWatchdog(LeafSystem):
    """``status`` (a :class:`StatusHeader`) → ``ready`` (1) and ``station_status``.

    Every control period it notes whether a new message arrived (its ``utime`` changed);
    ready means: a message has arrived, the last one is at most ``stale_after`` old (by
    this system's clock, which the loop keeps on the wall clock) and reports kMove."""

    def __init__(self, config: LcmStationConfig):
        super().__init__()
        self.config = config
        self._status = self.DeclareAbstractInputPort("status", AbstractValue.Make(StatusHeader()))
        # [last utime, arrival time, robot mode, messages, stale events, mode events,
        #  ready, reason]
        self._state = self.DeclareDiscreteState([-1.0, -np.inf, -1.0, 0, 0, 0, 0.0, 1.0])
        self.DeclarePeriodicDiscreteUpdateEvent(config.control_period, 0.0, self._update)
        self.DeclareInitializationDiscreteUpdateEvent(self._update)
        tickets = {self.discrete_state_ticket(self._state), self.time_ticket()}
        self.DeclareVectorOutputPort("ready", 1, self._calc_ready, prerequisites_of_calc=tickets)
        self.DeclareVectorOutputPort(
            "station_status",
            len(STATION_STATUS_FIELDS),
            self._calc_status,
            prerequisites_of_calc=tickets,
        )

    def _update(self, context, discrete_state):
        s = context.get_discrete_state(self._state).get_value().copy()
        msg = self._status.Eval(context)
        t = context.get_time()
        if msg.utime != 0 and msg.utime != s[0]:
            s[0], s[1], s[2], s[3] = msg.utime, t, msg.robot_mode, s[3] + 1
        if s[3] == 0:
            reason = _NONE_YET
        elif t - s[1] > self.config.stale_after + 1e-9:
            reason = _STALE
        elif s[2] != lcmt_panda_status.kMove:
            reason = _NOT_MOVE
        else:
            reason = 0
        if reason != s[7]:  # count each change into a not-ready state once
            s[4] += reason == _STALE
            s[5] += reason == _NOT_MOVE
        s[6], s[7] = float(reason == 0), reason
        discrete_state.set_value(self._state, s)

    def _calc_ready(self, context, output: BasicVector):
        output.SetAtIndex(0, context.get_discrete_state(self._state).get_value()[6])

    def _calc_status(self, context, output: BasicVector):
        s = context.get_discrete_state(self._state).get_value()
        age = context.get_time() - s[1] if s[3] else np.inf
        output.SetFromVector([s[6], age, s[2], s[7], s[3], s[4], s[5]])


class TorqueGuard(LeafSystem):
    """The controller's torque (gravity included) → the torque to publish (gravity
    removed), never non-finite, within ±τ_M, and changed by at most τ̇_M·Δt from the last
    one published; towards zero while not ``ready`` or not finite.

    ``torque_command`` is computed from the inputs and the last published torque, which
    the loop records after each publication (:meth:`record_published`); the first command
    is zero."""

    def __init__(self, config: LcmStationConfig, limits: FrankaLimits = FRANKA_LIMITS,
                 dynamics: PandaDynamics | None = None):  # fmt: skip
        super().__init__()
        self.limits = limits
        self.dynamics = dynamics if dynamics is not None else PandaDynamics()
        self._step = limits.taud_max * config.control_period
        self._torque = self.DeclareVectorInputPort("torque", NQ)
        self._state_in = self.DeclareVectorInputPort("state", 2 * NQ)
        self._ready = self.DeclareVectorInputPort("ready", 1)
        # the last published torque and how many were published (record_published)
        self._last = self.DeclareDiscreteState(NQ + 1)
        self.DeclareVectorOutputPort("torque_command", NQ, self._calc)

    def record_published(self, context, torque) -> None:
        """Note in ``context`` that ``torque`` was published: the next command moves from it
        by at most τ̇_M·Δt. The loop that publishes calls it (:mod:`.realtime`)."""
        # the mutable access invalidates what depends on it; the values are written in place
        last = context.get_mutable_discrete_state(self._last).get_mutable_value()
        last[:NQ] = torque
        last[NQ] += 1

    def gravity_free(self, tau, q) -> np.ndarray:
        """``τ − (−τ_g(q))``: the torque without the holding torque, by the nominal model."""
        return np.asarray(tau, dtype=float) + self.dynamics.gravity_forces(q)

    def _calc(self, context, output: BasicVector):
        last = context.get_discrete_state(self._last).get_value()
        tau = self._torque.Eval(context)
        x = self._state_in.Eval(context)
        ready = self._ready.Eval(context)[0] >= 0.5
        # τ_g only when it is used (the snapshot's, cached, when the state is finite)
        tau_g = self.dynamics.gravity_forces(x[:NQ]) if ready and all_finite(x) else _ZEROS
        out = output.get_mutable_value()
        _guarded(tau, x, tau_g, ready, last, self._step, self.limits.tau_max, out)


_ZEROS = np.zeros(NQ)
_ZEROS.setflags(write=False)


def guarded_torque(tau, x, tau_g, ready, last, step, tau_max) -> np.ndarray:
    """The torque :class:`TorqueGuard` publishes: zero as the first command
    (``last[NQ] == 0``); else the target (``τ + τ_g``, or zero when not ``ready`` or when
    ``τ`` or the state ``x`` is not finite) clipped to ±τ_M and then to within ``step``
    (τ̇_M·Δt) of the last published ``last[:NQ]``. The readable twin of the compiled
    :func:`_guarded`."""
    if last[NQ] == 0:
        return np.zeros(NQ)
    finite = np.isfinite(tau).all() and np.isfinite(x).all()
    target = np.asarray(tau) + tau_g if ready and finite else np.zeros(NQ)
    target = np.clip(target, -tau_max, tau_max)
    return np.clip(target, last[:NQ] - step, last[:NQ] + step)


@njit(cache=True)
def _guarded(tau, x, tau_g, ready, last, step, tau_max, out):
    """:func:`guarded_torque` into ``out``, in one compiled pass."""
    n = out.shape[0]
    if last[n] == 0:
        out[:] = 0.0
        return
    go = ready and all_finite(tau) and all_finite(x)
    for i in range(n):
        v = tau[i] + tau_g[i] if go else 0.0
        v = min(max(v, -tau_max[i]), tau_max[i])
        out[i] = min(max(v, last[i] - step[i]), last[i] + step[i])


class TorqueCommandSender(LeafSystem):
    """``torque`` (7) → ``lcmt_panda_command`` in torque mode, ``utime`` from the wall clock
    (``clock``, seconds; ``time.time`` by default)."""

    def __init__(self, clock=time.time):
        super().__init__()
        self._clock = clock
        self._torque = self.DeclareVectorInputPort("torque", NQ)
        self.DeclareAbstractOutputPort(
            "lcmt_panda_command", lambda: AbstractValue.Make(lcmt_panda_command()), self._calc
        )

    def _calc(self, context, output):
        msg = lcmt_panda_command()
        msg.utime = int(self._clock() * 1e6)
        msg.control_mode_expected = lcmt_panda_status.CONTROL_MODE_TORQUE
        msg.num_joint_position = msg.num_joint_velocity = 0
        msg.num_joint_torque = NQ
        msg.joint_position, msg.joint_velocity = [], []
        msg.joint_torque = [float(v) for v in self._torque.Eval(context)]
        output.set_value(msg)


def build_lcm_station(lcm, config: LcmStationConfig | None = None, dynamics=None,
                      clock=time.time) -> Diagram:  # fmt: skip
    """The station of the module doc on the DrakeLcm ``lcm``. Its command publisher only
    publishes when forced (:func:`publisher`); the loop does it right after each tick."""
    c = config if config is not None else LcmStationConfig()
    builder = DiagramBuilder()
    raw = builder.AddNamedSystem(
        "StatusSubscriber",
        LcmSubscriberSystem.Make(
            channel=c.status_channel, lcm_type=lcmt_panda_status, lcm=lcm,
            use_cpp_serializer=True,
        ),  # fmt: skip
    )
    decoded = builder.AddNamedSystem(
        "StatusHeaderSubscriber",
        LcmSubscriberSystem(c.status_channel, StatusHeaderSerializer(), lcm),
    )
    receiver = builder.AddNamedSystem("PandaStatusReceiver", PandaStatusReceiver(NQ))
    builder.Connect(raw.get_output_port(), receiver.get_input_port())
    mux = builder.AddNamedSystem("State", Multiplexer([NQ, NQ]))
    builder.Connect(receiver.get_position_measured_output_port(), mux.get_input_port(0))
    builder.Connect(receiver.get_velocity_measured_output_port(), mux.get_input_port(1))
    watchdog = builder.AddNamedSystem("StatusWatchdog", StatusWatchdog(c))
    builder.Connect(decoded.get_output_port(), watchdog.GetInputPort("status"))
    guard = builder.AddNamedSystem("TorqueGuard", TorqueGuard(c, dynamics=dynamics))
    builder.Connect(mux.get_output_port(), guard.GetInputPort("state"))
    builder.Connect(watchdog.GetOutputPort("ready"), guard.GetInputPort("ready"))
    sender = builder.AddNamedSystem("TorqueCommandSender", TorqueCommandSender(clock))
    builder.Connect(guard.get_output_port(), sender.get_input_port())
    publisher = builder.AddNamedSystem(
        "CommandPublisher",
        LcmPublisherSystem(
            c.command_channel, PySerializer(lcmt_panda_command), lcm,
            publish_triggers={TriggerType.kForced},
        ),  # fmt: skip
    )
    builder.Connect(sender.get_output_port(), publisher.get_input_port())
    # lcmt_panda_status.joint_torque_external has the opposite sign to Drake's
    flip = builder.AddNamedSystem("TorqueExternalSign", Gain(-1.0, NQ))
    builder.Connect(receiver.get_torque_external_output_port(), flip.get_input_port())
    builder.ExportInput(guard.GetInputPort("torque"), "torque")
    builder.ExportOutput(mux.get_output_port(), "state")
    builder.ExportOutput(flip.get_output_port(), "torque_external")
    builder.ExportOutput(watchdog.GetOutputPort("station_status"), "station_status")
    builder.ExportOutput(guard.get_output_port(), "torque_command")
    diagram = builder.Build()
    diagram.set_name("lcm_station")
    return diagram


def publisher(station: Diagram):
    """The station's ``LcmPublisherSystem`` (to ``ForcedPublish`` after each tick)."""
    return station.GetSubsystemByName("CommandPublisher")


def guard(station: Diagram) -> TorqueGuard:
    """The station's :class:`TorqueGuard` (to record what was published)."""
    return station.GetSubsystemByName("TorqueGuard")
