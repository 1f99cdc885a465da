"""`omnizen driver ...`: probe a robot's serial link, run the emulator, regenerate headers.

    omnizen driver probe --port /dev/ttyACM0 [--duration 3]   # handshake, latency, rates
    omnizen driver emulate --link /tmp/omnizen-tty            # a fake robot on a pty
    omnizen driver codegen [--check]                          # firmware headers from the spec

`main_driver(argv)` is the entry point (argv without the leading "driver").
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections import defaultdict
from typing import TextIO

import numpy as np

from omnizen.drivers import codegen, emulator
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
from omnizen.drivers.protocol import load_spec
from omnizen.drivers.serial_driver import SerialLink
from omnizen.stack.core.robot import load_robot
from omnizen.stack.runtime.errors import ConfigError

EXIT_OK, EXIT_MISMATCH, EXIT_NO_LINK = 0, 1, 2


def _kind(r: Reading) -> str:
    if isinstance(r, RangeReading):
        return r.kind
    return {EncoderReading: "encoders", CompassReading: "compass", FirmwareStatus: "status"}.get(type(r), "")


def probe(port: str, baud: int | None, duration: float, robot_path: str | None, out: TextIO) -> int:
    """Open the port, handshake, listen for `duration` s, print what the link does."""
    robot = load_robot(robot_path)
    spec = load_spec(robot)
    logging.getLogger("omnizen.drivers.serial_driver").setLevel(logging.ERROR)  # reported below instead
    core = DriverCore(spec, robot, DriverConfig(ping_period=0.1, reopen_after=max(duration, 1.0)))
    link = SerialLink(core, port, baud)
    print(f"port {port} @ {link.baud} baud, robot {robot.name} ({robot.source})", file=out)
    arrivals: dict[str, list[float]] = defaultdict(list)
    events: list[LinkEvent] = []
    end = time.monotonic() + duration
    try:
        while time.monotonic() < end:
            for r in link.step():
                if isinstance(r, LinkEvent):
                    events.append(r)
                elif _kind(r):
                    arrivals[_kind(r)].append(time.monotonic())
            if core.state is LinkState.MISMATCH:
                break
    finally:
        link.close()
    hs = core.handshake
    if hs is None:
        why = link.last_error or "no answer to HELLO"
        print(f"handshake: FAILED ({why})", file=out)
        return EXIT_NO_LINK
    causes = "+".join(n for n, b in spec.reset_cause.items() if hs.reset_cause >> b & 1) or "none"
    geometry = "matches" if hs.geometry_hash == robot.geometry_hash() else "MISMATCH with"
    print(
        f"handshake: protocol {hs.protocol_version} (host {spec.version}), firmware build "
        f"{hs.firmware_build:#010x}, layout {hs.layout_hash:#010x}, reset cause {causes}",
        file=out,
    )
    print(f"geometry hash {hs.geometry_hash:#010x} {geometry} {robot.source}", file=out)
    for e in events:
        if e.level != "info":
            print(f"{e.level}: {e.message}", file=out)
    if core.state is LinkState.MISMATCH:
        return EXIT_MISMATCH
    lat = np.array(core.latencies) * 1000
    if lat.size:
        print(
            f"latency: round trip median {np.median(lat):.1f} ms, p95 {np.percentile(lat, 95):.1f} ms, "
            f"max {lat.max():.1f} ms ({lat.size} pings)",
            file=out,
        )
    else:
        print("latency: no PONG received", file=out)
    rates = []
    for kind in ("encoders", "sonar", "ir", "compass", "status"):
        t = arrivals.get(kind, [])
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 2 and t[-1] > t[0] else 0.0
        rates.append(f"{kind} {rate:.1f} Hz" if rate else f"{kind} -")
    print("rates: " + ", ".join(rates), file=out)
    fw = core.fw_status
    if fw is not None:
        print(
            f"firmware: faults [{', '.join(fw.fault_names) or 'none'}], battery {fw.battery_mv} mV, "
            f"rx {fw.rx_frames} frames / {fw.rx_crc_errors} CRC errors, loop max {fw.loop_max_us} us",
            file=out,
        )
    d = core.counters.decoder
    print(f"host: {d.frames} frames, {d.crc_errors} CRC errors, {d.errors} bad, {core.counters.rx_lost} lost", file=out)
    return EXIT_OK


def main_driver(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="omnizen driver", description="Hardware driver tools.")
    sub = parser.add_subparsers(dest="verb", required=True)
    p = sub.add_parser("probe", help="handshake with the robot, print latency and sensor rates")
    p.add_argument("--port", default="/dev/ttyACM0", help="serial device, pty or pyserial URL")
    p.add_argument("--baud", type=int, default=None, help="default: the protocol's 115200")
    p.add_argument("--duration", type=float, default=3.0, help="seconds to listen")
    p.add_argument("--robot", default=None, help="robot.toml (default: the shipped one)")
    e = sub.add_parser("emulate", help="run the firmware emulator on a pty")
    e.add_argument("--link", default="/tmp/omnizen-emulator", help="symlink to create for the pty")
    e.add_argument("--robot", default=None)
    c = sub.add_parser("codegen", help="regenerate (or --check) the firmware headers")
    c.add_argument("--check", action="store_true")
    args = parser.parse_args(argv)
    try:
        if args.verb == "probe":
            return probe(args.port, args.baud, args.duration, args.robot, sys.stdout)
        if args.verb == "emulate":
            return emulator.main(["--link", args.link] + (["--robot", args.robot] if args.robot else []))
        return codegen.main(["--check"] if args.check else [])
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_MISMATCH


if __name__ == "__main__":
    sys.exit(main_driver())
