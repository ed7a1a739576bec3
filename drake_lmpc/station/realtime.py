"""The control loop of a controller on the LCM station: one control period per status.

:class:`LcmBridge` is handed to :func:`drake_lmpc.runs.simulate`, which advances the
controller diagram's time to each control period (no status is handled while it does)
and then calls :meth:`LcmBridge.cycle`:

1. while the status is awaited, what the period's events read that does not depend on
   it is computed: the plan's references at the period's time (the MPC's output ports,
   then in the cache);
2. the in-process driver (a :class:`~drake_lmpc.station.driver_sim.DriverSim`, if given)
   takes the last command, steps its plant at its next period of the wall clock (paced)
   and publishes the next status;
3. the loop handles the status channel, blocked in LCM's handle (its core free for
   others meanwhile), until a new status arrives (with a driver elsewhere, at most two
   periods after the last one, so that a driver that stops sending leaves the watchdog
   to act) and puts it into the subscribers' state (their forced update);
4. the period's events run (``AdvancePendingEvents``) on that status, and the command
   they give is published at once (``ForcedPublish``) and recorded as published (the
   guard's rate reference); the time from the status message's arrival to here is the
   cycle's latency. To a driver elsewhere, only a period that follows a new status
   publishes (or, while the station is not ready, the ramp to zero): one command per
   status;
5. then the MPC re-plans, at the periods its own period falls on (the controller's MPC
   has no periodic event of its own on this station): the torque just published followed
   the last plan, and the new one is followed from the next period on, as in-process, so
   its solve is off the status-to-command path; rows are recorded and the next inputs
   written; the simulator's advance to the next period follows, before its status is due.

The first period computes from the status :meth:`LcmBridge.start` took (steps 4–5); its
latency holds the controller's initialisation (the first plan) and is reported apart
(``first_command_ms``), not among the periods'.

A deadline miss is a driver period that began before its command was out. With a driver
elsewhere it is a command published more than a period after its status was stamped
(``utime``, the driver's wall clock), or a status that arrived while the loop was still
busy with the one before (the loop then skips to the newest). The report counts them per
second of the run too (``deadline_misses_per_s``), which tells the loop's own late periods
(a few in every second) from stalls of the machine (a burst in one second).

``busy_ms`` in the report is the controller's own work per period, the waiting (and the
in-process driver's period) taken out: what a robot's machine must fit into one period.

Of Python's own causes of a late cycle, the garbage collector is stopped while the loop
runs (``gc.freeze`` first, a collection after) and rows are recorded after the command is
out; first-call compilation is the caller's to take out of the loop
(``benchmarks/realtime.py`` runs an unpaced warm-up first).
"""

from __future__ import annotations

import gc
import math
import time

import numpy as np

from .cpus import allowed_cpus, check_realtime_blas, scheduling
from .lcm import LcmStationConfig, guard, publisher, status_header

__all__ = ["LcmBridge"]


class LcmBridge:
    """The loop of the module doc for ``diagram`` (a controller on
    :func:`~drake_lmpc.station.lcm.build_lcm_station`, from
    :func:`drake_lmpc.diagram.build_lcm_cascade`), on the DrakeLcm ``lcm``.

    ``driver``: an in-process :class:`DriverSim` stepped between the controller's
    periods (None: a driver elsewhere, e.g. the real one, paces the loop); ``paced``: hold
    the loop to the wall clock (False: as fast as the two can go, for tests)."""

    def __init__(self, diagram, lcm, config: LcmStationConfig | None = None, *,
                 driver=None, paced: bool = True, clock=time.perf_counter,
                 wall_clock=time.time):  # fmt: skip
        self.diagram, self.lcm, self.driver, self.paced = diagram, lcm, driver, paced
        self.wall_clock = wall_clock  # the clock of the status's utime (the driver's)
        self.config = config if config is not None else LcmStationConfig()
        self.period = self.config.control_period
        self.clock = clock
        station = diagram.GetSubsystemByName("station")
        self._publisher = publisher(station)
        self._guard = guard(station)
        self._mpc = diagram.GetSubsystemByName("controller").GetSubsystemByName(
            "TangentSpaceMPC"
        )
        every = self._mpc.period / self.period
        if self._mpc.periodic or abs(every - round(every)) > 1e-9 or round(every) < 1:
            raise ValueError(
                "LcmBridge: the controller's MPC must have no periodic event of its own "
                "(build_lcm_cascade) and a period that is a multiple of the control period, "
                f"got periodic={self._mpc.periodic}, period {self._mpc.period} s"
            )
        self._plan_every = int(round(every))
        self._references = [
            self._mpc.GetOutputPort(n)
            for n in ("desired_pose", "desired_twist", "desired_acceleration")
        ]
        self._cycles = 0  # periods run (cycle calls)
        self._latency: list[float] = []
        self._first_latency = None  # the first command's (start-up), not in _latency
        # the controller's own work per period: from one period's end to the next, less the
        # waiting (and the in-process driver's period) in between
        self._busy: list[float] = []
        self._ended = None  # when the last period's cycle returned
        self._waited = 0.0
        self._arrival = None
        self._start = None
        self.deadline_misses = 0
        self._misses_by_second: list[int] = []  # deadline misses in each second of the run
        self.status_timeouts = 0
        self.skipped_statuses = 0
        self.held_commands = 0  # periods that published nothing (_publishes)
        self._late = False  # this period's command was out after the robot's next period
        self._status_utime = 0  # the utime of the last status (µs, the driver's wall clock)
        # the statuses' control_command_success_rate: [count, sum, min] (no list per run)
        self._rates = np.array([0.0, 0.0, np.inf])
        self._watchdog = station.GetSubsystemByName("StatusWatchdog")
        self._subscribers = [
            station.GetSubsystemByName(n) for n in ("StatusSubscriber", "StatusHeaderSubscriber")
        ]
        self._published = None
        self._ready = self._watchdog.GetOutputPort("ready")
        self._last_arrival = None
        self._count = 0
        self._closed = False
        lcm.Subscribe(self.config.status_channel, self._on_status)
        self._gc_was_enabled = gc.isenabled()

    # ------------------------------------------------------------------ status
    def _on_status(self, data: bytes) -> None:
        if self._closed:  # (pydrake's DrakeLcm cannot unsubscribe)
            return
        self._count += 1
        self._arrival = self._last_arrival = self.clock()
        header = status_header(data)
        self._status_utime = header.utime
        if self._start is not None and math.isfinite(header.success_rate):
            r = self._rates
            r[0], r[1], r[2] = r[0] + 1, r[1] + header.success_rate, min(r[2], header.success_rate)

    def _wait_for_status(self, deadline: float | None) -> bool:
        """Handle the status channel until a new message arrived (True) or ``deadline``
        (a ``clock`` time; None: one period from now) passed (False). Messages that
        queued up behind it are handled too, so that the next period computes from the
        newest status; each one skipped counts in ``skipped_statuses``. (LCM's wait is in
        whole milliseconds: a deadline is kept to within one.)"""
        seen = self._count
        end = self.clock() + self.period if deadline is None else deadline
        while self._count == seen:
            left = end - self.clock()
            if left <= 0:
                return False
            self.lcm.HandleSubscriptions(max(math.ceil(left * 1e3), 0))
        while self.lcm.HandleSubscriptions(0) > 0:
            pass
        self.skipped_statuses += self._count - seen - 1
        return True

    # ------------------------------------------------------------------ the loop
    def apply_wrench(self, wrench) -> None:
        """The scenario's external wrench, for the in-process driver's plant."""
        if self.driver is not None:
            self.driver.wrench = np.asarray(wrench, dtype=float)

    def start(self, simulator) -> None:
        """Before the controller initialises: the first status, delivered into the
        subscribers' state, so that the controller's first measured pose is the robot's;
        the garbage collector stopped. Under a real-time policy, only with OpenBLAS on
        this thread (:func:`~drake_lmpc.station.cpus.check_realtime_blas`)."""
        check_realtime_blas("the control loop")
        if self.driver is not None:
            self.driver.publish_status(now=True)
        wait = self.config.first_status_s
        if not self._wait_for_status(self.clock() + wait):
            raise RuntimeError(
                f"no status on {self.config.status_channel!r} within {wait:g} s "
                "(station.first_status_s): is the driver running, and on the same LCM URL?"
            )
        # initialisation events run together: the subscribers take the message in theirs
        # while the MPC reads the state they held before (none yet). Run once here, they
        # hold it when the simulator's own initialisation runs the MPC's again.
        root = simulator.get_mutable_context()
        simulator.get_system().ExecuteInitializationEvents(root)
        # the subsystems' contexts within the simulator's, looked up once for the loop
        self._at = {name: system.GetMyMutableContextFromRoot(root) for name, system in (
            ("guard", self._guard), ("publisher", self._publisher), ("mpc", self._mpc),
            ("watchdog", self._watchdog))}  # fmt: skip
        self._subscriber_contexts = [
            s.GetMyMutableContextFromRoot(root) for s in self._subscribers
        ]
        gc.collect()
        gc.freeze()
        gc.disable()
        self._start = self.clock()
        self._driver_next = self._start + self.period  # the in-process driver's next period

    def cycle(self, t: float, simulator, after_publish=None) -> None:
        """The period at ``t``, to which the controller has advanced: the module doc's steps
        1–5, ``after_publish(context)`` the recorder of step 5."""
        if self._cycles:
            self._next_status()
        simulator.AdvancePendingEvents()
        context = simulator.get_context()
        if self._publishes():
            guard_context = self._at["guard"]
            torque = self._guard.get_output_port().Eval(guard_context).copy()
            self._publisher.ForcedPublish(self._at["publisher"])
            self._guard.record_published(guard_context, torque)
        else:
            self.held_commands += 1
        now = self._published = self.clock()
        if self._arrival is not None:
            if self._cycles:
                self._latency.append(now - self._arrival)
            else:  # the status start() took, before the simulator's initialisation
                self._first_latency = now - self._arrival
            self._arrival = None
        if self._cycles % self._plan_every == 0:
            self._mpc.plan(simulator.get_mutable_context())
        self._cycles += 1
        if after_publish is not None:
            after_publish(context)
        ended = self.clock()
        if self._ended is not None:
            self._busy.append(ended - self._ended - self._waited)
        self._ended, self._waited = ended, 0.0

    def _next_status(self) -> None:
        """Steps 1–3 of the module doc: the references, the in-process driver's period, the
        wait, the status into the subscribers' state."""
        # the plan's references at this period's time do not depend on the status: computed
        # while it is awaited, they are in the cache when the tracker's event reads them
        for port in self._references:
            port.Eval(self._at["mpc"])
        waiting = self.clock()
        if self.driver is not None:
            self._step_driver(self._published)
        else:
            late = self._late
            self._late = False
            skipped = self.skipped_statuses
            # a driver elsewhere paces the loop: its next status is due a period after the
            # last one; waiting a period more leaves a silent driver to the watchdog
            end = self.clock() + self.period
            if self._last_arrival is not None:
                end = max(end, self._last_arrival + 2 * self.period)
            if not self._wait_for_status(end):
                self.status_timeouts += 1
            if late or self.skipped_statuses > skipped:
                self._missed(1)
        self._waited = self.clock() - waiting
        for subscriber, sub in zip(self._subscribers, self._subscriber_contexts, strict=True):
            subscriber.ExecuteForcedEvents(sub, publish=False)

    def _publishes(self) -> bool:
        """Whether this period's command goes out: always to the in-process driver (it
        takes one per period); to a driver elsewhere, one command per status, or while the
        station is not ready (the ramp to zero), but not for a period that only timed out
        waiting. The guard bounds the change per command, the robot's rate rule is per
        period of its own: each command more than one per period is a step more at once.
        A command older than a period by its status's stamp is a deadline miss."""
        if self.driver is not None:
            return True
        if self._arrival is not None:
            # the status's age by its own stamp: a status that queued up while the loop was
            # busy arrived (was handled) late, but its period began when it was stamped
            self._late = self.wall_clock() - self._status_utime * 1e-6 > self.period
            return True
        return self._ready.Eval(self._at["watchdog"])[0] < 0.5

    def _step_driver(self, published: float) -> None:
        """The in-process driver's next period, with the command just published (memq
        delivers it at once). Paced, the driver's periods keep to the wall clock: those
        that began before the command was out are deadline misses (a robot would run them
        on the last command; the in-process driver, which shares this thread, skips them
        rather than fall further behind), and the loop waits for the next one."""
        if self.paced:
            if published >= self._driver_next:  # the driver's periods began without it
                missed = math.floor((published - self._driver_next) / self.period) + 1
                self._missed(missed)
                self._driver_next += missed * self.period
            self.lcm.HandleSubscriptions(0)
            while self.clock() < self._driver_next:
                pass
            self._driver_next += self.period
        else:
            self.lcm.HandleSubscriptions(0)
        self.driver.step()
        if not self._wait_for_status(self.clock() + self.period):
            self.status_timeouts += 1

    def _missed(self, count: int) -> None:
        """``count`` deadline misses at this period, counted in its second of the run."""
        self.deadline_misses += count
        second = int(self._cycles * self.period + 1e-9)  # (k·Δt may fall just short of k s)
        by_second = self._misses_by_second
        if second >= len(by_second):
            by_second.extend([0] * (second + 1 - len(by_second)))
        by_second[second] += count

    def stop(self) -> None:
        if self._gc_was_enabled:
            gc.enable()
        gc.unfreeze()
        gc.collect()
        self._closed = True
        if self.driver is not None:
            self.driver.close()

    def report(self) -> dict:
        """The ``"realtime"`` entry of a run's metrics (milliseconds)."""
        lat = np.array(self._latency) * 1e3
        q = (lambda p: float(np.percentile(lat, p))) if lat.size else (lambda p: None)
        busy = np.array(self._busy) * 1e3
        b = (lambda p: float(np.percentile(busy, p))) if busy.size else (lambda p: None)
        seconds = math.ceil(self._cycles * self.period - 1e-9)
        out = {
            "latency_ms": {"median": q(50), "p99": q(99), "p999": q(99.9),
                           "max": float(lat.max()) if lat.size else None},  # fmt: skip
            # the controller's own work per period (tracker, MPC, recording, the simulator's
            # advance), without waiting for the status or the in-process driver's period
            "busy_ms": {"median": b(50), "p99": b(99), "max": b(100)},
            # the first command, computed from the status taken before the controller's
            # initialisation (its first plan): a start-up figure, not a period's
            "first_command_ms": (None if self._first_latency is None
                                 else 1e3 * self._first_latency),  # fmt: skip
            "cycles": int(lat.size) + (self._first_latency is not None),
            "deadline_misses": int(self.deadline_misses),
            # ... in each second of the run: a few in every second are the loop's own late
            # periods; tens in one second, a stall of the machine's (e.g. a shared host's)
            "deadline_misses_per_s": self._misses_by_second
            + [0] * (seconds - len(self._misses_by_second)),
            "status_timeouts": int(self.status_timeouts),
            "skipped_statuses": int(self.skipped_statuses),
            "held_commands": int(self.held_commands),
            "paced": self.paced,
            "cpus": allowed_cpus(),  # the CPUs the loop ran on (--cpus)
            "scheduling": scheduling(),  # "other", or "fifo N" (--rt-priority N)
        }
        if self.driver is not None:
            d = self.driver.report()
            # paced, the wall clock's periods that the loop missed had no command either
            periods = d["cycles"] + (self.deadline_misses if self.paced else 0)
            out.update(
                command_success_rate=d["fresh_cycles"] / max(periods, 1),
                reflexes=d["reflexes"],
                reflex_reasons=d["reflex_reasons"],
                driver=d,
            )
        else:
            # the driver's own figure, over its last 100 periods in each status: averaged
            # over the run, the share of its periods with a fresh command
            n, total, low = self._rates
            out.update(
                command_success_rate=float(total / n) if n else None,
                reported_success_rate_min=float(low) if n else None,
                reflexes=None,
            )
        return out
