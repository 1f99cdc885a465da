"""`omnizen bag export --to ros2`: an omnizen bag made here becomes a ROS 2 bag that third-party
readers (mcap-ros2-support, rosbags) decode into the values that were recorded."""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader

from omnizen.bridge.bag_export import ExportReport, export_ros2
from omnizen.stack.cli import bag_export_cli
from omnizen.stack.core.robot import load_robot
from omnizen.stack.recording.bag import BagWriter
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError

SPEC = load_robot()
T0 = 100.0  # s, sim time of the first message
MAP_TO_ODOM = (0.5, -0.25, 0.3)


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """Pose b (in frame B) expressed in frame A, with a = B's pose in A."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2]))


def stamped(msg: msgs.Message, t: float, frame: str = "") -> msgs.Message:
    msg.header.stamp = t
    if frame:
        msg.header.frame = frame
    return msg


def odom_pose(k: int) -> tuple[float, float, float]:
    return (0.1 * k, 0.05 * k, wrap(0.2 * k - 0.5))


def sonar(k: int) -> msgs.Ranges:
    n = SPEC.sonar.count
    t = T0 + 0.1 * k
    return msgs.Ranges(ranges=[0.3 + 0.1 * i + 0.01 * k for i in range(n)],
                       valid=[i != n - 1 for i in range(n)], yaw=[2 * math.pi * i / n for i in range(n)],
                       beam_stamps=[t - 0.02 * (n - 1 - i) for i in range(n)],
                       min_range=0.02, max_range=4.0, cone=0.5)


def ir(k: int) -> msgs.Ranges:
    n = SPEC.ir.count
    return msgs.Ranges(ranges=[0.1 + 0.02 * i for i in range(n)], valid=[True] * n, yaw=[0.5 * i for i in range(n)],
                       min_range=0.04, max_range=0.3)


def grid() -> msgs.OccupancyGrid:
    data = np.full((4, 6), -1, dtype=np.int8)
    data[1, 2], data[3, 5], data[0, 0] = 100, 0, 37
    return msgs.OccupancyGrid(resolution=0.05, origin=[-1.0, -2.0, 0.1], data=data)


def scan(k: int) -> msgs.LaserScan:
    ranges = np.linspace(0.2, 3.0, 8, dtype=np.float32) + np.float32(0.01 * k)
    ranges[3] = np.inf
    return msgs.LaserScan(angle_min=-math.pi, angle_increment=math.pi / 4, range_min=0.1, range_max=8.0,
                          ranges=ranges)


def make_bag(path: Path, steps: int = 5, extra: list[tuple[str, bytes]] | None = None) -> Path:
    """A short run: every topic the exporter reads, at 10 Hz from T0 (sim time)."""
    with BagWriter(path, metadata={"omnizen": {"namespace": "sbu", "time_base": "sim"}}) as w:
        def put(topic: str, msg: msgs.Message, t: float, frame: str = "") -> None:
            w.write(topic, stamped(msg, t, frame).encode(), 1.7e9 + t)  # log time: wall clock

        put("map", grid(), T0, "map")
        for k in range(steps):
            t = T0 + 0.1 * k
            put("clock", msgs.Clock(time=t), t)
            put("state/pose", msgs.Odometry(pose=odom_pose(k), twist=[0.2, 0.1, 0.3],
                                            pose_covariance=np.diag([0.01, 0.02, 0.03])), t, "odom")
            put("state/pose_map", msgs.PoseEstimate(pose=compose(MAP_TO_ODOM, odom_pose(k)),
                                                    covariance=np.eye(3) * 0.04, map_to_odom=MAP_TO_ODOM), t, "map")
            put("sensors/encoders", msgs.Encoders(angles=[0.1 * k, 0.2 * k, 0.3 * k], speeds=[1.0, 2.0, 3.0]), t)
            put("sensors/sonar", sonar(k), t)
            put("sensors/ir", ir(k), t)
            put("sensors/scan", scan(k), t)
            put("cmd/twist", msgs.Twist(vx=0.1 * k, vy=-0.05, wz=0.25), t, "base_link")
            put("sensors/compass", msgs.Compass(yaw=0.1, variance=0.01), t)  # no route: not exported
        put("plan/path", msgs.Path(poses=[[0.0, 0.0, 0.0], [1.0, 0.5, 0.2], [2.0, 1.0, 0.4]], goal_id=3), T0, "map")
        for topic, payload in extra or []:
            w.write(topic, payload, 1.7e9 + T0 + 1.0)
    return path


def read_back(out: Path) -> dict[str, list[tuple[str, int, int, Any]]]:
    """topic -> [(schema name, log time ns, publish time ns, decoded ROS message)] read with
    mcap-ros2-support, in log-time order."""
    (mcap_file,) = out.glob("*.mcap")
    got: dict[str, list[tuple[str, int, int, Any]]] = defaultdict(list)
    with open(mcap_file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, ros in reader.iter_decoded_messages(log_time_order=True):
            assert channel.message_encoding == "cdr" and schema is not None and schema.encoding == "ros2msg"
            got[channel.topic].append((schema.name, message.log_time, message.publish_time, ros))
    return got


def ns(t: float) -> int:
    return round(t * 1e9)


def stamp_s(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def yaw_of(q: Any) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, ExportReport, dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("export")
    bag = make_bag(tmp / "run.mcap")
    lines: list[str] = []
    report = export_ros2(bag, tmp / "ros2", progress=lines.append)
    assert lines and "done" in lines[-1]
    return tmp / "ros2", report, read_back(tmp / "ros2")


def test_layout_and_metadata(exported: tuple[Path, ExportReport, dict[str, Any]]) -> None:
    out, report, got = exported
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "ros2_0.mcap"]
    info = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["ros2_0.mcap"]
    assert info["message_count"] == report.messages == sum(len(v) for v in got.values())
    assert info["starting_time"]["nanoseconds_since_epoch"] == ns(T0)
    assert info["custom_data"]["omnizen_time_base"] == "sim"
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
           for t in info["topics_with_message_count"]}
    assert qos["/tf_static"]["durability"] == "transient_local" and qos["/map"]["durability"] == "transient_local"
    assert qos["/scan"]["reliability"] == "best_effort" and qos["/odom"]["depth"] == 10
    assert report.unrouted == {"sensors/compass": 5} and not report.failed
    assert (report.start, report.end) == pytest.approx((T0, T0 + 0.4))  # log times: the omnizen stamps


def test_rosbags_reader_opens_it_and_counts_match(exported: tuple[Path, ExportReport, dict[str, Any]]) -> None:
    out, report, got = exported
    with Reader(out) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        assert counts == {t: len(v) for t, v in got.items()} == report.written
        assert r.message_count == report.messages
        types = {c.topic: c.msgtype for c in r.connections}
    steps, n_sonar, n_ir = 5, SPEC.sonar.count, SPEC.ir.count
    assert types["/odom"] == "nav_msgs/msg/Odometry" and types["/cmd_vel"] == "geometry_msgs/msg/Twist"
    assert counts["/odom"] == counts["/scan"] == counts["/cmd_vel"] == counts["/clock"] == steps
    assert counts["/tf"] == 3 * steps  # odom->base_link, map->odom, wheels per step
    assert counts["/tf_static"] == counts["/robot_description"] == counts["/map"] == counts["/plan"] == 1
    assert all(counts[f"/sonar_{i + 1}"] == steps for i in range(n_sonar))
    assert all(counts[f"/ir_{i + 1}"] == steps for i in range(n_ir))


def test_odometry_pose_and_stamps(exported: tuple[Path, ExportReport, dict[str, Any]]) -> None:
    got = exported[2]
    odom = got["/odom"]
    assert len(odom) == 5
    for k, (schema, log_ns, pub_ns, m) in enumerate(odom):
        x, y, yaw = odom_pose(k)
        assert schema == "nav_msgs/msg/Odometry"
        assert stamp_s(m.header.stamp) == pytest.approx(T0 + 0.1 * k, abs=1e-9)
        assert log_ns == pub_ns == ns(T0 + 0.1 * k)
        assert (m.header.frame_id, m.child_frame_id) == ("odom", "base_link")
        p = m.pose.pose
        assert (p.position.x, p.position.y) == pytest.approx((x, y), abs=1e-12)
        assert wrap(yaw_of(p.orientation) - yaw) == pytest.approx(0.0, abs=1e-12)
        assert (m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.angular.z) == (0.2, 0.1, 0.3)
        assert np.reshape(m.pose.covariance, (6, 6))[5, 5] == pytest.approx(0.03)


def test_tf_tree_composes_to_the_map_pose(exported: tuple[Path, ExportReport, dict[str, Any]]) -> None:
    got = exported[2]
    frames: dict[tuple[float, str, str], tuple[float, float, float]] = {}
    for _, _, _, m in got["/tf"]:
        for tf in m.transforms:
            tr, q = tf.transform.translation, tf.transform.rotation
            frames[(round(stamp_s(tf.header.stamp), 6), tf.header.frame_id, tf.child_frame_id)] = (
                tr.x, tr.y, yaw_of(q))
    for k in range(5):
        t = round(T0 + 0.1 * k, 6)
        pose = compose(frames[(t, "map", "odom")], frames[(t, "odom", "base_link")])
        want = compose(MAP_TO_ODOM, odom_pose(k))
        assert pose[:2] == pytest.approx(want[:2], abs=1e-9)
        assert wrap(pose[2] - want[2]) == pytest.approx(0.0, abs=1e-9)
        assert all((t, "base_link", f"wheel_{i + 1}_link") in frames for i in range(3))
    ((_, log_ns, _, static),) = got["/tf_static"]
    assert log_ns == ns(T0)  # the first thing in the bag
    assert {tf.child_frame_id for tf in static.transforms} >= {"laser", "sonar_1", "ir_1"}
    ((_, _, _, pose),) = got["/pose"][:1]
    assert (pose.pose.pose.position.x, pose.pose.pose.position.y) == pytest.approx(
        compose(MAP_TO_ODOM, odom_pose(0))[:2])
    assert "<robot" in got["/robot_description"][0][3].data


def test_scan_ranges_and_sonar_and_ir_ranges(exported: tuple[Path, ExportReport, dict[str, Any]]) -> None:
    got = exported[2]
    for k, (schema, log_ns, _, m) in enumerate(got["/scan"]):
        want = scan(k)
        assert schema == "sensor_msgs/msg/LaserScan"
        np.testing.assert_array_equal(np.asarray(m.ranges, dtype=np.float32), want.ranges)
        assert (m.angle_min, m.angle_increment) == pytest.approx((-math.pi, math.pi / 4))
        assert m.header.frame_id == "laser" and log_ns == ns(T0 + 0.1 * k)
    for i in range(SPEC.sonar.count):
        readings = got[f"/sonar_{i + 1}"]
        assert len(readings) == 5
        for k, (schema, log_ns, _, m) in enumerate(readings):
            want = sonar(k)
            assert schema == "sensor_msgs/msg/Range" and m.header.frame_id == f"sonar_{i + 1}"
            assert m.radiation_type == 0  # ULTRASOUND
            assert m.range == (pytest.approx(want.ranges[i]) if want.valid[i] else math.inf)
            assert stamp_s(m.header.stamp) == pytest.approx(want.beam_stamps[i], abs=1e-9)
            assert log_ns == ns(T0 + 0.1 * k)  # logged when the ring's message was published
            assert (m.min_range, m.max_range, m.field_of_view) == pytest.approx((0.02, 4.0, 0.5))
    for i in range(SPEC.ir.count):
        (_, _, _, m) = got[f"/ir_{i + 1}"][0]
        assert m.radiation_type == 1 and m.range == pytest.approx(ir(0).ranges[i])
        assert m.field_of_view == pytest.approx(0.05)  # the config's option for single-ray sensors


def test_twist_grid_path_clock_joints(exported: tuple[Path, ExportReport, dict[str, Any]]) -> None:
    got = exported[2]
    for k, (schema, log_ns, _, m) in enumerate(got["/cmd_vel"]):
        assert schema == "geometry_msgs/msg/Twist" and log_ns == ns(T0 + 0.1 * k)
        assert (m.linear.x, m.linear.y, m.angular.z) == pytest.approx((0.1 * k, -0.05, 0.25))
    ((schema, _, _, g),) = got["/map"]
    want = grid()
    assert schema == "nav_msgs/msg/OccupancyGrid" and g.header.frame_id == "map"
    assert (g.info.width, g.info.height) == (6, 4)
    assert g.info.resolution == pytest.approx(0.05)
    o = g.info.origin
    assert (o.position.x, o.position.y, yaw_of(o.orientation)) == pytest.approx((-1.0, -2.0, 0.1))
    np.testing.assert_array_equal(np.asarray(g.data, dtype=np.int8).reshape(4, 6), want.data)
    ((_, _, _, path),) = got["/plan"]
    assert [(p.pose.position.x, p.pose.position.y) for p in path.poses] == [(0.0, 0.0), (1.0, 0.5), (2.0, 1.0)]
    assert [stamp_s(m.clock) for _, _, _, m in got["/clock"]] == pytest.approx([T0 + 0.1 * k for k in range(5)])
    (_, _, _, js) = got["/joint_states"][2]
    assert list(js.position) == pytest.approx([0.2, 0.4, 0.6]) and len(js.name) == 3


def test_topic_selection(tmp_path: Path) -> None:
    bag = make_bag(tmp_path / "run.mcap", steps=2)
    report = export_ros2(bag, tmp_path / "out", topics=["sensors/**"])
    topics = set(read_back(tmp_path / "out"))
    assert "/scan" in topics and "/sonar_1" in topics and "/joint_states" in topics
    assert not topics & {"/odom", "/cmd_vel", "/map", "/clock"}
    assert "/tf_static" in topics  # the robot's own frames always go in
    assert report.read == 2 * 5  # encoders, sonar, ir, scan, compass


def test_a_file_that_is_not_mcap_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a bag at all\n")
    with pytest.raises(ConfigError, match="not an MCAP file"):
        export_ros2(bad, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="no bag"):
        export_ros2(tmp_path / "missing.mcap", tmp_path / "out")


def test_messages_that_do_not_convert_are_counted_not_fatal(tmp_path: Path) -> None:
    wrong_type = stamped(msgs.Twist(vx=1.0), T0 + 1.0).encode()  # a Twist on the scan topic
    broken = msgpack.packb({"type": "Odometry", "v": 1, "header": {"stamp": T0 + 1.0, "seq": 9, "frame": ""},
                            "pose": "not an array"})
    bag = make_bag(tmp_path / "run.mcap", steps=3,
                   extra=[("sensors/scan", wrong_type), ("state/pose", broken), ("state/pose", broken)])
    report = export_ros2(bag, tmp_path / "out")
    assert report.failed == {"sensors/scan": 1, "state/pose": 2}
    assert "expected LaserScan, got Twist" in report.errors["sensors/scan"]
    assert "cannot decode" in report.errors["state/pose"]
    assert report.written["/odom"] == 3 and report.written["/scan"] == 3  # the rest went through
    assert "FAILED" in report.format()


def test_out_dir_is_not_overwritten_without_force(tmp_path: Path) -> None:
    bag = make_bag(tmp_path / "run.mcap", steps=1)
    out = tmp_path / "out"
    out.mkdir()  # empty: fine
    export_ros2(bag, out)
    with pytest.raises(ConfigError, match="not empty"):
        export_ros2(bag, out)
    assert export_ros2(bag, out, overwrite=True).messages > 0
    (out / "my_notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="more than a ROS 2 bag"):
        export_ros2(bag, out, overwrite=True)
    assert (out / "my_notes.txt").exists()


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = make_bag(tmp_path / "run.mcap", steps=2)
    parser = argparse.ArgumentParser(prog="omnizen bag")
    bag_export_cli.add_export_parser(parser.add_subparsers(dest="verb"))

    def run(*argv: str) -> int:
        args = parser.parse_args(list(argv))
        return int(args.func(args))

    out = str(tmp_path / "ros2")
    assert run("export", str(bag), "--to", "ros2", "-o", out, "--topics", "cmd/twist") == 0
    assert set(read_back(Path(out))) == {"/cmd_vel", "/tf_static", "/robot_description"}
    assert "/cmd_vel" in capsys.readouterr().out
    assert run("export", str(bag), "-o", out) == 2  # exists: refused
    assert "--force" in capsys.readouterr().err
    assert run("export", str(bag), "-o", out, "--force") == 0
    assert "/odom" in read_back(Path(out))
    with pytest.raises(SystemExit):
        run("export", str(bag), "--to", "ros1", "-o", out)
    (tmp_path / "bad.mcap").write_text("x")
    assert run("export", str(tmp_path / "bad.mcap"), "-o", str(tmp_path / "o2")) == 2


def test_redundant_sources_pick_as_the_bridge_does(tmp_path: Path) -> None:
    """/odom from state/pose while it runs; odom/wheel only once state/pose has been silent for
    [ros] source_timeout (1 s) of the bag's own clock."""
    with BagWriter(tmp_path / "run.mcap") as w:
        for k in range(40):  # 10 Hz for 4 s; the fused pose stops after 1 s
            t = T0 + 0.1 * k
            for topic, x in (("state/pose", 1.0), ("odom/wheel", 2.0)):
                if topic == "state/pose" and k >= 10:
                    continue
                w.write(topic, stamped(msgs.Odometry(pose=[x, 0.0, 0.0]), t, "odom").encode(), 1.7e9 + t)
    report = export_ros2(tmp_path / "run.mcap", tmp_path / "out")
    xs = [(round(stamp_s(m.header.stamp) - T0, 3), m.pose.pose.position.x)
          for _, _, _, m in read_back(tmp_path / "out")["/odom"]]
    assert [x for t, x in xs if t < 0.95] == [1.0] * 10  # the fused pose only
    assert [t for t, x in xs if x == 2.0][0] == pytest.approx(1.9)  # wheel odometry after 1 s of silence
    assert report.written["/odom"] == 10 + len([t for t, x in xs if x == 2.0]) == len(xs)


def test_omnizen_bag_export_is_wired(tmp_path: Path) -> None:
    from omnizen.stack.cli.bag_cli import main_bag

    bag = make_bag(tmp_path / "run.mcap", steps=2)
    assert main_bag(["export", str(bag), "--to", "ros2", "-o", str(tmp_path / "ros2"), "--quiet"]) == 0
    with Reader(tmp_path / "ros2") as r:
        assert {c.topic for c in r.connections} >= {"/odom", "/scan", "/cmd_vel", "/map", "/sonar_1"}
