"""The firmware headers are generated from the one spec, and the C link code agrees with Python."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnizen.drivers import codegen
from omnizen.drivers.protocol import FrameDecoder, load_spec
from omnizen.stack.core.robot import load_robot
from omnizen.stack.core.sonar import sonar_timing

SPEC = load_spec()
ROBOT = load_robot()
SKETCH = codegen.SKETCH_DIR


def test_committed_headers_match_the_spec() -> None:
    for path, text in codegen.generated().items():
        assert path.read_text() == text, f"{path.name} is stale: run python -m omnizen.drivers.codegen"
    assert codegen.main(["--check"]) == 0


def test_headers_carry_the_robot_and_spec_constants() -> None:
    proto = codegen.PROTO_HEADER.read_text()
    config = codegen.CONFIG_HEADER.read_text()
    assert f"#define OMZ_LAYOUT_HASH {SPEC.layout_hash():#010x}UL" in proto
    assert f"#define OMZ_WATCHDOG_MS {SPEC.timing['watchdog_ms']}" in proto
    for m in SPEC.messages:
        assert f"#define OMZ_MSG_{m.name.upper()} {m.id:#04x}" in proto
        assert f"#define OMZ_SIZE_{m.name.upper()} {m.size}" in proto
    assert f"#define OMZ_GEOMETRY_HASH {ROBOT.geometry_hash():#010x}UL" in config
    assert f"#define OMZ_COUNTS_PER_WHEEL_REV {ROBOT.counts_per_wheel_rev!r}f" in config


def test_the_header_carries_the_shared_sonar_schedule() -> None:
    t = sonar_timing(ROBOT.sonar)
    assert t.slot_ms * 1000 > t.echo_timeout_us  # the previous echo is over before the next ping
    assert t.cycle_ms >= 60 and t.cycle_ms >= ROBOT.sonar.period * 1000
    config = codegen.CONFIG_HEADER.read_text()
    assert f"#define OMZ_SONAR_ECHO_TIMEOUT_US {t.echo_timeout_us}UL" in config
    assert f"#define OMZ_SONAR_SLOT_MS {t.slot_ms} " in config
    assert f"#define OMZ_SONAR_CYCLE_MS {t.cycle_ms} " in config


def test_check_reports_a_stale_header(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    stale = tmp_path / "omnizen_proto.h"
    stale.write_text("/* old */\n")
    monkeypatch.setattr(codegen, "PROTO_HEADER", stale)
    monkeypatch.setattr(codegen, "CONFIG_HEADER", tmp_path / "omnizen_config.h")
    assert codegen.main(["--check"]) == 1
    assert codegen.main([]) == 0 and codegen.main(["--check"]) == 0


def _echo_program() -> str:
    """C: read wire frames on stdin, unpack each with the generated code, repack, re-frame."""
    cases = "\n".join(
        f"        case OMZ_MSG_{m.name.upper()}: {{ omz_{m.name}_t v; if (n != OMZ_SIZE_{m.name.upper()}) break;"
        f" omz_unpack_{m.name}(&v, p); omz_pack_{m.name}(&v, buf); break; }}"
        for m in SPEC.messages
    )
    return f"""
#include <stdio.h>
#include "omnizen_link.h"
int main(void) {{
    omz_rx_t rx; memset(&rx, 0, sizeof rx);
    int c;
    while ((c = getchar()) != EOF) {{
        if (!omz_rx_byte(&rx, (uint8_t)c)) continue;
        uint8_t id = rx.frame[0], seq = rx.frame[1], n = (uint8_t)(rx.frame_len - 2);
        const uint8_t *p = rx.frame + 2;
        uint8_t buf[OMZ_MAX_PAYLOAD];
        memcpy(buf, p, n);
        switch (id) {{
{cases}
        default: break;
        }}
        uint8_t wire[OMZ_WIRE_MAX];
        fwrite(wire, 1, omz_build_frame(id, seq, buf, n, wire), stdout);
    }}
    fprintf(stderr, "%u %u %u\\n", rx.frames, rx.crc_errors, rx.bad_frames);
    return 0;
}}
"""


@pytest.fixture(scope="module")
def echo_binary(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no host C compiler (cc) to build the C link code")
    d = tmp_path_factory.mktemp("clink")
    src = d / "echo.c"
    src.write_text(_echo_program())
    exe = d / "echo"
    proc = subprocess.run(
        [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wno-unused-function", f"-I{SKETCH}", "-o", str(exe), str(src)],
        capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stderr
    return exe


@st.composite
def frame_bytes(draw: st.DrawFn) -> tuple[str, int, dict[str, object]]:
    msg = draw(st.sampled_from(SPEC.messages))
    values: dict[str, object] = {}
    for f in msg.fields:
        lo, hi = f.bounds
        one = st.integers(lo, hi).map(lambda r, f=f: r * f.scale if f.scale is not None else r)
        values[f.name] = draw(one if f.length is None else st.tuples(*[one] * f.length))
    return msg.name, draw(st.integers(0, 255)), values


@settings(max_examples=25, deadline=None)
@given(st.lists(frame_bytes(), min_size=1, max_size=20), st.binary(max_size=40))
def test_c_link_code_round_trips_python_frames(echo_binary: Path, items, garbage: bytes) -> None:
    wire = garbage + b"".join(SPEC.encode(*item) for item in items)
    proc = subprocess.run([str(echo_binary)], input=wire, capture_output=True, timeout=10)
    frames = FrameDecoder(SPEC).feed(proc.stdout)
    tail = [(f.name, f.seq, f.values) for f in frames][-len(items):]
    assert [(n, s) for n, s, _ in tail] == [(n, s) for n, s, _ in items]
    for (_, _, got), (_, _, want) in zip(tail, items, strict=True):
        assert got.keys() == want.keys()
        for k in want:
            assert got[k] == pytest.approx(want[k], abs=1e-9)


def test_c_receiver_counts_crc_errors(echo_binary: Path) -> None:
    good = SPEC.encode("ping", 1, token=42)
    bad = bytearray(good)
    bad[-2] ^= 0x10  # last CRC byte (COBS leaves a non-zero byte in place)
    proc = subprocess.run([str(echo_binary)], input=bytes(bad) + good, capture_output=True, timeout=10)
    frames, crc_errors, _ = map(int, proc.stderr.split())
    assert (frames, crc_errors) == (1, 1)
