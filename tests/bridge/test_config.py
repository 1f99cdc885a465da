"""configs/bridge.toml: the shipped routes are valid ROS names with Nav2's defaults; errors are precise."""

from __future__ import annotations

import tomllib

import pytest

from omnizen.bridge.config import load_bridge, parse_bridge
from omnizen.bridge.convert import OUT_KINDS
from omnizen.bridge.rmw_zenoh import Durability, Reliability, fully_qualified_name
from omnizen.stack.core.robot import config_path, load_robot
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.msgs import TOPICS


def shipped() -> dict:  # type: ignore[type-arg]
    return tomllib.loads(config_path("bridge.toml").read_text())


def test_shipped_config_routes() -> None:
    cfg = load_bridge()
    spec = load_robot()
    assert (cfg.domain_id, cfg.namespace, cfg.session.mode) == (0, "/", "shared")
    names: set[str] = set()
    for r in cfg.out_routes():
        count = spec.sonar.count if r.kind == "sonar" else spec.ir.count if r.kind == "ir" else 1
        for name in r.ros_names(count):
            names.add(fully_qualified_name(name, cfg.namespace))  # raises on an invalid ROS name
        kind = OUT_KINDS[r.kind]
        for topic in r.topics:  # sources are real omnizen topics of the right type
            assert kind.omnizen_type is TOPICS[topic], (r.ros, topic)
    assert {"/odom", "/tf", "/tf_static", "/scan", "/map", "/plan", "/joint_states",
            "/robot_description", "/sonar_1", "/sonar_3", "/ir_6"} <= names
    by_name = {r.ros: r for r in cfg.out_routes()}
    for latched in ("map", "tf_static", "robot_description"):
        assert by_name[latched].qos.durability == Durability.TRANSIENT_LOCAL
    assert by_name["scan"].qos.reliability == Reliability.BEST_EFFORT
    assert by_name["odom"].topics == ("state/pose", "odom/wheel")
    ins = {(r.ros, r.kind): r.topics for r in cfg.in_routes()}
    assert ins[("cmd_vel", "twist")] == ins[("cmd_vel", "twist_stamped")] == ("cmd/twist",)
    assert ins[("goal_pose", "goal")] == ("goal",)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d["ros"].update(domain_id=300), "domain_id"),
        (lambda d: d["ros"].update(colour="red"), "unknown key"),
        (lambda d: d["zenoh"].update(mode="client"), "mode"),
        (lambda d: d["out"][0].update(kind="teleport"), "unknown kind"),
        (lambda d: d["out"][0].update(to="x"), "use 'from'"),
        (lambda d: d["out"][0].pop("from"), "needs 'from'"),
        (lambda d: d["out"][1].update(qos={"depth": 5}), "disagree on QoS"),
        (lambda d: d["out"][0].update(qos={"reliability": "mostly"}), "unknown QoS"),
        (lambda d: d["in"][0].update(to=["a", "b"]), "exactly one"),
        (lambda d: d["frames"].update(map=""), "non-empty"),
    ],
)
def test_config_errors(edit, message: str) -> None:  # type: ignore[no-untyped-def]
    doc = shipped()
    edit(doc)
    with pytest.raises(ConfigError, match=message):
        parse_bridge(doc, "test.toml")


def test_two_types_on_one_topic_is_an_error() -> None:
    doc = shipped()
    doc["out"].append({"ros": "odom", "kind": "plan", "from": ["plan/path"], "qos": {"depth": 10}})
    with pytest.raises(ConfigError, match="two ROS types"):
        parse_bridge(doc, "test.toml")


def test_router_mode_defaults() -> None:
    doc = shipped()
    doc["zenoh"] = {"mode": "router"}
    cfg = parse_bridge(doc)
    assert cfg.session.mode == "router" and cfg.session.connect == ()
