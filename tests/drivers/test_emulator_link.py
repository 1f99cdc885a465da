"""The real pyserial path against the firmware emulator on a pseudo-terminal."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import pytest
import serial

from omnizen.drivers.driver_core import (
    CompassReading,
    DriverCore,
    EncoderReading,
    FirmwareStatus,
    LinkState,
    RangeReading,
    Reading,
)
from omnizen.drivers.emulator import BoxRoom, FirmwareEmulator
from omnizen.drivers.protocol import FrameDecoder, cobs_encode, crc16, load_spec
from omnizen.drivers.serial_driver import SerialLink
from omnizen.stack.core.robot import RangeSensorSpec, load_robot
from omnizen.stack.core.sonar import sonar_timing

ROBOT = load_robot()
SPEC = load_spec()


class Harness:
    """A SerialLink stepped on the test thread, collecting everything it reports."""

    def __init__(self, emu: FirmwareEmulator) -> None:
        self.emu = emu
        self.core = DriverCore(SPEC, ROBOT)
        self.link = SerialLink(self.core, emu.port)
        self.readings: list[Reading] = []

    def run(self, seconds: float, command: Callable[[float], list[float] | None] | None = None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if command is not None:
                w = command(end - time.monotonic())
                if w is not None:
                    self.link.command(w)
            self.readings += self.link.step()

    def until(self, cond: Callable[[], bool], timeout: float = 5.0, command: list[float] | None = None) -> None:
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, f"timed out; state {self.core.state}, events {self.events()[-5:]}"
            if command is not None:
                self.link.command(command)
            self.readings += self.link.step()

    def of(self, kind: type) -> list:
        return [r for r in self.readings if isinstance(r, kind)]

    def events(self) -> list[str]:
        return [r.message for r in self.readings if hasattr(r, "message")]

    def close(self) -> None:
        self.link.close()


@pytest.fixture
def rig():
    emu = FirmwareEmulator(robot=ROBOT, spec=SPEC).start()
    h = Harness(emu)
    yield h
    h.close()
    emu.stop()


def streaming(h: Harness) -> None:
    h.until(lambda: h.core.state is LinkState.STREAMING, 3.0)


@pytest.mark.timeout(60)
def test_handshake_and_sensors_flow(rig: Harness) -> None:
    streaming(rig)
    rig.run(0.5)
    enc, ranges = rig.of(EncoderReading), rig.of(RangeReading)
    sonar = [r for r in ranges if r.kind == "sonar"]
    ir = [r for r in ranges if r.kind == "ir"]
    assert len(enc) > 20 and len(sonar) >= 3 and len(ir) >= 10
    assert not rig.of(CompassReading) and rig.of(FirmwareStatus)  # no compass on the SBU robot
    # Robot at the centre of a 4 x 3 m room: the sonars at -60/+60 deg meet the long walls 30 deg
    # off their normal, every ray of their 15 deg fan beyond the 22.5 deg limit: no echo. The
    # one at 180 deg sees the end wall square on.
    room = BoxRoom()
    expected = room.ranges(0.0, np.zeros(3), ROBOT.sonar)
    assert sonar[-1].valid.tolist() == [False, False, True]
    assert sonar[-1].ranges[2] == pytest.approx(expected[2], abs=0.002)
    assert expected[2] == pytest.approx(2.0 - ROBOT.sonar.mount_radius)
    assert not ir[-1].valid.any()  # every wall is beyond the IR's 0.8 m
    assert rig.core.counters.decoder.errors == 0


@pytest.mark.timeout(60)
def test_setpoints_move_the_encoders(rig: Harness) -> None:
    streaming(rig)
    w = [4.0, -2.0, 1.0]
    rig.run(1.0, command=lambda left: w)
    readings = rig.of(EncoderReading)
    last = readings[-1]
    assert last.speeds == pytest.approx(w, abs=0.3)
    # The angles advance at the commanded speeds over the firmware's own clock (the last
    # half second, past the spin-up; the emulator's pace on a loaded machine is not the test).
    mid = next(r for r in readings if r.fw_time_us >= last.fw_time_us - 500_000)
    elapsed = (last.fw_time_us - mid.fw_time_us) * 1e-6
    assert elapsed > 0.2
    assert last.angles - mid.angles == pytest.approx(np.array(w) * elapsed, abs=0.1 + 0.1 * elapsed)
    assert rig.emu.received["setpoint"] >= 15  # refreshed well within the 250 ms watchdog


@pytest.mark.timeout(60)
def test_garbage_is_counted_and_the_link_resyncs(rig: Harness) -> None:
    streaming(rig)
    rig.run(0.2)
    rng = np.random.default_rng(4)
    ping = SPEC.by_name["pong"]
    body = bytes([ping.id, 9]) + ping.pack({"token": 5, "time_us": 6})
    bad_crc = b"\x00" + cobs_encode(body + (crc16(body) ^ 0x0100).to_bytes(2, "little")) + b"\x00"
    for _ in range(5):
        rig.emu.inject(bad_crc + rng.integers(1, 256, 40, dtype=np.uint8).tobytes())
        rig.run(0.05)
    before = len(rig.of(EncoderReading))
    rig.run(0.3)
    assert rig.core.counters.decoder.crc_errors >= 5
    assert rig.core.state is LinkState.STREAMING
    assert len(rig.of(EncoderReading)) - before >= 15  # still streaming at ~100 Hz


@pytest.mark.timeout(60)
def test_port_dropped_and_restored_reconnects(rig: Harness) -> None:
    streaming(rig)
    rig.run(0.2)
    rig.emu.drop_port()
    rig.until(lambda: rig.core.state is LinkState.DISCONNECTED, 2.0)
    assert any("link lost" in m for m in rig.events())
    rig.run(0.6)  # retries fail while unplugged, with backoff, without raising
    assert not rig.link.is_open
    rig.emu.restore_port()
    rig.until(lambda: rig.core.counters.handshakes == 2, 8.0)
    n = len(rig.of(EncoderReading))
    rig.run(0.3)
    assert len(rig.of(EncoderReading)) > n + 10
    assert rig.core.counters.links_lost == 1 and rig.core.counters.connects >= 2


@pytest.mark.timeout(60)
def test_frozen_firmware_triggers_rehandshake(rig: Harness) -> None:
    streaming(rig)
    rig.emu.freeze(True)
    rig.until(lambda: rig.core.state is LinkState.HANDSHAKING, 2.0)
    assert any("silent" in m for m in rig.events())
    rig.emu.freeze(False)
    rig.until(lambda: rig.core.state is LinkState.STREAMING, 3.0)


@pytest.mark.timeout(60)
def test_stop_command_stops_the_wheels(rig: Harness) -> None:
    streaming(rig)
    rig.run(0.5, command=lambda left: [5.0, 5.0, 5.0])
    assert rig.emu.wheel_speed == pytest.approx([5.0] * 3, abs=0.3)
    rig.link.stop_motion()
    rig.run(0.4)
    assert rig.emu.last_stop_reason == SPEC.values["stop_user"]
    assert np.all(np.abs(rig.emu.wheel_speed) < 0.2)
    assert rig.emu.fault_set("stopped")
    assert "stopped" in rig.of(FirmwareStatus)[-1].fault_names


@pytest.mark.timeout(60)
def test_deadman_stops_when_commands_go_silent(rig: Harness) -> None:
    streaming(rig)
    rig.run(0.3, command=lambda left: [3.0, 3.0, 3.0])
    t_silent = time.monotonic()
    rig.until(lambda: rig.emu.last_stop_reason is not None, 2.0)
    waited = time.monotonic() - t_silent
    assert rig.emu.last_stop_reason == SPEC.values["stop_deadman"]
    assert 0.3 < waited <= 0.5 + 0.3  # the deadman is 0.5 s (plus scheduling slack on a busy CI)
    sent = rig.emu.received["setpoint"]
    rig.run(0.5)
    assert rig.emu.received["setpoint"] == sent  # no more motion frames
    assert np.all(np.abs(rig.emu.wheel_speed) < 0.2)


@pytest.mark.timeout(60)
def test_firmware_watchdog_stops_motors_without_the_driver() -> None:
    """Talk to the emulator raw: a setpoint, then silence: its 250 ms watchdog must stop."""
    with FirmwareEmulator(robot=ROBOT, spec=SPEC) as emu:
        port = serial.serial_for_url(emu.port, baudrate=SPEC.default_baud, timeout=0.05)
        dec = FrameDecoder(SPEC)
        port.write(SPEC.encode("hello", 0, protocol_version=SPEC.version))
        port.write(SPEC.encode("setpoint", 1, wheel_speed=(6.0, 6.0, 6.0)))
        time.sleep(0.15)
        assert emu.wheel_speed == pytest.approx([6.0 * (1 - math.exp(-0.15 / emu.motor_tau))] * 3, abs=1.0)
        end = time.monotonic() + 0.6
        faults = []
        while time.monotonic() < end:
            faults += [f["faults"] for f in dec.feed(port.read(4096)) if f.name == "status"]
        assert np.all(np.abs(emu.wheel_speed) < 0.1)
        assert any(f & SPEC.fault_mask("watchdog") for f in faults)
        port.close()


@pytest.mark.timeout(60)
def test_threaded_link_delivers_readings() -> None:
    with FirmwareEmulator(robot=ROBOT, spec=SPEC) as emu:
        got: list[Reading] = []
        link = SerialLink(DriverCore(SPEC, ROBOT), emu.port, on_reading=got.append)
        link.start()
        try:
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                link.command([2.0, 2.0, 2.0])
                time.sleep(0.02)
        finally:
            link.close()
            time.sleep(0.05)  # let the emulator read the last frame
        enc = [r for r in got if isinstance(r, EncoderReading)]
        assert enc and enc[-1].speeds == pytest.approx([2.0] * 3, abs=0.3)
        assert emu.last_stop_reason == SPEC.values["stop_shutdown"]  # close() stops the robot


class Ramp:
    """A scene whose every range grows 1 m per second of the emulator's clock: a reading says
    when it was measured."""

    def ranges(self, t: float, pose: np.ndarray, sensor: RangeSensorSpec) -> np.ndarray:
        return np.full(sensor.count, 0.3 + t)

    def heading(self, t: float, pose: np.ndarray) -> float:
        return 0.0


@pytest.mark.timeout(60)
def test_emulated_sonars_ping_in_slots_and_send_once_per_cycle() -> None:
    # The firmware's schedule (sonar_slot; OMZ_SONAR_SLOT_MS, OMZ_SONAR_CYCLE_MS): one frame
    # per cycle, in which sonar i was pinged (count - i) slots before the frame was sent.
    timing = sonar_timing(ROBOT.sonar)
    emu = FirmwareEmulator(robot=ROBOT, spec=SPEC, scene=Ramp()).start()
    h = Harness(emu)
    try:
        streaming(h)
        h.run(1.5)
    finally:
        h.close()
        emu.stop()
    sonar = [r for r in h.of(RangeReading) if r.kind == "sonar" and r.valid.all()]
    assert len(sonar) >= 10
    sent = np.array([r.fw_time_us for r in sonar]) * 1e-6
    assert np.median(np.diff(sent)) == pytest.approx(timing.cycle, abs=0.002)
    pinged = np.array([r.ranges for r in sonar]) - 0.3  # the ramp's time at each ping
    age = sent[:, None] - pinged
    assert np.all(np.diff(age, axis=1) < 0)  # in every frame sonar 1 pinged first, then 2, then 3
    # A slot apart, the last one a slot before the frame (the emulator's thread paces slots to
    # a few ms on a loaded machine, so the medians)
    assert np.median(age, axis=0) == pytest.approx(timing.ping_offsets(), abs=0.003)
    # The driver stamps each beam with that same age
    assert all(r.beam_ages.tolist() == pytest.approx(timing.ping_offsets().tolist()) for r in sonar)
