"""A ROS 2 node, as rmw_zenoh puts it on the wire, built on one Zenoh session.

`RosParticipant` announces the node (an NN liveliness token) and makes publishers and
subscriptions that behave like rmw_zenoh_cpp's (0.2.10, Jazzy):

- each endpoint declares its MP/MS liveliness token, so `ros2 topic list/info` see it;
- a publisher puts CDR payloads with the 33-byte attachment (sequence from 1, wall-clock
  source time, the entity's GID) on the topic key, with rmw's congestion control (DROP)
  and reliability;
- transient-local endpoints use zenoh-ext's AdvancedPublisher (cache of `depth` samples,
  publisher detection, sporadic heartbeat for reliable ones) and AdvancedSubscriber
  (history with late-publisher detection, heartbeat recovery), which is how rmw_zenoh_cpp
  >= 0.2.2 implements TRANSIENT_LOCAL; volatile ones use plain publishers/subscribers,
  which interoperate with rmw's advanced ones configured without cache;
- a subscription drops samples whose attachment names one of the participant's own
  publishers (by GID), so a topic the bridge carries both ways (`/map`) does not come back
  in (rmw's `ignore_local_publications`, always on here);
- `watch_publishers` reports the *other* publishers of a topic from the liveliness graph.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh
import zenoh.ext as zext

from omnizen.bridge import convert
from omnizen.bridge.rmw_zenoh import (
    Attachment,
    AttachmentStamper,
    Entity,
    EntityKind,
    IdAllocator,
    NodeInfo,
    QoS,
    TopicInfo,
    node_liveliness_subscription,
)
from omnizen.stack.runtime.errors import DecodeError

HEARTBEAT_PERIOD = 0.5  # s, rmw_zenoh's SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD (500 ms)


class RosPublisher:
    """One ROS publisher: a liveliness token, a (possibly advanced) Zenoh publisher, a stamper."""

    def __init__(self, participant: RosParticipant, topic: str, ros_type: str, qos: QoS) -> None:
        p = participant
        self.qos = qos.adapted()
        self.entity = Entity(p.zid, p.node_id, p.ids(), EntityKind.PUBLISHER, p.node,
                             TopicInfo(topic, ros_type, convert.type_hash(ros_type), self.qos))
        self.key = self.entity.topic.keyexpr(p.node.domain_id)  # type: ignore[union-attr]
        # Ours before anything is declared, so that no echo and no graph event beats it.
        p.own_gids.add(self.entity.gid)
        p.own_tokens.add(self.entity.token)
        self._stamp = AttachmentStamper(self.entity.gid, legacy=p.legacy_attachment)
        reliability = zenoh.Reliability.RELIABLE if self.qos.reliable else zenoh.Reliability.BEST_EFFORT
        self._pub: Any
        if self.qos.transient_local:
            self._pub = zext.declare_advanced_publisher(
                p.session, self.key, congestion_control=zenoh.CongestionControl.DROP,
                reliability=reliability, cache=zext.CacheConfig(max_samples=self.qos.depth),
                publisher_detection=True,
                sample_miss_detection=(zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_PERIOD)
                                       if self.qos.reliable else None),
            )
        else:
            self._pub = p.session.declare_publisher(
                self.key, congestion_control=zenoh.CongestionControl.DROP, reliability=reliability
            )
        self._token = p.session.liveliness().declare_token(self.entity.token)
        self.published = 0

    def publish(self, ros_msg: Any) -> None:
        self.publish_cdr(convert.serialize(ros_msg))

    def publish_cdr(self, payload: bytes) -> None:
        # rmw stamps the attachment with the system clock (ns since the epoch), not ROS time.
        self._pub.put(payload, attachment=self._stamp(time.time_ns()))
        self.published += 1

    def close(self) -> None:
        for thing in (self._token, self._pub):
            with contextlib.suppress(Exception):
                thing.undeclare()


class RosSubscription:
    """One ROS subscription: calls `callback(ros_msg)` on Zenoh's thread for each valid sample.

    A payload that is not valid CDR of the type is counted in `errors` and passed to
    `on_error`, never to `callback`. A sample whose attachment carries the GID of one of the
    participant's own publishers is counted in `ignored` and dropped before decoding.
    """

    def __init__(self, participant: RosParticipant, topic: str, ros_type: str, qos: QoS,
                 callback: Callable[[Any], None],
                 on_error: Callable[[Exception], None] | None = None) -> None:
        p = participant
        self.qos = qos.adapted()
        self.ros_type = ros_type
        self.entity = Entity(p.zid, p.node_id, p.ids(), EntityKind.SUBSCRIPTION, p.node,
                             TopicInfo(topic, ros_type, convert.type_hash(ros_type), self.qos))
        self.key = self.entity.topic.keyexpr(p.node.domain_id)  # type: ignore[union-attr]
        self.received = 0
        self.errors = 0
        self.ignored = 0
        self._own_gids = p.own_gids
        self._callback = callback
        self._on_error = on_error
        self._sub: Any
        if self.qos.transient_local:
            self._sub = zext.declare_advanced_subscriber(
                p.session, self.key, self._on_sample, subscriber_detection=True,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=self.qos.depth),
                recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True) if self.qos.reliable else None,
            )
        else:
            self._sub = p.session.declare_subscriber(self.key, self._on_sample)
        self._token = p.session.liveliness().declare_token(self.entity.token)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.attachment is not None and self._own_gids:
            try:
                gid = Attachment.decode(sample.attachment.to_bytes()).gid
            except DecodeError:
                gid = b""  # not an rmw attachment: not one of ours either
            if gid in self._own_gids:
                self.ignored += 1
                return
        try:
            msg = convert.deserialize(sample.payload.to_bytes(), self.ros_type)
            self.received += 1
            self._callback(msg)
        except Exception as exc:  # bad CDR, or a conversion that rejects the values
            self.errors += 1
            if self._on_error is not None:
                self._on_error(exc)

    def close(self) -> None:
        for thing in (self._token, self._sub):
            with contextlib.suppress(Exception):
                thing.undeclare()


class RosParticipant:
    """A ROS node on a Zenoh session: its NN token, and the endpoints made through it."""

    def __init__(self, session: zenoh.Session, node: NodeInfo, legacy_attachment: bool = False) -> None:
        self.session = session
        self.node = node
        self.zid = str(session.info.zid())
        self.legacy_attachment = legacy_attachment
        self.ids = IdAllocator()
        self.node_id = self.ids()
        self.entity = Entity(self.zid, self.node_id, self.node_id, EntityKind.NODE, node)
        self._token = session.liveliness().declare_token(self.entity.token)
        self._endpoints: list[RosPublisher | RosSubscription] = []
        self._watches: list[Any] = []
        # Every publisher this participant ever made (closed ones too: their last samples
        # may still be in flight or in a peer's cache).
        self.own_gids: set[bytes] = set()
        self.own_tokens: set[str] = {self.entity.token}

    def publisher(self, topic: str, ros_type: str, qos: QoS) -> RosPublisher:
        """A publisher on a fully qualified topic (its GID joins `own_gids`)."""
        pub = RosPublisher(self, topic, ros_type, qos)
        self._endpoints.append(pub)
        return pub

    def remove(self, endpoint: RosPublisher | RosSubscription) -> None:
        """Close one endpoint now (its token goes from the graph); the others stay."""
        endpoint.close()
        with contextlib.suppress(ValueError):
            self._endpoints.remove(endpoint)

    def watch_publishers(self, topic: str, ros_type: str,
                         on_change: Callable[[frozenset[str]], None]) -> None:
        """Call `on_change(nodes)` on Zenoh's thread whenever the set of *other* publishers of
        `topic` with type `ros_type` changes; `nodes` names each by its node (`/namespace/name`)."""
        others: dict[str, str] = {}  # token -> node name
        lock = threading.Lock()

        def on_token(sample: zenoh.Sample) -> None:
            token = str(sample.key_expr)
            if token in self.own_tokens:
                return
            try:
                e = Entity.parse(token)
            except DecodeError:
                return
            if e.kind != EntityKind.PUBLISHER or e.topic is None or e.topic.name != topic \
                    or e.topic.ros_type != ros_type:
                return
            with lock:
                before = set(others)
                if sample.kind == zenoh.SampleKind.PUT:
                    others[token] = f"{e.node.namespace.rstrip('/')}/{e.node.name}"
                else:
                    others.pop(token, None)
                if set(others) != before:
                    on_change(frozenset(others.values()))

        self._watches.append(self.session.liveliness().declare_subscriber(
            node_liveliness_subscription(self.node.domain_id), on_token, history=True))

    def subscription(self, topic: str, ros_type: str, qos: QoS, callback: Callable[[Any], None],
                     on_error: Callable[[Exception], None] | None = None) -> RosSubscription:
        sub = RosSubscription(self, topic, ros_type, qos, callback, on_error)
        self._endpoints.append(sub)
        return sub

    @property
    def tokens(self) -> list[str]:
        """The liveliness tokens this participant declares: the node's, then its endpoints'."""
        return [self.entity.token, *(ep.entity.token for ep in self._endpoints)]

    def close(self) -> None:
        """Undeclare every endpoint, then the node token (the session stays open)."""
        for watch in self._watches:
            with contextlib.suppress(Exception):
                watch.undeclare()
        self._watches.clear()
        for ep in reversed(self._endpoints):
            ep.close()
        self._endpoints.clear()
        with contextlib.suppress(Exception):
            self._token.undeclare()
