"""A simulated Panda driver on the channels of Drake's Franka driver (torque mode).

:class:`DriverSim` holds a simulated station (:func:`~drake_lmpc.station.build_sim_station`)
and, every control period (:meth:`DriverSim.step`), does what the real driver and robot
do with the newest ``lcmt_panda_command``:

- it adds gravity compensation itself (the robot's model: here the plant's own);
- a command older than ``expire_sec`` by the wall clock is dropped, and the driver holds
  gravity compensation with joint damping (the real driver's gains), as the real one does;
- the optional first-order low-pass on the commanded torque (libfranka's, at
  ``low_pass_hz``; the real driver's default is 30 Hz);
- ``limit_rate`` (libfranka's, which the real driver turns on in torque mode): a command
  whose torque changes faster than τ̇_M (1000 N·m/s) from the last one applied is moved
  towards it at τ̇_M, and the period counted in ``rate_limited_cycles``; without it such a
  command is the robot's own torque-rate reflex;
- a command that is not finite or exceeds τ_M, a joint velocity above q̇_M, or no fresh
  command for ``silence_reflex_s`` once commands have been coming, puts the robot into
  ``kReflex``: it brakes to rest and ignores commands until :meth:`recover`;
- it publishes ``lcmt_panda_status`` (``utime`` from the wall clock, measured q, q̇, the
  applied torque, the external torque in Franka's sign, ``robot_mode``) and, as libfranka
  does, ``control_command_success_rate``: the share of the last 100 periods that applied
  a fresh command.

The link can be made worse: ``delay_periods`` of one-way delay on both channels, and a
share ``drop_rate`` of the messages lost on each (seeded). ``drake-lmpc driver-sim`` runs
it as a program (:func:`run_driver`), paced by the wall clock, as a robot runs: at each
period's start it publishes the state measured then and applies the newest command, which
a controller had the whole previous period to send, while it computes the period's motion.
It gives up its CPU after publishing and while it waits for the next period, so that an
``lcm-hub`` on the same core relays the status at once rather than after the period's
step. In-process (``memq://``) the real-time loop of :mod:`drake_lmpc.station.realtime`
steps it between the controller's ticks instead.
"""

from __future__ import annotations

import gc
import math
import os
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.systems.analysis import Simulator

from ..arrays import equal
from ..checks import check_fields
from ..robot import FRANKA_LIMITS, HOME_Q, NQ, PandaDynamics
from .realism import low_pass_gain
from .sim import build_sim_station

__all__ = ["DRIVER_DAMPING", "DriverSim", "DriverSimConfig", "run_driver"]

#: Joint damping (N·m·s/rad) the real driver holds when commands expire.
DRIVER_DAMPING = (37.5, 50.0, 37.5, 25.0, 5.0, 3.75, 2.5)
_WINDOW = 100  # periods over which the success rate is counted, as libfranka does
_BRAKE = 10.0  # s⁻¹: a reflex stops the joints with this rate (q̈ = −10 q̇), within τ_M


@dataclass(frozen=True)
class DriverSimConfig:
    """What :class:`DriverSim` does; the defaults are the real driver's where it has one."""

    status_channel: str = "PANDA_STATUS"
    command_channel: str = "PANDA_COMMAND"
    control_period: float = 1e-3
    expire_sec: float = 0.1
    low_pass_hz: float | None = 30.0
    limit_rate: bool = True
    delay_periods: int = 0
    drop_rate: float = 0.0
    seed: int = 0
    silence_reflex_s: float | None = 1.0
    time_step: float = 1e-3

    def __post_init__(self):
        check_fields(self, "driver.")
        for name in ("control_period", "expire_sec", "time_step"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"driver.{name} must be finite and > 0 seconds, got {v!r}")
        for name in ("low_pass_hz", "silence_reflex_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"driver.{name} must be None or finite and > 0, got {v!r}")
        if self.delay_periods < 0:
            raise ValueError(f"driver.delay_periods must be >= 0, got {self.delay_periods}")
        if not 0.0 <= self.drop_rate < 1.0:
            raise ValueError(f"driver.drop_rate must be in [0, 1), got {self.drop_rate!r}")


class _Link:
    """One direction of the link: messages delayed by ``delay`` periods, some dropped."""

    def __init__(self, delay: int, drop_rate: float, rng):
        self.delay, self.drop_rate, self.rng = delay, drop_rate, rng
        self.queue: deque = deque()
        self.dropped = 0

    def put(self, cycle: int, item) -> None:
        if self.drop_rate and self.rng.random() < self.drop_rate:
            self.dropped += 1
            return
        self.queue.append((cycle + self.delay, item))

    def due(self, cycle: int) -> list:
        out = []
        while self.queue and self.queue[0][0] <= cycle:
            out.append(self.queue.popleft()[1])
        return out


class DriverSim:
    """The simulated driver and robot of the module doc, on the DrakeLcm ``lcm``.

    ``station``: a simulated station diagram (default :func:`build_sim_station` at
    ``q0``, with ``realism``); ``clock``: the wall clock, in seconds."""

    def __init__(self, lcm, config: DriverSimConfig | None = None, *, station=None,
                 q0=HOME_Q, meshcat=None, clock=time.time, realism=None):  # fmt: skip
        self.config = c = config if config is not None else DriverSimConfig()
        self.lcm, self.clock = lcm, clock
        self.station = station if station is not None else build_sim_station(
            c.time_step, q0, meshcat, realism=realism)  # fmt: skip
        self.simulator = Simulator(self.station)
        self.context = self.simulator.get_mutable_context()
        self._torque = self.station.GetInputPort("torque")
        self._wrench = self.station.GetInputPort("external_wrench")
        self._state = self.station.GetOutputPort("state")
        self.model = PandaDynamics()  # the robot's own model of itself: gravity, J
        rng = np.random.default_rng(c.seed)
        self._commands = _Link(c.delay_periods, c.drop_rate, rng)
        self._statuses = _Link(c.delay_periods, c.drop_rate, rng)
        self._closed = False
        self._mute = 0  # statuses of the periods before this one are lost (drop_status)
        lcm.Subscribe(c.command_channel, self._receive)
        self.cycle = 0
        self.mode = lcmt_panda_status.kMove
        self.command: lcmt_panda_command | None = None
        self._fresh = False  # a new command arrived this period
        self._last_fresh = 0  # the cycle of the last fresh command applied
        self._first_fresh = None  # ... and of the first (none is fresh before it)
        self._raw_prev = None  # the last commanded torque (the rate rule's reference)
        self._raw_cycle = 0  # ... and the period it arrived in
        self._filtered = np.zeros(NQ)
        self._applied = np.zeros(NQ)
        self._window: deque = deque(maxlen=_WINDOW)
        self._window_fresh = 0  # how many of the window's periods were fresh
        self.wrench = np.zeros(6)
        self.counts = {"commands": 0, "fresh_cycles": 0, "expired_cycles": 0, "reflexes": 0,
                       "rate_limited_cycles": 0}  # fmt: skip
        self.reflex_reasons: list[str] = []
        self._wrench_fixed = self.wrench.copy()
        self._wrench.FixValue(self.context, self._wrench_fixed)
        self._torque.FixValue(self.context, np.zeros(NQ))
        self.simulator.Initialize()
        # the model's compiled functions, compiled (or loaded) now rather than in the first
        # period: a driver that has published its first status is publishing at 1 kHz
        self.model.snapshot(np.asarray(q0, dtype=float), np.zeros(NQ))
        self.model.gravity_forces(np.asarray(q0, dtype=float))

    # ------------------------------------------------------------------ the link
    def _receive(self, data: bytes) -> None:
        if self._closed:  # (pydrake's DrakeLcm cannot unsubscribe)
            return
        self._commands.put(self.cycle, lcmt_panda_command.decode(data))

    def publish_status(self, now: bool = False) -> None:
        """Queue the status of the current state (sent when its delay has passed, or at
        once with ``now``: the first status, when a controller connects)."""
        x = np.asarray(self._state.Eval(self.context), dtype=float)
        q, qd = x[:NQ], x[NQ:]
        tau_ext = np.zeros(NQ)
        if np.any(self.wrench):  # [f; m] at the end effector, world: τ = J_Bᵀ [Rᵀf; Rᵀm]
            X, J = self.model.ee_pose_and_jacobian(q)
            R = X[:3, :3]
            tau_ext = J.T @ np.concatenate((R.T @ self.wrench[:3], R.T @ self.wrench[3:]))
        msg = lcmt_panda_status()
        msg.utime = int(self.clock() * 1e6)
        msg.num_joints = NQ
        msg.joint_position = q.tolist()
        msg.joint_position_desired = q.tolist()
        msg.joint_velocity = qd.tolist()
        msg.joint_velocity_desired = [0.0] * NQ
        msg.joint_acceleration_desired = [0.0] * NQ
        msg.joint_torque = self._applied.tolist()
        raw = self._raw_prev if self._raw_prev is not None else np.zeros(NQ)
        msg.joint_torque_desired = raw.tolist()
        msg.joint_torque_external = (-tau_ext).tolist()  # Franka's sign
        msg.control_command_success_rate = self.success_rate
        msg.robot_mode = self.mode
        msg.robot_utime = int(round(self.context.get_time() * 1e6))
        if now:
            self.lcm.Publish(self.config.status_channel, msg.encode())
            return
        if self.cycle >= self._mute:
            self._statuses.put(self.cycle, msg)
        for due in self._statuses.due(self.cycle):
            self.lcm.Publish(self.config.status_channel, due.encode())

    # ------------------------------------------------------------------ the robot
    @property
    def success_rate(self) -> float:
        return self._window_fresh / len(self._window) if self._window else 0.0

    def drop_status(self, periods: int) -> None:
        """Lose the status of the next ``periods`` periods (a dropped run of packets)."""
        self._mute = self.cycle + int(periods)

    def reflex(self, why: str = "forced") -> None:
        """Put the robot into ``kReflex`` now (as a collision would)."""
        self._reflex(why)

    def recover(self) -> None:
        """Leave ``kReflex`` (libfranka's automatic error recovery): back to ``kMove``,
        with no command until a fresh one arrives."""
        self.mode = lcmt_panda_status.kMove
        self.command, self._raw_prev = None, None
        self._filtered = np.zeros(NQ)
        self._last_fresh = self.cycle

    def _reflex(self, why: str) -> None:
        if self.mode != lcmt_panda_status.kReflex:
            self.counts["reflexes"] += 1
            self.reflex_reasons.append(f"t={self.context.get_time():.3f} s: {why}")
        self.mode = lcmt_panda_status.kReflex

    def _commanded(self, q, qd) -> np.ndarray:
        """The torque without gravity that this period applies (and the rules' effects)."""
        c, lim = self.config, FRANKA_LIMITS
        for msg in self._commands.due(self.cycle):
            self.command, self._fresh = msg, True
            self.counts["commands"] += 1
        if self.mode == lcmt_panda_status.kReflex:
            return self._brake(q, qd)
        silent = (self.cycle - self._last_fresh) * c.control_period
        if (not self._fresh and self.command is not None and c.silence_reflex_s is not None
                and silent > c.silence_reflex_s):  # fmt: skip
            self._reflex(f"no fresh command for {silent:.3f} s")
            return self._brake(q, qd)
        expired = self.command is not None and abs(
            self.clock() - self.command.utime * 1e-6) > c.expire_sec  # fmt: skip
        if self.command is None or expired:
            self.counts["expired_cycles"] += self.command is not None
            self._raw_prev = None
            return -np.asarray(DRIVER_DAMPING) * qd  # the driver's damping controller
        tau = np.asarray(self.command.joint_torque, dtype=float)
        if (self.command.control_mode_expected != lcmt_panda_status.CONTROL_MODE_TORQUE
                or tau.shape != (NQ,)):  # fmt: skip
            self._reflex("a command that is not a 7-joint torque command")
            return self._brake(q, qd)
        if not np.isfinite(tau).all() or np.any(np.abs(tau) > lim.tau_max):
            self._reflex(f"commanded torque not finite or above tau_max: {tau.tolist()}")
            return self._brake(q, qd)
        if self._raw_prev is not None and self._fresh:
            # over the periods since the command it changes (one, or more after a loss)
            dt = (self.cycle - self._raw_cycle) * c.control_period
            rate = np.abs(tau - self._raw_prev) / dt
            if np.any(rate > lim.taud_max * (1 + 1e-9)):
                if not c.limit_rate:
                    self._reflex(f"torque rate {rate.max():.0f} N·m/s above tau_dot_max")
                    return self._brake(q, qd)
                step = lim.taud_max * dt
                tau = np.clip(tau, self._raw_prev - step, self._raw_prev + step)
                self.counts["rate_limited_cycles"] += 1
        if self._fresh:
            self._last_fresh = self.cycle
            self._raw_prev, self._raw_cycle = tau, self.cycle
            if self._first_fresh is None:
                self._first_fresh = self.cycle
        if c.low_pass_hz is None:
            self._filtered = tau
        else:
            gain = low_pass_gain(c.low_pass_hz, c.control_period)
            self._filtered = self._filtered + gain * (tau - self._filtered)
        return self._filtered

    def _brake(self, q, qd) -> np.ndarray:
        """A reflex: the joints braked to rest, within τ_M (gravity added by the caller)."""
        M = self.model.snapshot(q, qd).M
        return np.clip(-_BRAKE * (M @ qd), -FRANKA_LIMITS.tau_max, FRANKA_LIMITS.tau_max)

    def step(self, publish: bool = True) -> None:
        """One control period: take the newest command, apply the rules, advance the
        plant and (``publish``) publish the status of the state it ends in."""
        self._fresh = False
        x = np.asarray(self._state.Eval(self.context), dtype=float)
        q, qd = x[:NQ], x[NQ:]
        tau = self._commanded(q, qd)
        fresh = self._fresh and self.mode == lcmt_panda_status.kMove
        if len(self._window) == _WINDOW:
            self._window_fresh -= self._window[0]
        self._window.append(fresh)
        self._window_fresh += fresh
        self.counts["fresh_cycles"] += fresh
        self._applied = tau - self.model.gravity_forces(q)  # + the holding torque −τ_g
        self._torque.FixValue(self.context, self._applied)
        if not equal(self.wrench, self._wrench_fixed):  # (unchanged: no recompute)
            self._wrench_fixed = np.array(self.wrench, dtype=float)
            self._wrench.FixValue(self.context, self._wrench_fixed)
        self.cycle += 1
        self.simulator.AdvanceTo(self.cycle * self.config.control_period)
        x = np.asarray(self._state.Eval(self.context), dtype=float)
        if self.mode == lcmt_panda_status.kMove and np.any(
            np.abs(x[NQ:]) > FRANKA_LIMITS.qd_max * (1 + 1e-6)
        ):
            self._reflex(f"joint velocity above qd_max: {x[NQ:].tolist()}")
        if publish:
            self.publish_status()

    def close(self) -> None:
        """Stop taking commands."""
        self._closed = True

    def report(self) -> dict:
        """Counters of the run: commands received, periods with a fresh command, with an
        expired one, reflexes (and why), messages dropped on each channel; the success
        rate over the whole run and over the controller's session (the periods from the
        first fresh command to the last)."""
        first, last = self._first_fresh, self._last_fresh
        session = last - first + 1 if first is not None else 0
        return {
            **self.counts,
            "cycles": self.cycle,
            "command_success_rate": self.counts["fresh_cycles"] / max(self.cycle, 1),
            "session_cycles": session,
            "session_success_rate": self.counts["fresh_cycles"] / session if session else None,
            "reflex_reasons": list(self.reflex_reasons),
            "dropped_commands": self._commands.dropped,
            "dropped_statuses": self._statuses.dropped,
            "mode": int(self.mode),
        }


def run_driver(lcm, config: DriverSimConfig | None = None, duration: float | None = None,
               progress=None, clock=time.perf_counter, stop=None) -> DriverSim:  # fmt: skip
    """Run a :class:`DriverSim` on ``lcm`` in real time, one period per ``control_period``
    of the wall clock, for ``duration`` seconds, until ``stop()`` (checked every period:
    a signal handler sets what it reads) or until interrupted (KeyboardInterrupt);
    ``progress`` is called with the elapsed time now and then. The garbage collector is
    stopped while it runs. Returns the driver (its ``report``)."""
    driver = DriverSim(lcm, config)
    period = driver.config.control_period
    gc.collect()
    gc.freeze()
    enabled = gc.isenabled()
    gc.disable()
    start = clock()
    driver.publish_status(now=True)
    try:
        while duration is None or driver.cycle * period < duration:
            if stop is not None and stop():
                break
            if driver.cycle:
                driver.publish_status()  # the state measured at this period's start
                # the CPU to a hub beside it, to relay the status now, not after the step
                os.sched_yield()
            lcm.HandleSubscriptions(0)  # the commands that arrived during the last period
            driver.step(publish=False)
            due = start + driver.cycle * period
            left = due - clock()
            if left > 2e-4:
                time.sleep(left - 2e-4)
            while clock() < due:
                os.sched_yield()  # (the hub's relay of a command meanwhile)
            if progress is not None and driver.cycle % 1000 == 0:
                progress(driver.cycle * period)
    except KeyboardInterrupt:
        pass
    finally:
        driver.close()
        if enabled:
            gc.enable()
        gc.unfreeze()
    return driver
