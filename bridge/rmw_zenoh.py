"""rmw_zenoh's wire format, so that plain Zenoh peers look like ROS 2 nodes.

Everything a ROS 2 node using `RMW_IMPLEMENTATION=rmw_zenoh_cpp` puts on the Zenoh network for
topics, as read from rmw_zenoh_cpp 0.2.10 (Jazzy; Kilted 0.6.x and Rolling are the same for
messages): see `docs/ros2.md` for the sources and what was checked.

- Data key: ``<domain>/<fully qualified topic, outer '/' stripped>/<pkg>::msg::dds_::<Name>_/<RIHS01 hash>``.
- Liveliness tokens (the ROS graph): ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/
  <enclave>/<namespace>/<node>[/<topic>/<dds type>/<hash>/<qos>]`` with '/' in names written as '%'.
- QoS in tokens: ``rel:dur:hist,depth:dl_s,dl_ns:ls_s,ls_ns:liv,lease_s,lease_ns`` where every
  field equal to rmw_zenoh's default (reliable, volatile, keep-last 42, infinite, automatic)
  is left empty.
- GID of an entity: XXH3-128 of its liveliness token string, low 64 bits first, little-endian.
- Attachment on every sample: zenoh-ext serialisation of (int64 sequence number from 1,
  int64 source time in ns since the UNIX epoch, 16-byte GID as a sequence): 33 bytes.

Pure functions and small value classes; no Zenoh session is touched here.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field, replace
from enum import IntEnum, StrEnum
from itertools import count

import xxhash

from omnizen.stack.runtime.errors import ConfigError, DecodeError

ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16  # RMW_GID_STORAGE_SIZE since Iron
SLASH_REPLACEMENT = "%"

# rmw_time_t {sec, nsec} of RMW_DURATION_INFINITE (INT64_MAX ns).
DURATION_INFINITE = (9223372036, 854775807)
# rmw's "unspecified" duration, which rmw_zenoh replaces by its default (infinite).
DURATION_UNSPECIFIED = (0, 0)


# --------------------------------------------------------------------------- QoS
class Reliability(IntEnum):
    """rmw_qos_reliability_policy_e."""

    SYSTEM_DEFAULT = 0
    RELIABLE = 1
    BEST_EFFORT = 2
    UNKNOWN = 3
    BEST_AVAILABLE = 4


class Durability(IntEnum):
    """rmw_qos_durability_policy_e."""

    SYSTEM_DEFAULT = 0
    TRANSIENT_LOCAL = 1
    VOLATILE = 2
    UNKNOWN = 3
    BEST_AVAILABLE = 4


class History(IntEnum):
    """rmw_qos_history_policy_e."""

    SYSTEM_DEFAULT = 0
    KEEP_LAST = 1
    KEEP_ALL = 2
    UNKNOWN = 3


class Liveliness(IntEnum):
    """rmw_qos_liveliness_policy_e (2, MANUAL_BY_NODE, is deprecated and unused)."""

    SYSTEM_DEFAULT = 0
    AUTOMATIC = 1
    MANUAL_BY_TOPIC = 3
    UNKNOWN = 4
    BEST_AVAILABLE = 5


Duration = tuple[int, int]  # (sec, nsec) as in rmw_time_t


@dataclass(frozen=True)
class QoS:
    """A ROS 2 QoS profile. The defaults are rmw_zenoh's own defaults (an empty token field)."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 42
    deadline: Duration = DURATION_INFINITE
    lifespan: Duration = DURATION_INFINITE
    liveliness: Liveliness = Liveliness.AUTOMATIC
    liveliness_lease: Duration = DURATION_INFINITE

    @classmethod
    def of(cls, reliability: str = "reliable", durability: str = "volatile", depth: int = 10,
           history: str = "keep_last") -> QoS:
        """A profile from config-style names, e.g. ``QoS.of("best_effort", depth=5)``."""
        try:
            return cls(
                reliability=Reliability[reliability.upper()],
                durability=Durability[durability.upper()],
                history=History[history.upper()],
                depth=int(depth),
            )
        except KeyError as exc:
            raise ConfigError(f"unknown QoS policy value {exc.args[0]!r}") from None

    @property
    def transient_local(self) -> bool:
        return self.durability == Durability.TRANSIENT_LOCAL

    @property
    def reliable(self) -> bool:
        return self.reliability != Reliability.BEST_EFFORT

    def adapted(self) -> QoS:
        """What rmw_zenoh stores for this request (QoS::best_available_qos in qos.cpp).

        SYSTEM_DEFAULT/UNKNOWN policies take rmw_zenoh's defaults, depth 0 becomes 42 and
        unspecified durations become infinite; BEST_AVAILABLE is kept as it is.
        """
        d = _DEFAULT_QOS

        def policy(value: IntEnum, default: IntEnum) -> IntEnum:
            return default if value.name in ("SYSTEM_DEFAULT", "UNKNOWN") else value

        def duration(value: Duration, default: Duration) -> Duration:
            return default if tuple(value) == DURATION_UNSPECIFIED else value

        return replace(
            self,
            reliability=Reliability(policy(self.reliability, d.reliability)),
            durability=Durability(policy(self.durability, d.durability)),
            history=History(policy(self.history, d.history)),
            depth=self.depth or d.depth,
            deadline=duration(self.deadline, d.deadline),
            lifespan=duration(self.lifespan, d.lifespan),
            liveliness=Liveliness(policy(self.liveliness, d.liveliness)),
            liveliness_lease=duration(self.liveliness_lease, d.liveliness_lease),
        )

    def to_keyexpr(self) -> str:
        """The token's QoS chunk (qos_to_keyexpr): fields equal to the default are empty."""
        d = _DEFAULT_QOS

        def f(value: int, default: int) -> str:
            return "" if value == default else str(int(value))

        return (
            f"{f(self.reliability, d.reliability)}:{f(self.durability, d.durability)}:"
            f"{f(self.history, d.history)},{f(self.depth, d.depth)}:"
            f"{f(self.deadline[0], d.deadline[0])},{f(self.deadline[1], d.deadline[1])}:"
            f"{f(self.lifespan[0], d.lifespan[0])},{f(self.lifespan[1], d.lifespan[1])}:"
            f"{f(self.liveliness, d.liveliness)},"
            f"{f(self.liveliness_lease[0], d.liveliness_lease[0])},"
            f"{f(self.liveliness_lease[1], d.liveliness_lease[1])}"
        )

    @classmethod
    def from_keyexpr(cls, text: str) -> QoS:
        """Parse a token's QoS chunk (keyexpr_to_qos); raises DecodeError."""
        parts = text.split(":")
        if len(parts) < 6:
            raise DecodeError(f"QoS chunk {text!r}: expected 6 ':'-separated fields")
        hist, deadline, lifespan, live = (p.split(",") for p in parts[2:6])
        if len(hist) < 2 or len(deadline) < 2 or len(lifespan) < 2 or len(live) < 3:
            raise DecodeError(f"QoS chunk {text!r}: a field has too few ',' parts")
        d = _DEFAULT_QOS

        def num(s: str, default: int) -> int:
            if s == "":
                return default
            if not s.isdigit():
                raise DecodeError(f"QoS chunk {text!r}: {s!r} is not a non-negative integer")
            return int(s)

        try:
            return cls(
                reliability=Reliability(num(parts[0], d.reliability)),
                durability=Durability(num(parts[1], d.durability)),
                history=History(num(hist[0], d.history)),
                depth=num(hist[1], d.depth),
                deadline=(num(deadline[0], d.deadline[0]), num(deadline[1], d.deadline[1])),
                lifespan=(num(lifespan[0], d.lifespan[0]), num(lifespan[1], d.lifespan[1])),
                liveliness=Liveliness(num(live[0], d.liveliness)),
                liveliness_lease=(num(live[1], d.liveliness_lease[0]),
                                  num(live[2], d.liveliness_lease[1])),
            )
        except ValueError as exc:  # an enum value rmw does not define
            raise DecodeError(f"QoS chunk {text!r}: {exc}") from None


_DEFAULT_QOS = QoS()


# --------------------------------------------------------------------------- names and keys
_NAME_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_TYPE_NAME = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(msg|srv|action)/([A-Z][A-Za-z0-9]*)$")


def mangle_name(name: str) -> str:
    """'/' -> '%', as in liveliness tokens ("/" alone becomes "%")."""
    return name.replace("/", SLASH_REPLACEMENT)


def demangle_name(name: str) -> str:
    return name.replace(SLASH_REPLACEMENT, "/")


def strip_slashes(name: str) -> str:
    """Drop one leading and one trailing '/', as rmw_zenoh does for data keys."""
    start = 1 if name.startswith("/") else 0
    end = len(name) - 1 if name.endswith("/") and len(name) > start else len(name)
    return name[start:end]


def fully_qualified_name(name: str, namespace: str = "/") -> str:
    """A topic name resolved against a node namespace ("odom" in "/sbu" -> "/sbu/odom").

    Absolute names ("/odom") are kept. Raises ConfigError on names ROS would reject.
    """
    ns = normalise_namespace(namespace)
    if name.startswith("~"):
        raise ConfigError(f"topic name {name!r}: private (~) names are not supported")
    full = name if name.startswith("/") else (ns.rstrip("/") + "/" + name)
    tokens = full.strip("/").split("/")
    if not full.startswith("/") or full.endswith("/") or not all(_NAME_TOKEN.match(t) for t in tokens):
        raise ConfigError(f"topic name {name!r} (in namespace {ns!r}) is not a valid ROS 2 name")
    return full


def normalise_namespace(namespace: str) -> str:
    """'' or '/' -> '/', 'sbu' -> '/sbu'; raises ConfigError on an invalid namespace."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    if ns != "/" and not all(_NAME_TOKEN.match(t) for t in ns[1:].split("/")):
        raise ConfigError(f"ROS namespace {namespace!r} is not valid")
    return ns


def dds_type_name(ros_type: str) -> str:
    """'nav_msgs/msg/Odometry' -> 'nav_msgs::msg::dds_::Odometry_' (the type chunk of keys)."""
    m = _TYPE_NAME.match(ros_type)
    if not m:
        raise ConfigError(f"ROS type {ros_type!r}: expected 'package/msg/Name'")
    pkg, kind, name = m.groups()
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_name(dds_name: str) -> str:
    """Inverse of dds_type_name; raises DecodeError."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_"):
        raise DecodeError(f"{dds_name!r} is not an rmw DDS type name")
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def topic_keyexpr(domain_id: int, topic: str, ros_type: str, type_hash: str) -> str:
    """The data key expression of a topic, e.g. ``0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_…``."""
    return f"{domain_id}/{strip_slashes(topic)}/{dds_type_name(ros_type)}/{type_hash}"


# --------------------------------------------------------------------------- entities and tokens
class EntityKind(StrEnum):
    """The entity chunk of a liveliness token."""

    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE = "SS"
    CLIENT = "SC"


@dataclass(frozen=True)
class NodeInfo:
    """A ROS node as rmw sees it: domain, namespace ('/' for the root), name, SROS enclave."""

    name: str
    namespace: str = "/"
    domain_id: int = 0
    enclave: str = "/"


@dataclass(frozen=True)
class TopicInfo:
    """A publisher's or subscription's topic: fully qualified name, ROS type, RIHS01 hash, QoS."""

    name: str
    ros_type: str
    type_hash: str
    qos: QoS = field(default_factory=QoS)

    def keyexpr(self, domain_id: int) -> str:
        return topic_keyexpr(domain_id, self.name, self.ros_type, self.type_hash)


@dataclass(frozen=True)
class Entity:
    """One ROS graph entity (node, publisher, subscription) and its liveliness token.

    `node_id` is the id of the owning node; for a node, `entity_id == node_id`. Both are
    context-wide counters in rmw_zenoh (see IdAllocator).
    """

    zid: str
    node_id: int
    entity_id: int
    kind: EntityKind
    node: NodeInfo
    topic: TopicInfo | None = None

    def __post_init__(self) -> None:
        if self.kind != EntityKind.NODE and self.topic is None:
            raise ValueError(f"a {self.kind.name.lower()} entity needs a topic")

    @property
    def token(self) -> str:
        """The liveliness key expression (Entity::Entity in liveliness_utils.cpp)."""
        n = self.node
        parts = [
            ADMIN_SPACE, str(n.domain_id), self.zid, str(self.node_id), str(self.entity_id),
            self.kind.value, mangle_name(n.enclave), mangle_name(n.namespace), mangle_name(n.name),
        ]
        if self.topic is not None and self.kind != EntityKind.NODE:
            t = self.topic
            parts += [mangle_name(t.name), mangle_name(dds_type_name(t.ros_type)),
                      mangle_name(t.type_hash), t.qos.to_keyexpr()]
        return "/".join(parts)

    @property
    def gid(self) -> bytes:
        """The entity's 16-byte GID, derived from its token (see keyexpr_gid)."""
        return keyexpr_gid(self.token)

    @classmethod
    def parse(cls, token: str) -> Entity:
        """Read a liveliness token (Entity::make(keyexpr)); raises DecodeError."""
        p = token.split("/")
        if len(p) < 9 or p[0] != ADMIN_SPACE or any(s == "" for s in p):
            raise DecodeError(f"not an rmw_zenoh liveliness token: {token!r}")
        try:
            kind = EntityKind(p[5])
            domain, node_id, entity_id = int(p[1]), int(p[3]), int(p[4])
        except ValueError as exc:
            raise DecodeError(f"liveliness token {token!r}: {exc}") from None
        node = NodeInfo(name=demangle_name(p[8]), namespace=demangle_name(p[7]),
                        domain_id=domain, enclave=demangle_name(p[6]))
        topic = None
        if kind != EntityKind.NODE:
            if len(p) < 13:
                raise DecodeError(f"liveliness token {token!r}: topic fields missing")
            topic = TopicInfo(name=demangle_name(p[9]), ros_type=ros_type_name(demangle_name(p[10])),
                              type_hash=demangle_name(p[11]), qos=QoS.from_keyexpr(p[12]))
        return cls(zid=p[2], node_id=node_id, entity_id=entity_id, kind=kind, node=node, topic=topic)


def keyexpr_gid(text: str) -> bytes:
    """XXH3-128 of a string, as a GID: the low 64 bits then the high 64, little-endian."""
    return xxhash.xxh3_128_intdigest(text.encode()).to_bytes(GID_SIZE, "little")


def node_liveliness_subscription(domain_id: int) -> str:
    """The key ROS nodes watch to build their graph (subscription_token)."""
    return f"{ADMIN_SPACE}/{domain_id}/**"


class IdAllocator:
    """rmw_zenoh's context-wide entity counter: nodes and their endpoints share it, from 0."""

    def __init__(self, start: int = 0) -> None:
        self._next = count(start)

    def __call__(self) -> int:
        return next(self._next)


# --------------------------------------------------------------------------- attachments
_ATTACHMENT = struct.Struct("<qqB16s")
ATTACHMENT_SIZE = _ATTACHMENT.size  # 33
# The Jazzy 0.2.0-0.2.3 format wrote a zenoh-ext string key before each value.
_LEGACY_KEYS = (b"sequence_number", b"source_timestamp", b"source_gid")


@dataclass(frozen=True)
class Attachment:
    """The per-sample attachment a ROS subscriber needs (it drops samples without one)."""

    sequence_number: int
    source_timestamp: int  # ns since the UNIX epoch
    gid: bytes

    def __post_init__(self) -> None:
        if len(self.gid) != GID_SIZE:
            raise ValueError(f"GID must be {GID_SIZE} bytes, got {len(self.gid)}")

    def encode(self, legacy: bool = False) -> bytes:
        """zenoh-ext serialisation: q, q, then the GID as a sequence (a LEB128 length byte 16).

        `legacy` writes the keyed format of rmw_zenoh_cpp 0.2.0-0.2.3 (before PR #605).
        """
        if not legacy:
            return _ATTACHMENT.pack(self.sequence_number, self.source_timestamp, GID_SIZE, self.gid)
        k1, k2, k3 = (bytes([len(k)]) + k for k in _LEGACY_KEYS)
        return (k1 + struct.pack("<q", self.sequence_number) + k2
                + struct.pack("<q", self.source_timestamp) + k3 + bytes([GID_SIZE]) + self.gid)

    @classmethod
    def decode(cls, data: bytes | bytearray | memoryview) -> Attachment:
        """Parse either format; raises DecodeError."""
        raw = bytes(data)
        if len(raw) == ATTACHMENT_SIZE:
            seq, stamp, n, gid = _ATTACHMENT.unpack(raw)
            if n != GID_SIZE:
                raise DecodeError(f"attachment: GID length {n}, expected {GID_SIZE}")
            return cls(seq, stamp, gid)
        try:
            pos, values = 0, []
            for key, width in zip(_LEGACY_KEYS, (8, 8, GID_SIZE + 1), strict=True):
                if raw[pos] != len(key) or raw[pos + 1: pos + 1 + len(key)] != key:
                    raise DecodeError(f"attachment: expected key {key.decode()!r}")
                pos += 1 + len(key)
                values.append(raw[pos: pos + width])
                pos += width
        except IndexError:
            raise DecodeError(f"attachment of {len(raw)} bytes is truncated") from None
        if pos != len(raw) or values[2][0] != GID_SIZE or len(values[2]) != GID_SIZE + 1:
            raise DecodeError(f"attachment of {len(raw)} bytes has an unknown layout")
        (seq,), (stamp,) = struct.unpack("<q", values[0]), struct.unpack("<q", values[1])
        return cls(seq, stamp, values[2][1:])


class AttachmentStamper:
    """Numbers a publisher's samples as rmw_zenoh does: sequence from 1, the entity's GID."""

    def __init__(self, gid: bytes, legacy: bool = False) -> None:
        self.gid = gid
        self.legacy = legacy
        self.next_sequence = 1

    def __call__(self, source_timestamp_ns: int) -> bytes:
        att = Attachment(self.next_sequence, source_timestamp_ns, self.gid)
        self.next_sequence += 1
        return att.encode(self.legacy)
