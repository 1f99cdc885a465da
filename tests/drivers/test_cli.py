"""`omnizen driver probe` against the emulator, a mismatched emulator and a missing port."""

from __future__ import annotations

import pytest

from omnizen.drivers.cli import EXIT_MISMATCH, EXIT_NO_LINK, EXIT_OK, main_driver
from omnizen.drivers.emulator import FirmwareEmulator


@pytest.mark.timeout(60)
def test_probe_prints_handshake_latency_and_rates(capsys: pytest.CaptureFixture[str]) -> None:
    with FirmwareEmulator() as emu:
        rc = main_driver(["probe", "--port", emu.port, "--duration", "1.2"])
    out = capsys.readouterr().out
    assert rc == EXIT_OK, out
    assert "handshake: protocol 1" in out and "matches" in out
    assert "latency: round trip median" in out
    rates = next(line for line in out.splitlines() if line.startswith("rates:"))
    enc = float(rates.split("encoders ")[1].split(" Hz")[0])
    # The emulated firmware's 10 ms encoder period (wide: an emulator thread on a loaded
    # machine runs late; the speed itself is a benchmark matter, benchmarks/bench_driver.py).
    assert 40 < enc < 160


@pytest.mark.timeout(60)
def test_probe_flags_a_geometry_mismatch(capsys: pytest.CaptureFixture[str]) -> None:
    with FirmwareEmulator(geometry_hash=0xBAD0BAD0) as emu:
        rc = main_driver(["probe", "--port", emu.port, "--duration", "1"])
    out = capsys.readouterr().out
    assert rc == EXIT_MISMATCH
    assert "MISMATCH" in out and "0xbad0bad0" in out


@pytest.mark.timeout(30)
def test_probe_without_a_device(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    rc = main_driver(["probe", "--port", str(tmp_path / "ttyACM9"), "--duration", "0.5"])
    assert rc == EXIT_NO_LINK
    assert "cannot open" in capsys.readouterr().out
