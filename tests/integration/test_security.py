"""A secure group (`omnizen launch --secure DIR`): an open session on the same machine can
neither read the robot nor move it; the operator's `omnizen topic pub --secure` can."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.keys import init_keys
from omnizen.stack.runtime.transport import TransportConfig, open_session
from tests.integration.conftest import REPO, Launched, Network


def _truth(network: Network, keys: Path) -> tuple[float, float, float]:
    """The true pose (x, y, yaw), read by the operator."""
    out = network.cli("topic", "echo", "sim/truth", "--once", "--json", "--secure", str(keys), "--timeout", "10")
    assert out.returncode == 0, out.stderr
    x, y, yaw = json.loads(out.stdout)["pose"]
    return x, y, yaw


def _moved(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    """How far the robot moved between two poses: metres, plus radians turned."""
    return math.dist(a[:2], b[:2]) + abs(wrap_angle(b[2] - a[2]))


def test_a_plain_session_cannot_read_or_drive_a_secure_group(
        network: Network, launch: Callable[..., Launched], tmp_path: Path) -> None:
    keys = init_keys(tmp_path / "keys").folder
    group = launch(f'[group]\ninclude = ["{REPO}/configs/sim.toml"]\n', "--secure", str(keys))
    group.wait_for(r"listening on tls/127\.0\.0\.1:\d+ \(mutual TLS")
    group.wait_for(r"\[kinematics\].*ready|started kinematics", timeout=30)
    start = _truth(network, keys)  # the operator reads truth: the group is up

    plain = TransportConfig(connect=network.transport.connect, listen=["tcp/127.0.0.1:0"])
    session = open_session(plain.zenoh_config())
    seen: list[str] = []
    session.declare_subscriber(f"{network.ns}/**", lambda s: seen.append(str(s.key_expr)))
    twist = msgs.Twist(vx=0.3).encode()
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:  # 2 s of cmd/twist at 20 Hz
        session.put(f"{network.ns}/cmd/twist", twist)
        time.sleep(0.05)
    session.close()
    after_plain = _truth(network, keys)
    assert [k for k in seen if not k.endswith("cmd/twist")] == []  # only its own puts, echoed locally
    assert _moved(start, after_plain) < 1e-3, (start, after_plain)

    # the operator may not set wheel speeds ...
    wheels = network.cli("topic", "pub", "--secure", str(keys), "cmd/wheels", '{"speeds": [8, 8, 8]}',
                         "--rate", "20", "--count", "40")
    assert wheels.returncode == 0, wheels.stderr
    after_wheels = _truth(network, keys)
    assert _moved(start, after_wheels) < 1e-3, (start, after_wheels)
    # ... but drives the robot with a twist
    pub = network.cli("topic", "pub", "--secure", str(keys), "cmd/twist", '{"vx": 0.3}',
                      "--rate", "20", "--count", "40")
    assert pub.returncode == 0, pub.stderr
    moved = _truth(network, keys)
    assert _moved(start, moved) > 0.2, (start, moved)
    # the same wheel speeds the operator was refused do move it from the robot's identity
    robot = network.cli("topic", "pub", "--secure", str(keys), "--identity", "robot", "cmd/wheels",
                        '{"speeds": [8, 8, 8]}', "--rate", "20", "--count", "40")
    assert robot.returncode == 0, robot.stderr
    turned = _truth(network, keys)
    assert _moved(moved, turned) > 0.2, (moved, turned)
