"""The viz node: a Foxglove WebSocket client receives the map and the pose; the MCAP it writes
reads back with the mcap library; it refuses to listen beyond loopback; bad input does not
stop it. Loopback only, on a free port the server picks (port 0)."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import websockets
from mcap.reader import make_reader

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.bus import MemoryNetwork
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node, topic_key
from omnizen.stack.viz.viz_node import VizNode, is_loopback
from tests.stack.viz.protowire import decode_bytes

NS = "viztest"
# foxglove-sdk 0.30's server speaks the Foxglove WebSocket protocol under this subprotocol
# name (the older servers' name, foxglove.websocket.v1, is refused with HTTP 400).
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # binary opcode of a message from the server


@pytest.fixture
def network() -> MemoryNetwork:
    return MemoryNetwork()


@pytest.fixture
def source(network: MemoryNetwork) -> Iterator[Node]:
    node = Node("source", bus=network.bus(), ns=NS)
    yield node
    node.close()


def start_viz(network: MemoryNetwork, **params: Any) -> VizNode:
    viz = VizNode(bus=network.bus(), ns=NS, params=params)
    viz.begin()
    return viz


def a_map() -> msgs.OccupancyGrid:
    data = np.zeros((20, 30), dtype=np.int8)
    data[5, :] = 100
    data[0, 0] = -1
    return msgs.OccupancyGrid(resolution=0.1, origin=[-1.0, -2.0, 0.0], data=data)


async def receive_map_and_pose(port: int, publish_pose: Any, timeout: float = 20.0) -> dict[str, dict[str, Any]]:
    """Connect, wait for /map and /pose to be advertised, subscribe, and return the first
    decoded message of each (calling `publish_pose()` while waiting: poses are not latched)."""
    got: dict[str, dict[str, Any]] = {}
    async with asyncio.timeout(timeout), websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL]) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        channels: dict[str, dict[str, Any]] = {}
        while not {"/map", "/pose"} <= channels.keys():
            frame = await ws.recv()
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    channels.update({c["topic"]: c for c in op["channels"]})
        by_subscription = {1: channels["/map"], 2: channels["/pose"]}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sid, "channelId": c["id"]} for sid, c in by_subscription.items()]}))
        while len(got) < 2:
            publish_pose()
            try:
                frame = await asyncio.wait_for(ws.recv(), 0.1)
            except TimeoutError:
                continue
            if not isinstance(frame, bytes) or frame[0] != MESSAGE_DATA:
                continue  # a text op, or the server's time (opcode 2)
            subscription = int.from_bytes(frame[1:5], "little")
            channel = by_subscription[subscription]
            assert channel["encoding"] == "protobuf"
            payload = frame[13:]  # opcode, subscription id (u32), log time (u64)
            got[channel["topic"]] = decode_bytes(channel["schemaName"], base64.b64decode(channel["schema"]), payload)
    return got


def test_websocket_client_receives_the_map_and_the_pose(network: MemoryNetwork, source: Node):
    viz = start_viz(network, port=0)
    try:
        assert viz.port is not None and viz.port > 0
        source.publisher("map", frame="map").publish(a_map(), stamp=1.0)  # before the viewer connects
        poses = source.publisher("state/pose", frame="odom")
        stamp = [2.0]

        def publish_pose() -> None:
            stamp[0] += 0.05
            poses.publish(msgs.Odometry(pose=[1.5, -0.5, 0.7]), stamp=stamp[0])

        got = asyncio.run(receive_map_and_pose(viz.port, publish_pose))
        grid, pose = got["/map"], got["/pose"]
        assert grid["column_count"] == 30 and grid["frame_id"] == "map"
        assert grid["pose"]["position"] == pytest.approx({"x": -1.0, "y": -2.0})
        cells = np.frombuffer(grid["data"], dtype=np.uint8).reshape(20, 30, 2)
        assert cells[5, :, 0].tolist() == [100] * 30 and cells[0, 0, 0] == 255 and cells[1, 1, 0] == 0
        assert pose["frame_id"] == "odom"
        assert pose["pose"]["position"] == pytest.approx({"x": 1.5, "y": -0.5})
        q = pose["pose"]["orientation"]
        assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(0.7)
        assert viz.stats.published == 0  # an observer: nothing on omnizen topics
    finally:
        viz.close()


def test_mcap_file_holds_the_foxglove_topics_and_schemas(network: MemoryNetwork, source: Node, tmp_path: Path):
    out = tmp_path / "run.mcap"
    viz = start_viz(network, serve=False, mcap_file=str(out))
    assert viz.server is None
    try:
        spec = viz.robot
        source.publisher("map", frame="map").publish(a_map(), stamp=1.0)
        source.publisher("state/pose_map", frame="map").publish(  # first: /tf goes out with the pose
            msgs.PoseEstimate(pose=[1.1, 2.0, 0.3], map_to_odom=[0.1, 0.0, 0.0]), stamp=2.0)
        source.publisher("state/pose", frame="odom").publish(msgs.Odometry(pose=[1.0, 2.0, 0.3]), stamp=2.0)
        source.publisher("sim/truth", frame="map").publish(msgs.Truth(pose=[1.05, 2.0, 0.3]), stamp=2.0)
        source.publisher("sensors/sonar", frame="base_link").publish(msgs.Ranges(
            ranges=[1.0, 2.0, 3.0], valid=[True] * 3, yaw=list(spec.sonar.yaw), max_range=4.0, cone=0.26), stamp=2.0)
        source.publisher("sensors/ir", frame="base_link").publish(msgs.Ranges(
            ranges=[0.5] * 6, valid=[True] * 6, yaw=list(spec.ir.yaw), min_range=0.1, max_range=0.8), stamp=2.0)
        source.publisher("sensors/scan", frame="laser").publish(msgs.LaserScan(
            angle_min=-math.pi, angle_increment=0.1, range_min=0.1, range_max=8.0, ranges=[1.0] * 60), stamp=2.0)
        source.publisher("plan/path", frame="map").publish(msgs.Path(poses=[[0, 0, 0], [1, 1, 0]]), stamp=2.0)
        source.publisher("goal", frame="map").publish(msgs.Goal(x=3.0, y=4.0), stamp=2.0)
        deadline = time.monotonic() + 5.0
        while viz._map_picture is None and time.monotonic() < deadline:  # the sender thread sends the map
            time.sleep(0.01)
    finally:
        viz.close()
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        schema_of = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        assert schema_of == {
            "/map": "foxglove.Grid", "/robot": "foxglove.SceneUpdate", "/sonar": "foxglove.SceneUpdate",
            "/ir": "foxglove.SceneUpdate", "/scan": "foxglove.LaserScan", "/pose": "foxglove.PoseInFrame",
            "/pose_map": "foxglove.PoseInFrame", "/truth": "foxglove.PoseInFrame", "/plan": "foxglove.SceneUpdate",
            "/goal": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransforms",
        }
        decoded = {}
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            decoded.setdefault(channel.topic, (message.log_time, decode_bytes(schema.name, schema.data, message.data)))
    log_time, pose = decoded["/pose"]
    assert log_time == 2_000_000_000  # logged on the data's own clock
    assert pose["pose"]["position"] == pytest.approx({"x": 1.0, "y": 2.0})
    tf = {t["child_frame_id"]: t for t in decoded["/tf"][1]["transforms"]}
    assert tf["odom"]["translation"] == pytest.approx({"x": 0.1})  # map -> odom from state/pose_map
    assert decoded["/map"][1]["column_count"] == 30


def test_without_truth_there_is_no_truth_topic(network: MemoryNetwork, source: Node, tmp_path: Path):
    out = tmp_path / "robot.mcap"
    viz = start_viz(network, serve=False, mcap_file=str(out))
    source.publisher("state/pose", frame="odom").publish(msgs.Odometry(pose=[0.0, 0.0, 0.0]), stamp=1.0)
    viz.close()
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.topic for c in summary.channels.values()}
    assert "/pose" in topics and "/truth" not in topics


def test_bad_input_is_counted_and_the_node_goes_on(network: MemoryNetwork, source: Node, tmp_path: Path):
    out = tmp_path / "bad.mcap"
    viz = start_viz(network, serve=False, mcap_file=str(out))
    raw = network.bus().publisher(topic_key(NS, "state/pose"))
    raw.put(b"\x00not msgpack")
    raw.put(msgs.Twist(vx=1.0).encode())  # a valid message of the wrong type
    source.publisher("state/pose", frame="odom").publish(msgs.Odometry(pose=[1.0, 0.0, 0.0]), stamp=1.0)
    viz.close()
    assert viz.stats.decode_errors == {"state/pose": 2}
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    pose_channel = next(c.id for c in summary.channels.values() if c.topic == "/pose")
    assert summary.statistics.channel_message_counts[pose_channel] == 1


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.20", "::", "robot.example.org"])
def test_a_non_loopback_host_is_refused_without_allow_remote(network: MemoryNetwork, host: str):
    with pytest.raises(ConfigError, match="allow_remote"):
        VizNode(bus=network.bus(), ns=NS, params={"host": host, "port": 0})


def test_loopback_names():
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.0.1.1", "localhost", "::1", "[::1]"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "10.0.0.1", "::", "example.org"))


def test_nothing_to_do_is_a_config_error(network: MemoryNetwork):
    with pytest.raises(ConfigError, match="nothing to do"):
        VizNode(bus=network.bus(), ns=NS, params={"serve": False})


def test_a_taken_port_is_a_config_error(network: MemoryNetwork):
    first = start_viz(network, port=0)
    second = VizNode(name="viz2", bus=network.bus(), ns=NS, params={"port": first.port})
    try:
        with pytest.raises(ConfigError, match="cannot serve"):
            second.begin()  # the server starts with the node, not when it is built
    finally:
        second.close()
        first.close()


def test_building_the_node_opens_no_port_and_writes_no_file(network: MemoryNetwork, tmp_path: Path):
    out = tmp_path / "never.mcap"
    viz = VizNode(bus=network.bus(), ns=NS, params={"port": 0, "mcap_file": str(out)})  # as `node params` does
    try:
        assert viz.server is None and viz.port is None and not out.exists()
    finally:
        viz.close()


def test_in_lockstep_it_takes_no_part_in_the_rounds(network: MemoryNetwork):
    viz = VizNode(bus=network.bus(), ns=NS, params={"port": 0}, use_sim_time=True, lockstep=True)
    try:
        assert viz.lockstep is not None and viz.lockstep.subs == []  # every subscription outside the rounds
        assert viz._timers == []  # and no node timer a round would have to fire
    finally:
        viz.close()
