"""LCM between processes without multicast: Drake's LCM (its ``tcpq://`` provider) through
:class:`drake_lmpc.station.hub.LcmHub` on 127.0.0.1, with real ``lcmt_panda_*`` messages;
then the controller against ``drake-lmpc driver-sim`` running as a program of its own."""

import json
import signal
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from drake import lcmt_panda_status
from pydrake.lcm import DrakeLcm

from drake_lmpc import PACKAGE_ROOT
from drake_lmpc.station.hub import MAGIC_CLIENT, MAGIC_SERVER, LcmHub


class HubProcess:
    """``drake-lmpc lcm-hub`` on a free port of 127.0.0.1, a program of its own (DrakeLcm
    holds the GIL while it connects, so a hub thread in this process could not answer)."""

    def __init__(self):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"tcpq://127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "drake_lmpc.cli", "lcm-hub", "--port", str(self.port)],
            stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=PACKAGE_ROOT,
        )  # fmt: skip
        assert self.url in self.proc.stderr.readline()

    def stop(self) -> str:
        """Its closing line (how many messages it relayed)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=30)
        return out


@pytest.fixture
def hub():
    h = HubProcess()
    yield h
    h.stop()


def _handle_until(lcm, done, timeout=5.0):
    end = time.monotonic() + timeout
    while not done() and time.monotonic() < end:
        lcm.HandleSubscriptions(10)
    return done()


def test_messages_cross_the_hub_to_the_channels_subscribed(hub):
    a, b = DrakeLcm(hub.url), DrakeLcm(hub.url)
    got, other = [], []
    b.Subscribe("PANDA_STATUS", got.append)
    b.Subscribe("OTHER", other.append)
    time.sleep(0.2)  # the subscriptions reach the hub
    msg = lcmt_panda_status()
    msg.utime, msg.num_joints, msg.robot_mode = 42, 0, lcmt_panda_status.kMove
    for _ in range(3):
        a.Publish("PANDA_STATUS", msg.encode())
    assert _handle_until(b, lambda: len(got) == 3)
    assert lcmt_panda_status.decode(got[0]).utime == 42
    assert other == []
    del a, b  # the clients go before the hub does (LCM's tcpq aborts without it)
    assert "3 messages relayed" in hub.stop()


def test_a_subscription_is_a_regular_expression_over_the_whole_channel(hub):
    a, b = DrakeLcm(hub.url), DrakeLcm(hub.url)
    got = []
    b.SubscribeAllChannels(lambda channel, data: got.append(channel))
    time.sleep(0.2)
    for channel in ("PANDA_STATUS", "PANDA_COMMAND"):
        a.Publish(channel, b"x")
    assert _handle_until(b, lambda: len(got) == 2)
    assert sorted(got) == ["PANDA_COMMAND", "PANDA_STATUS"]


def test_the_hub_speaks_the_tcpq_handshake_and_drops_a_stranger():
    h = LcmHub("127.0.0.1", 0)
    try:
        with socket.create_connection(("127.0.0.1", h.port), timeout=5) as s:
            h.serve(0.2)
            assert h.clients == 1
            assert struct.unpack(">II", s.recv(8)) == (MAGIC_SERVER, 0x0100)
            s.sendall(struct.pack(">II", MAGIC_CLIENT, 0x0100))
            s.sendall(struct.pack(">II", 2, 5) + b"PANDA")  # subscribe to PANDA
            h.serve(0.2)
            assert h.clients == 1
        h.serve(0.2)
        assert h.clients == 0  # it hung up
        with socket.create_connection(("127.0.0.1", h.port), timeout=5) as s:
            h.serve(0.2)
            s.recv(8)
            s.sendall(b"GET / HTTP/1.1\r\n\r\n")
            h.serve(0.2)
            assert s.recv(8) == b""  # closed: not an LCM client
            assert h.clients == 0
    finally:
        h.close()


def _client(port, channel=None):
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    s.sendall(struct.pack(">II", MAGIC_CLIENT, 0x0100))
    if channel is not None:
        s.sendall(struct.pack(">II", 2, len(channel)) + channel.encode())
    return s


def test_a_client_that_stops_reading_never_holds_up_the_others():
    h = LcmHub("127.0.0.1", 0, max_queued=1 << 20)
    stalled = _client(h.port, "PANDA_STATUS")
    reader, writer = _client(h.port, "PANDA_STATUS"), _client(h.port)
    try:
        h.serve(0.1, timeout=0.01)
        reader.setblocking(False)
        frame = struct.pack(">II", 1, 12) + b"PANDA_STATUS" + struct.pack(">I", 60000)
        frame += b"s" * 60000
        got = -8  # the hub's greeting comes first
        n = 600  # 36 MB: more than the kernel buffers the stalled client for
        for _ in range(n):
            writer.sendall(frame)
            h.serve(0.002, timeout=0.001)
            try:
                while True:
                    got += len(reader.recv(1 << 20))
            except BlockingIOError:
                pass
        end = time.monotonic() + 10
        while got < n * len(frame) and time.monotonic() < end:
            h.serve(0.01, timeout=0.001)
            try:
                got += len(reader.recv(1 << 20))
            except BlockingIOError:
                pass
        assert got == n * len(frame)  # every message reached the reader
        assert h.dropped > 0  # and those beyond the stalled client's queue were dropped
        assert h.relayed == 2 * n - h.dropped
    finally:
        for s in (stalled, reader, writer):
            s.close()
        h.close()


def test_the_controller_drives_the_driver_sim_program_through_the_hub(tmp_path):
    """Two processes on LCM, as on a lab machine: ``drake-lmpc lcm-hub`` and ``drake-lmpc
    driver-sim`` are programs of their own; this process runs the controller, paced."""
    from pydrake.math import RigidTransform

    from drake_lmpc.diagram import StationOptions, build_run
    from drake_lmpc.robot import HOME_Q, PandaDynamics
    from drake_lmpc.runs import simulate

    hub = HubProcess()
    url = hub.url
    cli = [sys.executable, "-m", "drake_lmpc.cli"]
    report = tmp_path / "driver.json"
    # the driver flags the README gives for a robot: no low-pass on the commanded torque;
    # and commands expire after 10 ms, so that a loop this shared machine stalls does not
    # leave the robot on one command for the default 0.1 s (it holds the arm instead)
    driver = subprocess.Popen(
        cli + ["driver-sim", "--lcm-url", url, "--json", str(report), "--low-pass-hz", "0",
               "--expire-sec", "0.01"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=PACKAGE_ROOT,
    )  # fmt: skip
    lcm = diagram = bridge = None
    try:
        lcm, seen = DrakeLcm(url), []
        lcm.Subscribe("PANDA_STATUS", seen.append)
        assert _handle_until(lcm, lambda: seen, timeout=120.0), "driver-sim never spoke"
        diagram, bridge = build_run(None, StationOptions(kind="lcm", lcm_url=url))
        # 10 cm from where the arm starts: the path end to end, not the joint limits
        # (how close a late loop lets them come is the benchmark's figure)
        X0, _ = PandaDynamics().ee_pose_and_jacobian(HOME_Q)
        target = RigidTransform(X0)
        target.set_translation(X0[:3, 3] + [0.0, 0.1, 0.0])
        log = simulate(diagram, 2.0, target, bridge=bridge, record_period=0.01,
                       horizons="none")  # fmt: skip
        driver.send_signal(signal.SIGTERM)
        assert driver.wait(60) == 0, driver.stderr.read()
        r = json.loads(report.read_text())
    finally:
        if driver.poll() is None:
            driver.kill()
        del lcm, diagram, bridge  # the clients go before the hub does
        hub.stop()
    assert r["reflexes"] == 0, r["reflex_reasons"]
    # one command per status: on a shared machine the loop misses periods (the figures
    # are the benchmark's), but it answered a good share of its session's
    assert r["session_cycles"] > 1500 and r["session_success_rate"] > 0.3
    rt = log.realtime
    assert rt["cycles"] > 1500 and log.summary.nonfinite_steps == 0
    assert rt["latency_ms"]["median"] > 0
    # the rate the driver reports in its statuses (over its last 100 periods each, so it
    # starts from zero) shows the controller answering too
    assert 0.2 < rt["command_success_rate"] <= 1.0
    # and the arm went to the target
    err = np.linalg.norm(log.X[-1][:3, 3] - target.translation())
    assert err < 0.01
    assert log.summary.max_qd_ratio < 0.9
