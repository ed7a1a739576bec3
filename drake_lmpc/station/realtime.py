"""The control loop of a controller on the LCM station: one control period per status.

:class:`LcmBridge` is handed to :func:`drake_lmpc.runs.simulate`, which calls
:meth:`LcmBridge.cycle` after each control period it advances the controller diagram:

1. the period's events are run at its end time (``AdvancePendingEvents``), so they use
   the status that has just arrived, and the command they give is published at once
   (``ForcedPublish``) and recorded as published (the guard's rate reference); the time
   from the status message's arrival to here is the cycle's latency;
2. the in-process driver (a :class:`~drake_lmpc.station.driver_sim.DriverSim`, if given)
   takes the command, steps its plant at its next period of the wall clock (paced) and
   publishes the next status;
3. the loop handles the status channel until a new status arrives (at most one period
   past the tick's deadline, so that a driver that stops sending leaves the watchdog to
   act); the next period of the controller then computes from it.

A deadline miss is a driver period that began before its command was out (with a driver
elsewhere: a command published more than a period after its status arrived).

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

from .lcm import LcmStationConfig, guard, publisher

__all__ = ["LcmBridge"]


class LcmBridge:
    """The loop of the module doc for ``diagram`` (a controller on
    :func:`~drake_lmpc.station.lcm.build_lcm_station`, from
    :func:`drake_lmpc.diagram.build_lcm_cascade`), on the DrakeLcm ``lcm``.

    ``driver``: an in-process :class:`DriverSim` stepped between the controller's
    periods (None: a driver elsewhere, e.g. the real one, paces the loop); ``paced``: hold
    the loop to the wall clock (False: as fast as the two can go, for tests)."""

    def __init__(self, diagram, lcm, config: LcmStationConfig | None = None, *,
                 driver=None, paced: bool = True, clock=time.perf_counter):  # fmt: skip
        self.diagram, self.lcm, self.driver, self.paced = diagram, lcm, driver, paced
        self.config = config if config is not None else LcmStationConfig()
        self.period = self.config.control_period
        self.clock = clock
        station = diagram.GetSubsystemByName("station")
        self._publisher = publisher(station)
        self._guard = guard(station)
        self._latency: list[float] = []
        self._arrival = None
        self._start = None
        self._seen = 0
        self.deadline_misses = 0
        self.status_timeouts = 0
        self._count = 0
        self._closed = False
        lcm.Subscribe(self.config.status_channel, self._on_status)
        self._gc_was_enabled = gc.isenabled()

    # ------------------------------------------------------------------ status
    def _on_status(self, data: bytes) -> None:
        if self._closed:  # (pydrake's DrakeLcm cannot unsubscribe)
            return
        self._count += 1
        self._arrival = self.clock()

    def _wait_for_status(self, deadline: float | None) -> bool:
        """Handle the status channel until a new message arrived (True) or ``deadline``
        (a ``clock`` time; None: one period from now) passed (False)."""
        seen = self._count
        end = self.clock() + self.period if deadline is None else deadline
        while self._count == seen:
            left = end - self.clock()
            if left <= 0:
                return False
            self.lcm.HandleSubscriptions(max(int(left * 1e3), 0))
        return True

    # ------------------------------------------------------------------ the loop
    def apply_wrench(self, wrench) -> None:
        """The scenario's external wrench, for the in-process driver's plant."""
        if self.driver is not None:
            self.driver.wrench = np.asarray(wrench, dtype=float)

    def start(self, simulator) -> None:
        """Before the controller initialises: the first status, delivered into the
        subscribers' state, so that the controller's first measured pose is the robot's;
        the garbage collector stopped."""
        if self.driver is not None:
            self.driver.publish_status(now=True)
        if not self._wait_for_status(self.clock() + 1.0):
            raise RuntimeError(
                f"no status on {self.config.status_channel!r} within 1 s: is the driver "
                "running, and on the same LCM URL?"
            )
        # initialisation events run together: the subscribers take the message in theirs
        # while the MPC reads the state they held before (none yet). Run once here, they
        # hold it when the simulator's own initialisation runs the MPC's again.
        simulator.get_system().ExecuteInitializationEvents(simulator.get_mutable_context())
        gc.collect()
        gc.freeze()
        gc.disable()
        self._start = self.clock()
        self._driver_next = self._start + self.period  # the in-process driver's next period

    def cycle(self, t: float, simulator, after_publish=None) -> None:
        """After the controller has advanced to ``t``: its events at ``t``, publish,
        ``after_publish(context)`` (a recorder), wait, step the driver, take the next
        status (the module doc)."""
        simulator.AdvancePendingEvents()
        context = simulator.get_context()
        guard_context = self._guard.GetMyContextFromRoot(context)
        torque = self._guard.get_output_port().Eval(guard_context).copy()
        self._publisher.ForcedPublish(self._publisher.GetMyContextFromRoot(context))
        self._guard.record_published(
            self._guard.GetMyMutableContextFromRoot(simulator.get_mutable_context()), torque
        )
        now = self.clock()
        if self._arrival is not None:
            self._latency.append(now - self._arrival)
            self._arrival = None
        if after_publish is not None:
            after_publish(context)
        if self.driver is not None:
            self._step_driver(now)
        elif not self._wait_for_status(self._start + t + self.period if self.paced else None):
            self.status_timeouts += 1
        elif self._latency and self._latency[-1] > self.period:
            self.deadline_misses += 1  # too late for the driver's next period

    def _step_driver(self, published: float) -> None:
        """The in-process driver's next period, with the command just published (memq
        delivers it at once). Paced, the driver's periods keep to the wall clock: those
        that began before the command was out are deadline misses (a robot would run them
        on the last command; the in-process driver, which shares this thread, skips them
        rather than fall further behind), and the loop waits for the next one."""
        if self.paced:
            if published >= self._driver_next:  # the driver's periods began without it
                missed = math.floor((published - self._driver_next) / self.period) + 1
                self.deadline_misses += missed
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
        out = {
            "latency_ms": {"median": q(50), "p99": q(99), "p999": q(99.9),
                           "max": float(lat.max()) if lat.size else None},  # fmt: skip
            "cycles": int(lat.size),
            "deadline_misses": int(self.deadline_misses),
            "status_timeouts": int(self.status_timeouts),
            "paced": self.paced,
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
            out.update(command_success_rate=None, reflexes=None)
        return out
