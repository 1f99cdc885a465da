"""Firmware-in-the-loop: the compiled firmware runs on simavr's ATmega2560, UART0 on a pty.

The harness (drivers/simavr/omz_simavr.c) also simulates the motors and encoders (so the PI
loop closes), the HC-SR04 echoes and the IR/battery voltages. Skipped, with the reason, only
when the AVR toolchain or simavr is not installed (drivers/firmware/install_deps.sh).
"""

from __future__ import annotations

import contextlib
import shutil
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import serial

from omnizen.drivers.driver_core import (
    DriverCore,
    EncoderReading,
    FirmwareStatus,
    LinkState,
    RangeReading,
    Reading,
)
from omnizen.drivers.ir_model import IrModel
from omnizen.drivers.protocol import Frame, FrameDecoder, load_spec
from omnizen.drivers.serial_driver import SerialLink
from omnizen.stack.core.robot import load_robot
from omnizen.stack.core.sonar import sonar_timing

ROBOT = load_robot()
SPEC = load_spec()
FW_DIR = Path(__file__).resolve().parents[2] / "drivers" / "firmware"
ELF = FW_DIR / "build" / "omnizen_fw.elf"
HARNESS = FW_DIR / "build" / "omz_simavr"
SONAR_MM = (800, 1500, 2500)
IR_M = (0.15, 0.25, 0.35, 0.45, 0.6, 0.75)
FULL_SPEED = 0.85 * ROBOT.max_wheel_speed  # motor model a bit weaker than the feedforward


def _missing_toolchain() -> str | None:
    needs = {
        "avr-g++": shutil.which("avr-g++"),
        "make": shutil.which("make"),
        "simavr headers": Path("/usr/include/simavr/sim_avr.h").exists() or None,
        "arduino-core-avr": Path("/usr/share/arduino/hardware/arduino/avr/cores/arduino/Arduino.h").exists() or None,
        "pkg-config": shutil.which("pkg-config"),
    }
    missing = [name for name, found in needs.items() if not found]
    return ", ".join(missing) if missing else None


@pytest.fixture(scope="module")
def built() -> None:
    missing = _missing_toolchain()
    if missing:
        pytest.skip(f"firmware toolchain absent ({missing}): run drivers/firmware/install_deps.sh")
    proc = subprocess.run(
        ["make", "-C", str(FW_DIR), "all", "simavr"], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, f"firmware build failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    assert ELF.exists() and HARNESS.exists()


@contextlib.contextmanager
def _running_board(*extra: str) -> Iterator[str]:
    """A running simavr board (harness options `extra` added); yields the pty of its UART0."""
    ir_mv = ",".join(str(int(a * 5000 / 1023)) for a in IrModel().to_adc(IR_M))
    proc = subprocess.Popen(
        [
            str(HARNESS), str(ELF),
            "--counts-per-rev", str(ROBOT.counts_per_wheel_rev),
            "--full-speed", str(FULL_SPEED),
            "--sonar-mm", ",".join(map(str, SONAR_MM)),
            "--ir-mv", ir_mv,
            *extra,
        ],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        pty = None
        assert proc.stdout is not None
        end = time.monotonic() + 10
        while pty is None and time.monotonic() < end:
            line = proc.stdout.readline()
            if not line:
                break
            if line.startswith("omz_simavr: pty "):
                pty = line.split()[-1]
        assert pty, f"harness did not report its pty: {proc.stderr.read() if proc.poll() is not None else ''}"
        yield pty
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def board(built: None) -> Iterator[str]:
    """A running simavr board; yields the pty path of its UART0."""
    with _running_board() as pty:
        yield pty


class Driver:
    def __init__(self, port: str) -> None:
        self.core = DriverCore(SPEC, ROBOT)
        self.link = SerialLink(self.core, port)
        self.readings: list[Reading] = []

    def run(self, seconds: float, command: list[float] | None = None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if command is not None:
                self.link.command(command)
            self.readings += self.link.step()

    def until(self, cond: Callable[[], bool], timeout: float) -> None:
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, f"timed out in {self.core.state}"
            self.readings += self.link.step()

    def of(self, kind: type) -> list:
        return [r for r in self.readings if isinstance(r, kind)]


@pytest.mark.timeout(120)
def test_handshake_with_the_real_firmware(board: str) -> None:
    d = Driver(board)
    try:
        d.until(lambda: d.core.state is LinkState.STREAMING, 5.0)
        hs = d.core.handshake
        assert hs is not None
        assert hs.geometry_hash == ROBOT.geometry_hash()
        assert hs.layout_hash == SPEC.layout_hash()
        assert (hs.wheels, hs.sonars, hs.irs) == (3, ROBOT.sonar.count, ROBOT.ir.count)
        d.run(1.5)
        status = d.of(FirmwareStatus)[-1]
        assert abs(status.battery_mv - 12000) < 100  # harness: 12 V through the 1:3 divider
        # built without the compass add-on (the SBU robot has none): nothing missing, no headings
        assert "compass_missing" not in status.fault_names
        sonar = [r for r in d.of(RangeReading) if r.kind == "sonar"][-1]
        assert sonar.ranges == pytest.approx(np.array(SONAR_MM) / 1000, abs=0.01)
        ir = [r for r in d.of(RangeReading) if r.kind == "ir"][-1]
        assert ir.valid.all() and ir.ranges == pytest.approx(IR_M, rel=0.05)
        # Pings answered (the link's latency itself is benchmarks/bench_driver.py's; simavr on a
        # loaded machine runs slower than the real board).
        assert d.core.latencies and float(np.median(d.core.latencies)) < 0.25
        assert d.core.counters.decoder.errors == 0
    finally:
        d.link.close()


@pytest.mark.timeout(120)
def test_pi_loop_tracks_setpoints_through_the_simulated_wheels(board: str) -> None:
    d = Driver(board)
    try:
        d.until(lambda: d.core.state is LinkState.STREAMING, 5.0)
        w = [5.0, -3.0, 8.0]
        d.run(2.0, command=w)
        enc = d.of(EncoderReading)
        late = np.array([r.speeds for r in enc[-30:]])  # the last 0.3 s
        assert late.mean(axis=0) == pytest.approx(w, abs=0.25)
        assert d.core.fw_status is not None and "stall" not in d.core.fw_status.fault_names
        d.link.stop_motion()
        d.run(0.6)
        assert np.abs(d.of(EncoderReading)[-1].speeds).max() < 0.3
        assert "stopped" in d.of(FirmwareStatus)[-1].fault_names
    finally:
        d.link.close()


def _raw_session(port: str) -> tuple[serial.SerialBase, FrameDecoder]:
    ser = serial.serial_for_url(port, baudrate=SPEC.default_baud, timeout=0.02)
    dec = FrameDecoder(SPEC)
    end = time.monotonic() + 5
    while time.monotonic() < end:
        ser.write(SPEC.encode("hello", 0, protocol_version=SPEC.version))
        if any(f.name == "hello_ack" for f in dec.feed(ser.read(4096))):
            return ser, dec
    raise AssertionError("no HELLO_ACK from the firmware")


def _collect(ser: serial.SerialBase, dec: FrameDecoder, seconds: float) -> list[Frame]:
    out: list[Frame] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out += dec.feed(ser.read(4096))
    return out


@pytest.mark.timeout(120)
def test_firmware_watchdog_stops_the_motors(board: str) -> None:
    ser, dec = _raw_session(board)
    try:
        ser.write(SPEC.encode("setpoint", 1, wheel_speed=(6.0, 6.0, 6.0)))
        # The setpoint clears the watchdog (status frames from before it arrived may still
        # show it tripped since the boot: on a loaded machine it can take a while).
        early = _collect(ser, dec, 0.5)
        assert any(not f["faults"] & SPEC.fault_mask("watchdog") for f in early if f.name == "status")
        frames = early + _collect(ser, dec, 1.5)  # no more setpoints: the 250 ms watchdog must trip
        cleared = next(i for i, f in enumerate(frames)
                       if f.name == "status" and not f["faults"] & SPEC.fault_mask("watchdog"))
        frames = frames[cleared:]
        status = [f for f in frames if f.name == "status"]
        assert any(f["faults"] & SPEC.fault_mask("watchdog") for f in status)
        enc = [f for f in frames if f.name == "encoders"]
        tail = np.array([f["counts"] for f in enc[-10:]])
        assert np.abs(tail[-1] - tail[0]).max() <= 2  # wheels at rest again (coasting out)
        assert np.abs(tail[-1]).min() > 50  # ...after having turned
    finally:
        ser.close()


@pytest.mark.timeout(120)
def test_firmware_counts_bad_frames_and_keeps_answering(board: str) -> None:
    ser, dec = _raw_session(board)
    try:
        good = bytearray(SPEC.encode("ping", 3, token=77))
        bad = bytes(good[:-3]) + bytes([good[-3] ^ 0x01]) + bytes(good[-2:])  # CRC byte flipped
        ser.write(bad * 3 + b"\x17\x42\x99" + b"\x00" + bytes(good))
        frames = _collect(ser, dec, 0.5)
        assert any(f.name == "pong" and f["token"] == 77 for f in frames)
        status = [f for f in frames if f.name == "status"][-1]
        assert status["rx_crc_errors"] + status["rx_bad_frames"] >= 4
        assert status["rx_crc_errors"] >= 3
    finally:
        ser.close()


@pytest.mark.timeout(120)
def test_firmware_built_for_other_geometry_is_refused(board: str, tmp_path: Path) -> None:
    """A robot.toml edited after flashing (another gearbox) must not drive this firmware."""
    text = Path(ROBOT.source).read_text().replace("gear_ratio = 27.0", "gear_ratio = 30.0", 1)
    assert "gear_ratio = 30.0" in text
    (tmp_path / "robot.toml").write_text(text)
    other = load_robot(tmp_path / "robot.toml")
    core = DriverCore(load_spec(other), other)
    link = SerialLink(core, board)
    events: list[Reading] = []
    try:
        end = time.monotonic() + 5
        while core.state is not LinkState.MISMATCH and time.monotonic() < end:
            link.command([3.0, 3.0, 3.0])
            events += link.step()
        assert core.state is LinkState.MISMATCH
        assert any("geometry hash" in getattr(e, "message", "") for e in events)
        assert core.counters.setpoints_sent == 0
    finally:
        link.close()


@pytest.mark.timeout(120)
def test_firmware_sonar_schedule_is_the_shared_one(built: None, tmp_path: Path) -> None:
    """The real firmware's pings (the harness logs each trigger in simulated µs) and SONAR
    frames (stamped with the firmware's micros()) follow omnizen.stack.core.sonar's schedule,
    which the simulator, the emulator and the driver's beam stamps use."""
    timing = sonar_timing(ROBOT.sonar)
    log = tmp_path / "triggers.txt"
    with _running_board("--trigger-log", str(log)) as pty:
        d = Driver(pty)
        try:
            d.until(lambda: d.core.state is LinkState.STREAMING, 5.0)
            d.run(1.5)
        finally:
            d.link.close()
    pings = np.array([[int(v) for v in line.split()] for line in log.read_text().splitlines()])
    beam, at_us = pings[:, 0], pings[:, 1]
    n = ROBOT.sonar.count
    assert len(pings) > 30
    # one sonar per slot, in index order (after boot the first slot pings sonar 2: sonar_slot
    # first "reads" sonar 1, which no slot pinged yet), a slot apart
    assert beam.tolist() == [(beam[0] + k) % n for k in range(len(beam))]
    assert np.abs(np.diff(at_us) - timing.slot_ms * 1000).max() < 1500  # the loop polls millis()
    frames = [r for r in d.of(RangeReading) if r.kind == "sonar"]
    assert len(frames) >= 10
    sent = np.array([r.fw_time_us for r in frames])
    assert np.abs(np.diff(sent) - timing.cycle_ms * 1000).max() < 1500  # one frame per cycle
    for r in frames[1:]:
        # each beam's last ping before the frame is its age before it (the driver's beam stamps)
        last = np.array([at_us[(beam == i) & (at_us < r.fw_time_us)].max() for i in range(n)])
        assert r.fw_time_us - last == pytest.approx(r.beam_ages * 1e6, abs=1500)
        assert r.ranges == pytest.approx(np.array(SONAR_MM) / 1000, abs=0.01)
    assert frames[-1].beam_ages == pytest.approx(timing.ping_offsets())
