"""Message schemas for every omnizen topic, and their msgpack codec.

Each message is a dataclass. On the wire it is a msgpack map::

    {"type": "Twist", "v": 1, "header": {"stamp": 12.5, "seq": 7, "frame": "base_link"},
     "vx": 0.1, "vy": 0.0, "wz": 0.0}

numpy arrays travel as packed little-endian binary (`bin`), never as lists of floats, and
uncompressed (Zenoh compresses network links: see omnizen.stack.runtime.transport). Decoding
validates everything: the type name and schema version, unknown and missing fields, value
types, array sizes and shapes, finiteness where NaN/inf make no sense, and per-message
invariants. Every failure raises `DecodeError`, and nothing else, whatever the bytes.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar, TypeVar, get_type_hints

import msgpack
import numpy as np

from omnizen.stack.runtime.errors import DecodeError

M = TypeVar("M", bound="Message")
MAX_ARRAY_BYTES = 64 * 1024 * 1024  # no omnizen array comes near this (a 2000x2000 map is 4 MB)
T = TypeVar("T")


def _per_class(fn: Callable[[Any], T]) -> Callable[[Any], T]:
    """Memoise a schema lookup per message class (classes are few, lookups are hot).

    The lookup is a dict's own `__getitem__` (C code, no Python frame per call); a miss
    computes the entry through `__missing__`.
    """

    class Memo(dict[Any, T]):
        def __missing__(self, cls: Any) -> T:
            value = self[cls] = fn(cls)
            return value

    return Memo().__getitem__


# --------------------------------------------------------------------------- field specs
@dataclass(frozen=True)
class ArraySpec:
    """How a numpy field is typed and shaped. `None` in shape is a free dimension."""

    dtype: str
    shape: tuple[int | None, ...]
    finite: bool = True
    # numpy dtype objects, built once: constructing them costs ~1 µs per use on hot paths.
    native: np.dtype = field(init=False, repr=False, compare=False)
    wire: np.dtype = field(init=False, repr=False, compare=False)  # little-endian
    fixed: tuple[int, ...] | None = field(init=False, repr=False, compare=False)  # no free dim

    def __post_init__(self) -> None:
        object.__setattr__(self, "native", np.dtype(self.dtype))
        object.__setattr__(self, "wire", np.dtype(self.dtype).newbyteorder("<"))
        fixed = None if None in self.shape else self.shape
        object.__setattr__(self, "fixed", fixed)

    def coerce(self, value: Any, name: str) -> np.ndarray:
        """Convert user input (list, array) to the declared dtype/shape, or raise ValueError."""
        arr = np.asarray(value, dtype=self.native)
        if arr.ndim == 1 and len(self.shape) > 1 and arr.size == 0:
            arr = arr.reshape((0, *[d or 0 for d in self.shape[1:]]))
        self.check(arr, name)
        return arr

    def check(self, arr: np.ndarray, name: str) -> None:
        if arr.shape == self.fixed:  # the common case, in one tuple comparison
            if self.finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
                raise ValueError(f"field '{name}': NaN or inf not allowed")
            return
        if arr.ndim != len(self.shape):
            raise ValueError(f"field '{name}': expected {len(self.shape)}-D array, got shape {arr.shape}")
        for got, want in zip(arr.shape, self.shape, strict=True):
            if want is not None and got != want:
                raise ValueError(f"field '{name}': expected shape {self._shape_text()}, got {arr.shape}")
        if self.finite and arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise ValueError(f"field '{name}': NaN or inf not allowed")

    def _shape_text(self) -> str:
        return "(" + ", ".join("N" if d is None else str(d) for d in self.shape) + ")"

    def pack(self, arr: np.ndarray) -> dict[str, Any]:
        data = np.ascontiguousarray(arr, dtype=self.wire)
        raw: bytes | memoryview = memoryview(data).cast("B") if data.size else b""  # type: ignore[arg-type]
        return {"s": list(arr.shape), "b": raw}

    def unpack(self, obj: Any, name: str) -> np.ndarray:
        if not isinstance(obj, dict) or set(obj) != {"s", "b"}:
            raise DecodeError(f"field '{name}': expected a packed array {{s, b}}")
        shape, raw = obj["s"], obj["b"]
        if not isinstance(shape, list) or not all(isinstance(d, int) and d >= 0 for d in shape):
            raise DecodeError(f"field '{name}': bad array shape {shape!r}")
        if not isinstance(raw, bytes):
            raise DecodeError(f"field '{name}': array payload must be binary")
        dtype = self.wire
        count = math.prod(shape)
        expected = count * dtype.itemsize
        if expected > MAX_ARRAY_BYTES:
            raise DecodeError(f"field '{name}': shape {tuple(shape)} exceeds {MAX_ARRAY_BYTES} bytes")
        if len(raw) != expected:
            raise DecodeError(
                f"field '{name}': shape {tuple(shape)} needs {count * dtype.itemsize} bytes, got {len(raw)}"
            )
        arr = np.frombuffer(raw, dtype=dtype).reshape(shape).astype(self.native, copy=True)
        try:
            self.check(arr, name)
        except ValueError as exc:
            raise DecodeError(str(exc)) from exc
        return arr


def array(dtype: str, *shape: int | None, finite: bool = True) -> Any:
    """Declare a numpy field: `ranges: np.ndarray = array("f8", 3)`."""
    spec = ArraySpec(dtype, tuple(shape), finite)
    empty_shape = tuple(0 if d is None else d for d in shape)
    return field(
        default_factory=lambda: np.zeros(empty_shape, dtype=np.dtype(dtype)),
        metadata={"array": spec},
    )


def number(default: float = 0.0, finite: bool = True) -> Any:
    """Declare a float field that may (finite=False) hold NaN/inf."""
    return field(default=default, metadata={"finite": finite})


# --------------------------------------------------------------------------- base classes
@dataclass
class Header:
    """When (node clock, seconds), in which order, and in which frame a message was made."""

    stamp: float = 0.0
    seq: int = 0
    frame: str = ""


@dataclass
class Message:
    """Base of every message: a header plus the typed fields of the subclass."""

    TYPE: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1
    header: Header = field(default_factory=Header)

    def __post_init__(self) -> None:
        for name, spec in _arrays(type(self)).items():
            try:
                setattr(self, name, spec.coerce(getattr(self, name), name))
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{self.TYPE}: {exc}") from exc

    def validate(self) -> None:
        """Cross-field invariants; raise ValueError. Subclasses extend this."""

    def encode(self) -> bytes:
        """Serialise to msgpack bytes."""
        return encode(self)

    @classmethod
    def decode(cls: type[M], payload: bytes | bytearray | memoryview) -> M:
        """Parse and validate bytes as this message type; raises DecodeError."""
        return _decoders(cls)(payload)  # type: ignore[no-any-return]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly view (arrays as nested lists), for the CLI and logs."""
        out: dict[str, Any] = {"type": self.TYPE, "header": vars(self.header).copy()}
        for f in fields(self):
            if f.name == "header":
                continue
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    @classmethod
    def from_dict(cls: type[M], data: dict[str, Any]) -> M:
        """Build from a JSON-friendly dict (missing fields take defaults); raises DecodeError."""
        if not isinstance(data, dict):
            raise DecodeError(f"{cls.TYPE}: expected a JSON object, got {type(data).__name__}")
        known = {f.name for f in fields(cls)} | {"type"}
        unknown = set(data) - known
        if unknown:
            raise DecodeError(f"{cls.TYPE}: unknown field(s) {sorted(unknown)}; known: {sorted(known - {'type'})}")
        kwargs = {k: v for k, v in data.items() if k not in ("type", "header")}
        try:
            header = Header(**data.get("header", {}))
            msg = cls(header=header, **kwargs)
            _check_scalars(msg)
            msg.validate()
        except (TypeError, ValueError) as exc:
            raise DecodeError(f"{cls.TYPE}: {exc}") from exc
        return msg


# --------------------------------------------------------------------------- the messages
@dataclass
class Clock(Message):
    """Simulation time (s). Published by the simulator only."""

    TYPE: ClassVar[str] = "Clock"
    time: float = 0.0


@dataclass
class Twist(Message):
    """Body-frame velocity command: vx, vy (m/s), wz (rad/s), frame base_link."""

    TYPE: ClassVar[str] = "Twist"
    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0


@dataclass
class WheelSpeeds(Message):
    """Wheel speed setpoints φ̇1..3 (rad/s), reference-model sign convention."""

    TYPE: ClassVar[str] = "WheelSpeeds"
    speeds: np.ndarray = array("f8", 3)


@dataclass
class Encoders(Message):
    """Cumulative wheel angles (rad) and wheel speeds (rad/s)."""

    TYPE: ClassVar[str] = "Encoders"
    angles: np.ndarray = array("f8", 3)
    speeds: np.ndarray = array("f8", 3)


@dataclass
class Ranges(Message):
    """A ring of range sensors (sonar or IR): one range per sensor with a valid flag.

    `valid[i]` is False for "no echo" (nothing within max_range, or a dropout); its range then
    reads max_range. `yaw` is each sensor's boresight in base_link, so a reader needs no
    robot description to place a reading.

    `beam_stamps[i]` is when beam i was measured (same clock as the header): the sonars ping
    one at a time and a message carries one full cycle, so its beams are a slot apart, all
    before `header.stamp` (when the cycle was complete). Empty means every beam at
    `header.stamp`. Version 2 added it.
    """

    TYPE: ClassVar[str] = "Ranges"
    VERSION: ClassVar[int] = 2
    ranges: np.ndarray = array("f8", None)
    valid: np.ndarray = array("?", None)
    yaw: np.ndarray = array("f8", None)
    beam_stamps: np.ndarray = array("f8", None)
    min_range: float = 0.0
    max_range: float = 0.0
    cone: float = 0.0

    def validate(self) -> None:
        n = len(self.ranges)
        if len(self.valid) != n or len(self.yaw) != n:
            raise ValueError("ranges, valid and yaw must have the same length")
        if len(self.beam_stamps) not in (0, n):
            raise ValueError(f"beam_stamps must be empty or have {n} entries, got {len(self.beam_stamps)}")
        if not 0 <= self.min_range <= self.max_range:
            raise ValueError("need 0 <= min_range <= max_range")

    def beam_times(self) -> np.ndarray:
        """When each beam was measured: `beam_stamps`, or `header.stamp` for all when empty."""
        if len(self.beam_stamps):
            return np.asarray(self.beam_stamps, dtype=np.float64)
        return np.full(len(self.ranges), float(self.header.stamp))

    def measured_since(self, previous: np.ndarray | None) -> list[tuple[float, np.ndarray]]:
        """The beams measured anew, grouped by measurement time: [(stamp, mask)], oldest first.

        `previous` is the `beam_times()` of the ring's last message (None: every beam is
        new). A beam is new when its time is later than it was there; a ring of another size
        counts as all new. Readers place each group on the pose at its own stamp.
        """
        times = self.beam_times()
        new = np.ones(len(times), dtype=bool)
        if previous is not None and np.shape(previous) == times.shape:
            new = times > previous
        return [(float(t), new & (times == t)) for t in np.unique(times[new])]


@dataclass
class Compass(Message):
    """Heading (rad, REP-103 yaw, wrapped) and its variance (rad²)."""

    TYPE: ClassVar[str] = "Compass"
    yaw: float = 0.0
    variance: float = 0.0

    def validate(self) -> None:
        if not -math.pi <= self.yaw <= math.pi:
            raise ValueError(f"yaw {self.yaw} outside [-pi, pi]")
        if self.variance < 0:
            raise ValueError("variance must be >= 0")


@dataclass
class Gps(Message):
    """Position fix x, y (m, frame map/world) with its 2x2 covariance. Simulation only."""

    TYPE: ClassVar[str] = "Gps"
    x: float = 0.0
    y: float = 0.0
    covariance: np.ndarray = array("f8", 2, 2)


@dataclass
class LaserScan(Message):
    """A planar scan, REP-117: +inf is no return within range_max, -inf an object too close to
    measure, NaN an invalid reading (ignored by the mapper and the localizer)."""

    TYPE: ClassVar[str] = "LaserScan"
    angle_min: float = 0.0
    angle_increment: float = 0.0
    range_min: float = 0.0
    range_max: float = 0.0
    ranges: np.ndarray = array("f4", None, finite=False)


@dataclass
class Odometry(Message):
    """Pose (x, y, yaw) in header.frame, body twist (vx, vy, wz) in child_frame, covariances."""

    TYPE: ClassVar[str] = "Odometry"
    child_frame: str = "base_link"
    pose: np.ndarray = array("f8", 3)
    twist: np.ndarray = array("f8", 3)
    pose_covariance: np.ndarray = array("f8", 3, 3)
    twist_covariance: np.ndarray = array("f8", 3, 3)

    def validate(self) -> None:
        if not -math.pi <= self.pose[2] <= math.pi:
            raise ValueError(f"yaw {self.pose[2]} outside [-pi, pi]")


@dataclass
class PoseEstimate(Message):
    """A pose in frame `map` with covariance, and the map -> odom correction (x, y, yaw)."""

    TYPE: ClassVar[str] = "PoseEstimate"
    pose: np.ndarray = array("f8", 3)
    covariance: np.ndarray = array("f8", 3, 3)
    map_to_odom: np.ndarray = array("f8", 3)


@dataclass
class OccupancyGrid(Message):
    """ROS-style grid: int8 cells (-1 unknown, 0..100), row 0 at the lowest y.

    `origin` is the (x, y, yaw) of cell (0, 0)'s outer corner, as in map_server YAML.
    """

    TYPE: ClassVar[str] = "OccupancyGrid"
    resolution: float = 0.05
    origin: np.ndarray = array("f8", 3)
    data: np.ndarray = array("i1", None, None)

    #: Cell sizes a map can have (m): 1 mm to 100 m. Beyond them a grid's arithmetic breaks
    #: (a clearance search of max_distance / 5e-324 cells: int(inf)).
    RESOLUTION_RANGE: ClassVar[tuple[float, float]] = (1e-3, 100.0)

    def validate(self) -> None:
        lo, hi = self.RESOLUTION_RANGE
        if not lo <= self.resolution <= hi:
            raise ValueError(f"resolution must be in [{lo}, {hi}] m, got {self.resolution!r}")
        if self.data.size and (self.data.min() < -1 or self.data.max() > 100):
            raise ValueError("cells must be -1 (unknown) or 0..100")


@dataclass
class Goal(Message):
    """A navigation goal in header.frame; command 'stop' pre-empts and halts the behaviour."""

    TYPE: ClassVar[str] = "Goal"
    COMMANDS: ClassVar[tuple[str, ...]] = ("go", "stop")
    x: float = 0.0
    y: float = 0.0
    yaw: float = number(math.nan, finite=False)  # NaN: any final heading
    command: str = "go"
    goal_id: int = 0

    def validate(self) -> None:
        if self.command not in self.COMMANDS:
            raise ValueError(f"command must be one of {self.COMMANDS}, got {self.command!r}")
        if math.isinf(self.yaw):
            raise ValueError("yaw must be a heading or NaN (any), not inf")

    def repeats(self, other: Goal | None) -> bool:
        """Whether this is `other` sent again: a "go" with the same id, place and heading.
        Senders repeat a goal until it is acknowledged; a repeat must not restart the run."""
        if other is None or self.command != "go" or other.command != "go" or self.goal_id != other.goal_id:
            return False
        same_yaw = self.yaw == other.yaw or (math.isnan(self.yaw) and math.isnan(other.yaw))
        return self.x == other.x and self.y == other.y and same_yaw


@dataclass
class Path(Message):
    """A planned path: N poses (x, y, yaw) in header.frame (normally map)."""

    TYPE: ClassVar[str] = "Path"
    poses: np.ndarray = array("f8", None, 3)
    goal_id: int = 0


@dataclass
class BehaviourStatus(Message):
    """What the active behaviour is doing, and how it ended.

    outcome: "" while running, else reached | unreachable | timed_out | aborted | no_path |
    not_localized (navigate: the localizer never found the robot on the map).
    distance_to_goal is NaN when there is no goal.
    """

    TYPE: ClassVar[str] = "BehaviourStatus"
    OUTCOMES: ClassVar[tuple[str, ...]] = (
        "", "reached", "unreachable", "timed_out", "aborted", "no_path", "not_localized"
    )
    behaviour: str = ""
    state: str = ""
    outcome: str = ""
    goal_id: int = 0
    goal: np.ndarray = array("f8", 2, finite=False)
    distance_to_goal: float = number(math.nan, finite=False)
    hit_points: np.ndarray = array("f8", None, 2)
    leave_points: np.ndarray = array("f8", None, 2)
    message: str = ""

    def validate(self) -> None:
        if self.outcome not in self.OUTCOMES:
            raise ValueError(f"outcome must be one of {self.OUTCOMES}, got {self.outcome!r}")


@dataclass
class Truth(Message):
    """Simulator ground truth, for evaluation only: pose in world, body twist."""

    TYPE: ClassVar[str] = "Truth"
    pose: np.ndarray = array("f8", 3)
    twist: np.ndarray = array("f8", 3)


@dataclass
class Contacts(Message):
    """Robot-world collisions: contacts now, cumulative contact events, clearance to the world."""

    TYPE: ClassVar[str] = "Contacts"
    active: int = 0
    events: int = 0
    points: np.ndarray = array("f8", None, 2)
    clearance: float = number(math.inf, finite=False)


@dataclass
class LoopClosure(Message):
    """A loop closure the SLAM node tried: keyframe `current` seen again from keyframe `match`.

    `relative` is the measured pose of `current` in `match`'s frame (x, y, yaw), from scan
    matching; the stamps are the two keyframes' times, so an evaluator can compare it with the
    truth. `accepted` False: rejected, and `reason` says by which test.
    """

    TYPE: ClassVar[str] = "LoopClosure"
    current: int = 0
    match: int = 0
    current_stamp: float = 0.0
    match_stamp: float = 0.0
    relative: np.ndarray = array("f8", 3)
    covariance: np.ndarray = array("f8", 3, 3)
    score: float = 0.0  # share of the scan's points that fit the older map
    accepted: bool = False
    reason: str = ""
    accepted_total: int = 0
    rejected_total: int = 0


@dataclass
class Status(Message):
    """A node's health report (driver link state, counters)."""

    TYPE: ClassVar[str] = "Status"
    LEVELS: ClassVar[tuple[str, ...]] = ("ok", "warn", "error")
    node: str = ""
    level: str = "ok"
    message: str = ""
    counters: dict[str, float] = field(default_factory=dict)

    def validate(self) -> None:
        if self.level not in self.LEVELS:
            raise ValueError(f"level must be one of {self.LEVELS}")
        for k, v in self.counters.items():
            if not isinstance(k, str) or not isinstance(v, int | float) or isinstance(v, bool):
                raise ValueError("counters must map names to numbers")


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        Clock, Twist, WheelSpeeds, Encoders, Ranges, Compass, Gps, LaserScan, Odometry,
        PoseEstimate, OccupancyGrid, Goal, Path, BehaviourStatus, Truth, Contacts, LoopClosure, Status,
    )
}

# The topic map of the design notes: key under {ns}/ -> message type.
TOPICS: dict[str, type[Message]] = {
    "clock": Clock,
    "cmd/twist": Twist,
    "cmd/wheels": WheelSpeeds,
    "sensors/encoders": Encoders,
    "sensors/sonar": Ranges,
    "sensors/ir": Ranges,
    "sensors/compass": Compass,
    "sensors/gps": Gps,
    "sensors/scan": LaserScan,
    "odom/wheel": Odometry,
    "state/pose": Odometry,
    "state/pose_map": PoseEstimate,
    "initialpose": PoseEstimate,  # "the robot is here" (frame map or odom), for fusion and the localizer
    "map": OccupancyGrid,
    "goal": Goal,
    "plan/path": Path,
    "behaviour/status": BehaviourStatus,
    "sim/truth": Truth,
    "sim/contacts": Contacts,
    "slam/loops": LoopClosure,  # every loop closure the SLAM node tried, accepted or not
    "status": Status,
}


def topic_type(topic: str) -> type[Message]:
    """Message type of a topic (without namespace); raises KeyError with the known topics."""
    base = topic.strip("/")
    if base in TOPICS:
        return TOPICS[base]
    # Per-node status topics: status/<node>
    if base.startswith("status/"):
        return Status
    raise KeyError(f"unknown topic '{topic}'; known: {', '.join(sorted(TOPICS))}")


# --------------------------------------------------------------------------- codec
@_per_class
def _arrays(cls: type[Message]) -> dict[str, ArraySpec]:
    return {f.name: f.metadata["array"] for f in fields(cls) if "array" in f.metadata}


@_per_class
def _scalars(cls: type[Message]) -> dict[str, tuple[type, bool]]:
    """name -> (python type, must be finite) for every non-array, non-header field."""
    hints = get_type_hints(cls)
    out: dict[str, tuple[type, bool]] = {}
    for f in fields(cls):
        if f.name == "header" or "array" in f.metadata:
            continue
        kind = hints[f.name]
        origin = getattr(kind, "__origin__", kind)
        out[f.name] = (origin, f.metadata.get("finite", True))
    return out


@_per_class
def _required(cls: type[Message]) -> frozenset[str]:
    return frozenset(f.name for f in fields(cls)) | {"header"}


def _check_scalars(msg: Message) -> None:
    # Values of exactly the declared type (the usual case) need no conversion: the fast
    # path skips a call per field, which is most of a small message's codec time.
    for name, (kind, finite) in _scalars(type(msg)).items():
        value = getattr(msg, name)
        if type(value) is kind and (kind is not float or not finite or math.isfinite(value)):  # type: ignore[arg-type]
            continue
        setattr(msg, name, _check_value(value, kind, finite, name))
    h = msg.header
    if type(h.stamp) is not float or not math.isfinite(h.stamp):
        h.stamp = _check_value(h.stamp, float, True, "header.stamp")
    if type(h.seq) is not int:
        h.seq = _check_value(h.seq, int, True, "header.seq")
    if type(h.frame) is not str:
        h.frame = _check_value(h.frame, str, True, "header.frame")


def _check_value(value: Any, kind: type, finite: bool, name: str) -> Any:
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"field '{name}': expected a number, got {type(value).__name__}")
        value = float(value)
        if finite and not math.isfinite(value):
            raise ValueError(f"field '{name}': NaN or inf not allowed")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"field '{name}': expected an integer, got {type(value).__name__}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"field '{name}': expected true/false, got {type(value).__name__}")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"field '{name}': expected a string, got {type(value).__name__}")
        return value
    if kind is dict:
        if not isinstance(value, dict):
            raise ValueError(f"field '{name}': expected a map, got {type(value).__name__}")
        return value
    raise TypeError(f"field '{name}': unsupported schema type {kind}")  # a schema bug, not input


def _encode_checked(msg: Message) -> bytes:
    """The reference encoder: converts and checks every field, then packs (any message)."""
    cls = type(msg)
    arrays = _arrays(cls)
    _check_scalars(msg)
    msg.validate()
    h = msg.header
    body: dict[str, Any] = {
        "type": cls.TYPE,
        "v": cls.VERSION,
        "header": {"stamp": h.stamp, "seq": h.seq, "frame": h.frame},
    }
    for name in _scalars(cls):
        body[name] = getattr(msg, name)
    for name, spec in arrays.items():
        arr = spec.coerce(getattr(msg, name), name)
        body[name] = spec.pack(arr)
    return _packer().pack(body)


def encode(msg: Message) -> bytes:
    """Serialise a message; raises ValueError if it breaks its own schema (a caller bug)."""
    return _codec(type(msg)).encode(msg)


def encoder(cls: type[Message]) -> Callable[[Message], bytes]:
    """`encode`, with the per-class lookup done once: the fastest for messages of `cls`."""
    return _codec(cls).encode


_HEADER_KEYS = frozenset({"stamp", "seq", "frame"})
_unpackb = msgpack.unpackb


def _unpack(payload: bytes | bytearray | memoryview) -> Any:
    try:
        return _unpackb(payload if type(payload) is bytes else bytes(payload), raw=False,
                        strict_map_key=True, use_list=True)
    except Exception as exc:  # msgpack raises many types on garbage: fold them into one
        raise _not_msgpack(exc) from None


def _not_msgpack(exc: Exception) -> DecodeError:
    return DecodeError(f"not a msgpack message: {exc.__class__.__name__}: {exc}")


def _decode_checked(body: Any) -> Message:
    """The reference decoder of an unpacked body: every check, with a precise message."""
    if not isinstance(body, dict):
        raise DecodeError(f"expected a msgpack map, got {type(body).__name__}")
    type_name = body.get("type")
    cls = MESSAGE_TYPES.get(type_name) if isinstance(type_name, str) else None
    if cls is None:
        raise DecodeError(f"unknown message type {type_name!r}")
    version = body.get("v")
    if version != cls.VERSION:
        raise DecodeError(f"{cls.TYPE}: schema version {version!r}, this build speaks {cls.VERSION}")
    required = _required(cls)
    if len(body) != len(required) + 2 or not required <= body.keys():  # else: exactly the fields
        keys = set(body) - {"type", "v"}
        if keys - required:
            raise DecodeError(f"{cls.TYPE}: unknown field(s) {sorted(keys - required)}")
        if required - keys:
            raise DecodeError(f"{cls.TYPE}: missing field(s) {sorted(required - keys)}")
    header = body["header"]
    if not isinstance(header, dict) or header.keys() != _HEADER_KEYS:
        raise DecodeError(f"{cls.TYPE}: header must have exactly stamp, seq, frame")
    kwargs: dict[str, Any] = {}
    for name, spec in _arrays(cls).items():
        kwargs[name] = spec.unpack(body[name], name)
    for name in _scalars(cls):
        kwargs[name] = body[name]
    msg = cls.__new__(cls)
    msg.header = Header(header["stamp"], header["seq"], header["frame"])
    for name, value in kwargs.items():
        setattr(msg, name, value)
    try:
        _check_scalars(msg)
        msg.validate()
    except ValueError as exc:
        raise DecodeError(f"{cls.TYPE}: {exc}") from exc
    except (TypeError, AttributeError, IndexError) as exc:
        raise DecodeError(f"{cls.TYPE}: invalid value: {exc}") from exc
    return msg


def _decode_body(body: Any) -> Message:
    if type(body) is dict:
        type_name = body.get("type")
        cls = MESSAGE_TYPES.get(type_name) if type(type_name) is str else None
        if cls is not None:
            return _codec(cls).decode_body(body)
    return _decode_checked(body)


def decode(payload: bytes | bytearray | memoryview) -> Message:
    """Parse and validate any omnizen message; every failure is a DecodeError."""
    return _decode_body(_unpack(payload))


def decoder(cls: type[M]) -> Callable[[bytes | bytearray | memoryview], M]:
    """`cls.decode` with the per-class lookups done once (what subscribers call)."""
    if MESSAGE_TYPES.get(cls.TYPE) is cls:
        return _codec(cls).decode  # type: ignore[return-value]
    return lambda payload: _typed(cls, decode(payload))


_decoders = _per_class(decoder)


def _typed(cls: type[M], msg: Message) -> M:
    if not isinstance(msg, cls):
        raise DecodeError(f"expected a {cls.TYPE} message, got {msg.TYPE}")
    return msg


# --------------------------------------------------------------------------- fast paths
# The reference codec above reflects over the schema for each message. The fast paths
# below are compiled once per class into straight-line code (as dataclasses compile their
# __init__) and handle the common case themselves: every value of exactly its declared
# type, finite where it must be, arrays of the declared dtype and shape. For anything else,
# valid or not, they hand the message or body to the reference path, which converts it or
# raises its precise error: what is accepted and refused is the reference's, unchanged.
# tests/stack/test_msgs_fast_path.py checks that both agree.

_tls = threading.local()  # one msgpack Packer per thread (a Packer is not thread-safe)


def _packer() -> msgpack.Packer:
    try:
        packer: msgpack.Packer = _tls.packer
    except AttributeError:
        packer = _tls.packer = msgpack.Packer(use_bin_type=True)
    return packer


_SMALL = 16  # float arrays up to this many values are summed in Python (no numpy call)
_SUM_FORMATS: dict[tuple[str, int], str] = {("f", 8): "d", ("f", 4): "f"}  # memoryview formats


def _fast_array_unpacker(spec: ArraySpec, name: str) -> Callable[[Any], np.ndarray]:
    """Unpack `{s, b}` quickly when it is plainly right; else the checked `spec.unpack`."""
    slow = spec.unpack
    dims = spec.shape
    ndim = len(dims)
    native = spec.native
    itemsize = native.itemsize
    check_finite = spec.finite and native.kind == "f"
    fmt: Any = _SUM_FORMATS.get((native.kind, itemsize))
    if spec.wire != native or ndim not in (1, 2) or (check_finite and not fmt):
        return lambda obj: slow(obj, name)
    d0, d1 = dims[0], dims[-1]
    frombuffer, isfinite, np_isfinite = np.frombuffer, math.isfinite, np.isfinite

    def unpack(obj: Any) -> np.ndarray:
        if type(obj) is dict and len(obj) == 2:
            shape, raw = obj.get("s"), obj.get("b")
            if type(raw) is bytes and type(shape) is list and len(shape) == ndim:
                n = shape[0]
                m = shape[1] if ndim == 2 else 1
                if (type(n) is int and type(m) is int and n >= 0 and m >= 0
                        and (d0 is None or n == d0) and (ndim == 1 or d1 is None or m == d1)
                        and len(raw) == n * m * itemsize and len(raw) <= MAX_ARRAY_BYTES):
                    flat = frombuffer(raw, native)  # native == wire here (little-endian host)
                    arr = (flat.reshape(shape) if ndim == 2 else flat).copy()
                    # A finite sum means finite values; a sum can also overflow, so not
                    # finite means: check each value.
                    if check_finite and not (n * m <= _SMALL and isfinite(sum(memoryview(raw).cast(fmt)))) \
                            and not np_isfinite(arr).all():
                        raise DecodeError(f"field '{name}': NaN or inf not allowed")
                    return arr
        return slow(obj, name)

    return unpack


def _fast_array_packer(spec: ArraySpec) -> Callable[[Any], dict[str, Any] | None]:
    """Pack an ndarray of exactly the declared dtype and shape; None for anything else."""
    dims = spec.shape
    ndim = len(dims)
    native = spec.native
    check_finite = spec.finite and native.kind == "f"
    fmt: Any = _SUM_FORMATS.get((native.kind, native.itemsize))
    if native != spec.wire or ndim not in (1, 2) or (check_finite and not fmt):
        return lambda value: None
    known = tuple(d for d in dims if d is not None)
    fixed = known if len(known) == ndim else None
    fixed_list = list(dims)
    count = math.prod(fixed) if fixed else 0
    d1 = dims[-1]
    isfinite, np_isfinite, ndarray = math.isfinite, np.isfinite, np.ndarray

    def pack(value: Any) -> dict[str, Any] | None:
        if type(value) is not ndarray or (value.dtype is not native and value.dtype != native):
            return None
        sh = value.shape
        if fixed is not None:
            if sh != fixed:
                return None
            raw = value.tobytes()
            if check_finite and not (count <= _SMALL and isfinite(sum(memoryview(raw).cast(fmt)))) \
                    and not np_isfinite(value).all():
                return None
            return {"s": fixed_list, "b": raw}
        if len(sh) != ndim or (ndim == 2 and d1 is not None and sh[1] != d1) or dims[0] is not None:
            return None
        if check_finite and not np_isfinite(value).all():
            return None
        return {"s": list(sh), "b": value.tobytes()}

    return pack


@dataclass(frozen=True)
class _Codec:
    """A class's codec, fast paths first. `encode` takes any message (others go to their
    own class's codec); `decode_body` a body whose type is this class's; `decode` bytes,
    refusing other types."""

    encode: Callable[[Message], bytes]
    decode_body: Callable[[dict[str, Any]], Message]
    decode: Callable[[bytes | bytearray | memoryview], Message]


_SCALAR_TYPE_NAMES = {float: "float", int: "int", str: "str", bool: "bool", dict: "dict"}


@_per_class
def _codec(cls: type[Message]) -> _Codec:
    scalars = _scalars(cls)
    arrays = _arrays(cls)

    def decode_other(body: Any) -> Message:  # not a body of this type: the reference decides
        return _typed(cls, _decode_checked(body))

    if any(kind not in _SCALAR_TYPE_NAMES for kind, _ in scalars.values()):
        return _Codec(_encode_checked, _decode_checked, lambda payload: decode_other(_unpack(payload)))
    env: dict[str, Any] = {
        "cls": cls, "Header": Header, "new": object.__new__, "isfinite": math.isfinite,
        "DecodeError": DecodeError, "tls": _tls, "new_packer": _packer, "unpackb": _unpackb,
        "not_msgpack": _not_msgpack, "checked_encode": _encode_checked, "encode": encode,
        "checked_decode": _decode_checked, "decode_other": decode_other,
    }
    for name, spec in arrays.items():
        env[f"unpack_{name}"] = _fast_array_unpacker(spec, name)
        env[f"pack_{name}"] = _fast_array_packer(spec)
    names = [*scalars, *arrays]  # wire order: type, v, header, scalars, arrays
    types = [f"type(f_{n}) is {_SCALAR_TYPE_NAMES[k]}" for n, (k, _) in scalars.items()]
    finite = ["_stamp", *(f"f_{n}" for n, (k, fin) in scalars.items() if k is float and fin)]
    # A sum of finite floats is finite unless it overflows (then the reference path decides).
    scalar_test = " and ".join(["type(_stamp) is float", "type(_seq) is int", "type(_frame) is str",
                                *types, f"isfinite({' + '.join(finite)})"])
    validates = cls.validate is not Message.validate
    core = [  # body checks and construction, shared by decode_body and decode
        "    try:",
        "        _v = _body['v']",
        "        _hd = _body['header']",
        *(f"        f_{n} = _body[{n!r}]" for n in names),
        "    except KeyError:",
        "        return checked_decode(_body)",
        f"    if len(_body) != {3 + len(names)} or type(_v) is not int or _v != {cls.VERSION}"
        " or type(_hd) is not dict or len(_hd) != 3:",
        "        return checked_decode(_body)",
        "    try:",
        "        _stamp = _hd['stamp']",
        "        _seq = _hd['seq']",
        "        _frame = _hd['frame']",
        "    except KeyError:",
        "        return checked_decode(_body)",
        f"    if not ({scalar_test}):",
        "        return checked_decode(_body)",
        *(f"    f_{n} = unpack_{n}(f_{n})" for n in arrays),
        "    _h = new(Header)",
        "    _h.stamp = _stamp",
        "    _h.seq = _seq",
        "    _h.frame = _frame",
        "    _m = new(cls)",
        "    _m.header = _h",
        *(f"    _m.{n} = f_{n}" for n in (f.name for f in fields(cls) if f.name != "header")),
    ]
    if validates:
        core += [
            "    try:",
            "        _m.validate()",
            "    except ValueError as exc:",
            f"        raise DecodeError(f'{cls.TYPE}: {{exc}}') from exc",
            "    except (TypeError, AttributeError, IndexError) as exc:",
            f"        raise DecodeError(f'{cls.TYPE}: invalid value: {{exc}}') from exc",
        ]
    core.append("    return _m")
    packed = ["'header': {'stamp': _stamp, 'seq': _seq, 'frame': _frame}",
              *(f"{n!r}: f_{n}" for n in scalars), *(f"{n!r}: p_{n}" for n in arrays)]
    source = [
        "def decode_body(_body):",
        *core,
        "",
        "def decode(_payload):",
        "    try:",
        "        _body = unpackb(_payload if type(_payload) is bytes else bytes(_payload), raw=False,"
        " strict_map_key=True, use_list=True)",
        "    except Exception as exc:",
        "        raise not_msgpack(exc) from None",
        f"    if type(_body) is not dict or _body.get('type') != {cls.TYPE!r}:",
        "        return decode_other(_body)",
        *core,
        "",
        "def encode_message(_m):",
        "    if type(_m) is not cls:",
        "        return encode(_m)",
        "    _h = _m.header",
        "    if type(_h) is not Header:",
        "        return checked_encode(_m)",
        "    _stamp = _h.stamp",
        "    _seq = _h.seq",
        "    _frame = _h.frame",
        *(f"    f_{n} = _m.{n}" for n in scalars),
        f"    if not ({scalar_test}):",
        "        return checked_encode(_m)",
        *(line for n in arrays for line in (f"    p_{n} = pack_{n}(_m.{n})", f"    if p_{n} is None:",
                                              "        return checked_encode(_m)")),
        *(["    _m.validate()"] if validates else []),
        "    try:",
        "        _pk = tls.packer",
        "    except AttributeError:",
        "        _pk = new_packer()",
        f"    return _pk.pack({{'type': {cls.TYPE!r}, 'v': {cls.VERSION}, {', '.join(packed)}}})",
    ]
    exec(compile("\n".join(source) + "\n", f"<omnizen codec {cls.TYPE}>", "exec"), env)
    return _Codec(env["encode_message"], env["decode_body"], env["decode"])


def default_fields(cls: type[Message]) -> dict[str, Any]:
    """Field name -> default value, for help texts."""
    out: dict[str, Any] = {}
    for f in fields(cls):
        if f.default is not MISSING:
            out[f.name] = f.default
        elif f.default_factory is not MISSING:
            out[f.name] = f.default_factory()
    return out
