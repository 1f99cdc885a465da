"""DriverCore without I/O: handshake, conversions, deadman, link loss, reconnect."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from omnizen.drivers.driver_core import (
    Backoff,
    CompassReading,
    DriverConfig,
    DriverCore,
    EncoderReading,
    FirmwareStatus,
    LinkEvent,
    LinkState,
    RangeReading,
)
from omnizen.drivers.ir_model import IrModel
from omnizen.drivers.protocol import Frame, FrameDecoder, load_spec
from omnizen.stack.core.robot import load_robot

ROBOT = load_robot()
SPEC = load_spec()
CPR = ROBOT.counts_per_wheel_rev


class FakeFirmware:
    """Builds firmware frames and decodes what the core sends."""

    def __init__(self, geometry_hash: int | None = None) -> None:
        self.seq = 0
        self.geometry_hash = ROBOT.geometry_hash() if geometry_hash is None else geometry_hash
        self.decoder = FrameDecoder(SPEC)

    def frame(self, name: str, **values: object) -> bytes:
        self.seq = (self.seq + 1) & 0xFF
        return SPEC.encode(name, self.seq, values)

    def hello_ack(self, **over: object) -> bytes:
        values: dict[str, object] = dict(
            protocol_version=SPEC.version,
            firmware_build=0x1234,
            layout_hash=SPEC.layout_hash(),
            geometry_hash=self.geometry_hash,
            wheels=3,
            sonars=ROBOT.sonar.count,
            irs=ROBOT.ir.count,
            reset_cause=1,
        )
        values.update(over)
        return self.frame("hello_ack", **values)

    def encoders(self, t_us: int, counts: tuple[int, int, int]) -> bytes:
        return self.frame("encoders", time_us=t_us & 0xFFFFFFFF, counts=counts)

    def status(self, faults: int = 0) -> bytes:
        return self.frame(
            "status", time_us=0, faults=faults, stall_mask=0, rx_frames=0, rx_crc_errors=0,
            rx_bad_frames=0, battery_mv=12000, loop_max_us=100,
        )

    def sent(self, data: bytes) -> list[Frame]:
        return self.decoder.feed(data)


def streaming_core(config: DriverConfig | None = None) -> tuple[DriverCore, FakeFirmware]:
    core = DriverCore(SPEC, ROBOT, config)
    fw = FakeFirmware()
    hello = fw.sent(core.on_connected(0.0))
    assert [f.name for f in hello] == ["hello"] and hello[0]["protocol_version"] == SPEC.version
    core.feed(fw.hello_ack(), 0.01)
    assert core.state is LinkState.STREAMING
    return core, fw


def names(frames: list[Frame]) -> list[str]:
    return [f.name for f in frames]


def test_handshake_reaches_streaming_and_reports_it() -> None:
    core = DriverCore(SPEC, ROBOT)
    fw = FakeFirmware()
    core.on_connected(0.0)
    events = [e for e in core.drain_events() + core.feed(fw.hello_ack(), 0.01) if isinstance(e, LinkEvent)]
    assert [e.state for e in events] == [LinkState.HANDSHAKING, LinkState.STREAMING]
    assert "handshake ok" in events[-1].message
    assert core.handshake is not None and core.handshake.firmware_build == 0x1234
    assert core.counters.handshakes == 1


def test_geometry_mismatch_blocks_motion_and_names_the_hash() -> None:
    core = DriverCore(SPEC, ROBOT)
    fw = FakeFirmware(geometry_hash=0xDEADBEEF)
    core.on_connected(0.0)
    events = core.feed(fw.hello_ack(), 0.01)
    assert core.state is LinkState.MISMATCH
    error = [e for e in events if isinstance(e, LinkEvent) and e.level == "error"]
    assert error and "0xdeadbeef" in error[0].message and "geometry" in error[0].message
    assert fw.sent(core.command([1.0, 1.0, 1.0], 0.02)) == []
    assert "setpoint" not in names(fw.sent(core.poll(0.1)))


def test_protocol_and_count_mismatch_are_detected() -> None:
    for over in ({"protocol_version": SPEC.version + 1}, {"irs": 4}, {"layout_hash": 1}):
        core = DriverCore(SPEC, ROBOT)
        core.on_connected(0.0)
        core.feed(FakeFirmware().hello_ack(**over), 0.01)
        assert core.state is LinkState.MISMATCH, over


def test_no_setpoint_before_the_handshake() -> None:
    core = DriverCore(SPEC, ROBOT)
    fw = FakeFirmware()
    core.on_connected(0.0)
    assert fw.sent(core.command([2.0, 2.0, 2.0], 0.01)) == []
    core.feed(fw.hello_ack(), 0.02)
    # the live command goes out at the next poll once streaming
    assert "setpoint" in names(fw.sent(core.poll(0.03)))


def test_encoder_counts_become_wheel_angles_and_speeds() -> None:
    core, fw = streaming_core()
    quarter = round(CPR / 4)
    core.feed(fw.encoders(1_000_000, (0, 0, 0)), 1.0)
    out = []
    for k in range(1, 11):  # 10 ms apart, wheel 1 at +quarter turn per 0.1 s
        counts = (quarter * k // 10, -quarter * k // 10, 0)
        out += core.feed(fw.encoders(1_000_000 + 10_000 * k, counts), 1.0 + 0.01 * k)
    last = [r for r in out if isinstance(r, EncoderReading)][-1]
    assert last.angles == pytest.approx([quarter * 2 * math.pi / CPR, -quarter * 2 * math.pi / CPR, 0.0])
    expected = quarter * 2 * math.pi / CPR / 0.1  # rad/s
    assert last.speeds[0] == pytest.approx(expected, rel=0.05)
    assert last.speeds[1] == pytest.approx(-expected, rel=0.05)
    assert last.speeds[2] == 0.0


def test_counter_and_clock_wraparound_are_unwrapped() -> None:
    core, fw = streaming_core()
    t0 = 2**32 - 5_000  # the firmware's micros() wraps after 71 minutes
    c0 = 2**31 - 10  # and an int32 count after a long drive
    core.feed(fw.encoders(t0, (c0, 0, 0)), 1.0)
    (r,) = core.feed(fw.encoders(t0 + 40_000, (c0 + 100 - 2**32, 0, 0)), 1.04)
    assert isinstance(r, EncoderReading)
    assert r.fw_time_us == t0 + 40_000  # unwrapped past 2**32
    assert r.angles[0] == pytest.approx(100 * 2 * math.pi / CPR)
    assert r.speeds[0] == pytest.approx(100 * 2 * math.pi / CPR / 0.04)


def test_ranges_mark_no_echo_and_out_of_range_invalid() -> None:
    core, fw = streaming_core()
    no_echo = SPEC.values["sonar_no_echo"]
    (sonar,) = core.feed(fw.frame("sonar", time_us=5, range_mm=(1234, no_echo, 10)), 1.0)
    assert isinstance(sonar, RangeReading) and sonar.kind == "sonar"
    assert sonar.valid.tolist() == [True, False, False]  # 10 mm is below min_range
    assert sonar.ranges == pytest.approx([1.234, ROBOT.sonar.max_range, ROBOT.sonar.max_range])
    model = IrModel()
    adc = tuple(int(a) for a in model.to_adc([0.3, 0.5, 0.05, 0.7, 0.2, 0.4])[:5]) + (0,)
    (ir,) = core.feed(fw.frame("ir", time_us=6, adc=adc), 1.0)
    assert isinstance(ir, RangeReading)
    assert ir.valid.tolist() == [True, True, False, True, True, False]
    assert ir.ranges[[0, 1, 3]] == pytest.approx([0.3, 0.5, 0.7], abs=0.02)


def test_compass_heading_is_wrapped() -> None:
    core, fw = streaming_core()
    (c,) = core.feed(fw.frame("compass", time_us=1, heading=-3.1), 1.0)
    assert isinstance(c, CompassReading) and c.heading == pytest.approx(-3.1)


def test_status_faults_raise_events_on_change_only() -> None:
    core, fw = streaming_core()
    core.drain_events()
    stall = SPEC.fault_mask("stall")
    first = core.feed(fw.status(stall), 1.0)
    again = core.feed(fw.status(stall), 1.1)
    cleared = core.feed(fw.status(0), 1.2)
    ev = [[e for e in batch if isinstance(e, LinkEvent)] for batch in (first, again, cleared)]
    assert len(ev[0]) == 1 and ev[0][0].level == "warn" and "+stall" in ev[0][0].message
    assert ev[1] == []
    assert "-stall" in ev[2][0].message
    assert isinstance(first[-1], FirmwareStatus) and first[-1].fault_names == ("stall",)


def test_setpoints_are_clamped_refreshed_and_deadman_stops() -> None:
    cfg = DriverConfig()
    core, fw = streaming_core(cfg)
    (sp,) = fw.sent(core.command([50.0, -1.0, 0.5], 1.0))
    assert sp["wheel_speed"] == pytest.approx((ROBOT.max_wheel_speed, -1.0, 0.5))
    sent: list[Frame] = []
    t = 1.0
    while t < 1.0 + cfg.deadman + 0.3:  # commands stop at t = 1.0; the firmware keeps talking
        t += 0.01
        core.feed(fw.status(), t)
        sent += fw.sent(core.poll(t))
    setpoints = [f for f in sent if f.name == "setpoint"]
    stops = [f for f in sent if f.name == "stop"]
    # refreshed often enough for the 250 ms firmware watchdog, until the deadman
    assert len(setpoints) >= int(cfg.deadman / cfg.setpoint_period) - 1
    assert len(stops) == 1 and stops[0]["reason"] == SPEC.values["stop_deadman"]
    after_stop = sent[sent.index(stops[0]) + 1 :]
    assert "setpoint" not in names(after_stop)
    assert core.counters.deadman_trips == 1 and not core.moving
    # a new command resumes motion
    assert names(fw.sent(core.command([1.0, 1.0, 1.0], t + 0.01))) == ["setpoint"]


def test_setpoint_bursts_are_rate_limited() -> None:
    core, fw = streaming_core()
    sent = [f for k in range(100) for f in fw.sent(core.command([1.0, 0.0, 0.0], 1.0 + k * 0.001))]
    assert 5 <= len(sent) <= 12  # 0.1 s of 1 kHz commands -> about one per 10 ms


def test_explicit_stop() -> None:
    core, fw = streaming_core()
    core.command([1.0, 1.0, 1.0], 1.0)
    (stop,) = fw.sent(core.stop(1.01))
    assert stop.name == "stop" and stop["reason"] == SPEC.values["stop_user"]
    core.feed(fw.status(), 1.19)
    assert core.state is LinkState.STREAMING
    assert "setpoint" not in names(fw.sent(core.poll(1.2)))


def test_silent_link_rehandshakes_then_asks_for_reopen() -> None:
    cfg = DriverConfig()
    core, fw = streaming_core(cfg)
    core.feed(fw.status(), 1.0)
    assert fw.sent(core.poll(1.0 + cfg.link_timeout / 2)) == [] or core.state is LinkState.STREAMING
    out = fw.sent(core.poll(1.0 + cfg.link_timeout + 0.01))
    assert core.state is LinkState.HANDSHAKING and names(out) == ["hello"]
    assert core.counters.links_lost == 1
    t = 1.0 + cfg.link_timeout + 0.01
    hellos = 0
    while not core.request_reconnect and t < 10:
        t += 0.05
        hellos += names(fw.sent(core.poll(t))).count("hello")
    assert core.request_reconnect
    assert t - (1.0 + cfg.link_timeout) == pytest.approx(cfg.reopen_after, abs=0.1)
    assert hellos >= int(cfg.reopen_after / (cfg.handshake_retry + 0.05)) - 1


def test_angles_stay_continuous_across_a_firmware_reset() -> None:
    core, fw = streaming_core()
    core.feed(fw.encoders(0, (0, 0, 0)), 1.0)
    (before,) = core.feed(fw.encoders(100_000, (500, 0, 0)), 1.01)  # 24 rad/s: a wheel can
    core.on_disconnected(1.5, "unplugged")
    assert core.state is LinkState.DISCONNECTED and core.counters.links_lost == 1
    fw2 = FakeFirmware()
    core.on_connected(2.0)
    core.feed(fw2.hello_ack(), 2.01)
    assert core.counters.handshakes == 2
    (first,) = core.feed(fw2.encoders(3_000, (0, 0, 0)), 2.02)  # counts restarted at 0
    (moved,) = core.feed(fw2.encoders(13_000, (10, 0, 0)), 2.03)
    assert isinstance(before, EncoderReading) and isinstance(first, EncoderReading) and isinstance(moved, EncoderReading)
    assert first.angles == pytest.approx(before.angles)
    assert moved.angles[0] - first.angles[0] == pytest.approx(10 * 2 * math.pi / CPR)


def test_frames_before_the_handshake_are_ignored() -> None:
    core = DriverCore(SPEC, ROBOT)
    fw = FakeFirmware()
    core.on_connected(0.0)
    assert [r for r in core.feed(fw.encoders(0, (1, 2, 3)), 0.01) if not isinstance(r, LinkEvent)] == []


def test_ping_measures_round_trip() -> None:
    core, fw = streaming_core()
    core.feed(fw.status(), 4.99)
    (ping,) = [f for f in fw.sent(core.poll(5.0)) if f.name == "ping"]
    core.feed(fw.frame("pong", token=ping["token"], time_us=1), 5.004)
    assert list(core.latencies) == [pytest.approx(0.004)]


def test_lost_frames_are_counted_by_sequence() -> None:
    core, fw = streaming_core()
    core.feed(fw.status(), 1.0)
    fw.seq += 3  # three firmware frames never arrive
    core.feed(fw.status(), 1.1)
    assert core.counters.rx_lost == 3


def test_garbage_between_frames_is_counted_not_fatal() -> None:
    core, fw = streaming_core()
    out = core.feed(b"\x13\x37garbage\x00\xff\xfe\x00" + fw.status(), 1.0)
    assert any(isinstance(r, FirmwareStatus) for r in out)
    assert core.counters.decoder.errors >= 1 and core.state is LinkState.STREAMING


def test_backoff_doubles_to_the_cap_and_resets() -> None:
    b = Backoff(0.25, 2.0)
    assert [b.next_delay() for _ in range(6)] == [0.25, 0.5, 1.0, 2.0, 2.0, 2.0]
    b.reset()
    assert b.next_delay() == 0.25


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="deadman"):
        replace(DriverConfig(), deadman=0.0)
    with pytest.raises(ValueError):
        DriverCore(SPEC, ROBOT).command([1.0, float("nan"), 0.0], 0.0)


def test_ir_model_round_trip() -> None:
    model = IrModel()
    d = np.linspace(ROBOT.ir.min_range, ROBOT.ir.max_range, 30)
    back = model.to_range(model.to_adc(d))
    assert np.max(np.abs(back - d)) < 0.02  # ADC quantisation at the far end
