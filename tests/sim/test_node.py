"""The sim node: message conversion, pacing gate, deadman, and the throttle against a live
controller in another Zenoh session."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import zenoh

from omnizen.sim.sim_node import ControlGate, LagStats, SimNode, parse_speed, to_message
from omnizen.sim.simulator import Simulator
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import topic_key
from omnizen.stack.runtime.testing import isolated_transport
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port, open_session


def test_every_reading_becomes_a_valid_message() -> None:
    sim = Simulator("moving", lidar=True)
    sim.set_wheel_speeds([2.0, -2.0, 0.5])
    seen = set()
    for name, reading in sim.step(0.3):
        msg = to_message(reading)
        msg.header.stamp = reading.stamp
        back = msgs.decode(msg.encode())
        assert type(back) is type(msg)
        seen.add(name)
    assert seen == {"sonar", "ir", "encoders", "compass", "gps", "scan", "truth", "contacts"}


def test_speed_parameter() -> None:
    assert parse_speed("max") == math.inf and parse_speed(0) == math.inf and parse_speed(5) == 5.0
    for bad in (-1, "fast", True):
        with pytest.raises(ConfigError, match="'speed'"):
            parse_speed(bad)


def test_lag_stats_in_bounded_memory() -> None:
    stats = LagStats(span=1.0)
    assert stats.summary() == {}
    lags = [0.0] * 50 + [0.01] * 40 + [0.03] * 9 + [5.0]  # the step grid, and one beyond the span
    for lag in lags:
        stats.add(lag)
    size = stats.counts.nbytes
    for _ in range(10_000):  # a long run holds no more
        stats.add(0.02)
    assert stats.counts.nbytes == size
    stats = LagStats(span=1.0)
    for lag in lags:
        stats.add(lag)
    assert stats.summary() == {"median": 0.0, "p95": pytest.approx(0.03), "max": 5.0}
    assert stats.count == 100
    assert stats.quantile(0.9) == pytest.approx(0.01)  # 90 of 100 at or below 10 ms


def test_gate_throttles_only_a_live_lagging_stream_and_expires() -> None:
    gate = ControlGate(max_control_lag=0.05, stream_timeout=0.5, deadman=0.5)
    assert not gate.must_wait(sim_time=10.0, wall=0.0)  # no controller: run freely
    assert gate.expired(0.0)
    gate.command(stamp=1.00, sim_time=1.00, wall=100.0)
    assert not gate.must_wait(1.04, 100.01)
    assert gate.must_wait(1.06, 100.01)  # controller 60 ms behind: wait
    assert not gate.must_wait(1.06, 100.6)  # controller silent 0.6 s wall: ignore it
    assert not gate.expired(1.4) and gate.expired(1.51)


def test_node_steps_applies_commands_and_stops_on_silence() -> None:
    node = SimNode(params={"world": "empty", "speed": "max"}, transport=isolated_transport())
    try:
        cmd = msgs.WheelSpeeds(speeds=[2.0, 2.0, 2.0])
        cmd.header.stamp = node.sim.time
        node.on_wheels(cmd)
        for _ in range(20):
            node.advance()
        assert node.now() == pytest.approx(0.2)
        assert np.allclose(node.sim.wheel_setpoints(), 2.0)
        for _ in range(40):  # 0.4 s more: 0.6 s after the command
            node.advance()
        assert np.allclose(node.sim.wheel_setpoints(), 0.0)
    finally:
        node.close()


def sim_time_passes(latest: dict[str, float], t: float, within: float) -> bool:
    """Whether the latest clock reaches `t` within `within` wall s (slower on a loaded machine)."""
    deadline = time.monotonic() + within
    while latest["t"] <= t and time.monotonic() < deadline:
        time.sleep(0.02)
    return latest["t"] > t


@pytest.mark.timeout(60)
def test_max_speed_sim_waits_for_a_slow_controller_and_runs_on_when_it_dies() -> None:
    port = free_tcp_port()
    ns = f"simtest{port}"
    node = SimNode(ns=ns, params={"world": "empty", "speed": "max", "stream_timeout": 0.3},
                   transport=TransportConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    spinner = threading.Thread(target=node.spin, daemon=True)
    conf = TransportConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]).zenoh_config()
    session = open_session(conf)
    lags: list[float] = []
    latest = {"t": 0.0}
    pub = session.declare_publisher(topic_key(ns, "cmd/wheels"))

    def on_clock(sample: zenoh.Sample) -> None:
        latest["t"] = msgs.Clock.decode(sample.payload.to_bytes()).time

    sub = session.declare_subscriber(topic_key(ns, "clock"), on_clock)
    try:
        spinner.start()
        assert sim_time_passes(latest, 0.5, within=5.0)  # free running: no controller yet
        # A controller that answers every ~20 ms of wall time, stamped with the sim time it saw.
        for _ in range(50):
            t = latest["t"]
            lags.append(t)
            msg = msgs.WheelSpeeds(speeds=[1.0, 1.0, 1.0])
            msg.header.stamp = t
            pub.put(msg.encode())
            time.sleep(0.02)
        # while it runs, sim time advances at most ~(lag + step) per command
        advance = np.diff(lags[5:])
        lag, step = node.gate.max_control_lag, node.chunk
        assert advance.max() <= lag + 2 * step + 1e-9 and advance.sum() < 45 * (lag + step)
        # controller died: after stream_timeout the sim runs again
        assert sim_time_passes(latest, latest["t"] + 1.0, within=5.0)
        assert np.allclose(node.sim.wheel_setpoints(), 0.0)  # and the deadman stopped the wheels
    finally:
        node.request_shutdown()
        spinner.join(5)
        sub.undeclare()
        session.close()
        node.close()


@pytest.mark.timeout(60)
def test_speed_factor_paces_sim_time_against_wall_time() -> None:
    node = SimNode(params={"world": "empty", "speed": 2.0}, transport=isolated_transport())
    spinner = threading.Thread(target=node.spin, daemon=True)
    try:
        spinner.start()
        time.sleep(0.2)
        t0, w0 = node.sim.time, time.monotonic()
        time.sleep(1.0)
        rate = (node.sim.time - t0) / (time.monotonic() - w0)
        # never faster than asked; slower only if the (shared) machine cannot keep up
        assert 0.7 * 2.0 < rate < 1.1 * 2.0
    finally:
        node.request_shutdown()
        spinner.join(5)
        node.close()


@pytest.mark.timeout(90)
def test_sim_and_kinematics_nodes_close_the_loop_at_max_speed() -> None:
    """cmd/twist → kinematics node → cmd/wheels → sim → truth moves as commanded, and the
    max-speed sim keeps pace with the kinematics node's sim-time timer."""
    from omnizen.stack.motion.kinematics_node import KinematicsNode

    # Peers do not forward for each other: every pair that talks is connected directly.
    sim_port, kin_port = free_tcp_port(), free_tcp_port()
    ns = f"loop{sim_port}"
    sim_node = SimNode(ns=ns, params={"world": "empty", "speed": "max"},
                       transport=TransportConfig(connect=[], listen=[f"tcp/127.0.0.1:{sim_port}"]))
    kin_node = KinematicsNode(ns=ns, use_sim_time=True, transport=TransportConfig(
        connect=[f"tcp/127.0.0.1:{sim_port}"], listen=[f"tcp/127.0.0.1:{kin_port}"]))
    threads = [threading.Thread(target=n.spin, daemon=True) for n in (sim_node, kin_node)]
    me = TransportConfig(connect=[f"tcp/127.0.0.1:{sim_port}", f"tcp/127.0.0.1:{kin_port}"], listen=[])
    session = open_session(me.zenoh_config())
    truth: list[msgs.Truth] = []
    sub = session.declare_subscriber(topic_key(ns, "sim/truth"),
                                     lambda s: truth.append(msgs.Truth.decode(s.payload.to_bytes())))
    pub = session.declare_publisher(topic_key(ns, "cmd/twist"))
    try:
        for t in threads:
            t.start()
        deadline = time.monotonic() + 30
        start = None
        while time.monotonic() < deadline:
            twist = msgs.Twist(vx=0.0, vy=0.2, wz=0.0)  # sideways, to the left
            twist.header.stamp = sim_node.sim.time
            pub.put(twist.encode())
            time.sleep(0.02)
            if truth and start is None and truth[-1].header.stamp > 0.5:
                start = truth[-1]
            if start is not None and truth[-1].header.stamp > start.header.stamp + 3.0:
                break
        assert start is not None, "no truth received"
        end = truth[-1]
        dt = end.header.stamp - start.header.stamp
        v = (end.pose[:2] - start.pose[:2]) / dt
        assert v[1] == pytest.approx(0.2, rel=0.1) and abs(v[0]) < 0.02
        assert sim_node.stalled > 0.0  # the throttle engaged: the sim waited for the controller
    finally:
        sub.undeclare()
        session.close()
        for n in (kin_node, sim_node):
            n.request_shutdown()
        for t in threads:
            t.join(5)
        kin_node.close()
        sim_node.close()


@pytest.mark.timeout(60)
def test_sim_time_can_wait_for_the_first_goal() -> None:
    # A run that starts at a known instant: movers where the world file puts them.
    port = free_tcp_port()
    ns = f"simstart{port}"
    node = SimNode(ns=ns, params={"world": "moving", "speed": "max", "start_on": "goal"},
                   transport=TransportConfig(connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    spinner = threading.Thread(target=node.spin, daemon=True)
    session = open_session(TransportConfig(connect=[f"tcp/127.0.0.1:{port}"], listen=[]).zenoh_config())
    try:
        spinner.start()
        time.sleep(0.5)
        assert node.sim.time == 0.0  # held
        session.put(topic_key(ns, "goal"), msgs.Goal(x=7.0, y=2.5).encode())
        deadline = time.monotonic() + 10.0
        while node.sim.time < 1.0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.sim.time >= 1.0  # running at max speed once the goal came
    finally:
        node.request_shutdown()
        spinner.join(5)
        session.close()
        node.close()


def test_an_unknown_start_topic_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="start_on"):
        SimNode(params={"world": "empty", "start_on": "no/such/topic"}, transport=isolated_transport())
