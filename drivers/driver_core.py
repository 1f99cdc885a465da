"""The driver's pure core: bytes from the firmware in, readings out; commands in, bytes out.

No I/O and no clock of its own: the caller passes `now` (seconds, any monotonic clock) and
ships the returned bytes. The link goes through these states::

    DISCONNECTED --on_connected--> HANDSHAKING --HELLO_ACK ok--> STREAMING
         ^                             |   ^                        |
         |        HELLO_ACK mismatch   v   |  silent > link_timeout |
         +--- (caller reopens) --- MISMATCH +-----------------------+
         +--- no answer for reopen_after (request_reconnect) -------+

Safety rules kept here, not in the node: wheel setpoints are only sent while STREAMING,
they are refreshed often enough to feed the firmware watchdog, and when commands stop for
longer than `deadman` the core sends STOP once and no more motion until a new command.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from omnizen.drivers.ir_model import IrModel
from omnizen.drivers.protocol import DecoderStats, Frame, FrameDecoder, ProtocolSpec, seq_gap
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.robot import RobotSpec
from omnizen.stack.core.sonar import sonar_timing
from omnizen.stack.runtime.params import param

FloatArray = npt.NDArray[np.float64]


class LinkState(enum.Enum):
    DISCONNECTED = "disconnected"
    HANDSHAKING = "handshaking"
    STREAMING = "streaming"
    MISMATCH = "mismatch"  # the firmware answered, but for another protocol or robot


@dataclass(frozen=True)
class DriverConfig:
    """Timing of the link and safety logic (seconds)."""

    handshake_retry: float = 0.2  # HELLO resend period while handshaking
    link_timeout: float = 0.5  # streaming with nothing received for this long: link lost
    reopen_after: float = 2.0  # handshaking without an answer for this long: reopen the port
    deadman: float = param(0.5, "s of cmd/wheels silence before STOP (no more motion)")
    setpoint_period: float = 0.05  # resend the current setpoint (firmware watchdog is 250 ms)
    setpoint_min_interval: float = 0.01  # at most this often on command bursts
    ping_period: float = 1.0
    speed_window: float = 0.04  # wheel speeds are count differences over about this long
    backoff_initial: float = 0.25  # reconnect delays double from here...
    backoff_max: float = 4.0  # ...up to here
    # An ENCODERS frame whose counts imply a wheel this many times faster than the robot's
    # max_wheel_speed is corrupt (a CRC passes one bad frame in 65536): it is rejected.
    implausible_speed_factor: float = 5.0
    rejects_before_rebase: int = 3  # ...unless this many in a row: the counts jumped for good

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"DriverConfig.{name} = {value!r}: expected a positive number")


# ----------------------------------------------------------------------------- readings
@dataclass(frozen=True)
class Handshake:
    protocol_version: int
    firmware_build: int
    layout_hash: int
    geometry_hash: int
    wheels: int
    sonars: int
    irs: int
    reset_cause: int


@dataclass(frozen=True)
class EncoderReading:
    """Wheel angles (rad, continuous across reconnects) and speeds (rad/s)."""

    time: float  # host time the frame arrived
    fw_time_us: int  # firmware timestamp, unwrapped to 64 bits
    counts: npt.NDArray[np.int64]
    angles: FloatArray
    speeds: FloatArray


@dataclass(frozen=True)
class RangeReading:
    """Sonar or IR ranges (m); invalid beams read max_range.

    `beam_ages[i]`: how long before the frame was sent beam i was measured. The firmware
    pings the sonars one per slot and sends the cycle when the last one is read, so sonar i
    is (count - i) slots old (`SonarTiming.ping_offsets`); the IR ADCs are read as the
    frame is built (0).
    """

    kind: str  # "sonar" or "ir"
    time: float
    fw_time_us: int
    ranges: FloatArray
    valid: npt.NDArray[np.bool_]
    beam_ages: FloatArray


@dataclass(frozen=True)
class CompassReading:
    time: float
    fw_time_us: int
    heading: float  # rad, wrapped


@dataclass(frozen=True)
class FirmwareStatus:
    time: float
    faults: int
    fault_names: tuple[str, ...]
    stall_mask: int
    rx_frames: int
    rx_crc_errors: int
    rx_bad_frames: int
    battery_mv: int
    loop_max_us: int


@dataclass(frozen=True)
class LinkEvent:
    """A change worth telling the user about (state change, mismatch, firmware fault)."""

    time: float
    state: LinkState
    level: str  # "info", "warn", "error"
    message: str


Reading = EncoderReading | RangeReading | CompassReading | FirmwareStatus | LinkEvent


class Backoff:
    """Reconnect delays: initial, doubling, capped; reset after a good handshake."""

    def __init__(self, initial: float, maximum: float) -> None:
        self.initial, self.maximum = initial, maximum
        self._next = initial

    def next_delay(self) -> float:
        delay = self._next
        self._next = min(self._next * 2.0, self.maximum)
        return delay

    def reset(self) -> None:
        self._next = self.initial


@dataclass
class LinkCounters:
    """Counters the node publishes in its status; decoder errors live in `decoder`."""

    connects: int = 0
    handshakes: int = 0
    links_lost: int = 0
    rx_lost: int = 0  # firmware frames missing by sequence number
    tx_frames: int = 0
    setpoints_sent: int = 0
    stops_sent: int = 0
    deadman_trips: int = 0
    rx_rejected: int = 0  # frames that decoded but carried impossible values (dropped)
    decoder: DecoderStats = field(default_factory=DecoderStats)


class _Unwrapper:
    """Extends a wrapping unsigned/signed counter of `bits` bits to an unbounded integer."""

    def __init__(self, bits: int, signed: bool) -> None:
        self.mod = 1 << bits
        self.signed = signed
        self.last: np.ndarray | None = None
        self.total: np.ndarray | None = None

    def __call__(self, raw: Sequence[int]) -> npt.NDArray[np.int64]:
        r = np.asarray(raw, dtype=np.int64)
        if self.last is None or self.total is None:
            self.total = r.copy()
        else:
            d = np.mod(r - self.last, self.mod)
            self.total = self.total + np.where(d >= self.mod // 2, d - self.mod, d)
        self.last = r
        return self.total.copy()


# ----------------------------------------------------------------------------- the core
class DriverCore:
    """Link state machine, frame -> reading conversion, setpoint and deadman logic."""

    def __init__(
        self,
        spec: ProtocolSpec,
        robot: RobotSpec,
        config: DriverConfig | None = None,
        ir_model: IrModel | None = None,
    ) -> None:
        self.spec = spec
        self.robot = robot
        self.config = config or DriverConfig()
        self.ir_model = ir_model or IrModel()
        self.rad_per_count = 2.0 * math.pi / robot.counts_per_wheel_rev
        self._beam_ages = {"sonar": sonar_timing(robot.sonar).ping_offsets(), "ir": np.zeros(robot.ir.count)}
        self.counters = LinkCounters()
        self.backoff = Backoff(self.config.backoff_initial, self.config.backoff_max)
        self.state = LinkState.DISCONNECTED
        self.handshake: Handshake | None = None
        self.fw_status: FirmwareStatus | None = None
        self.request_reconnect = False  # the caller should close and reopen the port
        self.latencies: deque[float] = deque(maxlen=200)  # ping round trips, s
        self._decoder = FrameDecoder(spec)
        self.counters.decoder = self._decoder.stats
        self._tx_seq = 0
        self._rx_seq: int | None = None
        self._state_since = 0.0
        self._last_rx = 0.0
        self._last_hello = -math.inf
        self._last_ping = -math.inf
        self._pings: dict[int, float] = {}
        self._command: FloatArray | None = None  # active wheel command, rad/s
        self._last_command = -math.inf
        self._last_setpoint = -math.inf
        self._events: list[Reading] = []
        # Encoder angles stay continuous across reconnects and firmware resets.
        self._angle_base = np.zeros(len(robot.wheel_angles))
        self._last_angles = np.zeros(len(robot.wheel_angles))
        self._counts: _Unwrapper = _Unwrapper(32, True)
        self._fw_clock: _Unwrapper = _Unwrapper(32, False)
        self._speed_hist: deque[tuple[int, npt.NDArray[np.int64]]] = deque()
        self._first_counts: npt.NDArray[np.int64] | None = None
        self._fault_word = 0
        self._rejects_in_row = 0
        self._max_count_rate = (self.config.implausible_speed_factor * robot.max_wheel_speed / self.rad_per_count)

    # -------------------------------------------------------------- transport events
    def on_connected(self, now: float) -> bytes:
        """The port is open: start the handshake. Returns the bytes to send."""
        self.counters.connects += 1
        self._decoder.reset()
        self.request_reconnect = False
        self._enter(LinkState.HANDSHAKING, now, "info", "port open, handshaking")
        return self._hello(now)

    def on_disconnected(self, now: float, reason: str) -> None:
        """The port closed or failed; the caller reconnects after `backoff.next_delay()`."""
        if self.state is LinkState.STREAMING:
            self.counters.links_lost += 1
        self._enter(LinkState.DISCONNECTED, now, "warn", f"link lost: {reason}")
        self.request_reconnect = False

    # -------------------------------------------------------------- inputs
    def command(self, speeds: Sequence[float] | FloatArray, now: float) -> bytes:
        """A new wheel speed command (rad/s). Returns a SETPOINT frame unless rate-limited."""
        w = np.asarray(speeds, dtype=np.float64)
        if w.shape != (len(self.robot.wheel_angles),) or not np.all(np.isfinite(w)):
            raise ValueError(f"expected {len(self.robot.wheel_angles)} finite wheel speeds, got {speeds!r}")
        limit = self.robot.max_wheel_speed
        self._command = np.clip(w, -limit, limit)
        self._last_command = now
        if now - self._last_setpoint >= self.config.setpoint_min_interval:
            return self._setpoint(now)
        return b""

    def stop(self, now: float, reason: str = "user") -> bytes:
        """Drop the active command and tell the firmware to stop (if the link is up)."""
        self._command = None
        if self.state is not LinkState.STREAMING:
            return b""
        self.counters.stops_sent += 1
        return self._frame("stop", reason=self.spec.values[f"stop_{reason}"])

    def feed(self, data: bytes, now: float) -> list[Reading]:
        """Bytes from the port -> readings and link events, in arrival order."""
        for frame in self._decoder.feed(data):
            self._last_rx = now
            self.counters.rx_lost += seq_gap(self._rx_seq, frame.seq)
            self._rx_seq = frame.seq
            self._dispatch(frame, now)
        out, self._events = self._events, []
        return out

    def poll(self, now: float) -> bytes:
        """Call often (≥ 50 Hz): handshake retries, setpoint refresh, deadman, pings, timeouts."""
        cfg = self.config
        out = b""
        if self.state is LinkState.HANDSHAKING:
            if now - self._state_since > cfg.reopen_after:
                self.request_reconnect = True
            elif now - self._last_hello >= cfg.handshake_retry:
                out += self._hello(now)
        elif self.state is LinkState.MISMATCH:
            if now - self._last_hello >= cfg.reopen_after:  # reflashed firmware answers again
                out += self._hello(now)
        elif self.state is LinkState.STREAMING:
            if now - self._last_rx > cfg.link_timeout:
                self.counters.links_lost += 1
                self._enter(LinkState.HANDSHAKING, now, "warn", f"link silent for {cfg.link_timeout} s")
                return self._hello(now)
            if self._command is not None:
                if now - self._last_command > cfg.deadman:
                    self.counters.deadman_trips += 1
                    self._event(now, "warn", f"deadman: no wheel command for {cfg.deadman} s, stopping")
                    out += self.stop(now, "deadman")
                elif now - self._last_setpoint >= cfg.setpoint_period:
                    out += self._setpoint(now)
            if now - self._last_ping >= cfg.ping_period:
                out += self._ping(now)
        return out

    def drain_events(self) -> list[Reading]:
        """Events raised outside `feed` (state changes from poll/on_connected/on_disconnected)."""
        out, self._events = self._events, []
        return out

    @property
    def moving(self) -> bool:
        """True while a wheel command is active (setpoints are being sent)."""
        return self._command is not None and self.state is LinkState.STREAMING

    # -------------------------------------------------------------- frames out
    def _frame(self, name: str, **values: object) -> bytes:
        seq = self._tx_seq
        self._tx_seq = (self._tx_seq + 1) & 0xFF
        self.counters.tx_frames += 1
        return self.spec.encode(name, seq, values)

    def _hello(self, now: float) -> bytes:
        self._last_hello = now
        return self._frame("hello", protocol_version=self.spec.version)

    def _setpoint(self, now: float) -> bytes:
        if self.state is not LinkState.STREAMING or self._command is None:
            return b""
        self._last_setpoint = now
        self.counters.setpoints_sent += 1
        return self._frame("setpoint", wheel_speed=tuple(self._command))

    def _ping(self, now: float) -> bytes:
        self._last_ping = now
        token = int(now * 1e6) & 0xFFFFFFFF
        self._pings[token] = now
        if len(self._pings) > 16:  # unanswered pings: forget the oldest
            del self._pings[next(iter(self._pings))]
        return self._frame("ping", token=token)

    # -------------------------------------------------------------- frames in
    def _dispatch(self, frame: Frame, now: float) -> None:
        if frame.name == "hello_ack":
            self._on_hello_ack(frame, now)
        elif self.state is not LinkState.STREAMING:
            return  # data from before the handshake (or a mismatched firmware): ignore
        elif frame.name == "encoders":
            reading = self._on_encoders(frame, now)
            if reading is not None:
                self._events.append(reading)
        elif frame.name == "sonar":
            mm = np.asarray(frame["range_mm"], dtype=np.float64)
            ok = mm != self.spec.values["sonar_no_echo"]
            self._events.append(self._ranges("sonar", frame, now, mm * 1e-3, ok))
        elif frame.name == "ir":
            adc = frame["adc"]
            if max(adc) > self.ir_model.adc_max:  # beyond the ADC's full scale: not a reading
                self.counters.rx_rejected += 1
                return
            r = self.ir_model.to_range(adc)
            self._events.append(self._ranges("ir", frame, now, r, np.isfinite(r)))
        elif frame.name == "compass":
            heading = wrap_angle(float(frame["heading"]))
            self._events.append(CompassReading(now, self._fw_time(frame), heading))
        elif frame.name == "status":
            self._on_status(frame, now)
        elif frame.name == "pong":
            sent = self._pings.pop(frame["token"], None)
            if sent is not None:
                self.latencies.append(now - sent)

    def _on_hello_ack(self, frame: Frame, now: float) -> None:
        hs = Handshake(**frame.values)
        problems = []
        if hs.protocol_version != self.spec.version:
            problems.append(f"protocol version {hs.protocol_version} != {self.spec.version}")
        if hs.layout_hash != self.spec.layout_hash():
            problems.append(f"frame layout hash {hs.layout_hash:#010x} != {self.spec.layout_hash():#010x}")
        if hs.geometry_hash != self.robot.geometry_hash():
            problems.append(
                f"geometry hash {hs.geometry_hash:#010x} != {self.robot.geometry_hash():#010x} "
                f"of {self.robot.source or 'robot.toml'}: reflash the firmware built for this robot"
            )
        counts = (hs.wheels, hs.sonars, hs.irs)
        expected = (len(self.robot.wheel_angles), self.robot.sonar.count, self.robot.ir.count)
        if counts != expected:
            problems.append(f"wheel/sonar/IR counts {counts} != {expected}")
        self.handshake = hs
        if problems:
            if self.state is not LinkState.MISMATCH:
                self._enter(LinkState.MISMATCH, now, "error", "firmware mismatch: " + "; ".join(problems))
            return
        if self.state is LinkState.STREAMING:
            return  # a duplicate answer to a retried HELLO
        self.counters.handshakes += 1
        self.backoff.reset()
        self._rebase_encoders()
        causes = [n for n, b in self.spec.reset_cause.items() if hs.reset_cause >> b & 1]
        self._enter(
            LinkState.STREAMING,
            now,
            "info",
            f"handshake ok: protocol {hs.protocol_version}, firmware build {hs.firmware_build:#010x}, "
            f"reset cause {'+'.join(causes) or 'none'}",
        )
        self._last_rx = now
        self._last_setpoint = -math.inf  # a live command is resent at the next poll

    def _rebase_encoders(self) -> None:
        """Counts restart (new firmware session): keep angles continuous from the last ones."""
        self._angle_base = self._last_angles.copy()
        self._counts = _Unwrapper(32, True)
        self._fw_clock = _Unwrapper(32, False)
        self._speed_hist.clear()
        self._first_counts = None

    def _fw_time(self, frame: Frame) -> int:
        return int(self._fw_clock([frame["time_us"]])[0])

    def _on_encoders(self, frame: Frame, now: float) -> EncoderReading | None:
        """The reading of an ENCODERS frame; None (counted in `rx_rejected`) if its counts
        moved faster than any wheel can since the last one. After `rejects_before_rebase`
        of those in a row the counts are taken as a new start (angles stay continuous)."""
        if self._implausible_counts(frame):
            self._rejects_in_row += 1
            if self._rejects_in_row < self.config.rejects_before_rebase:
                self.counters.rx_rejected += 1
                return None
            self._rebase_encoders()
        self._rejects_in_row = 0
        t_us = self._fw_time(frame)
        counts = self._counts(frame["counts"])
        if self._first_counts is None:
            self._first_counts = counts.copy()
        angles = self._angle_base + (counts - self._first_counts) * self.rad_per_count
        self._last_angles = angles
        hist = self._speed_hist
        hist.append((t_us, counts))
        window_us = self.config.speed_window * 1e6
        while len(hist) > 2 and t_us - hist[1][0] >= window_us:
            hist.popleft()
        t0, c0 = hist[0]
        dt = (t_us - t0) * 1e-6
        speeds = (counts - c0) * (self.rad_per_count / dt) if dt > 0 else np.zeros(len(angles))
        return EncoderReading(now, t_us, counts, angles, speeds)

    def _implausible_counts(self, frame: Frame) -> bool:
        """Whether the frame's counts, against the last accepted ones, need an impossible speed."""
        if not self._speed_hist or self._counts.last is None or self._fw_clock.last is None:
            return False
        d_counts = np.asarray(frame["counts"], dtype=np.int64) - self._counts.last
        d_counts = np.mod(d_counts + (1 << 31), 1 << 32) - (1 << 31)  # the wrap-around difference
        d_us = (int(frame["time_us"]) - int(self._fw_clock.last[0])) % (1 << 32)
        # A frame period at least (10 ms), so a burst of frames with equal stamps is judged fairly.
        dt = max(d_us * 1e-6, self.spec.timing.get("encoder_period_ms", 10) * 1e-3)
        return bool(np.max(np.abs(d_counts)) > self._max_count_rate * dt)

    def _ranges(
        self, kind: str, frame: Frame, now: float, ranges: FloatArray, ok: npt.NDArray[np.bool_]
    ) -> RangeReading:
        sensor = self.robot.sonar if kind == "sonar" else self.robot.ir
        valid = ok & (ranges >= sensor.min_range) & (ranges <= sensor.max_range)
        return RangeReading(kind, now, self._fw_time(frame), np.where(valid, ranges, sensor.max_range), valid,
                            self._beam_ages[kind])

    def _on_status(self, frame: Frame, now: float) -> None:
        v = frame.values
        status = FirmwareStatus(
            time=now,
            faults=v["faults"],
            fault_names=tuple(self.spec.fault_names(v["faults"])),
            stall_mask=v["stall_mask"],
            rx_frames=v["rx_frames"],
            rx_crc_errors=v["rx_crc_errors"],
            rx_bad_frames=v["rx_bad_frames"],
            battery_mv=v["battery_mv"],
            loop_max_us=v["loop_max_us"],
        )
        self.fw_status = status
        changed = status.faults ^ self._fault_word
        if changed:
            raised = self.spec.fault_names(changed & status.faults)
            cleared = self.spec.fault_names(changed & ~status.faults)
            text = ", ".join([f"+{n}" for n in raised] + [f"-{n}" for n in cleared])
            serious = set(raised) - {"watchdog", "stopped"}
            self._event(now, "warn" if serious else "info", f"firmware faults {text}")
            self._fault_word = status.faults
        self._events.append(status)

    # -------------------------------------------------------------- state
    def _enter(self, state: LinkState, now: float, level: str, message: str) -> None:
        self.state = state
        self._state_since = now
        self._rx_seq = None
        if state is not LinkState.STREAMING:
            self._fault_word = 0
        self._event(now, level, message)

    def _event(self, now: float, level: str, message: str) -> None:
        self._events.append(LinkEvent(now, self.state, level, message))
