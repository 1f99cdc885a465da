"""omnizen bags: MCAP files holding a run's messages exactly as they were on the wire.

A bag is an MCAP file (https://mcap.dev) written with the `mcap` library:

- one channel per topic, named by the topic under the namespace (`sensors/sonar`), with
  message encoding `msgpack` (omnizen's own codec, omnizen.stack.runtime.msgs) and the
  payload bytes unchanged, so nothing is lost and a replay decodes what the nodes decoded;
- each channel's schema is the message type (`omnizen.Twist`) as a JSON Schema of its msgpack
  map, with the schema version, so a reader without omnizen knows what the bytes hold;
- a message's `log_time` is when the recorder received it (wall clock, ns since the epoch),
  its `publish_time` the message's header stamp (the publisher's clock: sim time in a
  simulated run, wall time on the robot) and its `sequence` the header seq;
- metadata `omnizen` names the namespace and the recorder, and, when a supervisor or
  the scenario runner recorded it, metadata `group` holds the group (its nodes, classes and
  parameters), which `omnizen bag replay` re-runs.

`BagWriter` splits into numbered files by size or duration; `BagReader` reads one file or
the numbered parts of a split one as one bag.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

import msgpack
import zenoh
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError, DecodeError

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
SCHEMA_PREFIX = "omnizen."
PROFILE = "omnizen"
LIBRARY = "omnizen-bag"
NS = 1_000_000_000  # nanoseconds per second
RECORDING = "recording"  # metadata: what the writer put in each file (counts per topic, rejected)
COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


# --------------------------------------------------------------------------- schemas
_SCALAR_SCHEMA = {float: {"type": "number"}, int: {"type": "integer"}, str: {"type": "string"},
                  bool: {"type": "boolean"}, dict: {"type": "object"}}


def _field_schema(f: Any, hint: Any) -> dict[str, Any]:
    spec = f.metadata.get("array")
    if spec is not None:
        shape = ", ".join("N" if d is None else str(d) for d in spec.shape)
        return {"type": "object", "required": ["s", "b"],
                "description": f"numpy array {spec.dtype} of shape ({shape}), little-endian, row-major",
                "properties": {"s": {"type": "array", "items": {"type": "integer"}},
                               "b": {"type": "string", "contentEncoding": "binary"}}}
    return dict(_SCALAR_SCHEMA.get(hint, {}))


def message_schema(cls: type[msgs.Message]) -> bytes:
    """The JSON Schema of message type `cls` as it travels (a msgpack map), as bytes."""
    from typing import get_type_hints

    hints = get_type_hints(cls)
    props: dict[str, Any] = {
        "type": {"const": cls.TYPE}, "v": {"const": cls.VERSION},
        "header": {"type": "object", "properties": {"stamp": {"type": "number"}, "seq": {"type": "integer"},
                                                    "frame": {"type": "string"}}},
    }
    required = ["type", "v", "header"]
    for f in fields(cls):
        if f.name == "header":
            continue
        props[f.name] = _field_schema(f, hints.get(f.name))
        if f.default is MISSING and f.default_factory is MISSING:
            required.append(f.name)
    doc = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": schema_name(cls),
           "description": (cls.__doc__ or "").strip(), "type": "object", "properties": props,
           "required": required}
    return json.dumps(doc, indent=1).encode()


def schema_name(cls: type[msgs.Message]) -> str:
    return f"{SCHEMA_PREFIX}{cls.TYPE}"


def peek_header(payload: bytes) -> tuple[str, float, int]:
    """(type, stamp, seq) of an encoded omnizen message, without validating the rest.
    DecodeError if the bytes are not an omnizen message."""
    try:
        body = msgpack.unpackb(payload)
        header = body["header"]
        return str(body["type"]), float(header["stamp"]), int(header["seq"])
    except Exception as exc:  # msgpack raises many kinds on hostile bytes
        raise DecodeError(f"not an omnizen message ({type(exc).__name__})") from exc


# --------------------------------------------------------------------------- writing
@dataclass
class BagWriter:
    """Writes a bag: `write(topic, payload, log_time)`, then `close()`.

    `split_bytes` / `split_seconds` (0: never) start a new file `NAME_1.mcap`, `NAME_2.mcap`, ...
    once the current one holds that many payload bytes or spans that long (log time); the
    first file is `NAME_0.mcap` then (as `ros2 bag` names its parts). `metadata` is written
    into every part.
    """

    path: Path
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    split_bytes: int = 0
    split_seconds: float = 0.0
    compression: str = "zstd"
    chunk_size: int = 1024 * 1024
    overwrite: bool = False  # else an existing file is an error (as `ros2 bag record` has it)
    counts: dict[str, int] = field(default_factory=dict, init=False)  # written, per topic
    files: list[Path] = field(default_factory=list, init=False)
    rejected_by_topic: dict[str, int] = field(default_factory=dict, init=False)  # not omnizen messages

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.path.suffix != ".mcap":
            raise ConfigError(f"bag file {self.path}: the name must end in .mcap")
        if self.compression not in COMPRESSIONS:
            raise ConfigError(f"bag compression {self.compression!r}: expected one of {sorted(COMPRESSIONS)}")
        if self.split_bytes < 0 or self.split_seconds < 0:
            raise ConfigError("bag split size and duration must be >= 0")
        if not self.overwrite and (self.path.exists() or (self.split and self._part_path(0).exists())):
            raise ConfigError(f"bag file {self.path} exists: remove it or choose another name")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer: Writer | None = None
        self._stream: Any = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._part_bytes = 0
        self._part_start: int | None = None
        self._open_part()

    @property
    def split(self) -> bool:
        return bool(self.split_bytes or self.split_seconds)

    def _part_path(self, index: int) -> Path:
        if not self.split:
            return self.path
        return self.path.with_name(f"{self.path.stem}_{index}{self.path.suffix}")

    def _open_part(self) -> None:
        path = self._part_path(len(self.files))
        self._stream = open(path, "wb")  # noqa: SIM115 - closed in _close_part
        self._writer = Writer(self._stream, chunk_size=self.chunk_size, compression=COMPRESSIONS[self.compression])
        self._writer.start(profile=PROFILE, library=LIBRARY)
        for name, data in self.metadata.items():
            self._writer.add_metadata(name, data)
        self._channels.clear()
        self._schemas.clear()
        self._part_bytes = 0
        self._part_start = None
        self._part_counts: dict[str, int] = {}
        self._part_rejected = 0
        self.files.append(path)

    def _close_part(self) -> None:
        if self._writer is not None:
            # The writer's own tally of this part, to check a file against (`recorded_counts`).
            self._writer.add_metadata(RECORDING, {"messages": str(sum(self._part_counts.values())),
                                                  "topics": json.dumps(self._part_counts),
                                                  "rejected": str(self._part_rejected)})
            self._writer.finish()
            self._stream.close()
            self._writer = None

    def _channel(self, topic: str, type_name: str) -> int:
        assert self._writer is not None
        cls = msgs.MESSAGE_TYPES[type_name]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(schema_name(cls), SCHEMA_ENCODING,
                                                                    message_schema(cls))
        channel = self._writer.register_channel(topic, MESSAGE_ENCODING, self._schemas[type_name],
                                                {"omnizen_type": type_name, "schema_version": str(cls.VERSION)})
        self._channels[topic] = channel
        return channel

    @property
    def rejected(self) -> int:
        """Payloads refused, on every topic."""
        return sum(self.rejected_by_topic.values())

    def write(self, topic: str, payload: bytes, log_time: float) -> bool:
        """Add one message received on `topic` at wall time `log_time` (s). False (and counted
        in `rejected`) for bytes that are not an omnizen message: a bag holds only what a
        node could decode."""
        try:
            type_name, stamp, seq = peek_header(payload)
        except DecodeError:
            type_name = ""
        if type_name not in msgs.MESSAGE_TYPES:
            self.rejected_by_topic[topic] = self.rejected_by_topic.get(topic, 0) + 1
            self._part_rejected += 1
            return False
        log_ns = int(round(log_time * NS))
        if self._part_due(log_ns):
            self._close_part()
            self._open_part()
        assert self._writer is not None
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channel(topic, type_name)
        publish_ns = int(round(stamp * NS)) if math.isfinite(stamp) and stamp >= 0 else log_ns
        self._writer.add_message(channel, log_time=log_ns, data=payload, publish_time=publish_ns,
                                 sequence=seq & 0xFFFFFFFF)
        self._part_bytes += len(payload)
        if self._part_start is None:
            self._part_start = log_ns
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self._part_counts[topic] = self._part_counts.get(topic, 0) + 1
        return True

    def _part_due(self, log_ns: int) -> bool:
        if self._part_start is None:
            return False
        return bool((self.split_bytes and self._part_bytes >= self.split_bytes)
                    or (self.split_seconds and log_ns - self._part_start >= self.split_seconds * NS))

    def close(self) -> None:
        """Finish the file (its summary and index); idempotent."""
        self._close_part()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class BagMessage:
    """One recorded message: its topic, times (s) and the payload as it was on the wire."""

    topic: str
    log_time: float  # when the recorder received it (wall clock)
    publish_time: float  # its header stamp (the publisher's clock)
    sequence: int
    data: bytes

    def decode(self) -> msgs.Message:
        """The omnizen message (validated; DecodeError if the bytes are not one)."""
        return msgs.decode(self.data)


@dataclass
class TopicSummary:
    topic: str
    type: str
    count: int
    first: float  # log time of its first message, s
    last: float
    first_stamp: float  # header stamp of its first message, s (sim time in a simulated run)
    last_stamp: float

    @staticmethod
    def _rate(count: int, span: float) -> float:
        return (count - 1) / span if count > 1 and span > 0 else 0.0

    @property
    def rate(self) -> float:
        """Messages per second of log (wall) time (0 for fewer than two)."""
        return self._rate(self.count, self.last - self.first)

    @property
    def stamp_rate(self) -> float:
        """Messages per second of stamp time: the rate in sim time for a simulated run."""
        return self._rate(self.count, self.last_stamp - self.first_stamp)


@dataclass
class BagSummary:
    """What `omnizen bag info` shows."""

    files: list[Path]
    topics: dict[str, TopicSummary]
    metadata: dict[str, dict[str, str]]
    bytes: int
    cut_short: list[str] = field(default_factory=list)  # files read up to a cut end
    # the writer's own tally (`BagReader.recorded_counts`): per topic, and payloads rejected
    recorded: dict[str, int] | None = None
    rejected: int = 0

    @property
    def start(self) -> float:
        return min((t.first for t in self.topics.values()), default=0.0)

    @property
    def end(self) -> float:
        return max((t.last for t in self.topics.values()), default=0.0)

    @property
    def duration(self) -> float:
        return self.end - self.start

    @property
    def count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def to_json(self) -> dict[str, Any]:
        return {"files": [str(f) for f in self.files], "bytes": self.bytes, "start": self.start, "end": self.end,
                "duration": self.duration, "messages": self.count, "metadata": self.metadata,
                "recorder": None if self.recorded is None else {"topics": self.recorded, "rejected": self.rejected},
                "cut_short": self.cut_short,
                "topics": {t.topic: {"type": t.type, "count": t.count, "rate": t.rate, "stamp_rate": t.stamp_rate,
                                     "first": t.first, "last": t.last, "first_stamp": t.first_stamp,
                                     "last_stamp": t.last_stamp} for t in self.topics.values()}}

    def format(self) -> str:
        """The summary as `ros2 bag info` lays it out."""
        import datetime as dt

        def when(t: float) -> str:
            return dt.datetime.fromtimestamp(t, dt.UTC).isoformat(timespec="milliseconds") + f" ({t:.3f})"

        info = self.metadata.get("omnizen", {})
        sim = "clock" in self.topics  # a simulated run: its stamps are sim time
        stamps = [t for t in self.topics.values()]
        lines = [f"Files:       {', '.join(str(f) for f in self.files)}",
                 f"Bag size:    {self.bytes / 1e6:.2f} MB",
                 f"Namespace:   {info.get('namespace', '?')}   stamps: {'sim time' if sim else 'wall clock'}",
                 f"Duration:    {self.duration:.3f} s",
                 f"Start:       {when(self.start)}",
                 f"End:         {when(self.end)}",
                 f"Messages:    {self.count}"]
        if sim and stamps:
            t0, t1 = min(t.first_stamp for t in stamps), max(t.last_stamp for t in stamps)
            lines.append(f"Sim time:    {t0:.3f} to {t1:.3f} s ({t1 - t0:.3f} s)")
        lines.append("Topics:" + " " * 40 + ("   Hz wall    Hz sim" if sim else "   Hz"))
        width = max((len(t) for t in self.topics), default=5)
        for t in sorted(self.topics.values(), key=lambda t: t.topic):
            row = f"  {t.topic:<{width}}  {t.type:<15} {t.count:>8} msgs  {t.rate:9.2f}"
            lines.append(row + (f" {t.stamp_rate:9.2f}" if sim else ""))
        lines += [f"Cut short:   {note}" for note in self.cut_short]
        if self.recorded is not None:
            same = self.recorded == {t: s.count for t, s in self.topics.items()}
            lines.append(f"Recorder:    wrote {sum(self.recorded.values())} messages "
                         f"({'all here' if same else 'NOT what the file holds'}), rejected {self.rejected}")
        if "group" in self.metadata:
            name = json.loads(self.metadata["group"]["json"]).get("group", {}).get("name", "?")
            lines.append(f"Group:       {name} (replayable: omnizen bag replay)")
        return "\n".join(lines)


def bag_parts(path: str | Path) -> list[Path]:
    """The files of bag `path`: the file itself, or the numbered parts NAME_0.mcap, NAME_1.mcap,
    ... of a split bag named NAME.mcap. ConfigError if there are none."""
    p = Path(path)
    if p.is_file():
        return [p]
    pattern = re.compile(rf"^{re.escape(p.stem)}_(\d+){re.escape(p.suffix or '.mcap')}$")
    parts = sorted((int(m.group(1)), f) for f in (p.parent.glob(f"{p.stem}_*.mcap") if p.parent.is_dir() else [])
                   if (m := pattern.match(f.name)))
    if not parts:
        raise ConfigError(f"no bag at {p}")
    return [f for _, f in parts]


def _open_part(path: Path) -> bool:
    """Check that a file is MCAP (ConfigError if not); True if it has its summary (a recording
    that was closed, not cut short)."""
    with open(path, "rb") as stream:
        try:
            reader = make_reader(stream)
            reader.get_header()
        except Exception as exc:
            raise ConfigError(f"{path}: not an MCAP file ({type(exc).__name__}: {exc})") from exc
        try:
            return reader.get_summary() is not None
        except Exception:  # noqa: BLE001 - any failure to read the footer means: cut short
            return False


def _stream_records(path: Path, cut: list[str]) -> Iterator[tuple[Channel, Message]]:
    """The messages of a file read front to back: what a recording cut short (a crash, the
    power gone) holds up to its last complete chunk. A note on where it ends goes to `cut`."""
    channels: dict[int, Channel] = {}
    count = 0
    with open(path, "rb") as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and record.channel_id in channels:
                    count += 1
                    yield channels[record.channel_id], record
        except Exception as exc:  # noqa: BLE001 - the end of a cut-short file, whatever it looks like
            cut.append(f"{path}: cut short after {count} messages ({type(exc).__name__})")


class BagReader:
    """Reads a bag (one file, or the parts of a split one). See the module docstring.

    A file without its summary (the recorder was killed) is read front to back up to its
    last complete chunk; `cut_short` then says where each such file ends."""

    def __init__(self, path: str | Path) -> None:
        self.files = bag_parts(path)
        self._complete = {f: _open_part(f) for f in self.files}
        self.cut_short: list[str] = []
        self._summary: BagSummary | None = None

    def _records(self, f: Path, starting_at: int | None = None, ending_before: int | None = None,
                 ordered: bool = True) -> Iterator[tuple[Channel, Message]]:
        if not self._complete[f]:
            for channel, message in _stream_records(f, self.cut_short):
                if (starting_at is None or message.log_time >= starting_at) and (
                        ending_before is None or message.log_time < ending_before):
                    yield channel, message
            return
        with open(f, "rb") as stream:
            for _schema, channel, message in make_reader(stream).iter_messages(
                    log_time_order=ordered, starting_at=starting_at, ending_before=ending_before):
                yield channel, message

    def metadata(self) -> dict[str, dict[str, str]]:
        """The metadata records of the first part (every part holds the same)."""
        from mcap.records import Metadata

        with open(self.files[0], "rb") as stream:
            if self._complete[self.files[0]]:
                return {m.name: dict(m.metadata) for m in make_reader(stream).iter_metadata() if m.name != RECORDING}
            out: dict[str, dict[str, str]] = {}
            try:
                for record in StreamReader(stream).records:
                    if isinstance(record, Metadata):
                        out[record.name] = dict(record.metadata)
            except Exception:  # noqa: BLE001 - the cut end
                pass
            return out

    def recorded_counts(self) -> tuple[dict[str, int], int] | None:
        """What the writer said it wrote, per topic, and how many payloads it rejected, summed
        over the parts; None if a part lacks the record (a recording cut short)."""
        from mcap.records import Metadata

        counts: dict[str, int] = {}
        rejected = 0
        for f in self.files:
            if not self._complete[f]:
                return None
            with open(f, "rb") as stream:
                record: Metadata | None = next((m for m in make_reader(stream).iter_metadata() if m.name == RECORDING),
                                               None)
            if record is None:
                return None
            for topic, n in json.loads(record.metadata["topics"]).items():
                counts[topic] = counts.get(topic, 0) + int(n)
            rejected += int(record.metadata["rejected"])
        return counts, rejected

    def messages(self, topics: Iterable[str] | None = None, start: float | None = None,
                 end: float | None = None) -> Iterator[BagMessage]:
        """The messages in log-time order, of the topics matching `topics` (key expressions
        relative to the namespace, `sensors/**`; None: all), logged in [start, end) (s)."""
        exprs = [zenoh.KeyExpr(t.strip("/")) for t in topics] if topics is not None else None
        matched: dict[str, bool] = {}

        def wanted(topic: str) -> bool:
            hit = matched.get(topic)
            if hit is None:
                hit = matched[topic] = exprs is None or any(e.intersects(zenoh.KeyExpr(topic)) for e in exprs)
            return hit

        starting_at = None if start is None else int(round(start * NS))
        ending_before = None if end is None else int(round(end * NS))
        for f in self.files:
            for channel, message in self._records(f, starting_at, ending_before):
                if channel.message_encoding != MESSAGE_ENCODING or not wanted(channel.topic):
                    continue
                yield BagMessage(channel.topic, message.log_time / NS, message.publish_time / NS,
                                 message.sequence, bytes(message.data))

    def summary(self) -> BagSummary:
        """Topics, types, counts, rates and times (read from every message's record, not its
        payload: a scan of the file, so a bag cut short without a summary section works too).
        Scanned once per reader."""
        if self._summary is None:
            self._summary = self._scan()
        return self._summary

    def _scan(self) -> BagSummary:
        topics: dict[str, TopicSummary] = {}
        size = 0
        self.cut_short.clear()
        for f in self.files:
            size += f.stat().st_size
            for channel, message in self._records(f, ordered=False):
                t, st = message.log_time / NS, message.publish_time / NS
                s = topics.get(channel.topic)
                if s is None:
                    topics[channel.topic] = TopicSummary(channel.topic, channel.metadata.get("omnizen_type", "?"),
                                                         1, t, t, st, st)
                    continue
                s.count += 1
                if t < s.first:
                    s.first = t
                elif t > s.last:
                    s.last = t
                if st < s.first_stamp:
                    s.first_stamp = st
                elif st > s.last_stamp:
                    s.last_stamp = st
        tally = self.recorded_counts()
        return BagSummary(self.files, topics, self.metadata(), size, list(self.cut_short),
                          recorded=None if tally is None else tally[0], rejected=0 if tally is None else tally[1])
