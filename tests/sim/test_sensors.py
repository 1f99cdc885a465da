"""Simulated sensors: plausible ranges against a known wall, noise statistics, schedules,
quantisation, contacts and determinism."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from omnizen.sim.sensors import (
    CompassReading,
    ContactReading,
    EncoderReading,
    FloatArray,
    GpsReading,
    RangeReading,
    ScanReading,
)
from omnizen.sim.shapes import Box
from omnizen.sim.simulator import Simulator
from omnizen.sim.world import World
from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.kinematics import OmniKinematics
from omnizen.stack.core.robot import load_robot
from omnizen.stack.core.sonar import sonar_timing
from tests.sim.conftest import wall_world

WALL_X = 3.25
TIMING = sonar_timing(load_robot().sonar)


def collect(sim: Simulator, name: str, duration: float) -> list:  # type: ignore[type-arg]
    return [r for n, r in sim.step(duration) if n == name]


def test_sonar_one_reads_a_wall_one_metre_ahead() -> None:
    # yaw +60° points sonar 1 (boresight -60°) along +x; its mount is 0.25 m from the centre
    sim = Simulator(wall_world((WALL_X - 1.25, 5.0, math.radians(60))), seed=1)
    readings: list[RangeReading] = collect(sim, "sonar", 12.0)
    assert len(readings) == pytest.approx(12.0 / TIMING.cycle, abs=1)  # one reading per cycle
    ranges = np.array([r.ranges[0] for r in readings if r.valid[0]])
    assert ranges.mean() == pytest.approx(1.0, abs=0.005)
    assert 0.005 < ranges.std() < 0.03  # noise 5 mm + 1 % of range
    assert np.allclose(ranges / 0.003, np.round(ranges / 0.003))  # 3 mm resolution
    dropouts = 1.0 - len(ranges) / len(readings)
    assert dropouts < 0.08  # 2 % dropout probability


def test_sonar_fan_sees_an_object_off_the_boresight() -> None:
    # The wall ends 0.1 m beside the boresight at 1 m: the 15° fan (±0.13 m at 1 m) still hits it
    sim = Simulator(wall_world((WALL_X - 1.25, 7.1, math.radians(60))), seed=1)
    readings: list[RangeReading] = collect(sim, "sonar", 1.0)
    valid = [r.ranges[0] for r in readings if r.valid[0]]
    assert np.median(valid) < 1.05


def test_sonar_beyond_range_is_no_echo_reading_max_range() -> None:
    sim = Simulator(wall_world((10.0, 10.0, 0.0), size=20.0), seed=1)
    sim.step(0.2)
    sonar = sim.sensors()["sonar"]
    assert isinstance(sonar, RangeReading)
    assert not sonar.valid.any() and np.all(sonar.ranges == sonar.max_range)


def test_sonars_ping_in_the_firmwares_slots_and_report_once_per_cycle() -> None:
    # The firmware (sonar_slot) pings one sonar per OMZ_SONAR_SLOT_MS and sends one SONAR
    # frame per OMZ_SONAR_CYCLE_MS, when the last sonar's slot is over.
    sim = Simulator(wall_world((2.0, 5.0, 0.0)), seed=0)
    assert sim.sensor_period("sonar") == pytest.approx(TIMING.slot)  # the pings
    readings: list[RangeReading] = collect(sim, "sonar", 0.5)
    stamps = np.array([r.stamp for r in readings])
    assert stamps[0] == pytest.approx(TIMING.cycle)  # the first cycle is complete at 78 ms
    assert np.allclose(np.diff(stamps), TIMING.cycle)
    for r in readings:
        # beam i pinged (count - i) slots before the frame: 0, 1, 2 in order, a slot apart
        assert r.beam_stamps == pytest.approx(TIMING.beam_stamps(r.stamp), abs=1e-9)


def _sonar_one_facing_the_wall(incidence_deg: float, distance: float = 1.0) -> Simulator:
    """Sonar 1's boresight `incidence_deg` off the wall's normal (-x), its mount `distance`
    from the wall along the normal."""
    yaw = math.radians(60.0 + incidence_deg)  # sonar 1 looks at yaw - 60°
    mount = 0.25
    x = WALL_X - distance - mount * math.cos(math.radians(incidence_deg))
    y = 5.0 - mount * math.sin(math.radians(incidence_deg))
    return Simulator(wall_world((x, y, yaw)), seed=3)


@pytest.mark.parametrize(("incidence_deg", "echo"), [(0.0, True), (15.0, True), (45.0, False)])
def test_a_wall_met_at_a_steep_angle_gives_no_echo(incidence_deg: float, echo: bool) -> None:
    # The wall is at 1 m along its normal, 1.41 m along the boresight at 45°: well in range.
    readings: list[RangeReading] = collect(_sonar_one_facing_the_wall(incidence_deg), "sonar", 2.0)
    valid = np.array([r.valid[0] for r in readings])
    if echo:
        assert valid.mean() > 0.9  # all but the 2 % dropouts
        # the nearest fan ray that echoes: the one nearest the normal (≤ 1 m / cos(15° - 7.5°))
        ranges = np.array([r.ranges[0] for r in readings])[valid]
        nearest = 1.0 / math.cos(math.radians(max(incidence_deg - 7.5, 0.0)))
        assert np.median(ranges) == pytest.approx(nearest, abs=0.02)
    else:
        assert not valid.any()
        assert all(r.ranges[0] == r.max_range for r in readings)


def test_ir_has_no_incidence_rule() -> None:
    # The front IR ranger (yaw 0) at 45° to the same wall, 0.5 m from it along the normal
    x = WALL_X - 0.5 - 0.25 * math.cos(math.radians(45))
    y = 5.0 - 0.25 * math.sin(math.radians(45))
    sim = Simulator(wall_world((x, y, math.radians(45))), seed=2)
    front = [r for r in collect(sim, "ir", 1.0)]
    ranges = np.array([r.ranges[0] for r in front if r.valid[0]])
    assert len(ranges) > 0.9 * len(front)
    assert np.median(ranges) == pytest.approx(0.5 * math.sqrt(2), abs=0.03)


def test_the_nearest_echoing_surface_is_reported_when_a_nearer_one_is_steep() -> None:
    # Sonar 1 looks along +x at the wall 1.5 m ahead (normal incidence). A thin plate at 45°
    # stands 0.8 m ahead across the boresight and the fan's right half: nearer, but it
    # reflects those rays away, so the reading is the left rays' wall.
    start = (WALL_X - 1.75, 5.0, math.radians(60))
    plain = wall_world(start)
    mount_x = start[0] + 0.25
    plate = Box(center=(mount_x + 0.8, 5.0 - 0.06), size=(0.2, 0.02), yaw=math.radians(45), height=0.3)

    def sonar_one(world: World) -> FloatArray:
        readings: list[RangeReading] = collect(Simulator(world, seed=4), "sonar", 2.0)
        ranges = np.array([r.ranges[0] for r in readings if r.valid[0]])
        assert len(ranges) > 0.9 * len(readings)
        return ranges

    assert np.median(sonar_one(World(**{**plain.__dict__, "boxes": (plate,)}))) == pytest.approx(1.5, abs=0.03)
    # The same plate turned square to the sonar is what it reports: the rule hid it, not the geometry.
    square = replace(plate, yaw=math.radians(90))
    assert np.median(sonar_one(World(**{**plain.__dict__, "boxes": (square,)}))) == pytest.approx(0.79, abs=0.03)


def test_ir_reads_a_wall_half_a_metre_ahead_and_nothing_beyond_its_range() -> None:
    sim = Simulator(wall_world((WALL_X - 0.75, 5.0, 0.0)), seed=2)
    readings: list[RangeReading] = collect(sim, "ir", 2.0)
    assert len(readings) == pytest.approx(100, abs=1)  # every 0.02 s, all six at once
    front = np.array([r.ranges[0] for r in readings if r.valid[0]])
    assert front.mean() == pytest.approx(0.5, abs=0.01)
    assert not any(r.valid[3] for r in readings)  # the rear one faces 2.5 m of nothing
    assert readings[0].yaw.tolist() == pytest.approx(np.radians([0, 60, 120, 180, 240, 300]).tolist())


def test_lidar_beam_zero_rad_hits_the_wall() -> None:
    sim = Simulator(wall_world((WALL_X - 0.75, 5.0, 0.0)), seed=3, lidar=True)
    scans: list[ScanReading] = collect(sim, "scan", 1.0)
    assert len(scans) == 10
    scan = scans[-1]
    assert len(scan.ranges) == 360 and scan.angle_min == pytest.approx(-math.pi)
    ahead = round((0.0 - scan.angle_min) / scan.angle_increment)
    assert scan.ranges[ahead] == pytest.approx(0.75, abs=0.04)
    # every finite range lies within the limits; nothing is NaN
    finite = scan.ranges[np.isfinite(scan.ranges)]
    assert not np.isnan(scan.ranges).any() and np.all((finite >= 0.12) & (finite <= 8.0))
    assert scan.ranges[0] == pytest.approx(2.5, abs=0.04)  # the outer wall at x = 0


def test_lidar_is_off_unless_asked() -> None:
    assert "scan" not in Simulator("empty").sensors()


def test_encoders_are_quantised_and_their_speeds_integrate_to_the_angle(kin: OmniKinematics) -> None:
    sim = Simulator("empty", seed=0)
    phi = kin.inverse_body([0.1, 0.05, 0.2])
    sim.set_wheel_speeds(phi)
    readings: list[EncoderReading] = collect(sim, "encoders", 2.0)
    assert len(readings) == 200
    tick = 2 * math.pi / sim.robot.counts_per_wheel_rev
    last = readings[-1]
    assert np.allclose(last.angles / tick, np.round(last.angles / tick))
    assert np.all(np.abs(last.angles - sim.wheel_angles()) <= tick)
    integrated = sum(r.speeds for r in readings) * 0.01
    assert np.allclose(integrated, last.angles - readings[0].angles + readings[0].speeds * 0.01)
    assert np.allclose(np.mean([r.speeds for r in readings[100:]], axis=0), phi, rtol=0.02)


def test_compass_and_gps_noise_match_robot_toml() -> None:
    sim = Simulator("empty", seed=4)
    out = sim.step(20.0)
    compass = [r for n, r in out if n == "compass"]
    gps = [r for n, r in out if n == "gps"]
    assert isinstance(compass[0], CompassReading) and isinstance(gps[0], GpsReading)
    assert len(compass) == 400 and len(gps) == 100
    x, y, yaw = sim.truth()
    err = np.array([wrap_angle(c.yaw - yaw) for c in compass])
    assert abs(err.mean()) < 0.005 and err.std() == pytest.approx(0.02, rel=0.15)
    assert compass[0].variance == pytest.approx(0.02**2)
    pos = np.array([[g.x - x, g.y - y] for g in gps])
    assert np.all(np.abs(pos.mean(axis=0)) < 0.02) and pos.std() == pytest.approx(0.05, rel=0.2)
    assert np.allclose(gps[0].covariance, np.eye(2) * 0.05**2)


def test_driving_into_a_wall_is_a_contact(kin: OmniKinematics) -> None:
    sim = Simulator(wall_world((2.0, 5.0, 0.0)), seed=0)
    first = sim.sensors()["contacts"]
    assert isinstance(first, ContactReading)
    assert first.active == 0 and first.clearance == pytest.approx(WALL_X - 2.0 - 0.25, abs=1e-6)
    sim.set_wheel_speeds(kin.inverse_body([0.2, 0.0, 0.0]))
    sim.step(6.0)
    now = sim.contacts()
    assert now.active > 0 and now.events == 1 and now.clearance < 0.001  # pressing: one episode
    assert np.all(np.abs(now.points[:, 0] - WALL_X) < 0.01)
    assert sim.truth()[0] == pytest.approx(WALL_X - 0.25, abs=0.01)  # stopped by the wall
    sim.set_wheel_speeds(kin.inverse_body([-0.2, 0.0, 0.0]))
    sim.step(1.0)
    assert sim.contacts().active == 0 and sim.sensors()["contacts"].events == 1  # type: ignore[union-attr]


def test_movers_move_and_are_seen() -> None:
    sim = Simulator("moving", seed=0)
    mover = sim.world.movers[0]
    sim.step(3.0)
    mocap = sim.data.mocap_pos[sim.index.mover_mocap[0], :2]
    assert np.allclose(mocap, mover.position(3.0))
    assert not np.allclose(mover.position(3.0), mover.position(0.0))


def test_same_seed_same_readings_other_seed_other_noise(kin: OmniKinematics) -> None:
    def trace(seed: int) -> list[tuple[str, np.ndarray]]:
        sim = Simulator("maze", seed=seed, lidar=True)
        sim.set_wheel_speeds(kin.inverse_body([0.1, 0.0, 0.1]))
        out = sim.step(1.0)
        flat = []
        for name, r in out:
            vals = [v for v in vars(r).values() if isinstance(v, np.ndarray | float | int)]
            flat.append((name, np.concatenate([np.ravel(v).astype(float) for v in vals])))
        return flat

    a, b, c = trace(5), trace(5), trace(6)
    assert [n for n, _ in a] == [n for n, _ in b]
    assert all(np.array_equal(x, y, equal_nan=True) for (_, x), (_, y) in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y, equal_nan=True) for (_, x), (_, y) in zip(a, c, strict=True))


def test_reset_restarts_time_pose_and_noise() -> None:
    sim = Simulator("maze", seed=7)
    sim.set_wheel_speeds([3.0, -3.0, 0.0])
    first = sim.step(0.5)
    sim.reset()
    assert sim.time == 0.0 and sim.truth() == pytest.approx(sim.world.start)
    sim.set_wheel_speeds([3.0, -3.0, 0.0])
    again = sim.step(0.5)
    assert [n for n, _ in first] == [n for n, _ in again]
    assert sim.time == pytest.approx(0.5)


def test_step_keeps_the_fraction_of_a_physics_step() -> None:
    sim = Simulator("empty")
    for _ in range(10):
        sim.step(0.0005)
    assert sim.steps == 2 and sim.time == pytest.approx(0.004)


def test_wheel_odometry_from_simulated_encoders_tracks_truth(kin: OmniKinematics) -> None:
    from omnizen.stack.core.kinematics import WheelOdometry

    sim = Simulator("empty", seed=0)
    odo = WheelOdometry(kin, pose=sim.truth())
    path = 0.0
    for twist in ([0.2, 0.0, 0.0], [0.0, 0.2, 0.5], [-0.15, 0.1, -0.4], [0.1, -0.2, 0.0]):
        sim.set_wheel_speeds(kin.inverse_body(twist))
        for name, r in sim.step(2.0):
            if name == "encoders":
                odo.update(r.stamp, r.angles)
        path += 2.0 * math.hypot(twist[0], twist[1])
    x, y, yaw = sim.truth()
    # dead reckoning from quantised encoders matches the physics to a fraction of the path
    assert math.hypot(odo.pose[0] - x, odo.pose[1] - y) < 0.01 * path
    assert abs(wrap_angle(odo.pose[2] - yaw)) < math.radians(1.0)
