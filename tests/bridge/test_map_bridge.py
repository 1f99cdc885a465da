"""/map both ways through the bridge, on real Zenoh peers in this process (a private router).

The ROS side is emulated the way rmw_zenoh_cpp puts a transient-local publisher on the wire
(slam_toolbox's /map): an MP liveliness token, an AdvancedPublisher with a one-sample cache,
publisher detection and a sporadic heartbeat, and the 33-byte attachment with its GID. The
omnizen side is plain omnizen nodes. Each test has its own router port and namespace,
loopback only, multicast scouting off (TransportConfig's default).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
import zenoh.ext as zext

from omnizen.bridge import convert
from omnizen.bridge.bridge_node import BridgeNode
from omnizen.bridge.rmw_zenoh import (
    Attachment,
    Entity,
    EntityKind,
    NodeInfo,
    QoS,
    TopicInfo,
    topic_keyexpr,
)
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.testing import private_network
from omnizen.stack.runtime.transport import TransportConfig, open_session
from tests.bridge.test_node import Inbox, wait_until

pytestmark = pytest.mark.timeout(60)

GRID = "nav_msgs/msg/OccupancyGrid"
LATCHED = QoS.of(durability="transient_local", depth=1)
MAP_KEY = topic_keyexpr(0, "/map", GRID, convert.type_hash(GRID))


class RosMapPublisher:
    """A ROS node's /map publisher as rmw_zenoh_cpp makes it (TRANSIENT_LOCAL, RELIABLE, depth 1).

    `announce=False` leaves out the liveliness tokens (a publisher the graph has not shown yet).
    """

    def __init__(self, session: zenoh.Session, node: str = "slam_toolbox", announce: bool = True) -> None:
        zid = str(session.info.zid())
        info = NodeInfo(node)
        self.node = Entity(zid, 0, 0, EntityKind.NODE, info)
        self.entity = Entity(zid, 0, 1, EntityKind.PUBLISHER, info,
                             TopicInfo("/map", GRID, convert.type_hash(GRID), LATCHED))
        self.pub = zext.declare_advanced_publisher(
            session, MAP_KEY, congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE, cache=zext.CacheConfig(max_samples=1),
            publisher_detection=True,
            sample_miss_detection=zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5))
        self.tokens = ([session.liveliness().declare_token(e.token) for e in (self.node, self.entity)]
                       if announce else [])
        self.seq = 0

    @property
    def gid(self) -> bytes:
        return self.entity.gid

    def publish(self, ros_msg: Any) -> None:
        self.seq += 1
        self.pub.put(convert.serialize(ros_msg), attachment=Attachment(self.seq, time.time_ns(), self.gid).encode())

    def withdraw(self) -> None:
        """The node goes: its tokens leave the graph."""
        for t in self.tokens:
            t.undeclare()
        self.tokens = []

    def close(self) -> None:
        self.withdraw()
        self.pub.undeclare()  # idempotent


def ros_map(width: int = 5, height: int = 3, yaw: float = 0.7, fill: int | None = None) -> Any:
    """slam_toolbox's kind of map: non-square, rotated, offset origin, -1/0..100 cells."""
    data = np.array([(37 * i) % 102 - 1 for i in range(width * height)], dtype=np.int8)
    data[[0, 1, -1]] = (-1, 0, 100)
    if fill is not None:
        data[:] = fill
    return convert.OccupancyGrid(
        header=convert.header(100.0, "map"),
        info=convert.MapMetaData(map_load_time=convert.ros_time(100.0), resolution=0.05, width=width,
                                 height=height, origin=convert.planar_pose(1.5, -2.0, yaw)),
        data=data)


def omnizen_map(value: int = 100) -> msgs.OccupancyGrid:
    data = np.zeros((4, 6), dtype=np.int8)
    data[1, 2] = value
    return msgs.OccupancyGrid(resolution=0.1, origin=[-1.0, -0.5, 0.0], data=data)


class Rig:
    """A private router, a "ROS" peer session with a view of the ROS graph, an omnizen helper
    node; the bridge is started when the test says so."""

    def __init__(self) -> None:
        self.transport, self.ns = private_network()
        self.router = open_session(TransportConfig(connect=[], listen=self.transport.connect, mode="router")
                                   .zenoh_config())
        self.ros = open_session(TransportConfig(connect=self.transport.connect).zenoh_config())
        self.graph: set[str] = set()
        self._lock = threading.Lock()
        self._keep: list[Any] = [self.ros.liveliness().declare_subscriber("@ros2_lv/0/**", self._on_token,
                                                                          history=True)]
        self.nodes: list[Node] = []
        self.publishers: list[RosMapPublisher] = []
        self.bridge: BridgeNode | None = None
        self.thread: threading.Thread | None = None
        self.wire = Inbox()  # every sample on ROS /map, whoever sent it
        self._keep.append(self.ros.declare_subscriber(MAP_KEY, self.wire))

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._lock:
            (self.graph.add if sample.kind == zenoh.SampleKind.PUT else self.graph.discard)(str(sample.key_expr))

    def ros_map_publishers(self) -> set[str]:
        with self._lock:
            tokens = set(self.graph)
        return {t for t in tokens if "/MP/" in t and "/%map/" in t}

    def ros_publisher(self, node: str = "slam_toolbox", announce: bool = True) -> RosMapPublisher:
        """A ROS /map publisher, closed after the bridge at the end of the test."""
        pub = RosMapPublisher(self.ros, node, announce)
        self.publishers.append(pub)
        return pub

    def node(self, name: str) -> Node:
        n = Node(name, ns=self.ns, transport=self.transport)
        self.nodes.append(n)
        return n

    def collect(self, name: str = "listener") -> list[msgs.OccupancyGrid]:
        """An omnizen node subscribed to `map` (latched, as every `map` reader is)."""
        got: list[msgs.OccupancyGrid] = []
        n = self.node(name)
        n.subscribe("map", got.append, msgs.OccupancyGrid)
        threading.Thread(target=n.spin, daemon=True).start()
        return got

    def start_bridge(self) -> BridgeNode:
        self.bridge = b = BridgeNode(ns=self.ns, transport=self.transport)
        self.thread = threading.Thread(target=b.spin, daemon=True)
        self.thread.start()
        assert wait_until(lambda: set(b.ros.tokens) <= self.graph, timeout=10)
        time.sleep(0.5)  # data routes settle once the peers have opened their direct links
        return b

    def wire_from(self, gid: bytes) -> list[zenoh.Sample]:
        return [s for s in self.wire.samples
                if s.attachment is not None and Attachment.decode(s.attachment.to_bytes()).gid == gid]

    def close(self) -> None:
        if self.bridge is not None:
            self.bridge.request_shutdown()
            assert self.thread is not None
            self.thread.join(5)
            self.bridge.close()
        for n in reversed(self.nodes):
            n.request_shutdown()
            n.close()
        for p in self.publishers:
            p.close()
        for k in self._keep:
            k.undeclare()
        self.ros.close()
        self.router.close()


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    yield r
    r.close()


def assert_same_map(got: msgs.OccupancyGrid, sent: Any) -> None:
    w, h = sent.info.width, sent.info.height
    assert got.data.shape == (h, w)
    np.testing.assert_array_equal(got.data.ravel(), sent.data)
    np.testing.assert_allclose(got.origin, [sent.info.origin.position.x, sent.info.origin.position.y,
                                            convert.quaternion_yaw(sent.info.origin.orientation)], atol=1e-12)
    assert got.resolution == pytest.approx(sent.info.resolution) and got.header.frame == "map"


# --------------------------------------------------------------------------- ROS -> omnizen
def test_a_ros_map_from_before_anyone_joined_reaches_a_late_omnizen_reader(rig: Rig) -> None:
    """slam_toolbox's map is published before the bridge runs and read on omnizen `map` by a
    node that joins after the bridge forwarded it: latched at both hops. It does not come back
    out on ROS /map (the bridge yields to slam_toolbox there, and drops its own import)."""
    slam = rig.ros_publisher()
    sent = ros_map()
    slam.publish(sent)
    time.sleep(0.5)
    bridge = rig.start_bridge()
    relay_in, relay_out = bridge.relays["in /map"], bridge.relays["out /map"]
    assert wait_until(lambda: relay_in.forwarded == 1, timeout=10), "the bridge did not take the ROS map in"
    assert wait_until(lambda: relay_out.yielding)
    time.sleep(0.5)  # the omnizen reader joins well after the map went by
    got = rig.collect()
    assert wait_until(lambda: len(got) >= 1, timeout=10), "late omnizen reader got no map"
    assert_same_map(got[0], sent)
    time.sleep(0.5)
    assert len(got) == 1  # once, not echoed back in
    assert bridge.echoes.dropped >= 1  # the bridge heard its own import on `map` and kept it in
    assert relay_out.forwarded == 0 and rig.wire_from(slam.gid)
    assert all(Attachment.decode(s.attachment.to_bytes()).gid == slam.gid  # type: ignore[union-attr]
               for s in rig.wire.samples), "the bridge put a /map of its own on ROS"


def test_the_bridge_does_not_send_a_ros_map_back_even_unannounced(rig: Rig) -> None:
    """A ROS map from a publisher the graph has not shown (no token, so nothing to yield to):
    the bridge's own `map` output must still not come back out on ROS /map."""
    bridge = rig.start_bridge()
    got = rig.collect()
    time.sleep(0.3)
    ros = rig.ros_publisher(announce=False)
    sent = ros_map(width=7, height=2, yaw=-1.2)
    ros.publish(sent)
    assert wait_until(lambda: len(got) >= 1, timeout=10)
    assert_same_map(got[-1], sent)
    assert wait_until(lambda: bridge.echoes.dropped >= 1)
    time.sleep(0.5)
    assert not bridge.relays["out /map"].yielding and bridge.relays["out /map"].forwarded == 0
    assert len(rig.wire.samples) == 1 and rig.wire_from(ros.gid)
    assert len(got) == 1


# --------------------------------------------------------------------------- omnizen -> ROS
def test_omnizen_map_goes_out_once_and_not_back_in(rig: Rig) -> None:
    """Our map on ROS /map: the bridge's own /map subscription hears it (same session) and
    drops it by GID, so omnizen `map` carries the mapper's message only."""
    bridge = rig.start_bridge()
    got = rig.collect()
    mapper = rig.node("mapper")
    mapper.publisher("map").publish(omnizen_map())
    assert wait_until(lambda: len(rig.wire.samples) >= 1, timeout=10), "no /map on the ROS side"
    sub = bridge.ros_subs[("/map", "map")]
    assert wait_until(lambda: sub.ignored >= 1)
    time.sleep(0.5)
    assert sub.received == 0 and bridge.inbound_errors == 0
    assert len(got) == 1 and got[0].header.seq == 1 and got[0].data[1, 2] == 100  # the mapper's, once
    (sample,) = rig.wire.samples
    m = convert.deserialize(sample.payload.to_bytes(), GRID)
    assert (m.info.width, m.info.height) == (6, 4) and m.data[1 * 6 + 2] == 100
    out_gids = {bridge.ros.entity.gid} | bridge.ros.own_gids
    assert Attachment.decode(sample.attachment.to_bytes()).gid in out_gids  # type: ignore[union-attr]


# --------------------------------------------------------------------------- yielding
def test_a_ros_map_waits_while_an_omnizen_node_publishes_map(rig: Rig) -> None:
    """An omnizen map server owns `map`: the ROS map is held; when it stops, the newest ROS map
    is published on `map` at once."""
    server = rig.node("map_server")
    server.publisher("map")  # announces itself, publishes nothing yet
    bridge = rig.start_bridge()
    relay = bridge.relays["in /map"]
    assert wait_until(lambda: relay.yielding and relay.others == {"map_server"})
    got = rig.collect()
    slam = rig.ros_publisher()
    slam.publish(ros_map(fill=0))
    newest = ros_map(fill=100)
    slam.publish(newest)
    assert wait_until(lambda: relay.withheld == 2, timeout=10)
    time.sleep(0.3)
    assert got == []
    server.close()
    assert wait_until(lambda: not relay.yielding and len(got) >= 1, timeout=10)
    assert_same_map(got[-1], newest)
    assert relay.forwarded == 1


def test_our_map_steps_aside_for_a_ros_map_publisher_and_returns(rig: Rig) -> None:
    """While a ROS node publishes /map the bridge withdraws its own /map publisher (cache and
    graph token); when that node goes, /map is declared again and a late ROS subscriber gets
    the newest omnizen map."""
    bridge = rig.start_bridge()
    relay = bridge.relays["out /map"]
    ours = rig.ros_map_publishers()
    assert len(ours) == 1  # the bridge's own
    mapper = rig.node("mapper")
    pub = mapper.publisher("map")
    pub.publish(omnizen_map(value=50))
    assert wait_until(lambda: relay.forwarded == 1, timeout=10)

    slam = rig.ros_publisher()
    assert wait_until(lambda: relay.yielding and relay.others == {"/slam_toolbox"})
    assert wait_until(lambda: rig.ros_map_publishers() == {slam.entity.token}), "the bridge kept its /map"
    pub.publish(omnizen_map(value=90))
    assert wait_until(lambda: relay.withheld == 1)

    slam.withdraw()
    assert wait_until(lambda: not relay.yielding and relay.forwarded == 2, timeout=10)
    assert wait_until(lambda: len(rig.ros_map_publishers()) == 1 and rig.ros_map_publishers() != ours)
    inbox = Inbox()  # a late rviz, configured as rmw_zenoh configures a latched subscription
    late = zext.declare_advanced_subscriber(
        rig.ros, MAP_KEY, inbox, subscriber_detection=True,
        history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True))
    try:
        samples = inbox.wait(1, timeout=10)
        assert samples, "late ROS subscriber got no /map after the bridge came back"
        m = convert.deserialize(samples[-1].payload.to_bytes(), GRID)
        assert m.data[1 * 6 + 2] == 90  # the newest, held while it yielded
    finally:
        late.undeclare()


# --------------------------------------------------------------------------- malformed
def test_malformed_ros_maps_are_dropped_logged_and_survived(rig: Rig, capsys: pytest.CaptureFixture[str]) -> None:
    bridge = rig.start_bridge()
    got = rig.collect()
    ros = rig.ros_publisher(announce=False)
    short = ros_map()
    short.data = short.data[:-1]  # 14 cells for 5 x 3
    ros.publish(short)
    bad = ros_map(fill=0)
    bad.data[4] = 120
    ros.publish(bad)
    assert wait_until(lambda: bridge.inbound_errors == 2, timeout=10)
    good = ros_map()
    ros.publish(good)
    assert wait_until(lambda: len(got) >= 1, timeout=10), "a good map after bad ones was not forwarded"
    assert_same_map(got[-1], good)
    assert rig.thread is not None and rig.thread.is_alive()  # still running
    time.sleep(0.3)
    log = [line for line in capsys.readouterr().err.splitlines() if "dropped a ROS message" in line]
    assert len(log) == 1, log  # rate-limited: the second error within 2 s is counted, not printed
    assert "topic=/map" in log[0] and "14 cells in data for a 5 x 3 map" in log[0]
