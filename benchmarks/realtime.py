"""Real-time figures of a controller on the LCM station against the simulated Panda driver,
paced by the wall clock at 1 kHz: per control cycle, the latency from a status message's
arrival to the publication of its command (median, p99, p99.9, max), deadline misses, the
driver's command success rate and reflexes, and what recording costs per tick. The
default ch. 4 cascade and the ch. 5 cascade with every set active, one after the other,
each after an unpaced warm-up, on two transports:

- ``memq``: the driver in this process, on an in-process bus, stepped between the
  controller's periods (one core for both);
- ``tcpq``: the driver a program of its own (``drake-lmpc driver-sim``), on LCM's TCP
  transport through ``drake-lmpc lcm-hub`` on 127.0.0.1, as a robot would be: it
  publishes each period's state at the period's start and applies the newest command the
  next; its success rate counts from the first command to the last.

With two CPUs or more, the controller (this process) runs on the first and the two
programs on the second (their ``--cpus``), as a robot's control machine keeps its loop on
a core of its own; ``--no-pin`` leaves them to the scheduler, for comparison.

    python benchmarks/realtime.py --duration 60

Aims (issue: the path to the real robot): success rate >= 0.999, latency median <= 0.4 ms,
p99 <= 0.8 ms, p99.9 <= 1 ms, no reflex in 60 s, for the default cascade.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import sysconfig
import time
from pathlib import Path

import numpy as np


def targets(seed: int, count: int):
    from pydrake.math import RigidTransform, RollPitchYaw

    rng = np.random.default_rng(seed)
    return [
        RigidTransform(
            RollPitchYaw(np.pi + rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3),
                         rng.uniform(-0.6, 0.6)),  # fmt: skip
            rng.uniform([0.3, -0.3, 0.2], [0.6, 0.3, 0.6]),
        )
        for _ in range(count)
    ]


def configs(mpc_period: float = 1e-3):
    """The two cascades, with the MPC re-planned every ``mpc_period`` (the default's 1 ms)."""
    from closed_loop import chapter5_sources  # the closed-loop benchmark's ch. 5 sets

    from drake_lmpc.diagram import CascadeConfig

    return {"default ch. 4": CascadeConfig(mpc_period=mpc_period),
            "ch. 5, every set": CascadeConfig(mpc_period=mpc_period,
                                              workspace_sources=chapter5_sources())}  # fmt: skip


def run(config, duration: float, paced: bool, record_period: float, seed: int,
        low_pass_hz: float = 0.0, expire_sec: float = 0.1, qd_margin: float = 0.02):  # fmt: skip
    from drake_lmpc.diagram import StationOptions, build_run
    from drake_lmpc.runs import simulate
    from drake_lmpc.station.driver_sim import DriverSimConfig
    from drake_lmpc.station.lcm import LcmStationConfig

    driver = DriverSimConfig(low_pass_hz=low_pass_hz or None, expire_sec=expire_sec)
    st = StationOptions(kind="lcm", driver_sim=True, paced=paced, driver=driver,
                        lcm=LcmStationConfig(qd_margin=qd_margin))  # fmt: skip
    diagram, bridge = build_run(config, st)
    poses = targets(seed, int(duration / 2.0) + 2)
    humans = np.array([2.0, 0.0, 0.5])  # nobody within d_M: the bound is V_M
    log = simulate(
        diagram,
        duration,
        lambda t: poses[int(t / 2.0)],
        humans=humans if diagram.HasInputPort("human_positions") else None,
        bridge=bridge,
        record_period=record_period,
        horizons="none",
    )
    return log


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_for_status(url: str, timeout: float) -> None:
    from pydrake.lcm import DrakeLcm

    lcm, seen = DrakeLcm(url), []
    lcm.Subscribe("PANDA_STATUS", seen.append)
    end = time.monotonic() + timeout
    while not seen:
        if time.monotonic() > end:
            raise RuntimeError(f"no driver-sim status on {url} within {timeout} s")
        lcm.HandleSubscriptions(100)


def cpu_layout(pin: bool):
    """``(controller's CPU, driver's and hub's CPU)``: the first two this process may run
    on, or None (``pin`` off, or fewer than two CPUs)."""
    from drake_lmpc.station.cpus import allowed_cpus

    cpus = allowed_cpus() or []
    return (cpus[0], cpus[1]) if pin and len(cpus) >= 2 else None


def run_two_process(config, duration: float, record_period: float, seed: int, tmp: Path,
                    low_pass_hz: float = 0.0, expire_sec: float = 0.1,
                    qd_margin: float = 0.02, driver_cpu: int | None = None,
                    rt_priority: int | None = None):  # fmt: skip
    """``(log, driver report)`` of a paced run against ``drake-lmpc driver-sim`` in its own
    process, both on ``drake-lmpc lcm-hub`` (127.0.0.1); ``driver_cpu``: the CPU of the
    two programs (their ``--cpus``), ``rt_priority`` their ``--rt-priority``."""
    import signal
    import subprocess

    from drake_lmpc import PACKAGE_ROOT
    from drake_lmpc.diagram import StationOptions, build_run
    from drake_lmpc.runs import simulate

    port = _free_port()
    url = f"tcpq://127.0.0.1:{port}"
    cli = [sys.executable, "-m", "drake_lmpc.cli"]
    pin = [] if driver_cpu is None else ["--cpus", str(driver_cpu)]
    if rt_priority is not None:
        pin += ["--rt-priority", str(rt_priority)]
    # the programs import the drake_lmpc this process runs, whose compiled functions the
    # warm-up has cached (PACKAGE_ROOT)
    hub = subprocess.Popen(cli + ["lcm-hub", "--port", str(port), *pin], stderr=subprocess.PIPE,
                           stdout=subprocess.DEVNULL, text=True, cwd=PACKAGE_ROOT)  # fmt: skip
    hub.stderr.readline()  # listening
    report = tmp / "driver.json"
    driver = subprocess.Popen(
        cli + ["driver-sim", "--lcm-url", url, "--json", str(report),
               "--low-pass-hz", str(low_pass_hz), "--expire-sec", str(expire_sec), *pin],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=PACKAGE_ROOT,
    )  # fmt: skip
    try:
        _wait_for_status(url, 120.0)
        from drake_lmpc.station.lcm import LcmStationConfig

        st = StationOptions(kind="lcm", lcm_url=url, lcm=LcmStationConfig(qd_margin=qd_margin))
        diagram, bridge = build_run(config, st)
        poses = targets(seed, int(duration / 2.0) + 2)
        log = simulate(
            diagram, duration, lambda t: poses[int(t / 2.0)], bridge=bridge,
            humans=np.array([2.0, 0.0, 0.5]) if diagram.HasInputPort("human_positions") else None,
            record_period=record_period, horizons="none",
        )  # fmt: skip
        driver.send_signal(signal.SIGTERM)
        driver.wait(60)
        return log, json.loads(report.read_text())
    finally:
        for proc in (driver, hub):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()


def _line(name, duration, wall, r, record_us, qd_ratio):
    lat = r["latency_ms"]
    by_second = r["deadline_misses_per_s"] or [0]
    per_s = (float(np.median(by_second)), max(by_second))
    return (
        f"{name}: {duration:g} s in {wall:.1f} s wall; latency ms median "
        f"{lat['median']:.3f}, p99 {lat['p99']:.3f}, p99.9 {lat['p999']:.3f}, max "
        f"{lat['max']:.3f} (first command {r['first_command_ms']:.1f}); controller's work "
        f"per period ms median "
        f"{r['busy_ms']['median']:.3f}, p99 {r['busy_ms']['p99']:.3f}; "
        f"deadline misses {r['deadline_misses']} (per second: median {per_s[0]:g}, worst "
        f"{per_s[1]:g}), command success rate "
        f"{r['command_success_rate']:.5f}, reflexes {r['reflexes']}, rate-limited periods "
        f"{r['rate_limited_cycles']}; recording "
        f"{record_us:.1f} µs per tick; max |qd|/qd_max {qd_ratio:.4f}"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per cascade")
    parser.add_argument("--record-period", type=float, default=0.01,
                        help="seconds between recorded rows (default 0.01)")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only-default", action="store_true")
    parser.add_argument(
        "--low-pass-hz", type=float, default=0.0,
        help="the driver's low-pass on the commanded torque, 0: off (default, as the README "
        "sets the real driver; the real driver's own default is 30)",
    )  # fmt: skip
    parser.add_argument(
        "--expire-sec", type=float, default=0.1,
        help="the driver's command expiry (default 0.1 s, the real driver's own; the README "
        "advises 0.01 or less on a robot)",
    )  # fmt: skip
    parser.add_argument(
        "--qd-margin", type=float, default=0.02,
        help="the share of q̇_M the tracker keeps off on the LCM station (default 0.02)",
    )  # fmt: skip
    parser.add_argument(
        "--mpc-period", type=float, default=1e-3,
        help="seconds between re-plans (default 0.001, the default cascade's; a multiple of "
        "the 1 ms control period)",
    )  # fmt: skip
    parser.add_argument(
        "--transport", choices=("memq", "tcpq", "both"), default="both",
        help="the driver in this process (memq), in its own (tcpq), or both",
    )  # fmt: skip
    parser.add_argument(
        "--no-pin", action="store_true",
        help="leave every process on any CPU (default: the controller on the first CPU, "
        "driver-sim and lcm-hub on the second, with --cpus)",
    )  # fmt: skip
    parser.add_argument(
        "--rt-priority", type=int, default=None, metavar="N",
        help="run this process, driver-sim and lcm-hub under SCHED_FIFO at priority N "
        "(needs OPENBLAS_NUM_THREADS=1 and the right to; default: the time-shared policy)",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    shared = bool(sysconfig.get_config_var("Py_ENABLE_SHARED"))
    print(f"{platform.python_implementation()} {platform.python_version()} "
          f"({'shared' if shared else 'static'} libpython), {sys.executable}")  # fmt: skip
    layout = cpu_layout(not args.no_pin)
    if layout is None:
        print("CPUs: not pinned (--no-pin, or fewer than two CPUs)")
    else:
        from drake_lmpc.station.cpus import pin_cpus

        pin_cpus(str(layout[0]))
        print(f"CPUs: the controller (and the in-process driver) on CPU {layout[0]}, "
              f"driver-sim and lcm-hub on CPU {layout[1]}")  # fmt: skip
    if args.rt_priority is not None:
        from drake_lmpc.station.cpus import set_realtime_priority

        if args.transport != "tcpq":
            parser.error("--rt-priority needs --transport tcpq: the in-process driver "
                         "spins between the loop's periods, which SCHED_FIFO throttles")
        try:
            print(f"scheduling: {set_realtime_priority(args.rt_priority)}, the two programs "
                  "too")  # fmt: skip
        except ValueError as e:
            parser.error(str(e))
    results = {}
    transports = ("memq", "tcpq") if args.transport == "both" else (args.transport,)
    for name, config in configs(args.mpc_period).items():
        if args.only_default and name != "default ch. 4":
            continue
        driver_args = (args.low_pass_hz, args.expire_sec, args.qd_margin)
        run(config, 1.0, False, args.record_period, args.seed, *driver_args)
        for transport in transports:
            started = time.perf_counter()
            if transport == "memq":
                log = run(config, args.duration, True, args.record_period, args.seed,
                          *driver_args)  # fmt: skip
                limited = log.realtime["driver"]["rate_limited_cycles"]
                r = dict(log.realtime, rate_limited_cycles=limited)
            else:
                import tempfile

                with tempfile.TemporaryDirectory() as tmp:
                    log, driver = run_two_process(
                        config, args.duration, args.record_period, args.seed, Path(tmp),
                        *driver_args, driver_cpu=None if layout is None else layout[1],
                        rt_priority=args.rt_priority,
                    )
                r = dict(log.realtime, command_success_rate=driver["session_success_rate"],
                         reflexes=driver["reflexes"], reflex_reasons=driver["reflex_reasons"],
                         driver_session_cycles=driver["session_cycles"],
                         rate_limited_cycles=driver["rate_limited_cycles"],
                         driver_cpus=driver["cpus"],
                         driver_scheduling=driver["scheduling"])  # fmt: skip
            wall = time.perf_counter() - started
            steps = max(log.summary.steps, 1)
            record_us = 1e6 * log.summary.record_s / steps
            replans = "" if args.mpc_period == 1e-3 else f", MPC every {args.mpc_period * 1e3:g} ms"
            key = f"{name}{replans}, {transport}"
            results[key] = {**{k: v for k, v in r.items() if k != "driver"},
                            "record_us_per_step": record_us, "wall_s": wall,
                            "max_qd_ratio": log.summary.max_qd_ratio}  # fmt: skip
            print(_line(key, args.duration, wall, r, record_us, log.summary.max_qd_ratio),
                  flush=True)  # fmt: skip
    print("Aims (default ch. 4): success rate >= 0.999, latency median <= 0.4 ms, "
          "p99 <= 0.8 ms, p99.9 <= 1 ms, no reflex")  # fmt: skip
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
