"""The viz node: the robot's topics live in Foxglove, and optionally as a Foxglove MCAP file.

It serves foxglove-sdk's WebSocket server (default ws://127.0.0.1:8765; `port = 0` takes any
free port and the node logs the one it got) and shows, in Foxglove's own schemas
(omnizen.stack.viz.scene does the conversions):

==============  ======================  =====================================================
Foxglove topic  schema                  from
==============  ======================  =====================================================
/map            foxglove.Grid           map (at most `map_rate` Hz; sent again to a new viewer)
/robot          foxglove.SceneUpdate    robot.toml: footprint, heading arrow, wheels (base_link)
/sonar          foxglove.SceneUpdate    sensors/sonar: cones with their ranges as text
/ir             foxglove.SceneUpdate    sensors/ir: rays with their ranges as text
/scan           foxglove.LaserScan      sensors/scan (frame laser)
/pose           foxglove.PoseInFrame    state/pose (the fused pose, frame odom)
/pose_map       foxglove.PoseInFrame    state/pose_map (localizer or SLAM, frame map)
/truth          foxglove.PoseInFrame    sim/truth, only once the simulator publishes it
/plan           foxglove.SceneUpdate    plan/path as a line strip
/goal           foxglove.SceneUpdate    goal as a marker
/tf             foxglove.FrameTransforms map → odom (state/pose_map's map_to_odom, else
                                        identity), odom → base_link (state/pose), base_link → laser
==============  ======================  =====================================================

It is an observer: it publishes nothing on omnizen topics, takes its messages outside the
lockstep rounds (`in_lockstep=False`: a lockstep group never waits for it) and has no node
timers. Heavy or fast topics are throttled in wall time (`map_rate`, `pose_rate`,
`sensor_rate`), so a run at `--speed max` costs the view a bounded amount of work; the map
and the robot are converted and sent by the node's own sender thread, not in the callbacks.
A message that fails to convert is logged (rate-limited) and dropped.

The server listens on loopback only unless `allow_remote = true` (a non-loopback `host`
without it is a ConfigError): it has no authentication. With `mcap_file` the same messages
go to that MCAP file too (foxglove-sdk's writer), with or without the server (`serve`).
"""

from __future__ import annotations

import contextlib
import ipaddress
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import foxglove
from foxglove.channels import (
    FrameTransformsChannel,
    GridChannel,
    LaserScanChannel,
    PoseInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.websocket import Capability, ChannelView, Client, ServerListener

from omnizen.stack.core.robot import declare_robot
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.log import RateLimited
from omnizen.stack.runtime.node import Node
from omnizen.stack.viz import DEFAULT_HOST, DEFAULT_PORT, VIZ_NODE_NAME, scene

ROBOT_PERIOD = 1.0  # wall s between re-sends of the robot's (static) picture
MAP_RESEND_PERIOD = 5.0  # wall s: the last map is sent again this often, for new viewers' panels


def is_loopback(host: str) -> bool:
    """Whether `host` names this machine only ("localhost", 127.0.0.0/8, ::1)."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class RateGate:
    """At most `rate` events per wall second (rate <= 0: no limit)."""

    def __init__(self, rate: float) -> None:
        self.period = 1.0 / rate if rate > 0 else 0.0
        self.last = -math.inf

    def wait_left(self, now: float) -> float:
        """Wall seconds until the gate opens (0: open now)."""
        return max(0.0, self.last + self.period - now)

    def take(self, now: float | None = None) -> bool:
        """Open: note the event and say True; closed: False."""
        now = time.monotonic() if now is None else now
        if now - self.last >= self.period:
            self.last = now
            return True
        return False


class _Resender(ServerListener):
    """Sends the latched pictures (map, robot) again when a viewer subscribes to them."""

    def __init__(self, on_subscribe: Callable[[str], None]) -> None:
        self._on_subscribe = on_subscribe

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self._on_subscribe(channel.topic)


class VizNode(Node):
    """Foxglove live view and Foxglove-schema MCAP of a run (see the module docstring)."""

    def __init__(self, name: str = VIZ_NODE_NAME, **kw: Any) -> None:
        super().__init__(name, **kw)
        self.robot = declare_robot(self)
        self.host: str = self.declare_param("host", DEFAULT_HOST, "WebSocket server address (loopback unless allow_remote)")
        port = self.declare_param("port", DEFAULT_PORT, "WebSocket server port; 0: any free port (logged)")
        allow_remote = self.declare_param("allow_remote", False, "let the server listen on a non-loopback host")
        self.serve = self.declare_param("serve", True, "run the WebSocket server")
        mcap_file: str = self.declare_param("mcap_file", "", "write the Foxglove-schema MCAP of the run here ('' = none)")
        map_rate = self.declare_param("map_rate", 1.0, "Hz, at most this many maps a wall second")
        pose_rate = self.declare_param("pose_rate", 30.0, "Hz, at most this many poses and /tf a wall second, per topic")
        sensor_rate = self.declare_param("sensor_rate", 20.0, "Hz, at most this many sonar, IR or scan messages a wall second, per topic")
        if not 0 <= port <= 65535:
            raise ConfigError(f"viz: port = {port}: expected 0..65535")
        if not is_loopback(self.host) and not allow_remote:
            raise ConfigError(f"viz: host = {self.host!r} is not a loopback address: the Foxglove server has no "
                              "authentication, so it listens on this machine only unless allow_remote = true "
                              "(or reach it through an SSH tunnel: docs/viewer.md)")
        if not self.serve and not mcap_file:
            raise ConfigError("viz: serve = false and no mcap_file: the node would have nothing to do")
        self._lock = threading.Lock()  # the sender thread and the server's listener share state below
        self._convert_log = RateLimited(2.0)
        self.context = foxglove.Context()
        self.channels: dict[str, Any] = {
            "map": GridChannel("/map", context=self.context),
            "robot": SceneUpdateChannel("/robot", context=self.context),
            "sonar": SceneUpdateChannel("/sonar", context=self.context),
            "ir": SceneUpdateChannel("/ir", context=self.context),
            "scan": LaserScanChannel("/scan", context=self.context),
            "pose": PoseInFrameChannel("/pose", context=self.context),
            "pose_map": PoseInFrameChannel("/pose_map", context=self.context),
            "plan": SceneUpdateChannel("/plan", context=self.context),
            "goal": SceneUpdateChannel("/goal", context=self.context),
            "tf": FrameTransformsChannel("/tf", context=self.context),
        }
        self.truth_channel: PoseInFrameChannel | None = None  # made at the first sim/truth
        self.gates = {topic: RateGate(pose_rate) for topic in ("pose", "pose_map", "truth")}
        self.gates.update({topic: RateGate(sensor_rate) for topic in ("sonar", "ir", "scan")})
        self.map_gate = RateGate(map_rate)
        self.latest_stamp = 0.0  # the newest data time seen (s): the log time of re-sends
        self.map_to_odom: tuple[float, float, float] | None = None
        self._pending_map: msgs.OccupancyGrid | None = None
        self._map_picture: tuple[Any, int] | None = None  # (Grid, log time ns) last sent
        self._map_sent_wall = -math.inf
        self._robot_wall = -math.inf
        self._resend: set[str] = set()
        self._wake = threading.Event()
        self._stop_sender = threading.Event()
        self.mcap: Any = None
        self.server: Any = None
        self.port: int | None = None  # the server's, once started
        self._requested_port = port
        self._mcap_path = Path(mcap_file) if mcap_file else None
        self._sender: threading.Thread | None = None
        observe = {"in_lockstep": False}
        self.subscribe("map", self.on_map, **observe)
        self.subscribe("sensors/sonar", self.on_sonar, **observe)
        self.subscribe("sensors/ir", self.on_ir, **observe)
        self.subscribe("sensors/scan", self.on_scan, **observe)
        self.subscribe("state/pose", self.on_pose, **observe)
        self.subscribe("state/pose_map", self.on_pose_map, **observe)
        self.subscribe("sim/truth", self.on_truth, **observe)
        self.subscribe("plan/path", self.on_path, **observe)
        self.subscribe("goal", self.on_goal, **observe)

    def on_start(self) -> None:
        """Open the MCAP file and start the server and the sender thread (here, not in the
        constructor, so `omnizen node params` opens no port and writes no file)."""
        if self._mcap_path is not None:
            self._mcap_path.parent.mkdir(parents=True, exist_ok=True)
            self.mcap = foxglove.open_mcap(self._mcap_path, allow_overwrite=True, context=self.context)
            self.log.info("writing Foxglove MCAP", file=str(self._mcap_path))
        if self.serve:
            port = self._requested_port
            try:
                self.server = foxglove.start_server(
                    name=f"omnizen {self.ns}", host=self.host, port=port, context=self.context,
                    capabilities=[Capability.Time], server_listener=_Resender(self._on_viewer_subscribe))
            except Exception as exc:  # the port is taken, the address is not ours, ...
                raise ConfigError(f"viz: cannot serve on {self.host}:{port}: {exc}") from exc
            self.port = int(self.server.port)
            self.log.info("Foxglove WebSocket server listening", url=f"ws://{self.host}:{self.port}",
                          port=self.port)
        self._sender = threading.Thread(target=self._send_loop, name=f"{self.name}-sender", daemon=True)
        self._sender.start()

    # ------------------------------------------------------------------ logging helpers
    def _log(self, channel: Any, picture: Any, stamp: float) -> None:
        channel.log(picture, log_time=scene.nanoseconds(stamp))

    def _convert(self, what: str, fn: Callable[..., None], *args: Any) -> None:
        """Run one conversion-and-log, `fn(*args)`; a message that fails is logged
        (rate-limited) and dropped."""
        try:
            fn(*args)
        except Exception as exc:
            if self._convert_log.ready():
                self.log.warning("viz: could not show a message", topic=what, error=f"{type(exc).__name__}: {exc}",
                                 suppressed=self._convert_log.take_suppressed())

    def _note_stamp(self, stamp: float) -> None:
        if stamp > self.latest_stamp:
            self.latest_stamp = stamp

    # ------------------------------------------------------------------ callbacks
    def on_map(self, msg: msgs.OccupancyGrid) -> None:
        with self._lock:
            self._pending_map = msg
        self._wake.set()

    def on_sonar(self, msg: msgs.Ranges) -> None:
        if self.gates["sonar"].take():
            self._convert("sensors/sonar", lambda: self._log(
                self.channels["sonar"], scene.sonar_scene(msg, self.robot.sonar), msg.header.stamp))

    def on_ir(self, msg: msgs.Ranges) -> None:
        if self.gates["ir"].take():
            self._convert("sensors/ir", lambda: self._log(
                self.channels["ir"], scene.ir_scene(msg, self.robot.ir), msg.header.stamp))

    def on_scan(self, msg: msgs.LaserScan) -> None:
        if self.gates["scan"].take():
            self._convert("sensors/scan", lambda: self._log(self.channels["scan"], scene.laser_scan(msg),
                                                            msg.header.stamp))

    def on_pose(self, msg: msgs.Odometry) -> None:
        self._note_stamp(msg.header.stamp)
        if not self.gates["pose"].take():
            return

        def show() -> None:
            stamp = msg.header.stamp
            self._log(self.channels["pose"], scene.odometry_pose(msg), stamp)
            self._log(self.channels["tf"], scene.frame_tree(msg, self.map_to_odom, self.robot.lidar.height), stamp)
            if self.server is not None:
                self.server.broadcast_time(scene.nanoseconds(stamp))

        self._convert("state/pose", show)

    def on_pose_map(self, msg: msgs.PoseEstimate) -> None:
        self.map_to_odom = (float(msg.map_to_odom[0]), float(msg.map_to_odom[1]), float(msg.map_to_odom[2]))
        if self.gates["pose_map"].take():
            self._convert("state/pose_map", lambda: self._log(self.channels["pose_map"], scene.map_pose(msg),
                                                              msg.header.stamp))

    def on_truth(self, msg: msgs.Truth) -> None:
        if not self.gates["truth"].take():
            return
        if self.truth_channel is None:  # only a simulator run has a /truth topic
            self.truth_channel = PoseInFrameChannel("/truth", context=self.context)
        channel = self.truth_channel
        self._convert("sim/truth", lambda: self._log(channel, scene.truth_pose(msg), msg.header.stamp))

    def on_path(self, msg: msgs.Path) -> None:
        self._convert("plan/path", lambda: self._log(self.channels["plan"], scene.path_scene(msg), msg.header.stamp))

    def on_goal(self, msg: msgs.Goal) -> None:
        self._convert("goal", lambda: self._log(self.channels["goal"], scene.goal_scene(msg), msg.header.stamp))

    # ------------------------------------------------------------------ the sender thread
    def _on_viewer_subscribe(self, topic: str) -> None:
        """From the server's thread: a viewer subscribed; latched pictures go out again."""
        if topic in ("/map", "/robot"):
            with self._lock:
                self._resend.add(topic)
            self._wake.set()

    def _send_loop(self) -> None:
        """Sends the map (throttled to `map_rate`, and again every MAP_RESEND_PERIOD or to a
        new viewer) and the robot's picture (every ROBOT_PERIOD), off the callbacks' threads."""
        while not self._stop_sender.is_set():
            now = time.monotonic()
            with self._lock:
                pending = self._pending_map
                resend, self._resend = self._resend, set()
            wait = ROBOT_PERIOD
            if pending is not None:
                left = self.map_gate.wait_left(now)
                if left == 0.0:
                    self.map_gate.take(now)
                    with self._lock:
                        if self._pending_map is pending:
                            self._pending_map = None
                    self._convert("map", self._send_map, pending, now)
                else:
                    wait = min(wait, left)
            if self._map_picture is not None and ("/map" in resend or now - self._map_sent_wall >= MAP_RESEND_PERIOD):
                self._convert("map", self._resend_map, now)
            if "/robot" in resend or now - self._robot_wall >= ROBOT_PERIOD:
                self._robot_wall = now
                self._convert("robot", self._send_robot, self.latest_stamp)
            self._wake.wait(max(0.001, wait))
            self._wake.clear()

    def _send_robot(self, stamp: float) -> None:
        self._log(self.channels["robot"], scene.robot_scene(self.robot, stamp), stamp)

    def _resend_map(self, now: float) -> None:
        if self._map_picture is not None:
            picture, log_time = self._map_picture
            self.channels["map"].log(picture, log_time=log_time)
        self._map_sent_wall = now

    def _send_map(self, msg: msgs.OccupancyGrid, now: float) -> None:
        picture = scene.occupancy_grid(msg)
        log_time = scene.nanoseconds(msg.header.stamp)
        self.channels["map"].log(picture, log_time=log_time)
        self._map_picture = (picture, log_time)
        self._map_sent_wall = now

    # ------------------------------------------------------------------ shutdown
    def on_shutdown(self) -> None:
        self._stop_sender.set()
        self._wake.set()
        sender = self._sender
        if sender is not None and sender.is_alive() and sender is not threading.current_thread():
            sender.join(2.0)
        if self.server is not None:
            with contextlib.suppress(Exception):
                self.server.stop()
            self.server = None
        if self.mcap is not None:
            with contextlib.suppress(Exception):
                self.mcap.close()
            self.mcap = None
