"""A firmware emulator behind a pseudo-terminal, so the real pyserial path runs in tests.

It behaves like `firmware/omnizen_fw/omnizen_fw.ino` as seen from the serial port: it answers
HELLO, streams encoders / sonar / IR / compass / status at the firmware's rates once a host has
said HELLO (the sonars one per slot of `omnizen.stack.core.sonar.sonar_timing`, one SONAR frame
per full cycle, as the firmware's sonar_slot does), follows SETPOINTs with first-order motor dynamics, stops on STOP and when its
250 ms watchdog expires, and answers PING. Sensor values come from a scripted scene (by
default a rectangular room the emulated robot drives around in, using the reference
kinematics). Test hooks inject garbage, drop and restore the port, freeze or reset the
"board".

The host opens `emulator.port` (a stable symlink to the current pty, like a udev
/dev/serial/by-id link); `drop_port()` closes the pty so the host sees the device vanish,
and `restore_port()` makes a new one behind the same link.

    python -m omnizen.drivers.emulator --link /tmp/omnizen-tty   # stand-alone, for launches
"""

from __future__ import annotations

import argparse
import math
import os
import select
import signal
import tempfile
import threading
import time
import tty
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from omnizen.drivers.ir_model import IrModel
from omnizen.drivers.protocol import Frame, FrameDecoder, ProtocolSpec, load_spec
from omnizen.stack.core.geometry import rotate_xy, wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import RangeSensorSpec, RobotSpec, load_robot
from omnizen.stack.core.sonar import fan_offsets, incidence, nearest_echo, sonar_timing
from omnizen.stack.runtime.lifecycle import StopFlag

FloatArray = npt.NDArray[np.float64]


class Scene(Protocol):
    """Where the sensor values come from: ranges (m, inf = no echo) and heading (rad)."""

    def ranges(self, t: float, pose: FloatArray, sensor: RangeSensorSpec) -> FloatArray: ...

    def heading(self, t: float, pose: FloatArray) -> float: ...


@dataclass
class BoxRoom:
    """An empty rectangular room centred on the origin; the robot starts at its centre.

    Each sensor casts its fan (`fan_offsets`) from its mount on the rim; the reading is the
    nearest ray that echoes under the sensor's incidence rule (`nearest_echo`, the
    simulator's rule: a sonar ray meeting a wall more than max_incidence from its normal
    hears nothing).
    """

    half_x: float = 2.0
    half_y: float = 1.5
    heading_offset: float = 0.0  # compass reading minus the true yaw

    def ranges(self, t: float, pose: FloatArray, sensor: RangeSensorSpec) -> FloatArray:
        boresight = pose[2] + np.asarray(sensor.yaw)  # sensors sit on the rim, facing outward
        x = pose[0] + sensor.mount_radius * np.cos(boresight)
        y = pose[1] + sensor.mount_radius * np.sin(boresight)
        a = boresight[:, None] + fan_offsets(sensor)[None, :]  # (sensors, rays)
        c, s = np.cos(a), np.sin(a)
        with np.errstate(divide="ignore", invalid="ignore"):
            tx = np.where(c > 1e-12, (self.half_x - x[:, None]) / c,
                          np.where(c < -1e-12, (-self.half_x - x[:, None]) / c, np.inf))
            ty = np.where(s > 1e-12, (self.half_y - y[:, None]) / s,
                          np.where(s < -1e-12, (-self.half_y - y[:, None]) / s, np.inf))
        d = np.maximum(np.minimum(tx, ty), 0.0)
        # The walls' normals: along x for the end walls, along y for the side walls.
        normals = np.where((tx <= ty)[..., None], np.array([1.0, 0.0]), np.array([0.0, 1.0]))
        angles = incidence(np.stack([c, s], axis=-1), normals)
        out = np.array([nearest_echo(d[i], angles[i], sensor.max_incidence) for i in range(len(d))])
        return np.where(out <= sensor.max_range, out, np.inf)

    def heading(self, t: float, pose: FloatArray) -> float:
        return wrap_angle(float(pose[2]) + self.heading_offset)


class FirmwareEmulator:
    """The firmware's serial behaviour, on a thread, behind a pty."""

    def __init__(
        self,
        robot: RobotSpec | None = None,
        spec: ProtocolSpec | None = None,
        scene: Scene | None = None,
        link: str | Path | None = None,
        motor_tau: float = 0.05,
        ir_model: IrModel | None = None,
        firmware_build: int = 0xE0E0E0E0,
        geometry_hash: int | None = None,
        clock_start_us: int = 0,
        compass: bool = False,
    ) -> None:
        """`compass`: the board has the optional HMC5883L (the firmware built with
        HAS_COMPASS=1) and streams COMPASS frames; the SBU robot has none."""
        self.robot = robot or load_robot()
        self.compass = compass
        self.spec = spec or load_spec(robot)
        self.scene: Scene = scene or BoxRoom()
        self.kin = OmniKinematics.from_robot(self.robot)
        self.ir_model = ir_model or IrModel()
        self.motor_tau = motor_tau
        self.firmware_build = firmware_build
        self.geometry_hash = self.robot.geometry_hash() if geometry_hash is None else geometry_hash
        self.clock_start_us = clock_start_us
        if link is None:
            self._tmpdir: tempfile.TemporaryDirectory[str] | None = tempfile.TemporaryDirectory(prefix="omz-emu-")
            link = Path(self._tmpdir.name) / "ttyOMZ0"
        else:
            self._tmpdir = None
        self.port = str(link)
        n = len(self.robot.wheel_angles)
        timing = self.spec.timing
        self.sonar_timing = sonar_timing(self.robot.sonar)
        self.periods = {  # s
            "encoders": timing["encoder_period_ms"] / 1000,
            "ir": timing["ir_period_ms"] / 1000,
            "status": timing["status_period_ms"] / 1000,
            "compass": timing["compass_period_ms"] / 1000,
            "sonar_slot": self.sonar_timing.slot,
        }
        self.watchdog = timing["watchdog_ms"] / 1000
        self._lock = threading.RLock()
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._running = threading.Event()
        self._decoder = FrameDecoder(self.spec)
        # --- observable state (read under the lock or after stop())
        self.received: Counter[str] = Counter()  # frames from the host, by name
        self.sent: Counter[str] = Counter()
        self.setpoint = np.zeros(n)  # rad/s being tracked
        self.wheel_speed = np.zeros(n)  # rad/s, actual
        self.wheel_angle = np.zeros(n)  # rad
        self.pose = np.zeros(3)  # x, y, yaw in the room
        self.faults = 0
        self.last_stop_reason: int | None = None
        self.frozen = False  # a hung board: reads nothing, sends nothing
        self.streaming = False  # a host said HELLO since boot
        self._reset_state()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> FirmwareEmulator:
        self._open_pty()
        self._running.set()
        self._thread = threading.Thread(target=self._run, name="firmware-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(2.0)
            self._thread = None
        with self._lock:
            self._close_pty()
        if self._tmpdir is not None:
            self._tmpdir.cleanup()
            self._tmpdir = None

    def __enter__(self) -> FirmwareEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ test hooks
    def inject(self, data: bytes) -> None:
        """Write raw bytes to the host (garbage, half frames...)."""
        with self._lock:
            if self._master is not None:
                os.write(self._master, data)

    def drop_port(self) -> None:
        """Unplug: the pty disappears (the host's reads fail) and the link path dangles."""
        with self._lock:
            self._close_pty()
            self.streaming = False

    def restore_port(self) -> None:
        """Replug: a new pty behind the same link path; the board rebooted (USB reset)."""
        with self._lock:
            self._reset_state()
            self._open_pty()

    def reboot(self) -> None:
        """Reset the board without dropping the port: silence until the next HELLO."""
        with self._lock:
            self._reset_state()

    def freeze(self, frozen: bool = True) -> None:
        with self._lock:
            self.frozen = frozen

    @property
    def host_crc_errors(self) -> int:
        return self._decoder.stats.crc_errors

    def fault_set(self, name: str) -> bool:
        return bool(self.faults >> self.spec.faults[name] & 1)

    # ------------------------------------------------------------------ internals
    def _reset_state(self) -> None:
        self._t0 = time.monotonic() - self.clock_start_us * 1e-6
        self._tx_seq = 0
        self._last_setpoint_t = -math.inf
        self._next = dict.fromkeys(self.periods, 0.0)
        self._sonar_next = 0  # the sonar the next slot pings
        self._sonar_pings = 0
        self._sonar_mm = [self.spec.values["sonar_no_echo"]] * self.robot.sonar.count
        self.setpoint[:] = 0.0
        self.wheel_speed[:] = 0.0
        self.wheel_angle[:] = 0.0
        self.faults = 0
        self.streaming = False
        self._decoder.reset()
        self._reset_cause = 1 << self.spec.reset_cause["external"]
        self._last_step = time.monotonic()

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        link = Path(self.port)
        tmp = link.with_name(link.name + ".new")
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(link)

    def _close_pty(self) -> None:
        link = Path(self.port)
        if link.is_symlink():
            link.unlink()
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None

    def _now_us(self) -> int:
        return int((time.monotonic() - self._t0) * 1e6) & 0xFFFFFFFF

    def _send(self, name: str, **values: object) -> None:
        if self._master is None:
            return
        frame = self.spec.encode(name, self._tx_seq, values)
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        try:
            os.write(self._master, frame)
            self.sent[name] += 1
        except BlockingIOError:
            pass  # the host is not reading: the bytes are lost, as on a real UART
        except OSError:
            pass

    def _run(self) -> None:
        while self._running.is_set():
            master = self._master
            if master is None:
                time.sleep(0.002)
                with self._lock:
                    self._step_physics()
                continue
            try:
                readable, _, _ = select.select([master], [], [], 0.001)
            except (OSError, ValueError):
                readable = []
            with self._lock:
                if self._master is None or self._master != master:
                    continue
                data = b""
                if readable and not self.frozen:
                    try:
                        data = os.read(master, 4096)
                    except (BlockingIOError, OSError):
                        data = b""
                for frame in self._decoder.feed(data):
                    self._handle(frame)
                self._step_physics()
                if self.streaming and not self.frozen:
                    self._stream()

    def _handle(self, frame: Frame) -> None:
        self.received[frame.name] += 1
        if frame.name == "hello":
            self.streaming = True
            self.faults &= ~self.spec.fault_mask("brownout", "rx_overflow")
            self._send(
                "hello_ack",
                protocol_version=self.spec.version,
                firmware_build=self.firmware_build,
                layout_hash=self.spec.layout_hash(),
                geometry_hash=self.geometry_hash,
                wheels=len(self.robot.wheel_angles),
                sonars=self.robot.sonar.count,
                irs=self.robot.ir.count,
                reset_cause=self._reset_cause,
            )
        elif frame.name == "setpoint":
            self.setpoint[:] = frame["wheel_speed"]
            self._last_setpoint_t = time.monotonic()
            self._set_fault("watchdog", False)
            self._set_fault("stopped", False)
        elif frame.name == "stop":
            self.setpoint[:] = 0.0
            self.last_stop_reason = frame["reason"]
            self._last_setpoint_t = -math.inf
            self._set_fault("stopped", True)
        elif frame.name == "ping":
            self._send("pong", token=frame["token"], time_us=self._now_us())

    def _set_fault(self, name: str, on: bool) -> None:
        bit = 1 << self.spec.faults[name]
        old = self.faults
        self.faults = (self.faults | bit) if on else (self.faults & ~bit)
        if old != self.faults and self.streaming:
            self._next["status"] = 0.0  # report at once

    def _step_physics(self) -> None:
        now = time.monotonic()
        dt = min(now - self._last_step, 0.05)
        self._last_step = now
        if now - self._last_setpoint_t > self.watchdog and np.any(self.setpoint != 0.0):
            self.setpoint[:] = 0.0
            self._set_fault("watchdog", True)
        target = np.clip(self.setpoint, -self.robot.max_wheel_speed, self.robot.max_wheel_speed)
        self.wheel_speed += (target - self.wheel_speed) * (1.0 - math.exp(-dt / self.motor_tau))
        self.wheel_angle += self.wheel_speed * dt
        body = self.kin.forward_body(self.wheel_speed)
        world = rotate_xy(body * dt, self.pose[2])
        self.pose = np.array([self.pose[0] + world[0], self.pose[1] + world[1], wrap_angle(self.pose[2] + world[2])])

    def _due(self, name: str, now: float) -> bool:
        """The firmware's due(): fixed rate; having fallen a period behind, skip (no burst)."""
        if now < self._next[name]:
            return False
        self._next[name] += self.periods[name]
        if now >= self._next[name]:
            self._next[name] = now + self.periods[name]
        return True

    def _sonar_slot(self, t: float, t_us: int) -> None:
        """The firmware's sonar_slot: once the last sonar's slot is over, send the cycle; then
        ping the next sonar (measured at once: the echo's flight time is not modelled)."""
        n = self.robot.sonar.count
        i = self._sonar_next
        if i == 0 and self._sonar_pings >= n:
            self._send("sonar", time_us=t_us, range_mm=tuple(self._sonar_mm))
        r = float(self.scene.ranges(t, self.pose, self.robot.sonar)[i])
        self._sonar_mm[i] = int(np.rint(r * 1000)) if math.isfinite(r) else self.spec.values["sonar_no_echo"]
        self._sonar_pings += 1
        self._sonar_next = (i + 1) % n

    def _stream(self) -> None:
        now = time.monotonic()
        t = now - self._t0
        t_us = self._now_us()
        if self._due("encoders", now):
            counts = np.floor(self.wheel_angle * self.robot.counts_per_wheel_rev / (2 * math.pi))
            wrapped = ((counts.astype(np.int64) + (1 << 31)) % (1 << 32)) - (1 << 31)
            self._send("encoders", time_us=t_us, counts=tuple(int(c) for c in wrapped))
        if self._due("sonar_slot", now):
            self._sonar_slot(t, t_us)
        if self._due("ir", now):
            r = self.scene.ranges(t, self.pose, self.robot.ir)
            adc = np.where(np.isfinite(r), self.ir_model.to_adc(np.where(np.isfinite(r), r, 0.0)), 0)
            self._send("ir", time_us=t_us, adc=tuple(int(v) for v in adc))
        if self.compass and self._due("compass", now):
            self._send("compass", time_us=t_us, heading=self.scene.heading(t, self.pose))
        if self._due("status", now):
            self._send(
                "status",
                time_us=t_us,
                faults=self.faults,
                stall_mask=0,
                rx_frames=self._decoder.stats.frames & 0xFFFF,
                rx_crc_errors=self._decoder.stats.crc_errors & 0xFFFF,
                rx_bad_frames=(self._decoder.stats.errors - self._decoder.stats.crc_errors) & 0xFFFF,
                battery_mv=12000,
                loop_max_us=150,
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run the omnizen firmware emulator on a pty.")
    parser.add_argument("--link", default="/tmp/omnizen-emulator", help="symlink to the pty (the port to open)")
    parser.add_argument("--robot", help="robot.toml (default: the shipped one)")
    args = parser.parse_args(argv)
    robot = load_robot(args.robot) if args.robot else None
    emu = FirmwareEmulator(robot=robot, link=args.link).start()
    print(f"emulator: port {emu.port}", flush=True)
    stop = StopFlag()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    stop.wait()
    emu.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
