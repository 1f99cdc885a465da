"""The zenoh-cli decoder plugin: readable JSON lines, error lines for anything else, and the
real `zenoh subscribe --decoder omnizen` against a publisher on a private port."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from importlib.metadata import entry_points
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omnizen.stack.cli.zenoh_cli_codec import MAX_INLINE, decode
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port


def test_small_message_prints_every_field_in_schema_order() -> None:
    msg = msgs.Twist(vx=0.25, vy=-0.5, wz=1.0)
    msg.header.frame, msg.header.seq, msg.header.stamp = "base_link", 7, 12.5
    line = decode("sbu/cmd/twist", msg.encode())
    assert "\n" not in line
    out = json.loads(line)
    assert list(out) == ["type", "header", "vx", "vy", "wz"]
    assert out["type"] == "Twist"
    assert out["header"] == {"stamp": 12.5, "seq": 7, "frame": "base_link"}
    assert (out["vx"], out["vy"], out["wz"]) == (0.25, -0.5, 1.0)


def test_short_arrays_inline_long_arrays_summarised() -> None:
    odom = msgs.Odometry(pose=[1.0, 2.0, 0.5], pose_covariance=np.eye(3))
    out = json.loads(decode("k", odom.encode()))
    assert out["pose"] == [1.0, 2.0, 0.5]
    assert out["pose_covariance"] == np.eye(3).tolist()
    ranges = np.linspace(0.2, 8.0, 360, dtype=np.float32)
    ranges[10] = np.inf
    out = json.loads(decode("k", msgs.LaserScan(ranges=ranges).encode()))
    summary = out["ranges"]
    assert isinstance(summary, str) and summary.startswith("<360 float32")
    assert "min 0.2" in summary and "max 8" in summary and "1 non-finite" in summary
    assert MAX_INLINE < 360


def test_non_finite_scalars_are_strings_so_the_line_is_strict_json() -> None:
    line = decode("k", msgs.Goal(x=1.0).encode())  # yaw NaN = any heading
    out = json.loads(line, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert out["yaw"] == "nan"


def test_grid_is_summarised() -> None:
    grid = msgs.OccupancyGrid(data=np.full((200, 200), -1, np.int8))
    out = json.loads(decode("sbu/map", grid.encode()))
    assert out["data"] == "<200x200 int8: min -1 max -1>"
    assert len(decode("sbu/map", grid.encode())) < 400


@pytest.mark.parametrize("payload", [b"", b"garbage", b"\xc1", msgpack.packb({"type": "Nope", "v": 1}),
                                     msgpack.packb([1, 2, 3])])
def test_undecodable_payload_is_an_error_line(payload: bytes) -> None:
    out = json.loads(decode("k", payload))
    assert out["error"].startswith("not an omnizen message")
    assert out["bytes"] == len(payload)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_never_raises(payload: bytes) -> None:
    assert json.loads(decode("k", payload))


def test_registered_as_zenoh_cli_decoder() -> None:
    found = {ep.name: ep for ep in entry_points(group="zenoh_cli.codecs.decoders")}
    assert "omnizen" in found
    assert found["omnizen"].load() is decode


# --------------------------------------------------------------------------- the real CLI
ZENOH_CLI = Path(sys.executable).with_name("zenoh")


@pytest.mark.timeout(90)
@pytest.mark.skipif(not ZENOH_CLI.exists(), reason="zenoh-cli not installed (pip install -e '.[dev]')")
def test_zenoh_cli_subscribe_prints_decoded_messages() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    ns = f"cli{os.getpid()}"
    node = Node("talker", ns=ns, transport=TransportConfig(connect=[], listen=[endpoint]))
    cli = subprocess.Popen(
        [str(ZENOH_CLI), "--connect", endpoint, "--listen", "tcp/127.0.0.1:0",
         "--cfg", "scouting/multicast/enabled:false", "--cfg", "scouting/gossip/enabled:false",
         "subscribe", "-k", f"{ns}/**", "--decoder", "omnizen", "--line", "{key} {value}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(cli.stdout.readline, "")), daemon=True).start()  # type: ignore[union-attr]
    try:
        pub = node.publisher("cmd/twist")
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and not (
            any(" {\"type\": \"Twist\"" in ln for ln in lines) and any("\"error\"" in ln for ln in lines)
        ):
            pub.publish(msgs.Twist(vx=0.3))
            node.session.put(f"{ns}/junk", b"not msgpack")
            time.sleep(0.1)
            assert cli.poll() is None, cli.stderr.read()  # type: ignore[union-attr]
    finally:
        cli.send_signal(signal.SIGINT)
        try:
            cli.wait(10)
        except subprocess.TimeoutExpired:
            cli.kill()
            cli.wait()
        node.close()
    twist = next(ln for ln in lines if f"{ns}/cmd/twist " in ln)
    key, _, value = twist.partition(" ")
    assert key == f"{ns}/cmd/twist"
    assert json.loads(value)["vx"] == 0.3
    junk = next(ln for ln in lines if ln.startswith(f"{ns}/junk "))
    assert json.loads(junk.partition(" ")[2])["error"].startswith("not an omnizen message")
