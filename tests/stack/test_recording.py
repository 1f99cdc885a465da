"""Bags: what goes in comes out byte for byte, with its schema, times and topics; split,
cut-short and hostile input; the recorder and player nodes on the in-memory bus."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from omnizen.stack.evaluation.replay import compare
from omnizen.stack.recording.bag import BagMessage, BagReader, BagWriter, message_schema
from omnizen.stack.recording.player_node import PlayerNode, by_stamp
from omnizen.stack.recording.recorder_node import RecorderNode, recorder_config
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import group_from_dict, load_group
from omnizen.stack.runtime.testing import Probe

REPO = Path(__file__).resolve().parents[2]


def stamped(msg: msgs.Message, stamp: float, seq: int, frame: str = "") -> msgs.Message:
    msg.header.stamp, msg.header.seq, msg.header.frame = stamp, seq, frame
    return msg


def ring(*ranges: float) -> msgs.Ranges:
    n = len(ranges)
    return msgs.Ranges(ranges=np.array(ranges), valid=np.array([r < 3.0 for r in ranges]),
                       yaw=np.linspace(0.0, 2.0, n), min_range=0.02, max_range=3.0)


def some_messages() -> list[tuple[str, msgs.Message]]:
    grid = msgs.OccupancyGrid(resolution=0.05, origin=np.array([-1.0, -2.0, 0.0]),
                              data=np.arange(12, dtype=np.int8).reshape(3, 4))
    return [
        ("cmd/twist", stamped(msgs.Twist(vx=0.2, vy=-0.1, wz=0.5), 0.01, 1, "base_link")),
        ("sensors/sonar", stamped(ring(0.5, 3.0, 1.2), 0.02, 1)),
        ("state/pose", stamped(msgs.Odometry(pose=np.array([1.0, 2.0, 0.3])), 0.03, 1, "odom")),
        ("map", stamped(grid, 0.04, 1, "map")),
        ("cmd/twist", stamped(msgs.Twist(vx=0.3), 0.05, 2, "base_link")),
    ]


def test_a_bag_gives_back_every_payload_with_its_topic_times_and_schema(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    written = some_messages()
    with BagWriter(path, metadata={"omnizen": {"namespace": "sbu"}}) as bag:
        for k, (topic, msg) in enumerate(written):
            assert bag.write(topic, msg.encode(), 1000.0 + k)
    reader = BagReader(path)
    got = list(reader.messages())
    assert [(m.topic, m.data) for m in got] == [(t, m.encode()) for t, m in written]
    assert [m.log_time for m in got] == pytest.approx([1000.0 + k for k in range(len(written))])
    assert [m.publish_time for m in got] == pytest.approx([m.header.stamp for _, m in written])
    assert [m.sequence for m in got] == [m.header.seq for _, m in written]
    assert np.array_equal(got[3].decode().data, written[3][1].data)  # type: ignore[attr-defined]
    assert [m.topic for m in reader.messages(["cmd/*"])] == ["cmd/twist", "cmd/twist"]
    assert [m.topic for m in reader.messages(start=1003.0)] == ["map", "cmd/twist"]
    assert reader.metadata()["omnizen"] == {"namespace": "sbu"}
    with open(path, "rb") as stream:  # a reader that knows nothing of omnizen sees the schemas
        summary = make_reader(stream).get_summary()
    assert summary is not None
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {"omnizen.Twist", "omnizen.Ranges", "omnizen.Odometry", "omnizen.OccupancyGrid"}
    twist = json.loads(schemas["omnizen.Twist"].data)
    assert schemas["omnizen.Twist"].encoding == "jsonschema"
    assert {"vx", "vy", "wz", "header"} <= set(twist["properties"])
    assert {c.message_encoding for c in summary.channels.values()} == {"msgpack"}


def test_bag_info_counts_topics_types_and_rates(tmp_path: Path) -> None:
    path = tmp_path / "rates.mcap"
    with BagWriter(path) as bag:
        for k in range(101):  # 10 Hz of wall time, 50 Hz of stamps
            bag.write("sensors/encoders", stamped(msgs.Encoders(), 0.02 * k, k + 1).encode(), 10.0 + 0.1 * k)
        bag.write("clock", stamped(msgs.Clock(time=2.0), 2.0, 1).encode(), 20.0)
    s = BagReader(path).summary()
    enc = s.topics["sensors/encoders"]
    assert (enc.type, enc.count) == ("Encoders", 101)
    assert enc.rate == pytest.approx(10.0)
    assert enc.stamp_rate == pytest.approx(50.0)
    assert (s.count, s.start, s.end, s.duration) == (102, pytest.approx(10.0), pytest.approx(20.0), pytest.approx(10.0))
    text = s.format()
    assert "sensors/encoders" in text and "sim time" in text


def test_a_split_bag_reads_as_one(tmp_path: Path) -> None:
    path = tmp_path / "long.mcap"
    with BagWriter(path, split_seconds=1.0) as bag:
        for k in range(30):
            bag.write("cmd/twist", stamped(msgs.Twist(vx=0.01 * k), 0.1 * k, k + 1).encode(), 0.1 * k)
    assert [f.name for f in bag.files] == ["long_0.mcap", "long_1.mcap", "long_2.mcap"]
    reader = BagReader(path)  # the name given to the writer finds its parts
    assert [m.sequence for m in reader.messages()] == list(range(1, 31))
    assert reader.summary().count == 30
    with BagWriter(tmp_path / "big.mcap", split_bytes=1000) as bag:
        for k in range(100):
            bag.write("cmd/twist", stamped(msgs.Twist(), 0.1 * k, k + 1).encode(), 0.1 * k)
    assert len(bag.files) > 2
    assert BagReader(tmp_path / "big.mcap").summary().count == 100


def test_a_bag_cut_short_is_read_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    path = tmp_path / "crash.mcap"
    bag = BagWriter(path, chunk_size=2000)
    for k in range(500):
        bag.write("cmd/twist", stamped(msgs.Twist(vx=0.001 * k), 0.01 * k, k + 1).encode(), 0.01 * k)
    bag._stream.flush()  # the recorder killed here: no summary, a partial chunk
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes())
    bag.close()
    reader = BagReader(cut)
    seqs = [m.sequence for m in reader.messages()]
    assert 400 < len(seqs) < 500 and seqs == list(range(1, len(seqs) + 1))
    summary = reader.summary()
    assert summary.count == len(seqs) and summary.cut_short


def test_bad_input_gets_a_clear_error_or_is_counted(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / "x.mcap")
    assert not bag.write("cmd/twist", b"\x93garbage", 1.0)
    assert not bag.write("cmd/twist", msgs.Twist().encode()[:-3], 1.0)
    bag.close()
    assert bag.rejected == 2 and bag.counts == {}
    with pytest.raises(ConfigError, match="exists"):
        BagWriter(tmp_path / "x.mcap")
    with pytest.raises(ConfigError, match=r"\.mcap"):
        BagWriter(tmp_path / "x.bag")
    (tmp_path / "not.mcap").write_bytes(b"hello, this is not an MCAP file")
    with pytest.raises(ConfigError, match="not an MCAP file"):
        BagReader(tmp_path / "not.mcap")
    with pytest.raises(ConfigError, match="no bag"):
        BagReader(tmp_path / "missing.mcap")


def test_every_message_type_has_a_schema_naming_its_fields() -> None:
    for cls in msgs.MESSAGE_TYPES.values():
        doc = json.loads(message_schema(cls))
        assert doc["title"] == f"omnizen.{cls.TYPE}"
        assert doc["properties"]["v"] == {"const": cls.VERSION}


def test_stamp_order_sorts_within_the_reorder_window() -> None:
    def m(stamp: float, log: float) -> BagMessage:
        return BagMessage("t", log, stamp, 0, b"")

    arrived = [m(0.10, 1.0), m(0.05, 1.01), m(0.20, 1.02), m(0.15, 1.03), m(5.0, 1.04), m(4.5, 1.05)]
    assert [x.publish_time for x in by_stamp(iter(arrived), window=1.0)] == [0.05, 0.10, 0.15, 0.20, 4.5, 5.0]


# ---------------------------------------------------------------------------- the nodes
def test_the_recorder_keeps_each_message_once_and_what_is_excluded_out(tmp_path: Path) -> None:
    path = tmp_path / "rec.mcap"
    with Probe(ns="rc") as probe:
        rec = probe.start(RecorderNode, params={"file": str(path), "topics": ["**", "sensors/*"],
                                                "exclude": ["sim/**"]})
        for k in range(20):
            probe.tick(0.01 * k)
            probe.publish("sensors/sonar", ring(0.3, 0.4, 0.5))
            probe.publish("sim/truth", msgs.Truth())
        probe.network.put("rc/cmd/twist", b"not msgpack", None)
        rec.finish()
        counts = rec.counts()
    assert counts == {"clock": 20, "sensors/sonar": 20}
    assert rec.writer.rejected_by_topic == {"cmd/twist": 1} and rec.writer.rejected == 1
    summary = BagReader(path).summary()
    assert {t: s.count for t, s in summary.topics.items()} == {"clock": 20, "sensors/sonar": 20}


def test_the_player_keeps_the_recorded_timing_at_its_rate(tmp_path: Path) -> None:
    path = tmp_path / "play.mcap"
    with BagWriter(path) as bag:
        for k in range(11):  # 1 s of log time
            bag.write("cmd/twist", stamped(msgs.Twist(vx=0.01 * k), 5.0 + 0.1 * k, k + 1).encode(), 100.0 + 0.1 * k)
    with Probe(ns="pl") as probe:
        got = probe.record("cmd/twist")
        player = probe.start(PlayerNode, params={"file": str(path), "rate": 4.0}, use_sim_time=False)
        t0 = time.monotonic()
        assert player.play_once() == 11
        elapsed = time.monotonic() - t0
    assert 0.2 <= elapsed < 1.0  # 1 s of bag at 4x
    assert [m.vx for m in got] == pytest.approx([0.01 * k for k in range(11)])
    assert [m.header.stamp for m in got] == pytest.approx([5.0 + 0.1 * k for k in range(11)])


def test_the_player_drives_sim_time_from_the_stamps_with_clock(tmp_path: Path) -> None:
    path = tmp_path / "clock.mcap"
    with BagWriter(path) as bag:
        for k in range(21):
            bag.write("clock", stamped(msgs.Clock(time=99.0), 99.0, k + 1).encode(), 0.05 * k)  # left out
            bag.write("cmd/twist", stamped(msgs.Twist(), 2.0 + 0.05 * k, k + 1).encode(), 0.05 * k)
    with Probe(ns="pc") as probe:
        ticks = probe.record("clock")
        seen: list[tuple[float, float]] = []  # (clock when a twist arrived, its stamp)
        probe.node.subscribe("cmd/twist", lambda m: seen.append((ticks[-1].time if ticks else -1.0, m.header.stamp)))
        player = probe.start(PlayerNode, params={"file": str(path), "rate": 10.0, "clock": True}, use_sim_time=False)
        player.play_once()
    times = [t.time for t in ticks]
    assert 99.0 not in times  # the recorded clock is replaced
    assert times == sorted(times) and times[0] == pytest.approx(2.0) and times[-1] == pytest.approx(3.0)
    assert all(clock >= stamp - 1e-9 for clock, stamp in seen)  # time never lags the data


def test_the_launch_recorder_keeps_the_group_for_replay() -> None:
    group = load_group(REPO / "configs" / "bug2.toml")
    cfg = recorder_config(group, "run.mcap")
    assert cfg.restart == "never" and cfg.params["file"] == "run.mcap"
    back = group_from_dict(json.loads(cfg.params["group"]), "<bag>")
    assert back.to_dict() == group.to_dict()
    assert back.nodes["fusion"].cls == group.nodes["fusion"].cls
    with pytest.raises(ConfigError, match="group document"):
        group_from_dict({"nodes": {}}, "<bag>")


def test_comparing_poses_finds_the_largest_difference() -> None:
    rec = [stamped(msgs.Odometry(pose=np.array([0.01 * k, 0.0, 0.0])), 0.1 * k, k + 1) for k in range(5)]
    rep = [stamped(msgs.Odometry(pose=np.array([0.01 * k, 0.002 * (k == 3), 0.0])), 0.1 * k, k + 10)
           for k in range(5)]
    c = compare("state/pose", rec, rep)
    assert (c.recorded, c.replayed, c.matched, c.identical) == (5, 5, 5, 4)  # seq aside, 4 are equal
    assert c.max_position_error_m == pytest.approx(0.002)
