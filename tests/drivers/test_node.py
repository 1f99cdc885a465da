"""DriverNode on an in-memory bus against the emulator: wheel commands in, sensor topics and
status out."""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import pytest

from omnizen.drivers.driver_node import DriverNode
from omnizen.drivers.emulator import FirmwareEmulator
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryBus
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.testing import Probe

ROBOT = load_robot()
TOPICS = ("encoders", "sonar", "ir", "compass")


def start_driver(probe: Probe, emu: FirmwareEmulator) -> DriverNode:
    # A driver runs on wall time: the robot's, not a simulator's.
    return probe.start(DriverNode, use_sim_time=False, params={"port": emu.port, "status_period": 0.2})


@pytest.fixture
def emu() -> Iterator[FirmwareEmulator]:
    emu = FirmwareEmulator(robot=ROBOT).start()
    yield emu
    emu.stop()


def spin_for(probe: Probe, node: DriverNode, seconds: float, wheels: list[float] | None = None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if wheels is not None:
            probe.publish("cmd/wheels", msgs.WheelSpeeds(speeds=wheels))
        node.spin_once(0.02)


@pytest.mark.timeout(60)
def test_node_publishes_the_sim_topics(emu: FirmwareEmulator, probe: Probe) -> None:
    got = {name: probe.record(f"sensors/{name}") for name in TOPICS}
    statuses = probe.record("status/driver")
    node = start_driver(probe, emu)
    spin_for(probe, node, 1.0, wheels=[3.0, 3.0, 3.0])
    enc = got["encoders"]
    assert len(enc) > 50 and enc[-1].header.frame == "base_link"
    assert enc[-1].speeds == pytest.approx([3.0] * 3, abs=0.3)
    sonar, ir = got["sonar"][-1], got["ir"][-1]
    assert len(sonar.ranges) == ROBOT.sonar.count
    assert np.allclose(sonar.yaw, ROBOT.sonar.yaw) and sonar.max_range == ROBOT.sonar.max_range
    assert len(ir.ranges) == ROBOT.ir.count
    assert not got["compass"]  # the SBU robot has no compass: the firmware builds without it
    status = statuses[-1]
    assert status.level == "ok" and "streaming" in status.message
    assert status.counters["handshakes"] == 1
    # commands stop: the deadman stops the wheels
    spin_for(probe, node, 0.9)
    assert emu.last_stop_reason == node.spec.values["stop_deadman"]
    assert np.all(np.abs(emu.wheel_speed) < 0.2)


@pytest.mark.timeout(60)
def test_node_reports_a_mismatched_firmware(probe: Probe) -> None:
    statuses = probe.record("status/driver")
    with FirmwareEmulator(robot=ROBOT, geometry_hash=0x12345678) as emu:
        node = start_driver(probe, emu)
        try:
            spin_for(probe, node, 0.8, wheels=[1.0, 1.0, 1.0])
        finally:
            node.close()
        assert statuses[-1].level == "error" and "mismatch" in statuses[-1].message
        assert emu.received["setpoint"] == 0  # never moves a robot built for other geometry


def test_unknown_param_is_an_error() -> None:
    node = DriverNode(bus=MemoryBus(), params={"port": "loop://", "bogus": 1})
    try:
        with pytest.raises(ConfigError, match="bogus"):
            node.params.check_unknown()
    finally:
        node.close()


@pytest.mark.timeout(60)
def test_a_board_with_the_compass_add_on_publishes_headings(probe: Probe) -> None:
    emu = FirmwareEmulator(robot=ROBOT, compass=True).start()
    try:
        headings = probe.record("sensors/compass")
        node = start_driver(probe, emu)
        spin_for(probe, node, 0.6)
        assert headings and headings[-1].variance == pytest.approx(ROBOT.compass_noise_std**2)
    finally:
        emu.stop()
