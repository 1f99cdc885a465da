"""The bridge node against real Zenoh peers in this process (one private router).

The "ROS side" here is a raw Zenoh session reading rmw_zenoh keys, tokens and attachments,
so these tests check the node's wire behaviour; tests/integration/test_ros_bridge.py does
the same across processes with an independent client.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
import zenoh.ext as zext

from omnizen.bridge import convert
from omnizen.bridge.bridge_node import BridgeNode
from omnizen.bridge.outbound import SourceSelector
from omnizen.bridge.rmw_zenoh import Attachment, Entity, EntityKind, keyexpr_gid, topic_keyexpr
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.testing import private_network
from omnizen.stack.runtime.transport import TransportConfig, free_tcp_port, open_session

pytestmark = pytest.mark.timeout(60)


class Inbox:
    """Samples received on a key, with a condition to wait on."""

    def __init__(self) -> None:
        self.samples: list[zenoh.Sample] = []
        self.cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.cond:
            self.samples.append(sample)
            self.cond.notify_all()

    def wait(self, n: int = 1, timeout: float = 5.0) -> list[zenoh.Sample]:
        with self.cond:
            self.cond.wait_for(lambda: len(self.samples) >= n, timeout)
            return list(self.samples)


class Net:
    def __init__(self) -> None:
        self.transport, self.ns = private_network()
        self.router = open_session(TransportConfig(connect=[], listen=self.transport.connect, mode="router")
                                 .zenoh_config())
        self.ros = open_session(TransportConfig(connect=self.transport.connect).zenoh_config())
        # the ROS graph as rmw_zenoh builds it: a liveliness subscriber with history
        self.alive: set[str] = set()
        self._graph = self.ros.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token, history=True)
        self.src = Node("src", ns=self.ns, transport=self.transport)
        self.bridge = BridgeNode(ns=self.ns, transport=self.transport)
        self.thread = threading.Thread(target=self.bridge.spin, daemon=True)
        self.thread.start()

    def _on_token(self, sample: zenoh.Sample) -> None:
        token = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.PUT:
            self.alive.add(token)
        else:
            self.alive.discard(token)

    def key(self, topic: str, ros_type: str) -> str:
        return topic_keyexpr(0, topic, ros_type, convert.type_hash(ros_type))

    def listen(self, topic: str, ros_type: str) -> Inbox:
        inbox = Inbox()
        self._keep(self.ros.declare_subscriber(self.key(topic, ros_type), inbox))
        time.sleep(0.3)  # let the subscription reach the bridge's session
        return inbox

    def collect(self, topic: str, msg_type: type[msgs.Message]) -> list[msgs.Message]:
        got: list[msgs.Message] = []
        self._keep(self.ros.declare_subscriber(
            f"{self.ns}/{topic}", lambda s: got.append(msg_type.decode(s.payload.to_bytes()))))
        return got

    def _keep(self, obj: Any) -> None:
        self.__dict__.setdefault("_kept", []).append(obj)

    def close(self) -> None:
        self.bridge.request_shutdown()
        self.thread.join(5)
        self.bridge.close()
        self.src.close()
        self.ros.close()
        self.router.close()


@pytest.fixture(scope="module")
def net() -> Iterator[Net]:
    n = Net()
    assert wait_until(lambda: set(n.bridge.ros.tokens) <= n.alive, timeout=10)
    time.sleep(0.5)  # data routes settle once the peers have opened their direct links
    yield n
    n.close()


def wait_until(pred: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return pred()


def ros_put(net: Net, topic: str, ros_msg: Any, seq: int = 1) -> None:
    """What a ROS publisher does: CDR payload + attachment on the topic key."""
    gid = keyexpr_gid(f"test publisher {topic}")
    net.ros.put(net.key(topic, ros_msg.__msgtype__), convert.serialize(ros_msg),
                attachment=Attachment(seq, time.time_ns(), gid).encode())


# --------------------------------------------------------------------------- graph
def test_graph_tokens(net: Net) -> None:
    tokens = sorted(net.alive)
    assert tokens == sorted(net.bridge.ros.tokens)
    entities = [Entity.parse(t) for t in tokens]
    nodes = [e for e in entities if e.kind == EntityKind.NODE]
    assert [(n.node.name, n.node.namespace) for n in nodes] == [("omnizen_bridge", "/")]
    node_id = nodes[0].node_id
    assert all(e.node_id == node_id and e.zid == nodes[0].zid for e in entities)
    assert len({e.entity_id for e in entities}) == len(entities)  # ids are unique
    pubs = {e.topic.name: e.topic for e in entities if e.kind == EntityKind.PUBLISHER and e.topic}
    subs = {(e.topic.name, e.topic.ros_type) for e in entities if e.kind == EntityKind.SUBSCRIPTION and e.topic}
    assert {"/odom", "/tf", "/tf_static", "/map", "/scan", "/plan", "/joint_states", "/robot_description",
            "/sonar_1", "/sonar_2", "/sonar_3", "/ir_1", "/ir_6", "/clock", "/pose"} == set(pubs) - {
                "/ir_2", "/ir_3", "/ir_4", "/ir_5"}
    assert pubs["/odom"].ros_type == "nav_msgs/msg/Odometry"
    assert pubs["/odom"].type_hash == convert.type_hash("nav_msgs/msg/Odometry")
    assert pubs["/map"].qos.to_keyexpr() == ":1:,1:,:,:,,"
    assert pubs["/scan"].qos.to_keyexpr() == "2::,5:,:,:,,"
    assert {("/cmd_vel", "geometry_msgs/msg/Twist"), ("/cmd_vel", "geometry_msgs/msg/TwistStamped"),
            ("/goal_pose", "geometry_msgs/msg/PoseStamped"),
            ("/initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped"),
            ("/map", "nav_msgs/msg/OccupancyGrid")} == subs


# --------------------------------------------------------------------------- out
def test_odom_samples_carry_rmw_attachments(net: Net) -> None:
    inbox = net.listen("/odom", "nav_msgs/msg/Odometry")
    tf_inbox = net.listen("/tf", "tf2_msgs/msg/TFMessage")
    pose = net.src.publisher("state/pose")
    for i in range(3):
        pose.publish(msgs.Odometry(pose=[0.1 * i, 0.0, 0.2], twist=[0.1, 0.0, 0.0]))
    samples = inbox.wait(3)
    assert len(samples) == 3
    atts = [Attachment.decode(s.attachment.to_bytes()) for s in samples]  # type: ignore[union-attr]
    seqs = [a.sequence_number for a in atts]
    assert seqs == sorted(seqs) and seqs[1] - seqs[0] == 1 and seqs[2] - seqs[1] == 1
    assert abs(atts[0].source_timestamp - time.time_ns()) < 5e9
    (token,) = [t for t in net.alive if "/MP/" in t and "/%odom/" in t]
    assert atts[0].gid == keyexpr_gid(token)  # the GID ROS tools derive from our token
    last = convert.deserialize(samples[-1].payload.to_bytes(), "nav_msgs/msg/Odometry")
    assert last.pose.pose.position.x == pytest.approx(0.2)
    assert last.header.frame_id == "odom" and last.child_frame_id == "base_link"
    tfs = tf_inbox.wait(3)
    t = convert.deserialize(tfs[-1].payload.to_bytes(), "tf2_msgs/msg/TFMessage").transforms[0]
    assert (t.header.frame_id, t.child_frame_id) == ("odom", "base_link")


def test_per_sensor_ranges(net: Net) -> None:
    inboxes = [net.listen(f"/sonar_{i}", "sensor_msgs/msg/Range") for i in (1, 2, 3)]
    net.src.publisher("sensors/sonar").publish(msgs.Ranges(
        ranges=[0.5, 4.0, 1.25], valid=[True, False, True], yaw=[-1.05, 1.05, 3.14],
        min_range=0.02, max_range=4.0, cone=0.26))
    got = [convert.deserialize(b.wait()[0].payload.to_bytes(), "sensor_msgs/msg/Range") for b in inboxes]
    assert [g.header.frame_id for g in got] == ["sonar_1", "sonar_2", "sonar_3"]
    assert got[0].range == 0.5 and got[1].range == float("inf") and got[2].range == 1.25
    assert got[0].radiation_type == convert.Range.ULTRASOUND


def test_map_reaches_a_late_ros_subscriber(net: Net) -> None:
    grid = np.zeros((20, 30), dtype=np.int8)
    grid[5, 7] = 100
    net.src.publisher("map").publish(msgs.OccupancyGrid(resolution=0.1, origin=[-1.5, -1.0, 0.0], data=grid))
    time.sleep(1.0)  # the ROS subscriber joins after the map was published
    inbox = Inbox()
    # configured as rmw_zenoh_cpp configures a TRANSIENT_LOCAL, RELIABLE, depth-1 subscription
    sub = zext.declare_advanced_subscriber(
        net.ros, net.key("/map", "nav_msgs/msg/OccupancyGrid"), inbox, subscriber_detection=True,
        history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
    )
    try:
        samples = inbox.wait(1, timeout=5.0)
        assert samples, "late subscriber got no /map"
        m = convert.deserialize(samples[-1].payload.to_bytes(), "nav_msgs/msg/OccupancyGrid")
        assert (m.info.width, m.info.height) == (30, 20) and m.data[5 * 30 + 7] == 100
        assert Attachment.decode(samples[-1].attachment.to_bytes()).sequence_number >= 1  # type: ignore[union-attr]
    finally:
        sub.undeclare()


def test_static_topics_for_late_joiners(net: Net) -> None:
    got: dict[str, Any] = {}
    subs = []
    for topic, ros_type in (("/robot_description", "std_msgs/msg/String"),
                            ("/tf_static", "tf2_msgs/msg/TFMessage")):
        inbox = Inbox()
        subs.append(zext.declare_advanced_subscriber(
            net.ros, net.key(topic, ros_type), inbox, subscriber_detection=True,
            history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1)))
        samples = inbox.wait(1)
        assert samples, topic
        got[topic] = convert.deserialize(samples[0].payload.to_bytes(), ros_type)
    for s in subs:
        s.undeclare()
    assert got["/robot_description"].data.startswith('<?xml version="1.0"?>\n<robot name="sbu_omni">')
    children = {t.child_frame_id for t in got["/tf_static"].transforms}
    assert {"sonar_1", "ir_6", "laser"} <= children


# --------------------------------------------------------------------------- in
def test_cmd_vel_twist_and_twist_stamped(net: Net) -> None:
    got = net.collect("cmd/twist", msgs.Twist)
    time.sleep(0.3)
    twist = convert.Twist(linear=convert.Vector3(x=0.2, y=-0.1, z=0.0),
                          angular=convert.Vector3(x=0.0, y=0.0, z=0.5))
    ros_put(net, "/cmd_vel", twist)
    assert wait_until(lambda: len(got) >= 1)
    ros_put(net, "/cmd_vel", convert.TwistStamped(header=convert.header(1.0, "base_link"), twist=twist))
    assert wait_until(lambda: len(got) >= 2)
    assert all((t.vx, t.vy, t.wz) == (0.2, -0.1, 0.5) for t in got)  # type: ignore[attr-defined]
    assert [t.header.seq for t in got] == [1, 2]  # one omnizen publisher for both ROS types
    assert got[0].header.frame == "base_link"


def test_goal_and_initialpose(net: Net) -> None:
    goals = net.collect("goal", msgs.Goal)
    inits = net.collect("initialpose", msgs.PoseEstimate)
    time.sleep(0.3)
    ros_put(net, "/goal_pose", convert.PoseStamped(header=convert.header(0.0, "map"),
                                                   pose=convert.planar_pose(2.0, 1.0, 0.5)))
    cov = np.zeros(36)
    cov[0] = cov[7] = 0.25
    cov[35] = 0.07
    ros_put(net, "/initialpose", convert.PoseWithCovarianceStamped(
        header=convert.header(0.0, "map"),
        pose=convert.PoseWithCovariance(pose=convert.planar_pose(-1.0, 3.0, 1.0), covariance=cov)))
    assert wait_until(lambda: goals and inits)
    g = goals[0]
    assert (g.x, g.y, g.command, g.header.frame) == (2.0, 1.0, "go", "map")  # type: ignore[attr-defined]
    assert g.yaw == pytest.approx(0.5) and g.goal_id >= 1  # type: ignore[attr-defined]
    np.testing.assert_allclose(inits[0].pose, [-1.0, 3.0, 1.0])  # type: ignore[attr-defined]
    assert inits[0].covariance[2, 2] == pytest.approx(0.07)  # type: ignore[attr-defined]


def test_bad_ros_payload_is_counted_and_dropped(net: Net) -> None:
    got = net.collect("cmd/twist", msgs.Twist)
    time.sleep(0.3)
    before = net.bridge.inbound_errors
    net.ros.put(net.key("/cmd_vel", "geometry_msgs/msg/Twist"), b"\x00\x01\x00\x00garbage")
    assert wait_until(lambda: net.bridge.inbound_errors == before + 1)
    time.sleep(0.2)
    assert got == []


# --------------------------------------------------------------------------- pure parts
def test_source_selector_prefers_the_fused_estimate() -> None:
    sel = SourceSelector(2, timeout=1.0)
    assert sel.accept(1, 0.0)  # raw odometry alone: forwarded
    assert sel.accept(0, 0.5)  # the fused estimate appears: forwarded
    assert not sel.accept(1, 0.6)  # raw odometry now suppressed
    assert not sel.accept(1, 1.4)
    assert sel.accept(1, 1.6)  # fused silent for > 1 s: raw takes over again


def test_router_mode_serves_ros_nodes_itself() -> None:
    transport, ns = private_network()
    router = open_session(TransportConfig(connect=[], listen=transport.connect, mode="router").zenoh_config())
    ros_port = free_tcp_port()
    bridge = BridgeNode(ns=ns, transport=transport, params={
        "zenoh_mode": "router", "zenoh_listen": [f"tcp/127.0.0.1:{ros_port}"], "domain_id": 3})
    ros = open_session(TransportConfig(connect=[f"tcp/127.0.0.1:{ros_port}"]).zenoh_config())
    try:
        seen: list[str] = []
        graph = ros.liveliness().declare_subscriber(
            "@ros2_lv/3/**", lambda s: seen.append(str(s.key_expr)), history=True)
        assert wait_until(lambda: bridge.ros.entity.token in seen, timeout=5)
        graph.undeclare()
        assert bridge.ros.session is not bridge.session
    finally:
        bridge.close()
        ros.close()
        router.close()
