"""--secure: Zenoh's own mutual TLS and access control, built by omnizen, on real sessions."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import zenoh

from omnizen.stack.cli.main import main
from omnizen.stack.recording.recorder_node import ready_token_key
from omnizen.stack.runtime import lockstep, router
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.keys import OPERATOR, ROBOT, add_identity, init_keys
from omnizen.stack.runtime.node import endpoint_token_key, node_token_key, topic_key
from omnizen.stack.runtime.security import OPERATOR_PUTS, Security, access_control, is_loopback
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port, open_session

NS = "sec"


def _allowed_keys(rule_id: str) -> list[zenoh.KeyExpr]:
    rule = next(r for r in access_control(NS)["rules"] if r["id"] == rule_id)
    return [zenoh.KeyExpr(k) for k in rule["key_exprs"]]


def test_the_access_control_covers_every_key_the_runtime_makes() -> None:
    """Zenoh's ** skips @-chunks: each verbatim chunk the stack uses must be named in the rules."""
    keys = [topic_key(NS, "cmd/wheels"), topic_key(NS, "map") + "/@adv/pub/abc/1/_/_/_",
            node_token_key(NS, "fusion"), endpoint_token_key(NS, "pub", "sim", "Truth", "sim/truth"),
            endpoint_token_key(NS, "sub", "kinematics", "Twist", "cmd/twist"), ready_token_key(NS),
            lockstep.peer_prefix(NS) + "fusion/1", lockstep.go_key(NS, "fusion-1"),
            lockstep.report_key(NS, "fusion-1"), lockstep.member_prefix(NS) + "fusion/1"]
    for rule_id in ("robot-all", "operator-read", "operator-ask"):
        allowed = _allowed_keys(rule_id)
        for key in keys:
            assert any(a.includes(zenoh.KeyExpr(key)) for a in allowed), (rule_id, key)
    command = _allowed_keys("operator-command")
    for topic in OPERATOR_PUTS:
        assert any(a.includes(zenoh.KeyExpr(topic_key(NS, topic))) for a in command)
    for topic in ("cmd/wheels", "sensors/encoders", "clock", "sim/truth"):
        assert not any(a.intersects(zenoh.KeyExpr(topic_key(NS, topic))) for a in command), topic
    # another robot's namespace is not the operator's to read
    assert not any(a.intersects(zenoh.KeyExpr("other/state/pose")) for a in _allowed_keys("operator-read"))


@pytest.mark.parametrize(("endpoint", "local"), [
    ("tcp/127.0.0.1:7447", True), ("tls/127.0.0.2:0", True), ("tcp/[::1]:7447", True),
    ("tcp/localhost:7447", True), ("tcp/0.0.0.0:7447", False), ("tcp/192.168.1.20:7447", False),
    ("tcp/[::]:7447", False), ("tcp/robot.local:7447", False), ("udp/10.0.0.1:7447#iface=eth0", False),
])
def test_loopback_endpoints(endpoint: str, local: bool) -> None:
    assert is_loopback(endpoint) is local


def test_listening_beyond_loopback_needs_secure_or_insecure(tmp_path: Path) -> None:
    exposed = TransportConfig(connect=[], listen=["tcp/0.0.0.0:0"])
    with pytest.raises(ConfigError, match="--secure"):
        exposed.zenoh_config()
    exposed.with_overrides(insecure=True).zenoh_config()  # said explicitly: accepted
    keys = init_keys(tmp_path / "keys")
    secure = exposed.with_overrides(security=Security.load(keys.folder))
    cfg = secure.zenoh_config()
    assert "tls/0.0.0.0:0" in cfg.get_json("listen/endpoints")
    assert '"enable_mtls":true' in cfg.get_json("transport/link/tls").replace(" ", "")


def test_the_router_refuses_an_open_listener_and_says_why(capsys: pytest.CaptureFixture[str]) -> None:
    assert router.main(["--listen", f"tcp/0.0.0.0:{free_tcp_port()}"]) == 2
    assert "refusing to listen on tcp/0.0.0.0" in capsys.readouterr().err


def test_security_loads_only_a_complete_identity(tmp_path: Path) -> None:
    keys = init_keys(tmp_path / "keys")
    with pytest.raises(ConfigError, match="missing"):
        Security.load(keys.folder, "visitor")
    (keys.folder / "operator.key").unlink()
    with pytest.raises(ConfigError, match="operator.key"):
        Security.load(keys.folder, OPERATOR)


class _Peer:
    """One session of the test's network, counting what it receives."""

    def __init__(self, transport: TransportConfig) -> None:
        self.session = open_session(transport.zenoh_config())
        self.seen: list[str] = []
        self.session.declare_subscriber(f"{NS}/**", lambda s: self.seen.append(str(s.key_expr)))

    def put_for(self, key: str, n: int = 10) -> None:
        for _ in range(n):
            self.session.put(key, b"x")
            time.sleep(0.02)


def test_only_the_robot_and_the_operator_get_through(tmp_path: Path) -> None:
    """A router and a robot node over mutual TLS with access control; then, one by one, an
    operator, an identity of the same CA that the rules do not name, a certificate of another
    CA, and a plain TCP session try to read the robot's topics and drive it."""
    keys = init_keys(tmp_path / "keys").folder
    add_identity(keys, "visitor")
    other_ca = init_keys(tmp_path / "other").folder
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    base = TransportConfig(connect=[endpoint], listen=["tcp/127.0.0.1:0"])

    def secure(folder: Path, identity: str) -> TransportConfig:
        return base.with_overrides(security=Security.load(folder, identity, NS))

    hub = TransportConfig(connect=[], listen=[endpoint], mode="router",
                          security=Security.load(keys, ROBOT, NS))
    router_session = open_session(hub.zenoh_config())
    robot = _Peer(secure(keys, ROBOT))
    got: dict[str, int] = {"cmd/twist": 0, "cmd/wheels": 0}
    for topic in got:
        robot.session.declare_subscriber(topic_key(NS, topic),
                                         lambda s, t=topic: got.__setitem__(t, got[t] + 1))
    pose = robot.session.declare_publisher(topic_key(NS, "state/pose"))
    try:
        results = {}
        for name, transport in (("operator", secure(keys, OPERATOR)), ("visitor", secure(keys, "visitor")),
                                ("other-ca", secure(other_ca, OPERATOR)), ("plain", base)):
            peer = _Peer(transport)
            time.sleep(1.0)  # links and declarations settle
            for _ in range(10):
                pose.put(b"pose")
                peer.put_for(topic_key(NS, "cmd/twist"), 1)
                peer.put_for(topic_key(NS, "cmd/wheels"), 1)
            time.sleep(0.5)
            results[name] = (sum(k.endswith("state/pose") for k in peer.seen), dict(got))
            got.update({"cmd/twist": 0, "cmd/wheels": 0})
            peer.session.close()
    finally:
        robot.session.close()
        router_session.close()
    assert results["operator"] == (10, {"cmd/twist": 10, "cmd/wheels": 0})
    for name in ("visitor", "other-ca", "plain"):
        assert results[name] == (0, {"cmd/twist": 0, "cmd/wheels": 0}), name


def test_launch_refuses_an_open_router_before_starting_anything(capsys: pytest.CaptureFixture[str]) -> None:
    repo = Path(__file__).resolve().parents[2]
    assert main(["launch", str(repo / "configs/sim.toml"), "--connect", f"tcp/0.0.0.0:{free_tcp_port()}"]) == 2
    err = capsys.readouterr().err
    assert "refusing to listen on tcp/0.0.0.0" in err and "started" not in err
