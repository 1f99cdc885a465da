"""Serial driver speed: codec cost per frame, core cost per reading, link round trips.

Run: .venv/bin/python benchmarks/bench_driver.py  → benchmarks/results/driver.md and .json

Round trips (PING → PONG) are measured over a real pty: against the Python emulator, and
against the compiled firmware on simavr when `make -C drivers/firmware all simavr` has been
run (skipped otherwise). The simavr number includes the simulated 115200-baud UART.
"""

from __future__ import annotations

import json
import platform
import subprocess
import time
import timeit
from pathlib import Path

import numpy as np
import serial

from omnizen.drivers.driver_core import DriverCore
from omnizen.drivers.emulator import FirmwareEmulator
from omnizen.drivers.protocol import FrameDecoder, load_spec
from omnizen.stack.core.robot import load_robot

RESULTS = Path(__file__).parent / "results"
FW = Path(__file__).resolve().parents[1] / "drivers" / "firmware" / "build"


def per_call_us(fn, number: int) -> float:
    """Best of 5 repeats, microseconds per call."""
    return min(timeit.repeat(fn, number=number, repeat=5)) / number * 1e6


def round_trips(port: str, n: int = 300) -> dict[str, float]:
    spec = load_spec()
    ser = serial.serial_for_url(port, baudrate=spec.default_baud, timeout=0.5)
    dec = FrameDecoder(spec)
    ser.write(spec.encode("hello", 0, protocol_version=spec.version))
    time.sleep(0.2)
    ser.reset_input_buffer()
    rtts = []
    for k in range(n):
        t0 = time.perf_counter()
        ser.write(spec.encode("ping", k & 0xFF, token=k))
        done = False
        while not done and time.perf_counter() - t0 < 0.5:
            done = any(f.name == "pong" and f["token"] == k for f in dec.feed(ser.read(max(1, ser.in_waiting))))
        if done:
            rtts.append(time.perf_counter() - t0)
        time.sleep(0.005)
    ser.close()
    a = np.array(rtts) * 1e3
    return {"samples": len(a), "p50_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max())}


def main() -> None:
    robot = load_robot()
    spec = load_spec()
    enc = spec.encode("encoders", 1, time_us=123456, counts=(1000, -2000, 3000))
    sp_values = {"wheel_speed": (1.5, -2.5, 3.5)}
    dec = FrameDecoder(spec)
    burst = b"".join(spec.encode("encoders", k & 0xFF, time_us=k * 10_000, counts=(k, -k, 2 * k)) for k in range(1000))
    core = DriverCore(spec, robot)
    core.on_connected(0.0)
    core.feed(spec.encode("hello_ack", 0, protocol_version=spec.version, firmware_build=0,
                          layout_hash=spec.layout_hash(), geometry_hash=robot.geometry_hash(),
                          wheels=3, sonars=robot.sonar.count, irs=robot.ir.count, reset_cause=0), 0.0)
    t = {"k": 0}

    def core_step() -> None:
        t["k"] += 1
        k = t["k"]
        core.feed(spec.encode("encoders", k & 0xFF, time_us=k * 10_000, counts=(k, -k, 0)), k * 0.01)

    rows = {
        "encode SETPOINT frame (us)": per_call_us(lambda: spec.encode("setpoint", 3, sp_values), 5000),
        "decode ENCODERS frame (us)": per_call_us(lambda: dec.feed(enc), 5000),
        "decode 1000-frame burst (us per frame)": per_call_us(lambda: dec.feed(burst), 5) / 1000,
        "DriverCore: ENCODERS frame -> reading, incl. encode (us)": per_call_us(core_step, 2000),
    }
    link: dict[str, dict[str, float]] = {}
    with FirmwareEmulator(robot=robot) as emu:
        link["emulator (pty)"] = round_trips(emu.port)
    elf, harness = FW / "omnizen_fw.elf", FW / "omz_simavr"
    if elf.exists() and harness.exists():
        proc = subprocess.Popen([str(harness), str(elf)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout is not None
            pty = next(line.split()[-1] for line in proc.stdout if line.startswith("omz_simavr: pty"))
            link["firmware on simavr (pty, simulated UART)"] = round_trips(pty)
        finally:
            proc.terminate()
            proc.wait(5)
    RESULTS.mkdir(exist_ok=True)
    env = f"{platform.python_implementation()} {platform.python_version()}, {platform.machine()}"
    lines = [
        "# Serial driver benchmark",
        "",
        f"Machine: {env}. Produced by `benchmarks/bench_driver.py`.",
        "",
        "| operation | time |",
        "| --- | --- |",
        *[f"| {k} | {v:.1f} |" for k, v in rows.items()],
        "",
        "PING → PONG round trip over a pty (300 pings, 5 ms apart):",
        "",
        "| peer | p50 ms | p99 ms | max ms |",
        "| --- | --- | --- | --- |",
        *[f"| {k} | {v['p50_ms']:.2f} | {v['p99_ms']:.2f} | {v['max_ms']:.2f} |" for k, v in link.items()],
        "",
    ]
    (RESULTS / "driver.md").write_text("\n".join(lines))
    (RESULTS / "driver.json").write_text(json.dumps({"codec": rows, "round_trip": link}, indent=2))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
