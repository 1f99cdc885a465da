"""Export an omnizen bag to a ROS 2 bag: `omnizen bag export FILE --to ros2 -o OUT`.

The ROS 2 bag is a rosbag2 directory, `OUT/metadata.yaml` + `OUT/OUT_0.mcap` (storage
`mcap`, serialization `cdr`, metadata version 9 as ROS 2 Jazzy writes it), written with
rosbags' own `rosbags.rosbag2.Writer` and its MCAP storage, zstd-compressed chunks. Each
channel's schema is the ROS message definition (`ros2msg`) from rosbags' Jazzy typestore,
so `ros2 bag info/play`, Foxglove, PlotJuggler and mcap-ros2-support read it.

Its messages are the bridge's own conversions (`omnizen.bridge.outbound`, the code the live
bridge runs) of each recorded omnizen message, per the bridge config's `[[out]]` routes and
its bag-only `[[export]]` routes (by default configs/bridge.toml: /odom, /tf, /tf_static,
/robot_description, /joint_states, /sonar_i, /ir_i, /scan, /map, /plan, /pose, /clock and
/cmd_vel). A route with several sources picks among them as the bridge does, on the
messages' own clock. /tf_static and /robot_description are written once, at the start.

Times: a ROS message's header stamp is the omnizen header stamp (sim time in a simulated
run; a Range's is when its own sensor pinged, as the bridge stamps it), and its log time in
the bag is the omnizen message's header stamp, when it was published (the recorder's wall
clock receive time is not used). Messages that cannot be decoded or converted are counted
per omnizen topic in the report, not fatal.
"""

from __future__ import annotations

import contextlib
import itertools
import shutil
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from rosbags.interfaces import (
    Connection,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter

from omnizen.bridge import convert
from omnizen.bridge.config import BridgeConfig, Route, load_bridge
from omnizen.bridge.outbound import Outbound, RosOut, source_handlers
from omnizen.bridge.rmw_zenoh import QoS, fully_qualified_name
from omnizen.stack.core.robot import RobotSpec, load_robot
from omnizen.stack.recording.bag import BagMessage, BagReader
from omnizen.stack.runtime.errors import ConfigError

ROSBAG2_VERSION: Literal[9] = 9  # metadata.yaml format of ROS 2 Jazzy (QoS profiles as a list)
PROGRESS_PERIOD = 2.0  # s of wall time between progress lines
#: What may be in a directory that `overwrite=True` replaces: a ROS 2 bag and nothing else.
_BAG_FILES = ("metadata.yaml", "*.mcap", "*.db3", "*.mcap.zstd", "*.db3.zstd")


@dataclass
class ExportReport:
    """What an export wrote, and what it could not."""

    source: Path
    out_dir: Path
    files: list[Path] = field(default_factory=list)
    read: int = 0  # omnizen messages read from the bag (of the selected topics)
    written: dict[str, int] = field(default_factory=dict)  # ROS topic -> messages
    unrouted: dict[str, int] = field(default_factory=dict)  # omnizen topic no route exports -> messages
    failed: dict[str, int] = field(default_factory=dict)  # omnizen topic -> messages not (fully) converted
    errors: dict[str, str] = field(default_factory=dict)  # omnizen topic -> its first failure
    start: float = 0.0  # s, ROS time of the first and last message written
    end: float = 0.0

    @property
    def messages(self) -> int:
        """ROS messages written."""
        return sum(self.written.values())

    def to_json(self) -> dict[str, Any]:
        return {"source": str(self.source), "out_dir": str(self.out_dir), "files": [str(f) for f in self.files],
                "read": self.read, "messages": self.messages, "written": dict(self.written),
                "unrouted": dict(self.unrouted), "failed": dict(self.failed), "errors": dict(self.errors),
                "start": self.start, "end": self.end}

    def format(self) -> str:
        """A summary for people: topics written, then what was left out and why."""
        lines = [f"ROS 2 bag:   {self.out_dir} ({', '.join(f.name for f in self.files)})",
                 f"From:        {self.source} ({self.read} omnizen messages)",
                 f"Time:        {self.start:.3f} .. {self.end:.3f} s ({self.end - self.start:.3f} s)",
                 f"Messages:    {self.messages}", "Topics:"]
        width = max((len(t) for t in self.written), default=5)
        lines += [f"  {t:<{width}} {n:>8}" for t, n in sorted(self.written.items())]
        if self.unrouted:
            lines.append("Not exported (no route): " + ", ".join(
                f"{t} ({n})" for t, n in sorted(self.unrouted.items())))
        for topic, n in sorted(self.failed.items()):
            lines.append(f"FAILED:      {topic}: {n} message(s) not converted; first: {self.errors[topic]}")
        return "\n".join(lines)


class _PartZeroMcap(McapWriter):
    """rosbags' MCAP storage, its file named `OUT_0.mcap` as `ros2 bag record` names it."""

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        part = path / f"{path.name}_0.mcap"
        self.path.rename(part)  # the open file keeps being written under its new name
        self.path = part


class _Rosbag2Writer(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _PartZeroMcap}


def rosbag_qos(qos: QoS) -> Qos:
    """A bridge QoS profile as rosbags writes it into metadata.yaml (offered_qos_profiles)."""
    return Qos(history=QosHistory[qos.history.name], depth=qos.depth,
               reliability=QosReliability[qos.reliability.name], durability=QosDurability[qos.durability.name],
               deadline=QosTime(*qos.deadline), lifespan=QosTime(*qos.lifespan),
               liveliness=QosLiveliness[qos.liveliness.name],
               liveliness_lease_duration=QosTime(*qos.liveliness_lease), avoid_ros_namespace_conventions=False)


def _ns(t: float) -> int:
    return max(0, round(t * 1e9))


def _prepare_out_dir(out: Path, overwrite: bool) -> None:
    """Make room for the bag at `out`: refuse a non-empty directory unless `overwrite`, and
    even then delete only a ROS 2 bag (metadata.yaml, .mcap/.db3 files), nothing else."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"{out} exists and is not a directory")
    entries = list(out.iterdir())
    if entries and not overwrite:
        raise ConfigError(f"{out} exists and is not empty; choose another -o or pass --force to replace it")
    foreign = [e.name for e in entries if not e.is_file() or not any(e.match(p) for p in _BAG_FILES)]
    if foreign:
        raise ConfigError(f"{out} holds more than a ROS 2 bag ({', '.join(sorted(foreign)[:3])}); "
                          "not deleting it")
    shutil.rmtree(out)


class _Export:
    """One export in progress: the routes' handlers, the writer's connections, the report."""

    def __init__(self, cfg: BridgeConfig, spec: RobotSpec, writer: Writer, report: ExportReport) -> None:
        self.cfg, self.writer, self.report = cfg, writer, report
        self.outbound = Outbound(spec, cfg.frames)
        self.connections: dict[str, Connection] = {}
        self.now = 0.0  # the stamp of the message being exported: the routes' clock
        self.routes = cfg.export_routes()
        self.handlers: dict[str, list[tuple[Route, Callable[[Any], None]]]] = {}
        for route in self.routes:
            if not convert.OUT_KINDS[route.kind].needs_source:
                continue
            for topic, handler in source_handlers(route, cfg.source_timeout, self._forward(route),
                                                  lambda: self.now):
                self.handlers.setdefault(topic, []).append((route, handler))

    def _forward(self, route: Route) -> Callable[[Any], None]:
        to_ros = self.outbound.converter(route)
        return lambda msg: self.write(route, to_ros(msg), self.now)

    def write(self, route: Route, outs: list[RosOut], stamp: float) -> None:
        """Serialise every message first, so that a route's output is written whole or not at all."""
        data = [(name, convert.serialize(ros)) for name, ros in outs]
        for name, payload in data:
            full = fully_qualified_name(name, self.cfg.namespace)
            conn = self.connections.get(full)
            if conn is None:
                conn = self.connections[full] = self.writer.add_connection(
                    full, convert.OUT_KINDS[route.kind].ros_type, typestore=convert.TYPESTORE,
                    offered_qos_profiles=[rosbag_qos(route.qos)])
            self.writer.write(conn, _ns(stamp), payload)
            r = self.report
            if not r.written:
                r.start = r.end = stamp
            r.start, r.end = min(r.start, stamp), max(r.end, stamp)
            r.written[full] = r.written.get(full, 0) + 1

    def statics(self, stamp: float) -> None:
        """The routes without a source (tf_static, robot_description), once, at `stamp`."""
        for route in self.routes:
            if not convert.OUT_KINDS[route.kind].needs_source:
                self.write(route, [(route.ros, self.outbound.static(route, stamp))], stamp)

    def message(self, bm: BagMessage) -> None:
        """Export one recorded message through every route that takes its topic."""
        r = self.report
        r.read += 1
        handlers = self.handlers.get(bm.topic)
        if not handlers:
            r.unrouted[bm.topic] = r.unrouted.get(bm.topic, 0) + 1
            return
        self.now = bm.publish_time
        failure: str | None = None
        try:
            msg = bm.decode()
        except Exception as exc:
            failure = f"cannot decode: {exc}"
        else:
            for route, handler in handlers:
                expected = convert.OUT_KINDS[route.kind].omnizen_type
                try:
                    if expected is not None and not isinstance(msg, expected):
                        raise TypeError(f"expected {expected.TYPE}, got {msg.TYPE}")
                    handler(msg)
                except Exception as exc:  # one bad message or route must not end the export
                    failure = failure or f"{route.kind} -> {route.ros}: {type(exc).__name__}: {exc}"
        if failure is not None:
            r.failed[bm.topic] = r.failed.get(bm.topic, 0) + 1
            r.errors.setdefault(bm.topic, failure)


def export_ros2(bag_path: str | Path, out_dir: str | Path, bridge_config: str | Path | BridgeConfig | None = None,
                topics: Iterable[str] | None = None, progress: Callable[[str], None] | None = None, *,
                robot: str | Path | RobotSpec | None = None, overwrite: bool = False) -> ExportReport:
    """Write the ROS 2 bag of omnizen bag `bag_path` into directory `out_dir` (see the module
    docstring) and say what went in.

    `bridge_config`: a bridge TOML file or a parsed config (None: configs/bridge.toml);
    `topics`: key expressions relative to the namespace selecting what is exported (None:
    all); `progress`: called every few seconds with a line saying how far the export is;
    `robot`: the robot description for frames, wheels and sensor counts (None: the shipped
    configs/robot.toml); `overwrite`: replace an existing non-empty `out_dir` if it holds
    only a ROS 2 bag. ConfigError if `bag_path` is not an omnizen bag (or not MCAP) or
    `out_dir` is taken.
    """
    cfg = bridge_config if isinstance(bridge_config, BridgeConfig) else load_bridge(bridge_config)
    spec = robot if isinstance(robot, RobotSpec) else load_robot(robot)
    reader = BagReader(bag_path)
    meta: Mapping[str, str] = reader.metadata().get("omnizen", {})
    total = reader.summary().count
    out = Path(out_dir)
    _prepare_out_dir(out, overwrite)
    report = ExportReport(Path(bag_path), out)
    writer = _Rosbag2Writer(out, version=ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.set_custom_data("omnizen_source", str(Path(bag_path).name))
    for key in ("namespace", "time_base"):
        if key in meta:
            writer.set_custom_data(f"omnizen_{key}", str(meta[key]))
    writer.open()
    try:
        export = _Export(cfg, spec, writer, report)
        messages = reader.messages(topics)
        first = next(messages, None)
        export.statics(first.publish_time if first is not None else 0.0)
        last_line = time.monotonic()
        for bm in itertools.chain([first] if first is not None else [], messages):
            export.message(bm)
            if progress is not None and time.monotonic() - last_line >= PROGRESS_PERIOD:
                last_line = time.monotonic()
                share = f" ({100.0 * report.read / total:.0f} %)" if total else ""
                progress(f"export: {report.read}/{total} omnizen messages{share}, "
                         f"{report.messages} ROS messages, t = {report.end:.1f} s")
    except BaseException:
        writer.abort()
        with contextlib.suppress(OSError):
            shutil.rmtree(out)
        raise
    writer.close()
    report.files = sorted(out.glob("*.mcap"))
    if progress is not None:
        progress(f"export: done, {report.read} omnizen messages -> {report.messages} ROS messages")
    return report
