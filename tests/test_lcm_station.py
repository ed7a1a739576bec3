"""The controller on the LCM station against the simulated Panda driver, in one process on
an in-process ``memq://`` bus (real ``lcmt_panda_*`` messages, Drake's C++ status
receiver), stepped as fast as it goes (unpaced)."""

import os

import numpy as np
import pytest
from drake import lcmt_panda_command, lcmt_panda_status
from pydrake.lcm import DrakeLcm
from pydrake.math import RigidTransform, RollPitchYaw

from drake_lmpc.diagram import StationOptions, build_lcm_cascade
from drake_lmpc.robot import FRANKA_LIMITS, HOME_Q, PandaDynamics
from drake_lmpc.runs import simulate
from drake_lmpc.station.driver_sim import DRIVER_DAMPING, DriverSim, DriverSimConfig
from drake_lmpc.station.lcm import (
    ROBOT_MODES,
    STATION_STATUS_FIELDS,
    LcmStationConfig,
    _guarded,
    guarded_torque,
    status_header,
)
from drake_lmpc.station.realtime import LcmBridge

GOOD = RigidTransform(RollPitchYaw(3.14, 0, 0.3), [0.45, 0.2, 0.35])
LIM = FRANKA_LIMITS
ST = {n: i for i, n in enumerate(STATION_STATUS_FIELDS)}


class Wire:
    """Every command published on the command channel, decoded."""

    def __init__(self, lcm, channel="PANDA_COMMAND"):
        self.torques = []
        lcm.Subscribe(channel, lambda data: self.torques.append(
            lcmt_panda_command.decode(data).joint_torque))  # fmt: skip

    def check(self):
        tau = np.array(self.torques)
        assert len(tau) > 0 and np.isfinite(tau).all()
        assert np.all(np.abs(tau) <= LIM.tau_max + 1e-12)
        assert np.all(np.abs(tau[0]) == 0.0)  # the first command is zero
        rate = np.abs(np.diff(tau, axis=0)) / 1e-3
        assert rate.max() <= LIM.taud_max[0] * (1 + 1e-9)
        return tau


def lcm_run(driver_config=None, station_config=None):
    lcm = DrakeLcm("memq://")
    diagram = build_lcm_cascade(lcm=lcm, station=station_config)
    driver = DriverSim(lcm, driver_config)
    wire = Wire(lcm)
    bridge = LcmBridge(diagram, lcm, station_config, driver=driver, paced=False)
    return diagram, driver, bridge, wire


@pytest.mark.parametrize("low_pass_hz", [None, 30.0])
def test_the_lcm_path_reaches_the_target_with_gravity_off_the_wire(low_pass_hz):
    diagram, driver, bridge, wire = lcm_run(DriverSimConfig(low_pass_hz=low_pass_hz))
    log = simulate(diagram, 3.0, GOOD, bridge=bridge, record_period=0.01)
    lin, ang = log.target_error()
    assert lin[-1] < 1e-3 and ang[-1] < 1e-2
    r = log.realtime
    assert r["reflexes"] == 0 and r["deadline_misses"] == 0
    busy = r["busy_ms"]  # the controller's own work, the driver's periods taken out
    assert 0 < busy["median"] <= busy["p99"] <= busy["max"]
    assert len(bridge._busy) == r["cycles"] - 1
    assert r["driver"]["rate_limited_cycles"] == 0  # no command was too fast for the robot
    assert r["command_success_rate"] > 0.999
    tau = wire.check()
    # at rest at the target the controller's torque holds the arm against gravity, and the
    # wire carries that torque without gravity: the driver adds it back
    holding = -PandaDynamics().gravity_forces(log.q[-1])
    np.testing.assert_allclose(log.tau[-1], holding, atol=0.05)
    assert np.abs(tau[-1]).max() < 0.05 < np.abs(holding).max()
    assert log.summary.max_qd_ratio <= 1.0


def test_deadline_misses_are_counted_in_the_second_they_happen():
    """Paced by a clock at a fifth of the wall clock's speed, the loop has time to spare
    once it runs: after the start-up's misses (the first plan, in the first second), the
    only ones are the ~10 periods of a 10.5 ms stall injected 1.1 s into the run, all in
    its second second."""
    import time

    class Slow:
        """A fifth of perf_counter's speed, and 10.5 ms later once ``stall`` is set."""

        def __init__(self):
            self.start, self.offset, self.stall = time.perf_counter(), 0.0, False

        def __call__(self):
            if self.stall:
                self.stall, self.offset = False, self.offset + 10.5e-3
            return 0.2 * (time.perf_counter() - self.start) + self.offset

    clock = Slow()
    lcm = DrakeLcm("memq://")
    diagram = build_lcm_cascade(lcm=lcm)
    bridge = LcmBridge(diagram, lcm, driver=DriverSim(lcm, DriverSimConfig(low_pass_hz=None)),
                       paced=True, clock=clock)  # fmt: skip

    def stall_once(t):
        if abs(t - 1.1) < 5e-4:
            clock.stall = True
        return GOOD

    log = simulate(diagram, 1.2, stall_once, bridge=bridge, record_period=0.01)
    r = log.realtime
    per_s = r["deadline_misses_per_s"]
    assert len(per_s) == 2 and sum(per_s) == r["deadline_misses"]
    assert 9 <= per_s[1] <= 11, per_s


def test_moving_target_through_the_lcm_station_meets_its_aims(tmp_path):
    from drake_lmpc.scenarios.moving_target import run_moving_target

    st = StationOptions(kind="lcm", driver_sim=True, paced=False)
    m = run_moving_target(tmp_path, station=st)
    assert m["aims"]["all_met"], m["aims"]
    r = m["realtime"]
    assert m["station"]["kind"] == "lcm" and r["latency_ms"]["median"] > 0
    # the operator's push drives a joint past q̇_max (in-process too, to 1.05 q̇_max): a
    # real Panda stops in a reflex then, and so does the simulated driver; before the
    # push every period applied a fresh command
    start, end = m["hold"]["window_s"]
    assert r["reflexes"] <= 1
    for why in r["reflex_reasons"]:
        t = float(why.split("t=")[1].split(" s")[0])
        assert start <= t <= end and "joint velocity" in why
    d = r["driver"]
    assert d["fresh_cycles"] >= start / 1e-3 - 1
    assert d["rate_limited_cycles"] == 0  # no command too fast for the robot (no reflex)


def run_with(fault, duration=3.0):
    """A run towards GOOD with ``fault(driver, t)`` called before each driver period."""
    diagram, driver, bridge, wire = lcm_run()
    statuses = []
    step = driver.step
    context = {}

    def faulty():
        fault(driver, driver.cycle * 1e-3)
        step()

    driver.step = faulty
    port = diagram.GetOutputPort("station_status")

    def progress(t):
        statuses.append((t, port.Eval(context["sim"]).copy()))

    from pydrake.systems.analysis import Simulator

    sim = Simulator(diagram)
    context["sim"] = sim.get_context()
    log = simulate(
        diagram, duration, GOOD, bridge=bridge, simulator=sim, progress=progress,
        record_period=0.01,
    )  # fmt: skip
    t = np.array([s[0] for s in statuses])
    s = np.array([s[1] for s in statuses])
    return log, t, s, wire.check(), driver


def test_a_50_ms_status_gap_stops_the_motion_and_resumes_cleanly():
    def gap(driver, t):
        if abs(t - 0.6) < 5e-4:
            driver.drop_status(50)

    log, t, s, tau, driver = run_with(gap)
    during = (t > 0.62) & (t < 0.65)
    assert s[during, ST["ready"]].max() == 0 and set(s[during, ST["not_ready_reason"]]) == {2}
    assert s[t > 0.7, ST["ready"]].min() == 1 and s[-1, ST["stale_events"]] == 1
    # the commands ramp towards zero while stale (robot-side gravity compensation holds)
    stale = np.abs(tau[605:650])
    assert np.all(np.diff(stale, axis=0) <= 1e-12)
    assert np.all(tau[615:650] == 0.0) and np.abs(tau[600]).max() > 0
    assert driver.report()["reflexes"] == 0 and driver.report()["rate_limited_cycles"] == 0
    lin, ang = log.target_error()
    assert lin[-1] < 1e-3 and ang[-1] < 1e-2


def test_a_reflex_stops_commanding_motion_until_recovery():
    def reflex(driver, t):
        if abs(t - 0.5) < 5e-4:
            driver.reflex("test")
        if abs(t - 1.0) < 5e-4:
            driver.recover()

    log, t, s, tau, driver = run_with(reflex, 3.5)
    during = (t > 0.55) & (t < 1.0)
    assert s[during, ST["ready"]].max() == 0 and set(s[during, ST["not_ready_reason"]]) == {3}
    assert np.abs(tau[560:1000]).max() < np.abs(tau[500]).max()  # ramped down, not up
    assert s[t > 1.05, ST["ready"]].min() == 1 and s[-1, ST["mode_events"]] == 1
    assert driver.report()["reflexes"] == 1  # the forced one only: the resume is smooth
    assert driver.report()["rate_limited_cycles"] == 0
    lin, ang = log.target_error()
    assert lin[-1] < 1e-3 and ang[-1] < 1e-2


@pytest.mark.parametrize("kind", ["nan target", "inside the base"])
def test_no_published_command_breaks_a_limit_whatever_the_controller_gets(kind):
    """With the driver's low-pass off, as the README recommends (a 30 Hz filter delays the
    braking the controller plans: a joint then overshot q̇_M by 6e-4 in this fault, and the
    driver's reflex caught it)."""
    diagram, driver, bridge, wire = lcm_run(DriverSimConfig(low_pass_hz=None))
    if kind == "nan target":
        bad = RigidTransform()
        bad.set_translation([np.nan, 0.0, 0.0])
    else:
        bad = RigidTransform(RollPitchYaw(3.14, 0, 0.3), [0.0, 0.0, 0.05])
    log = simulate(diagram, 2.0, lambda t: bad if t < 1.5 else GOOD, bridge=bridge,
                   record_period=0.01)  # fmt: skip
    wire.check()
    assert log.realtime["reflexes"] == 0
    assert log.realtime["driver"]["rate_limited_cycles"] == 0
    assert log.summary.max_qd_ratio <= 1.0


# --------------------------------------------------------------------------- the driver


def command(torque, utime):
    msg = lcmt_panda_command()
    msg.utime = int(utime)
    msg.control_mode_expected = lcmt_panda_status.CONTROL_MODE_TORQUE
    msg.num_joint_position = msg.num_joint_velocity = 0
    msg.joint_position, msg.joint_velocity = [], []
    msg.num_joint_torque = 7
    msg.joint_torque = list(map(float, torque))
    return msg


class Clock:
    def __init__(self):
        self.now = 1000.0

    def __call__(self):
        return self.now


def driver_with(**kw):
    lcm = DrakeLcm("memq://")
    clock = Clock()
    driver = DriverSim(lcm, DriverSimConfig(**kw), clock=clock)
    statuses = []
    lcm.Subscribe("PANDA_STATUS", lambda d: statuses.append(lcmt_panda_status.decode(d)))
    return lcm, driver, clock, statuses


def send(lcm, driver, torque, utime):
    lcm.Publish("PANDA_COMMAND", command(torque, utime).encode())
    lcm.HandleSubscriptions(0)
    driver.step()
    lcm.HandleSubscriptions(0)


def test_the_driver_adds_gravity_and_holds_the_arm_on_zero_torque():
    lcm, driver, clock, statuses = driver_with(low_pass_hz=None)
    for _ in range(200):
        send(lcm, driver, np.zeros(7), clock.now * 1e6)
        clock.now += 1e-3
    q = np.array(statuses[-1].joint_position)
    assert np.abs(q - HOME_Q).max() < 1e-6
    assert statuses[-1].robot_mode == lcmt_panda_status.kMove
    assert statuses[-1].control_command_success_rate == 1.0
    holding = -PandaDynamics().gravity_forces(q)
    np.testing.assert_allclose(statuses[-1].joint_torque, holding, atol=1e-9)


def test_an_expired_command_gives_the_drivers_damping():
    lcm, driver, clock, statuses = driver_with(low_pass_hz=None, expire_sec=0.1)
    push = np.zeros(7)
    push[0] = 5.0
    for _ in range(50):  # spin joint 1 up
        send(lcm, driver, push, clock.now * 1e6)
        clock.now += 1e-3
    qd = np.array(statuses[-1].joint_velocity)
    assert qd[0] > 0.05
    old = (clock.now - 0.2) * 1e6  # 200 ms old: dropped
    send(lcm, driver, push, old)
    q = np.array(statuses[-1].joint_position)
    holding = -PandaDynamics().gravity_forces(np.array(statuses[-2].joint_position))
    applied = np.array(statuses[-1].joint_torque) - holding
    np.testing.assert_allclose(applied[0], -DRIVER_DAMPING[0] * qd[0], rtol=1e-6)
    assert driver.report()["expired_cycles"] == 1 and np.isfinite(q).all()


def test_a_torque_rate_above_the_limit_is_a_reflex_without_rate_limiting():
    lcm, driver, clock, statuses = driver_with(low_pass_hz=None, limit_rate=False)
    send(lcm, driver, np.zeros(7), clock.now * 1e6)
    clock.now += 1e-3
    jump = np.zeros(7)
    jump[3] = 1.5  # 1500 N·m/s
    send(lcm, driver, jump, clock.now * 1e6)
    assert statuses[-1].robot_mode == lcmt_panda_status.kReflex
    assert "torque rate" in driver.report()["reflex_reasons"][0]
    for _ in range(100):  # commands are ignored, the arm is braked to rest
        clock.now += 1e-3
        send(lcm, driver, jump, clock.now * 1e6)
    assert np.abs(statuses[-1].joint_velocity).max() < 1e-3
    assert statuses[-1].control_command_success_rate == 0.0
    driver.recover()
    send(lcm, driver, jump * 0.5, clock.now * 1e6)
    assert statuses[-1].robot_mode == lcmt_panda_status.kMove


def test_with_rate_limiting_a_torque_jump_is_applied_at_the_rate_limit():
    lcm, driver, clock, statuses = driver_with(low_pass_hz=None)  # limit_rate, the default
    send(lcm, driver, np.zeros(7), clock.now * 1e6)
    jump = np.zeros(7)
    jump[3] = 1.5  # 1500 N·m/s
    for k in (1, 2):
        clock.now += 1e-3
        send(lcm, driver, jump, clock.now * 1e6)
        assert statuses[-1].robot_mode == lcmt_panda_status.kMove
        # the applied torque (gravity removed by the robot) moved by τ̇_M·Δt a period
        assert statuses[-1].joint_torque_desired[3] == pytest.approx(min(1.0 * k, 1.5))
    assert driver.report()["rate_limited_cycles"] == 1
    assert driver.report()["reflexes"] == 0


def test_silence_longer_than_tolerated_is_a_reflex():
    lcm, driver, clock, statuses = driver_with(silence_reflex_s=0.05)
    send(lcm, driver, np.zeros(7), clock.now * 1e6)
    for _ in range(60):
        clock.now += 1e-3
        driver.step()
        lcm.HandleSubscriptions(0)
    assert statuses[-1].robot_mode == lcmt_panda_status.kReflex
    assert "no fresh command" in driver.report()["reflex_reasons"][0]


def test_the_low_pass_filters_the_commanded_torque_at_its_cutoff():
    lcm, driver, clock, statuses = driver_with(low_pass_hz=30.0)
    target = np.zeros(7)
    sent = []
    for k in range(200):  # a ramp to 0.5 N·m on joint 1, within the rate limit
        target[0] = min(0.5, 0.9e-3 * 1000 * k * 1e-3)
        sent.append(target[0])
        send(lcm, driver, target, clock.now * 1e6)
        clock.now += 1e-3
    # first-order filter, y += a/(a+1) (x - y), a = 2π·30 Hz·1 ms
    a = 2 * np.pi * 30.0 * 1e-3
    y = 0.0
    for x in sent:
        y += a / (a + 1) * (x - y)
    holding = -PandaDynamics().gravity_forces(np.array(statuses[-2].joint_position))
    assert statuses[-1].joint_torque[0] - holding[0] == pytest.approx(y, rel=1e-6)


def test_a_delayed_and_lossy_link_still_reaches_the_target():
    diagram, driver, bridge, wire = lcm_run(
        DriverSimConfig(delay_periods=1, drop_rate=0.01, seed=3),
        LcmStationConfig(stale_after=0.01),
    )
    log = simulate(diagram, 3.0, GOOD, bridge=bridge, record_period=0.01)
    wire.check()
    d = log.realtime["driver"]
    assert d["dropped_commands"] > 0 and d["dropped_statuses"] > 0 and d["reflexes"] == 0
    assert d["rate_limited_cycles"] == 0
    lin, ang = log.target_error()
    assert lin[-1] < 1e-3 and ang[-1] < 1e-2


@pytest.mark.parametrize("posture_in_acceleration", [True, False])
def test_the_null_space_stays_at_rest_behind_a_delayed_link(posture_in_acceleration):
    """Four periods of delay each way (8 ms from a status to its command's effect), a
    10 cm move: the arm reaches the target, and then nothing moves. With the posture PD in
    torque (Table 4.1's gains taken as N·m/rad and N·m·s/rad), the wrist's light null-space
    modes, damped at hundreds per second, oscillate: the hand stays on the target while
    the joints swing (an LCM-hub test once ended in a velocity reflex so). The station
    decides (LcmStationConfig.posture_in_acceleration, on by default)."""
    station = LcmStationConfig(posture_in_acceleration=posture_in_acceleration)
    lcm = DrakeLcm("memq://")
    diagram = build_lcm_cascade(lcm=lcm, station=station)
    tsid = diagram.GetSubsystemByName("controller").GetSubsystemByName("TSIDController")
    assert tsid.config.posture_in_acceleration is posture_in_acceleration
    driver = DriverSim(lcm, DriverSimConfig(low_pass_hz=None, delay_periods=4, seed=1))
    bridge = LcmBridge(diagram, lcm, driver=driver, paced=False)
    X0, _ = PandaDynamics().ee_pose_and_jacobian(HOME_Q)
    target = RigidTransform(X0)
    target.set_translation(X0[:3, 3] + [0.0, 0.1, 0.0])
    log = simulate(diagram, 2.0, target, bridge=bridge, record_period=1e-3, horizons="none")
    at_rest = log.t > 1.2
    err = np.linalg.norm(log.X[at_rest][:, :3, 3] - target.translation(), axis=1)
    assert err.max() < 1e-3 and log.realtime["reflexes"] == 0
    swing = np.abs(log.qd[at_rest]).max()
    if posture_in_acceleration:
        assert swing < 0.05 and log.summary.max_qd_ratio < 0.3
    else:
        assert swing > 0.5  # the oscillation this option removes


# --------------------------------------------------------------------------- the command line


def test_run_through_the_lcm_station_with_the_driver_sim_writes_realtime_figures(tmp_path):
    import json

    from drake_lmpc.cli import main

    out = tmp_path / "lcm"
    args = ["run", "moving-target", "--station", "lcm", "--driver-sim", "--duration", "0.3"]
    assert main([*args, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    r = m["realtime"]
    assert set(r["latency_ms"]) == {"median", "p99", "p999", "max"}
    assert {"deadline_misses", "command_success_rate", "reflexes"} <= set(r)
    # paced by the wall clock, latency and success rate depend on the machine; a reflex
    # would mean a command the robot refuses, on any machine
    assert r["cycles"] == 301 and r["paced"] is True and r["reflexes"] == 0
    # the first command waited for the controller's initialisation: apart from the periods'
    assert r["first_command_ms"] > 0 and r["cpus"] == sorted(os.sched_getaffinity(0))
    assert r["scheduling"] == "other"  # the default policy (--rt-priority: "fifo N")
    assert r["driver"]["rate_limited_cycles"] == 0
    assert 0 <= r["command_success_rate"] <= 1 and r["latency_ms"]["median"] > 0
    realism = m["station"].pop("realism")
    lcm_record = m["station"].pop("lcm")
    assert m["station"] == {"kind": "lcm", "lcm_url": "memq://", "driver_sim": True,
                            "paced": True}  # fmt: skip
    assert lcm_record["qd_margin"] == 0.02 and lcm_record["status_channel"] == "PANDA_STATUS"
    assert realism["preset"] == "ideal"  # the simulated driver's robot: the nominal one
    assert m["run"]["options"]["station"] == "lcm"


def test_run_takes_the_lcm_stations_qd_margin(tmp_path, capsys):
    """``--qd-margin`` reaches the station the run used (its record; build_run takes it to
    the tracker: test_station_options_carry_the_lcm_station_config); out of range or
    without --station lcm, it is refused by name."""
    import json

    from drake_lmpc.cli import main

    out = tmp_path / "lcm"
    args = ["run", "moving-target", "--station", "lcm", "--driver-sim", "--duration", "0.3"]
    assert main([*args, "--qd-margin", "0.1", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["station"]["lcm"]["qd_margin"] == 0.1
    assert m["run"]["options"]["qd_margin"] == 0.1
    for bad, why in ((["--qd-margin", "0.6"], "station.qd_margin must be in [0, 0.5)"),
                     (["--qd-margin", "nan"], "station.qd_margin must be in [0, 0.5)")):
        with pytest.raises(SystemExit):
            main([*args, *bad, "--out", str(tmp_path / "x")])
        assert why in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "moving-target", "--qd-margin", "0.1", "--out", str(tmp_path / "y")])
    assert "need --station lcm" in capsys.readouterr().err


def test_lcm_options_need_the_lcm_station(capsys):
    from drake_lmpc.cli import main

    with pytest.raises(SystemExit):
        main(["run", "moving-target", "--driver-sim", "--out", "x"])
    assert "need --station lcm" in capsys.readouterr().err


def test_the_driver_sim_program_runs_and_reports(tmp_path):
    import subprocess
    import sys

    from drake_lmpc import PACKAGE_ROOT

    proc = subprocess.run(
        [sys.executable, "-m", "drake_lmpc.cli", "driver-sim", "--lcm-url", "memq://",
         "--duration", "0.2", "--delay-ms", "1", "--drop-rate", "0.1"],
        capture_output=True, text=True, timeout=300, cwd=PACKAGE_ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "driver-sim: 200 periods, 0 commands" in proc.stdout
    assert "memq://" in proc.stderr


def test_cpus_pin_the_programs_and_refuse_what_this_machine_lacks(tmp_path, capsys):
    import json
    import subprocess
    import sys

    from drake_lmpc import PACKAGE_ROOT
    from drake_lmpc.cli import main
    from drake_lmpc.station.cpus import allowed_cpus, parse_cpus

    allowed = allowed_cpus()
    first, last = allowed[0], allowed[-1]
    assert parse_cpus(str(first)) == {first} and parse_cpus(f"{first}-{first}") == {first}
    assert parse_cpus(" , ".join(map(str, allowed[::-1]))) == set(allowed)
    for bad in ("", "a", "1-0", "-1", "0-", "0,,1"):
        with pytest.raises(ValueError, match="--cpus must be a list of CPUs such as 0"):
            parse_cpus(bad)
    with pytest.raises(ValueError, match=r"--cpus must name CPUs this machine has \(0"):
        parse_cpus(f"{first},{os.cpu_count() + 1000}")
    with pytest.raises(ValueError, match="driver.cpus must"):
        parse_cpus("x", "driver.cpus")
    # a program on the CPU it was given: its report says so
    cli = [sys.executable, "-m", "drake_lmpc.cli"]
    report, out = tmp_path / "driver.json", tmp_path / "run"
    proc = subprocess.run(
        [*cli, "driver-sim", "--lcm-url", "memq://", "--duration", "0.05", "--cpus",
         str(last), "--json", str(report)],
        capture_output=True, text=True, timeout=300, cwd=PACKAGE_ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(report.read_text())["cpus"] == [last]
    proc = subprocess.run(
        [*cli, "run", "moving-target", "--station", "lcm", "--driver-sim", "--duration", "0.05",
         "--cpus", str(first), "--out", str(out)],
        capture_output=True, text=True, timeout=300, cwd=PACKAGE_ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "metrics.json").read_text())["realtime"]["cpus"] == [first]
    for program in (["driver-sim"], ["lcm-hub", "--port", "0"]):
        proc = subprocess.run([*cli, *program, "--cpus", "4096"], capture_output=True,
                              text=True, timeout=300, cwd=PACKAGE_ROOT)  # fmt: skip
        assert proc.returncode == 2 and "--cpus must name CPUs this" in proc.stderr, proc.stderr
    # in this process only what is refused before anything is pinned
    with pytest.raises(SystemExit):
        main(["run", "moving-target", "--cpus", str(first), "--out", str(out)])
    assert "--cpus needs --station lcm" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "moving-target", "--station", "lcm", "--driver-sim", "--cpus", "x",
              "--out", str(out)])  # fmt: skip
    assert "--cpus must be a list of CPUs" in capsys.readouterr().err
    assert allowed_cpus() == allowed


def _program(args, blas_threads=None, timeout=300):
    """``python ARGS`` with OpenBLAS's thread variables unset, or set to ``blas_threads``."""
    import subprocess
    import sys

    from drake_lmpc import PACKAGE_ROOT

    names = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")
    env = {k: v for k, v in os.environ.items() if k not in names}
    if blas_threads is not None:
        env["OPENBLAS_NUM_THREADS"] = str(blas_threads)
    return subprocess.run([sys.executable, *args], capture_output=True, text=True,
                          timeout=timeout, cwd=PACKAGE_ROOT, env=env)  # fmt: skip


def test_rt_priority_runs_a_program_under_sched_fifo_only_with_openblas_on_one_thread(
    tmp_path, capsys
):
    """``--rt-priority`` is refused, naming the fix, where OpenBLAS keeps worker threads (a
    real-time thread beside them would hang the loop) or out of range; with
    OPENBLAS_NUM_THREADS=1 the program runs under SCHED_FIFO and its report says so, or,
    where the process may not raise its priority, it is refused saying what it needs."""
    import json

    from drake_lmpc.cli import main
    from drake_lmpc.station.cpus import scheduling

    cli = ["-m", "drake_lmpc.cli", "driver-sim", "--lcm-url", "memq://", "--duration", "0.05"]
    proc = _program([*cli, "--rt-priority", "10"])
    assert proc.returncode == 2 and "OPENBLAS_NUM_THREADS=1" in proc.stderr, proc.stderr
    for bad in ("0", "100"):
        proc = _program([*cli, "--rt-priority", bad], blas_threads=1)
        assert proc.returncode == 2 and "--rt-priority must be an integer in [1, 99]" in (
            proc.stderr), proc.stderr  # fmt: skip
    report = tmp_path / "driver.json"
    proc = _program([*cli, "--rt-priority", "10", "--json", str(report)], blas_threads=1)
    if proc.returncode == 0:
        assert json.loads(report.read_text())["scheduling"] == "fifo 10"
    else:
        assert proc.returncode == 2 and "may not run at a real-time priority" in proc.stderr
    # what the run command refuses, before changing anything in this process
    for args, why in (
        (["--rt-priority", "10"], "--rt-priority needs --station lcm"),
        (["--station", "lcm", "--driver-sim", "--rt-priority", "10"],
         "--rt-priority is for a driver elsewhere"),
    ):  # fmt: skip
        with pytest.raises(SystemExit):
            main(["run", "moving-target", *args, "--out", str(tmp_path / "run")])
        assert why in capsys.readouterr().err
    assert scheduling() == "other"


def test_a_realtime_policy_is_refused_unless_openblas_runs_on_one_thread(monkeypatch):
    """The check itself, in this process, on any machine (no priority is changed): under
    a real-time policy it refuses while OpenBLAS may start workers, names the fix, and
    lets a process go on whose OpenBLAS is told to use one thread."""
    from drake_lmpc.station import cpus

    for name in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(cpus, "_threads", lambda: [1, 2, 3])  # the main one and two workers
    cpus.check_realtime_blas()  # the time-shared policy: nothing to refuse
    monkeypatch.setattr(cpus, "scheduling", lambda: "fifo 10")
    with pytest.raises(RuntimeError, match=r"the loop runs under the real-time policy "
                       r"'fifo 10'.*OPENBLAS_NUM_THREADS=1"):  # fmt: skip
        cpus.check_realtime_blas("the loop")
    for value, refused in (("4", True), ("1", False)):
        monkeypatch.setenv("OPENBLAS_NUM_THREADS", value)
        if refused:
            with pytest.raises(RuntimeError, match="OPENBLAS_NUM_THREADS=1"):
                cpus.check_realtime_blas()
        else:
            cpus.check_realtime_blas()
    monkeypatch.delenv("OPENBLAS_NUM_THREADS")
    monkeypatch.setattr(cpus, "_threads", lambda: [1])  # no worker thread at all
    cpus.check_realtime_blas()


def test_the_control_loop_refuses_a_realtime_policy_beside_openblas_threads():
    """Put under SCHED_FIFO from outside (``chrt``), with OpenBLAS's worker threads, the
    loop stops at its start with the fix, not hanging in its first large solve; with
    OPENBLAS_NUM_THREADS=1 it runs, and its report gives its policy."""
    code = """
import os, sys
from pydrake.lcm import DrakeLcm
from drake_lmpc.diagram import build_lcm_cascade
from drake_lmpc.runs import simulate
from drake_lmpc.station.driver_sim import DriverSim
from drake_lmpc.station.realtime import LcmBridge
from pydrake.math import RigidTransform
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
except PermissionError:
    print("not permitted"); sys.exit(0)
lcm = DrakeLcm("memq://")
diagram = build_lcm_cascade(lcm=lcm)
bridge = LcmBridge(diagram, lcm, driver=DriverSim(lcm), paced=False)
try:
    log = simulate(diagram, 0.01, RigidTransform([0.4, 0.0, 0.4]), bridge=bridge)
except RuntimeError as e:
    print("refused:", e); sys.exit(0)
print("ran:", log.realtime["scheduling"])
"""
    proc = _program(["-c", code], timeout=120)
    assert proc.returncode == 0, proc.stderr
    if proc.stdout.strip() != "not permitted":
        assert proc.stdout.startswith("refused: the control loop runs under the real-time "
                                      "policy 'fifo 10'"), proc.stdout  # fmt: skip
        assert "OPENBLAS_NUM_THREADS=1" in proc.stdout
        proc = _program(["-c", code], blas_threads=1, timeout=120)
        assert proc.returncode == 0 and proc.stdout.strip() == "ran: fifo 10", (
            proc.stdout + proc.stderr)  # fmt: skip


def _status(rng, n=7):
    msg = lcmt_panda_status()
    msg.utime, msg.num_joints = int(rng.integers(1, 2**62)), n
    for f in ("joint_position", "joint_position_desired", "joint_velocity",
              "joint_velocity_desired", "joint_acceleration_desired", "joint_torque",
              "joint_torque_desired", "joint_torque_external"):  # fmt: skip
        setattr(msg, f, rng.normal(size=n).tolist())
    msg.control_command_success_rate = float(rng.uniform())
    msg.robot_mode = int(rng.choice(list(ROBOT_MODES.values())))
    msg.robot_utime, msg.control_mode = int(rng.integers(0, 2**40)), 2
    return msg


def test_sigterm_ends_the_driver_sim_program_with_its_report(tmp_path):
    """SIGTERM ends the program with its report and exit code 0. Its handler only sets a
    flag that the loop reads at each period's start (``run_driver(stop=...)``): an
    exception raised by the handler could land inside a compiled call, which numba turns
    into a SystemError (seen once at the end of the lcm-hub test, on a bare machine), and
    the report was lost. That race is rare; the loop's own stop is checked exactly below."""
    import json
    import signal
    import subprocess
    import sys
    import time

    from drake_lmpc import PACKAGE_ROOT
    from drake_lmpc.station.driver_sim import run_driver

    report = tmp_path / "driver.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "drake_lmpc.cli", "driver-sim", "--lcm-url", "memq://",
         "--json", str(report)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=PACKAGE_ROOT,
    )  # fmt: skip
    assert "driver-sim: a simulated Panda" in proc.stderr.readline()
    time.sleep(2.0)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert json.loads(report.read_text())["cycles"] > 0 and "periods" in out
    # the loop stops at the first period whose start finds stop() true
    calls = []
    driver = run_driver(DrakeLcm("memq://"), stop=lambda: calls.append(1) or len(calls) > 25)
    assert driver.cycle == 25 and driver.report()["cycles"] == 25


@pytest.mark.parametrize("n", [7, 0, 3])
def test_the_status_header_reads_what_the_full_decode_reads(n):
    rng = np.random.default_rng(n)
    for _ in range(50):
        msg = _status(rng, n)
        h = status_header(msg.encode())
        full = lcmt_panda_status.decode(msg.encode())
        assert (h.utime, h.robot_mode) == (full.utime, full.robot_mode)
        assert h.success_rate == full.control_command_success_rate
    with pytest.raises(ValueError, match="fingerprint"):
        status_header(lcmt_panda_command().encode())
    with pytest.raises(ValueError, match="truncated"):
        status_header(_status(rng, n).encode()[:-10])


def test_the_compiled_guard_is_its_numpy_twin():
    rng = np.random.default_rng(3)
    step = LIM.taud_max * 1e-3
    for i in range(500):
        tau = rng.normal(scale=60.0, size=7)
        x = rng.normal(size=14)
        if i % 7 == 0:
            tau[rng.integers(7)] = np.nan
        if i % 11 == 0:
            x[rng.integers(14)] = np.inf
        tau_g = rng.normal(scale=20.0, size=7)
        # the last published torque is within the limits (it went through the guard)
        last = np.append(rng.uniform(-LIM.tau_max, LIM.tau_max), float(i % 5))
        ready = bool(i % 3)
        out = np.empty(7)
        _guarded(tau, x, tau_g, ready, last, step, LIM.tau_max, out)
        ref = guarded_torque(tau, x, tau_g, ready, last, step, LIM.tau_max)
        np.testing.assert_array_equal(out, ref)
        assert np.isfinite(out).all() and np.all(np.abs(out) <= LIM.tau_max)
        if last[7]:
            assert np.all(np.abs(out - last[:7]) <= step + 1e-12)


def test_station_options_carry_the_lcm_station_config():
    """``StationOptions.lcm`` reaches the station (its watchdog), the tracker's q̇ margin and
    the loop; what does not fit is refused by name."""
    from drake_lmpc.diagram import build_run

    lcm_config = LcmStationConfig(stale_after=0.01, qd_margin=0.05)
    diagram, bridge = build_run(
        None, StationOptions(kind="lcm", driver_sim=True, paced=False, lcm=lcm_config)
    )
    assert bridge.config is lcm_config
    station = diagram.GetSubsystemByName("station")
    assert station.GetSubsystemByName("StatusWatchdog").config is lcm_config
    tsid = diagram.GetSubsystemByName("controller").GetSubsystemByName("TSIDController")
    np.testing.assert_allclose(tsid.config.limits.qd_max, 0.95 * LIM.qd_max, rtol=1e-15)
    bridge.stop()
    with pytest.raises(ValueError, match="station.lcm configures the LCM station"):
        StationOptions(lcm=lcm_config)
    with pytest.raises(TypeError, match="station.lcm must be an LcmStationConfig"):
        StationOptions(kind="lcm", lcm={"qd_margin": 0.05})
    with pytest.raises(ValueError, match="station.lcm.status_channel"):
        StationOptions(kind="lcm", driver_sim=True, lcm=LcmStationConfig(status_channel="X"))


def test_without_a_driver_the_loop_says_so_after_its_first_status_wait():
    """No driver on the bus: the run stops before anything moves, after
    ``first_status_s``, and names the setting; a bad value is refused by name."""
    import time

    from drake_lmpc.diagram import build_run
    from drake_lmpc.runs import simulate

    lcm_config = LcmStationConfig(first_status_s=0.2)
    diagram, bridge = build_run(None, StationOptions(kind="lcm", lcm_url="memq://",
                                                     lcm=lcm_config))  # fmt: skip
    started = time.monotonic()
    try:
        with pytest.raises(RuntimeError, match=r"within 0\.2 s \(station\.first_status_s\)"):
            simulate(diagram, 0.1, np.eye(4), bridge=bridge)
    finally:
        bridge.stop()
    assert 0.2 <= time.monotonic() - started < 30.0
    with pytest.raises(ValueError, match="station.first_status_s"):
        LcmStationConfig(first_status_s=0.0)

