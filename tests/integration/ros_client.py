"""A minimal ROS 2 client built only from raw Zenoh and rosbags, following rmw_zenoh's public
design (docs/design.md of ros2/rmw_zenoh): no omnizen import, so it checks the bridge from
the outside the way an rmw_zenoh_cpp node would see it.

- data key: <domain>/<topic>/<pkg>::msg::dds_::<Name>_/<RIHS01 hash>
- attachment: int64 sequence, int64 source time (ns), uint8 16, 16-byte GID (little-endian)
- graph: liveliness tokens under @ros2_lv/<domain>/...
"""

from __future__ import annotations

import contextlib
import itertools
import os
import struct
import threading
import time
from typing import Any

import zenoh
import zenoh.ext as zext
from rosbags.typesys import Stores, get_typestore

TYPES = get_typestore(Stores.ROS2_JAZZY)


def dds_name(ros_type: str) -> str:
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def data_key(domain: int, topic: str, ros_type: str) -> str:
    return f"{domain}/{topic.strip('/')}/{dds_name(ros_type)}/{TYPES.hash_rihs01(ros_type)}"


class RosClient:
    """One ROS node ('ros_client') on its own Zenoh peer session."""

    def __init__(self, connect: list[str], domain: int = 0, name: str = "ros_client") -> None:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"peer"')
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("connect/endpoints", str(list(connect)).replace("'", '"'))
        cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
        cfg.insert_json5("timestamping/enabled", "true")
        self.session = zenoh.open(cfg)
        self.domain = domain
        self.zid = str(self.session.info.zid())
        self.name = name
        self._ids = itertools.count(1)
        self._keep: list[Any] = []
        self.graph: set[str] = set()
        self._graph_lock = threading.Lock()
        self._keep.append(self.session.liveliness().declare_token(
            f"@ros2_lv/{domain}/{self.zid}/0/0/NN/%/%/{name}"))
        self._keep.append(self.session.liveliness().declare_subscriber(
            f"@ros2_lv/{domain}/**", self._on_token, history=True))

    def _on_token(self, sample: zenoh.Sample) -> None:
        with self._graph_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.graph.add(str(sample.key_expr))
            else:
                self.graph.discard(str(sample.key_expr))

    def _token(self, kind: str, topic: str, ros_type: str, qos: str) -> None:
        self._keep.append(self.session.liveliness().declare_token(
            f"@ros2_lv/{self.domain}/{self.zid}/0/{next(self._ids)}/{kind}/%/%/{self.name}/"
            f"{topic.replace('/', '%')}/{dds_name(ros_type)}/{TYPES.hash_rihs01(ros_type)}/{qos}"))

    def subscribe(self, topic: str, ros_type: str, transient_local: bool = False) -> Inbox:
        """Receive `topic`; transient_local joins late the way rmw_zenoh_cpp does (history query)."""
        inbox = Inbox(ros_type)
        key = data_key(self.domain, topic, ros_type)
        if transient_local:
            sub: Any = zext.declare_advanced_subscriber(
                self.session, key, inbox, subscriber_detection=True,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
                recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
            )
            self._token("MS", topic, ros_type, ":1:,1:,:,:,,")
        else:
            sub = self.session.declare_subscriber(key, inbox)
            self._token("MS", topic, ros_type, "::,10:,:,:,,")
        self._keep.append(sub)
        return inbox

    def publisher(self, topic: str, ros_type: str, transient_local: bool = False) -> Publisher:
        """A publisher; transient_local caches the last sample for late joiners, as
        rmw_zenoh_cpp does (AdvancedPublisher, publisher detection, 500 ms sporadic heartbeat)."""
        key = data_key(self.domain, topic, ros_type)
        if not transient_local:
            self._token("MP", topic, ros_type, "::,10:,:,:,,")
            return Publisher(self.session, key)
        pub = zext.declare_advanced_publisher(
            self.session, key, congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE, cache=zext.CacheConfig(max_samples=1),
            publisher_detection=True,
            sample_miss_detection=zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5),
        )
        self._keep.append(pub)
        self._token("MP", topic, ros_type, ":1:,1:,:,:,,")
        return Publisher(self.session, key, pub)

    def close(self) -> None:
        for thing in reversed(self._keep):
            with contextlib.suppress(Exception):
                thing.undeclare()
        self.session.close()


class Inbox:
    """Deserialised messages (and their attachments) received on one topic."""

    def __init__(self, ros_type: str) -> None:
        self.ros_type = ros_type
        self.messages: list[Any] = []
        self.attachments: list[tuple[int, int, bytes]] = []
        self.cond = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        msg = TYPES.deserialize_cdr(sample.payload.to_bytes(), self.ros_type)
        att = sample.attachment.to_bytes() if sample.attachment is not None else b""
        seq, stamp, n = struct.unpack_from("<qqB", att) if len(att) == 33 else (-1, -1, 0)
        with self.cond:
            self.messages.append(msg)
            self.attachments.append((seq, stamp, att[17:17 + n]))
            self.cond.notify_all()

    def wait(self, n: int = 1, timeout: float = 10.0) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: len(self.messages) >= n, timeout)


class Publisher:
    """Puts CDR messages with an rmw_zenoh attachment (sequence from 1, a random GID)."""

    def __init__(self, session: zenoh.Session, key: str, advanced: Any = None) -> None:
        self.session = session
        self.key = key
        self.advanced = advanced
        self.gid = os.urandom(16)
        self.seq = 0

    def publish(self, msg: Any) -> None:
        self.seq += 1
        attachment = struct.pack("<qqB", self.seq, time.time_ns(), 16) + self.gid
        payload = bytes(TYPES.serialize_cdr(msg, msg.__msgtype__))
        if self.advanced is not None:
            self.advanced.put(payload, attachment=attachment)
        else:
            self.session.put(self.key, payload, attachment=attachment)


def twist(vx: float, vy: float = 0.0, wz: float = 0.0) -> Any:
    t = TYPES.types
    return t["geometry_msgs/msg/Twist"](
        linear=t["geometry_msgs/msg/Vector3"](x=vx, y=vy, z=0.0),
        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=wz),
    )
