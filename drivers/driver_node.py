"""The hardware driver node: the real robot behind the same topics as the simulator.

Inputs:  cmd/wheels (WheelSpeeds, rad/s).
Outputs: sensors/encoders, sensors/sonar, sensors/ir, sensors/compass (frame base_link),
         status/<name> (link state and counters, once a second).

Swapping `omnizen.sim.sim_node:SimNode` for `omnizen.drivers.driver_node:DriverNode` in a group config
is all it takes to run a stack on the robot. The serial link runs on its own thread
(`SerialLink`); readings come back to the executor thread through `call_soon`.

Timeouts (deadman, link loss) run on the link thread's monotonic wall clock, never on sim
time: on hardware there is no simulator, and a clock that stood still would disarm the
deadman.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from omnizen.drivers.driver_core import (
    CompassReading,
    DriverConfig,
    DriverCore,
    EncoderReading,
    FirmwareStatus,
    LinkEvent,
    LinkState,
    RangeReading,
    Reading,
)
from omnizen.drivers.ir_model import IrModel
from omnizen.drivers.protocol import load_spec
from omnizen.drivers.serial_driver import SerialLink
from omnizen.stack.core.robot import declare_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.node import Node


class DriverNode(Node):
    """Serial driver for the Arduino Mega firmware (see the module docstring)."""

    def __init__(self, name: str = "driver", **kw: Any) -> None:
        super().__init__(name, **kw)
        port = self.declare_param("port", "/dev/ttyACM0", "serial device, pty or pyserial URL")
        baud = self.declare_param("baud", 0, "baud rate (0: the protocol's default, 115200)")
        self.robot = declare_robot(self)
        config = self.declare_params(DriverConfig)
        ir_model = self.declare_params(IrModel, prefix="ir_")
        status_period = self.declare_param("status_period", 1.0, "s between status/<name> reports")
        self.spec = load_spec(self.robot)
        variance = self.declare_param(
            "compass_variance", self.robot.compass_noise_std**2, "rad², reported with each heading"
        )
        self.compass_variance = float(variance)
        self.core = DriverCore(
            self.spec, self.robot, config, ir_model
        )
        self.link = SerialLink(self.core, str(port), int(baud) or None, on_reading=self._from_link)
        self.encoders = self.publisher("sensors/encoders", frame="base_link")
        self.sonar = self.publisher("sensors/sonar", frame="base_link")
        self.ir = self.publisher("sensors/ir", frame="base_link")
        self.compass = self.publisher("sensors/compass", frame="base_link")
        self.status = self.publisher(f"status/{name}", msgs.Status)
        self.subscribe("cmd/wheels", self.on_wheels)
        self.timer(float(status_period), self.publish_status)
        self.published: dict[str, int] = {"encoders": 0, "sonar": 0, "ir": 0, "compass": 0}

    # ------------------------------------------------------------------ lifecycle
    def on_start(self) -> None:
        self.log.info("driver starting", port=self.link.port_name, baud=self.link.baud)
        self.link.start()

    def on_shutdown(self) -> None:
        self.link.close()  # sends STOP (reason shutdown) while the link is up

    # ------------------------------------------------------------------ inputs
    def on_wheels(self, msg: msgs.WheelSpeeds) -> None:
        self.link.command(msg.speeds.tolist())

    def _from_link(self, reading: Reading) -> None:
        """Called on the link thread: hand the reading to the executor."""
        self.call_soon(lambda: self.handle(reading))

    # ------------------------------------------------------------------ outputs
    def handle(self, r: Reading) -> None:
        """Publish one reading (executor thread)."""
        if isinstance(r, EncoderReading):
            self.encoders.publish(msgs.Encoders(angles=r.angles, speeds=r.speeds))
            self.published["encoders"] += 1
        elif isinstance(r, RangeReading):
            sensor = self.robot.sonar if r.kind == "sonar" else self.robot.ir
            pub = self.sonar if r.kind == "sonar" else self.ir
            stamp = self.now()  # the frame's arrival: each beam was measured its age before
            pub.publish(
                msgs.Ranges(
                    ranges=r.ranges, valid=r.valid, yaw=np.asarray(sensor.yaw), beam_stamps=stamp - r.beam_ages,
                    min_range=sensor.min_range, max_range=sensor.max_range, cone=sensor.cone,
                ),
                stamp=stamp,
            )
            self.published[r.kind] += 1
        elif isinstance(r, CompassReading):
            self.compass.publish(msgs.Compass(yaw=r.heading, variance=self.compass_variance))
            self.published["compass"] += 1
        elif isinstance(r, LinkEvent):
            log = {"info": self.log.info, "warn": self.log.warning, "error": self.log.error}[r.level]
            log(r.message, link=r.state.value)
        elif isinstance(r, FirmwareStatus):
            pass  # summarised in publish_status

    def publish_status(self) -> None:
        c = self.core.counters
        fw = self.core.fw_status
        state = self.core.state
        level = "ok" if state is LinkState.STREAMING else "error" if state is LinkState.MISMATCH else "warn"
        faults = ", ".join(fw.fault_names) if fw is not None and state is LinkState.STREAMING else ""
        if faults and level == "ok" and set(fw.fault_names if fw else ()) - {"watchdog", "stopped", "compass_missing"}:
            level = "warn"
        counters: dict[str, float] = {
            "connects": c.connects, "handshakes": c.handshakes, "links_lost": c.links_lost,
            "rx_frames": c.decoder.frames, "rx_crc_errors": c.decoder.crc_errors,
            "rx_errors": c.decoder.errors, "rx_lost": c.rx_lost, "tx_frames": c.tx_frames,
            "deadman_trips": c.deadman_trips, "rx_rejected": c.rx_rejected,
            **{f"published_{k}": v for k, v in self.published.items()},
        }
        if self.core.latencies:
            counters["latency_ms"] = 1000 * float(np.median(self.core.latencies))
        if fw is not None:
            counters.update(fw_faults=fw.faults, fw_rx_crc_errors=fw.rx_crc_errors, battery_mv=fw.battery_mv)
        message = f"{state.value} on {self.link.port_name}" + (f"; faults: {faults}" if faults else "")
        self.status.publish(msgs.Status(node=self.name, level=level, message=message, counters=counters))
