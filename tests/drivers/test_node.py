"""DriverNode on an isolated transport against the emulator: topics in and out."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from omnizen.drivers.driver_node import DriverNode
from omnizen.drivers.emulator import FirmwareEmulator
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import isolated_transport

ROBOT = load_robot()


class Recorder:
    def __init__(self) -> None:
        self.sent: list[Any] = []

    def publish(self, msg: Any, stamp: float | None = None) -> None:
        self.sent.append(msg)


@pytest.fixture
def rig() -> Iterator[tuple[DriverNode, FirmwareEmulator, dict[str, Recorder]]]:
    emu = FirmwareEmulator(robot=ROBOT).start()
    node = DriverNode(transport=isolated_transport(), params={"port": emu.port, "status_period": 0.2})
    pubs = {name: Recorder() for name in ("encoders", "sonar", "ir", "compass", "status")}
    for name, rec in pubs.items():
        setattr(node, name, rec)
    node.params.check_unknown()
    node.on_start()
    try:
        yield node, emu, pubs
    finally:
        node.close()
        emu.stop()


def spin_for(node: DriverNode, seconds: float, wheels: list[float] | None = None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if wheels is not None:
            node.on_wheels(msgs.WheelSpeeds(speeds=wheels))
        node.spin_once(0.02)


@pytest.mark.timeout(60)
def test_node_publishes_the_sim_topics(rig: tuple[DriverNode, FirmwareEmulator, dict[str, Recorder]]) -> None:
    node, emu, pubs = rig
    spin_for(node, 1.0, wheels=[3.0, 3.0, 3.0])
    enc = pubs["encoders"].sent
    assert len(enc) > 50 and isinstance(enc[-1], msgs.Encoders)
    assert enc[-1].speeds == pytest.approx([3.0] * 3, abs=0.3)
    sonar, ir = pubs["sonar"].sent[-1], pubs["ir"].sent[-1]
    assert isinstance(sonar, msgs.Ranges) and len(sonar.ranges) == ROBOT.sonar.count
    assert np.allclose(sonar.yaw, ROBOT.sonar.yaw) and sonar.max_range == ROBOT.sonar.max_range
    assert isinstance(ir, msgs.Ranges) and len(ir.ranges) == ROBOT.ir.count
    assert pubs["compass"].sent and isinstance(pubs["compass"].sent[-1], msgs.Compass)
    assert pubs["compass"].sent[-1].variance == pytest.approx(ROBOT.compass_noise_std**2)
    # a round trip through the message codec: what subscribers will decode
    assert isinstance(msgs.decode(msgs.encode(sonar)), msgs.Ranges)
    status = pubs["status"].sent[-1]
    assert isinstance(status, msgs.Status) and status.level == "ok" and "streaming" in status.message
    assert status.counters["handshakes"] == 1
    # commands stop: the deadman stops the wheels
    spin_for(node, 0.9)
    assert emu.last_stop_reason == node.spec.values["stop_deadman"]
    assert np.all(np.abs(emu.wheel_speed) < 0.2)


@pytest.mark.timeout(60)
def test_node_reports_a_mismatched_firmware() -> None:
    with FirmwareEmulator(robot=ROBOT, geometry_hash=0x12345678) as emu:
        node = DriverNode(transport=isolated_transport(), params={"port": emu.port, "status_period": 0.2})
        status = Recorder()
        node.status = status  # type: ignore[assignment]
        node.on_start()
        try:
            spin_for(node, 0.8, wheels=[1.0, 1.0, 1.0])
        finally:
            node.close()
        assert status.sent[-1].level == "error" and "mismatch" in status.sent[-1].message
        assert emu.received["setpoint"] == 0  # never moves a robot built for other geometry


def test_unknown_param_is_an_error() -> None:
    node = DriverNode(transport=isolated_transport(), params={"port": "loop://", "bogus": 1})
    try:
        with pytest.raises(ConfigError, match="bogus"):
            node.params.check_unknown()
    finally:
        node.close()
