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
    # /map both ways, latched both ways, each direction yielding to other producers
    maps = {r.direction: r for r in cfg.routes if r.kind == "map"}
    assert maps["in"].topics == ("map",) and maps["out"].topics == ("map",)
    assert maps["in"].ros == maps["out"].ros == "map"
    for r in maps.values():
        assert r.qos.durability == Durability.TRANSIENT_LOCAL and r.qos.depth == 1 and r.yields
    assert [r.ros for r in cfg.routes if r.yields] == ["map", "map"]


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
        (lambda d: _route(d, "in", "map").update(options={"yield": "yes"}), "true or false"),
        (lambda d: _route(d, "in", "twist").update(options={"yield": True}), "only route to omnizen topic 'cmd/twist'"),
        (lambda d: _route(d, "out", "map_tf").update(options={"yield": True}), "only route to ROS topic 'tf'"),
        (lambda d: _route(d, "out", "sonar").update(options={"yield": True}), "cannot yield"),
        (lambda d: _route(d, "out", "tf_static").update(options={"yield": True}), "cannot yield"),
        (lambda d: _route(d, "export", "twist").update(options={"yield": True}), "no meaning"),
        (lambda d: _route(d, "export", "twist").update(to="cmd/twist"), "use 'from'"),
        (lambda d: _route(d, "export", "twist").update(kind="goal"), "unknown kind"),
        (lambda d: _route(d, "export", "twist").update(ros="odom"), "two ROS types"),
    ],
)
def test_config_errors(edit, message: str) -> None:  # type: ignore[no-untyped-def]
    doc = shipped()
    edit(doc)
    with pytest.raises(ConfigError, match=message):
        parse_bridge(doc, "test.toml")


def _route(doc: dict, direction: str, kind: str) -> dict:  # type: ignore[type-arg]
    (route,) = [r for r in doc[direction] if r["kind"] == kind]
    return route  # type: ignore[no-any-return]


def test_an_inbound_map_can_go_to_another_topic_without_yielding() -> None:
    doc = shipped()
    _route(doc, "in", "map").update(to="map/ros", options={})
    (r,) = [r for r in parse_bridge(doc).in_routes() if r.kind == "map"]
    assert r.topics == ("map/ros",) and not r.yields


def test_two_types_on_one_topic_is_an_error() -> None:
    doc = shipped()
    doc["out"].append({"ros": "odom", "kind": "plan", "from": ["plan/path"], "qos": {"depth": 10}})
    with pytest.raises(ConfigError, match="two ROS types"):
        parse_bridge(doc, "test.toml")


def test_export_routes_are_for_bags_only() -> None:
    cfg = load_bridge()
    exports = [r for r in cfg.export_routes() if r.direction == "export"]
    assert [(r.ros, r.kind, r.topics) for r in exports] == [("cmd_vel", "twist", ("cmd/twist",))]
    assert cfg.export_routes()[: len(cfg.out_routes())] == cfg.out_routes()
    assert all(r.direction == "out" for r in cfg.out_routes())  # the live bridge never sees them
    assert OUT_KINDS["twist"].omnizen_type is TOPICS["cmd/twist"]


def test_router_mode_defaults() -> None:
    doc = shipped()
    doc["zenoh"] = {"mode": "router"}
    cfg = parse_bridge(doc)
    assert cfg.session.mode == "router" and cfg.session.connect == ()
