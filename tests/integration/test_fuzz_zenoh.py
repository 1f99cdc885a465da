"""The motion chain as a real process, fuzzed over Zenoh: it stays up, and no NaN or too-fast
setpoint leaves it on cmd/wheels."""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest
import zenoh

from omnizen.stack.core.robot import load_robot
from omnizen.stack.evaluation.fuzz import HostilePayloads, encode_at
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import DecodeError
from omnizen.stack.runtime.introspect import open_session
from omnizen.stack.runtime.node import topic_key

from .conftest import pid_alive

pytestmark = pytest.mark.timeout(120)

MOTION_GROUP = """
[group]
name = "motion-fuzz"
use_sim_time = false
[nodes.kinematics]
class = "omnizen.stack.motion.kinematics_node:KinematicsNode"
restart = "never"
"""
PAYLOADS = 2000  # per topic


class WheelLog:
    """Every cmd/wheels sample: how many, the largest |value|, and any that is not a sane setpoint."""

    def __init__(self, session: zenoh.Session, ns: str, limit: float) -> None:
        self.limit = limit
        self.count = 0
        self.peak = 0.0
        self.moving = threading.Event()
        self.bad: list[str] = []
        self.sub = session.declare_subscriber(topic_key(ns, "cmd/wheels"), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            speeds = msgs.WheelSpeeds.decode(sample.payload.to_bytes()).speeds
        except DecodeError as exc:
            self.bad.append(str(exc))
            return
        self.count += 1
        if not np.isfinite(speeds).all() or np.abs(speeds).max() > self.limit:
            self.bad.append(f"{speeds.tolist()}")
        self.peak = max(self.peak, float(np.abs(speeds).max()))
        if np.abs(speeds).max() > 0.5:
            self.moving.set()


def test_a_fuzzed_kinematics_process_stays_up_and_sends_only_sane_wheels(network, launch) -> None:
    robot = load_robot()
    group = launch(MOTION_GROUP)
    group.wait_for(r"started kinematics \(pid \d+\)")
    pid = group.pids()["kinematics"]
    with open_session(network.transport) as s:
        wheels = WheelLog(s, network.ns, robot.max_wheel_speed)
        deadline = time.monotonic() + 20
        while wheels.count == 0 and time.monotonic() < deadline:  # its 50 Hz zeros: it is up
            time.sleep(0.05)
        assert wheels.count > 0, group.output()[-2000:]
        for i, (topic, template) in enumerate((("cmd/twist", msgs.Twist(vx=0.2)),
                                               ("sensors/encoders", msgs.Encoders()))):
            template.header = msgs.Header(time.time(), 1, "base_link")
            pub = s.declare_publisher(topic_key(network.ns, topic))
            gen = HostilePayloads(template, seed=i)
            for _ in range(PAYLOADS):
                pub.put(next(gen)[1])
        twist = s.declare_publisher(topic_key(network.ns, "cmd/twist"))
        for k in range(100):  # a valid command still drives the wheels
            twist.put(encode_at(msgs.Twist(vx=0.3), time.time(), k + 1))
            if wheels.moving.wait(0.05):
                break
        assert wheels.moving.is_set(), group.output()[-3000:]
    assert wheels.bad == []
    assert wheels.peak <= robot.max_wheel_speed
    assert group.proc.poll() is None and pid_alive(pid) and group.pids()["kinematics"] == pid
    out = group.output()
    assert "callback failed" not in out and "Traceback" not in out
    # Thousands of bad payloads, a bounded number of lines (one per kind per 2 s).
    assert 1 <= len(re.findall(r"dropped invalid message", out)) <= 30
    assert 1 <= len(re.findall(r"rejected implausible message", out)) <= 30
