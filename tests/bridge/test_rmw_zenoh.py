"""Golden tests of the rmw_zenoh wire format (keys, tokens, QoS, GID, attachments).

Expected strings come from rmw_zenoh's docs/design.md (verbatim examples), from the
source (liveliness_utils.cpp, qos.cpp, attachment_helpers.cpp of rmw_zenoh_cpp 0.2.10),
and from zenoh-ext's own serializer as an independent reference for the attachment bytes.
"""

from __future__ import annotations

import pytest
import zenoh.ext as zext

from omnizen.bridge.rmw_zenoh import (
    ATTACHMENT_SIZE,
    Attachment,
    AttachmentStamper,
    Durability,
    Entity,
    EntityKind,
    History,
    IdAllocator,
    NodeInfo,
    QoS,
    Reliability,
    TopicInfo,
    dds_type_name,
    demangle_name,
    fully_qualified_name,
    keyexpr_gid,
    mangle_name,
    node_liveliness_subscription,
    normalise_namespace,
    ros_type_name,
    strip_slashes,
    topic_keyexpr,
)
from omnizen.stack.runtime.errors import ConfigError, DecodeError

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
ODOM_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"


# --------------------------------------------------------------------------- data keys
def test_data_keys_match_design_doc_examples() -> None:
    assert topic_keyexpr(0, "/chatter", "std_msgs/msg/String", STRING_HASH) == (
        "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    )
    assert topic_keyexpr(0, "/robot1/chatter", "std_msgs/msg/String", STRING_HASH) == (
        "0/robot1/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    )


def test_odom_key_matches_notes() -> None:
    assert topic_keyexpr(0, "/odom", "nav_msgs/msg/Odometry", ODOM_HASH) == (
        "0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc"
        "34d946e3f2eda2766dfec6e0"
    )
    # the domain id is the first chunk: different domains never match
    assert topic_keyexpr(7, "/odom", "nav_msgs/msg/Odometry", ODOM_HASH).startswith("7/odom/")


def test_type_names() -> None:
    assert dds_type_name("tf2_msgs/msg/TFMessage") == "tf2_msgs::msg::dds_::TFMessage_"
    assert ros_type_name("geometry_msgs::msg::dds_::Twist_") == "geometry_msgs/msg/Twist"
    with pytest.raises(ConfigError):
        dds_type_name("Odometry")
    with pytest.raises(DecodeError):
        ros_type_name("nav_msgs::msg::Odometry")


def test_names_and_namespaces() -> None:
    assert strip_slashes("/odom") == "odom"
    assert strip_slashes("/a/b/") == "a/b"
    assert strip_slashes("/") == ""
    assert mangle_name("/") == "%"
    assert mangle_name("/robot1/chatter") == "%robot1%chatter"
    assert demangle_name("%robot1%chatter") == "/robot1/chatter"
    assert fully_qualified_name("odom") == "/odom"
    assert fully_qualified_name("odom", "sbu") == "/sbu/odom"
    assert fully_qualified_name("sonar_1", "/sbu/") == "/sbu/sonar_1"
    assert fully_qualified_name("/tf", "/sbu") == "/tf"
    assert normalise_namespace("") == "/"
    # ROS 2 rejects a name token that starts with a digit (rmw_validate_full_topic_name)
    for bad in ("1odom", "sonar/1", "odom/", "a//b", "~/x", "od om"):
        with pytest.raises(ConfigError):
            fully_qualified_name(bad)


# --------------------------------------------------------------------------- QoS
@pytest.mark.parametrize(
    ("qos", "text"),
    [
        (QoS(), "::,:,:,:,,"),
        (QoS.of(depth=10), "::,10:,:,:,,"),  # rclcpp's default QoS(10)
        (QoS.of(depth=7), "::,7:,:,:,,"),
        (QoS.of("best_effort", depth=5), "2::,5:,:,:,,"),  # SensorDataQoS
        (QoS.of(durability="transient_local", depth=1), ":1:,1:,:,:,,"),  # map / tf_static
        (QoS.of(history="keep_all", depth=10), "::2,10:,:,:,,"),
        (QoS(deadline=(1, 500)), "::,:1,500:,:,,"),
    ],
)
def test_qos_strings(qos: QoS, text: str) -> None:
    assert qos.to_keyexpr() == text
    assert QoS.from_keyexpr(text) == qos


def test_qos_adaptation_follows_rmw_zenoh_defaults() -> None:
    # rclcpp leaves durations unspecified (0, 0) and may ask for system defaults / depth 0
    asked = QoS(
        reliability=Reliability.SYSTEM_DEFAULT, durability=Durability.SYSTEM_DEFAULT,
        history=History.SYSTEM_DEFAULT, depth=0, deadline=(0, 0), lifespan=(0, 0),
        liveliness_lease=(0, 0),
    )
    adapted = asked.adapted()
    assert adapted == QoS()
    assert adapted.depth == 42 and adapted.durability == Durability.VOLATILE
    assert adapted.to_keyexpr() == "::,:,:,:,,"
    assert QoS(reliability=Reliability.BEST_AVAILABLE).adapted().reliability == Reliability.BEST_AVAILABLE


def test_qos_bad_input() -> None:
    for bad in ("", "::,10:,:,:", "::,x:,:,:,,", "9::,:,:,:,,", "::,:,:,:,"):
        with pytest.raises(DecodeError):
            QoS.from_keyexpr(bad)
    with pytest.raises(ConfigError):
        QoS.of("sometimes")


# --------------------------------------------------------------------------- tokens
def test_node_token_matches_design_doc() -> None:
    node = NodeInfo(name="listener", domain_id=2)
    e = Entity("aac3178e146ba6f1fc6e6a4085e77f21", 0, 0, EntityKind.NODE, node)
    assert e.token == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"


def test_endpoint_tokens_match_design_doc() -> None:
    topic = TopicInfo("/chatter", "std_msgs/msg/String", STRING_HASH, QoS.of(depth=10))
    sub = Entity("aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, EntityKind.SUBSCRIPTION,
                 NodeInfo("listener", domain_id=2), topic)
    assert sub.token == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
        "std_msgs::msg::dds_::String_/" + STRING_HASH + "/::,10:,:,:,,"
    )
    pub = Entity("8b20917502ee955ac4476e0266340d5c", 0, 10, EntityKind.PUBLISHER,
                 NodeInfo("talker", domain_id=2),
                 TopicInfo("/chatter", "std_msgs/msg/String", STRING_HASH, QoS.of(depth=7)))
    assert pub.token == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        "std_msgs::msg::dds_::String_/" + STRING_HASH + "/::,7:,:,:,,"
    )


def test_namespaced_transient_local_token_and_parse_round_trip() -> None:
    node = NodeInfo("omnizen_bridge", namespace="/sbu", domain_id=0)
    topic = TopicInfo("/sbu/map", "nav_msgs/msg/OccupancyGrid", "RIHS01_8d34",
                      QoS.of(durability="transient_local", depth=1))
    e = Entity("f571536fc890f28ed779e3c0b903c131", 3, 5, EntityKind.PUBLISHER, node, topic)
    assert e.token == (
        "@ros2_lv/0/f571536fc890f28ed779e3c0b903c131/3/5/MP/%/%sbu/omnizen_bridge/%sbu%map/"
        "nav_msgs::msg::dds_::OccupancyGrid_/RIHS01_8d34/:1:,1:,:,:,,"
    )
    assert Entity.parse(e.token) == e
    n = Entity("f5", 3, 3, EntityKind.NODE, node)
    assert Entity.parse(n.token) == n


def test_parse_rejects_bad_tokens() -> None:
    for bad in ("@ros2_lv/0/z/0/0/NN/%/%", "@other/0/z/0/0/NN/%/%/n", "@ros2_lv/0/z/0/0/XX/%/%/n",
                "@ros2_lv/0/z/0/0/MP/%/%/n", "@ros2_lv/0/z/a/0/NN/%/%/n", "@ros2_lv/0/z/0/0/NN/%//n"):
        with pytest.raises(DecodeError):
            Entity.parse(bad)
    with pytest.raises(ValueError):
        Entity("z", 0, 1, EntityKind.PUBLISHER, NodeInfo("n"))


def test_graph_subscription_key() -> None:
    assert node_liveliness_subscription(0) == "@ros2_lv/0/**"


def test_ids_are_a_context_wide_counter_from_zero() -> None:
    ids = IdAllocator()
    assert [ids(), ids(), ids()] == [0, 1, 2]


# --------------------------------------------------------------------------- GID
def test_gid_is_xxh3_128_low_then_high_little_endian() -> None:
    # XXH3_128bits("") = {low64 0x6001C324468D497F, high64 0x99AA06D3014798D8} (xxHash test vector)
    assert keyexpr_gid("") == bytes.fromhex("7f498d4624c30160d8984701d306aa99")
    node = Entity("aac3178e146ba6f1fc6e6a4085e77f21", 0, 0, EntityKind.NODE, NodeInfo("listener"))
    assert node.gid == keyexpr_gid(node.token)
    assert len(node.gid) == 16
    other = Entity("aac3178e146ba6f1fc6e6a4085e77f21", 0, 0, EntityKind.NODE, NodeInfo("talker"))
    assert other.gid != node.gid


# --------------------------------------------------------------------------- attachments
GID = bytes(range(0x10, 0x20))


def test_attachment_bytes_are_zenoh_ext_serialisation() -> None:
    att = Attachment(1, 1_700_000_000_123_456_789, GID)
    raw = att.encode()
    assert len(raw) == ATTACHMENT_SIZE == 33
    assert raw == (
        bytes.fromhex("0100000000000000") + (1_700_000_000_123_456_789).to_bytes(8, "little")
        + b"\x10" + GID
    )
    reference = zext.z_serialize((zext.Int64(1), zext.Int64(1_700_000_000_123_456_789), GID))
    assert raw == reference.to_bytes()
    assert Attachment.decode(raw) == att


def test_legacy_keyed_attachment() -> None:
    att = Attachment(42, -5, GID)
    reference = zext.z_serialize(
        ("sequence_number", zext.Int64(42), "source_timestamp", zext.Int64(-5), "source_gid", GID)
    )
    assert att.encode(legacy=True) == reference.to_bytes()
    assert Attachment.decode(reference.to_bytes()) == att


def test_attachment_decode_errors() -> None:
    good = Attachment(1, 2, GID).encode()
    for bad in (b"", good[:-1], good[:16] + b"\x0f" + GID, good + b"\x00",
                Attachment(1, 2, GID).encode(legacy=True)[:-3]):
        with pytest.raises(DecodeError):
            Attachment.decode(bad)
    with pytest.raises(ValueError):
        Attachment(1, 2, b"short")


def test_stamper_numbers_from_one() -> None:
    stamp = AttachmentStamper(GID)
    seqs = [Attachment.decode(stamp(t)).sequence_number for t in (10, 20, 30)]
    assert seqs == [1, 2, 3]
    assert Attachment.decode(stamp(99)) == Attachment(4, 99, GID)
