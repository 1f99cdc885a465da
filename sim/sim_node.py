"""The simulator node: owns time, steps the Simulator, publishes clock, sensors and truth.

Inputs:  cmd/wheels (WheelSpeeds).
Outputs: clock, sensors/{encoders,sonar,ir,compass,gps,scan}, sim/truth, sim/contacts, each
         at its sensor's own rate in sim time, stamped with the reading's sim time. Of the
         sensors, only those of the run's set (the node's `sensors`: robot.toml's default
         set, encoders + sonar + IR, unless the group or `--sensors` names more) are published.

Pacing (`speed`): a number N runs N× real time; "max" (or 0) runs as fast as it can. At any
speed the sim never runs away from the control loop in other processes: once a cmd/wheels
stream exists and was heard within `stream_timeout` wall seconds, stepping pauses while the
newest command's stamp lags sim time by more than `max_control_lag` (0.1 s). With
`start_on` (a topic, e.g. "goal") sim time stays at 0 until that topic's first message, so a
run starts at a known instant: movers are where the world file puts them, whatever the time
the other processes took to start (the scenario runner uses it). Controllers
stamp a command with the data time it was computed for (the pose's stamp, kept through the
kinematics node), so the lag is the whole chain's: sensors → fusion → behaviour → wheels,
and "max" means as fast as the slowest link keeps up. A sim with no
controller (or whose controller died) runs freely. Deadman: wheels are zeroed when
cmd/wheels has been silent for `deadman` s of sim time.

Lockstep (a node built with `lockstep=True`, as `omnizen scenario` runs it): the simulator is
the coordinator of omnizen.stack.runtime.lockstep. After each physics chunk it runs the rounds until
every node has handled everything the step caused, so the control lag above is zero and a run
is the same whatever the machine's load; `speed` still paces it (default "max"). Once sim
time runs, a node of `lockstep_wait_for` that is gone (it died, and its supervisor is
starting it again) cannot be waited for: until it is back, the world goes on at no more than
`incomplete_speed` (1× real time), as it would round a real robot whose node restarts,
instead of racing through the restart at "max".
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

from omnizen.sim.sensors import (
    CompassReading,
    ContactReading,
    EncoderReading,
    GpsReading,
    RangeReading,
    Reading,
    ScanReading,
    TruthReading,
)
from omnizen.sim.simulator import Simulator
from omnizen.sim.viewer import PassiveViewer
from omnizen.stack.core.robot import declare_robot, node_sensors
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.lockstep import DEFAULT_TIMEOUT, LockstepCoordinator
from omnizen.stack.runtime.node import Node

# The simulator's sensor name for each robot.toml sensor (the lidar's readings are scans).
SIM_SENSOR = {"encoders": "encoders", "sonar": "sonar", "ir": "ir", "compass": "compass", "gps": "gps",
              "lidar": "scan"}
JUDGING = ("truth", "contacts")  # published in every run, for judging it: no robot node reads them
# sensor name -> (topic, frame)
TOPICS: dict[str, tuple[str, str]] = {
    "encoders": ("sensors/encoders", "base_link"),
    "sonar": ("sensors/sonar", "base_link"),
    "ir": ("sensors/ir", "base_link"),
    "compass": ("sensors/compass", "base_link"),
    "gps": ("sensors/gps", "map"),
    "scan": ("sensors/scan", "laser"),
    "truth": ("sim/truth", "map"),
    "contacts": ("sim/contacts", "map"),
}


def to_message(reading: Reading) -> msgs.Message:
    """The omnizen message carrying a sensor reading (header filled in by the publisher)."""
    if isinstance(reading, RangeReading):
        return msgs.Ranges(ranges=reading.ranges, valid=reading.valid, yaw=reading.yaw,
                           beam_stamps=reading.beam_stamps, min_range=reading.min_range, max_range=reading.max_range, cone=reading.cone)
    if isinstance(reading, EncoderReading):
        return msgs.Encoders(angles=reading.angles, speeds=reading.speeds)
    if isinstance(reading, CompassReading):
        return msgs.Compass(yaw=reading.yaw, variance=reading.variance)
    if isinstance(reading, GpsReading):
        return msgs.Gps(x=reading.x, y=reading.y, covariance=reading.covariance)
    if isinstance(reading, ScanReading):
        return msgs.LaserScan(angle_min=reading.angle_min, angle_increment=reading.angle_increment,
                              range_min=reading.range_min, range_max=reading.range_max,
                              ranges=reading.ranges.astype(np.float32))
    if isinstance(reading, TruthReading):
        return msgs.Truth(pose=reading.pose, twist=reading.twist)
    if isinstance(reading, ContactReading):
        return msgs.Contacts(active=reading.active, events=reading.events, points=reading.points,
                             clearance=reading.clearance)
    raise TypeError(f"no message for {type(reading).__name__}")


def parse_speed(value: Any) -> float:
    """'max' or 0 → inf (as fast as possible); a positive number → that factor."""
    if isinstance(value, str) and value.strip().lower() == "max":
        return math.inf
    if isinstance(value, int | float) and not isinstance(value, bool) and value >= 0 and math.isfinite(value):
        return math.inf if value == 0 else float(value)
    raise ConfigError(f"sim: parameter 'speed' = {value!r}: expected a positive number or \"max\"")


class ControlGate:
    """The throttle and deadman decisions, separated from time sources for testing.

    `sim_time` is the simulator's; `wall` a monotonic wall clock (s).
    """

    def __init__(self, max_control_lag: float, stream_timeout: float, deadman: float) -> None:
        self.max_control_lag, self.stream_timeout, self.deadman = max_control_lag, stream_timeout, deadman
        self.last_stamp: float | None = None  # newest command's header stamp (sim s)
        self.last_wall: float | None = None  # wall time it arrived
        self.last_sim: float | None = None  # sim time it arrived

    def command(self, stamp: float, sim_time: float, wall: float) -> None:
        self.last_stamp = stamp if self.last_stamp is None else max(stamp, self.last_stamp)
        self.last_wall, self.last_sim = wall, sim_time

    def must_wait(self, sim_time: float, wall: float) -> bool:
        """True while a live controller lags sim time by more than max_control_lag."""
        if self.last_stamp is None or self.last_wall is None or wall - self.last_wall > self.stream_timeout:
            return False
        return sim_time - self.last_stamp > self.max_control_lag

    def expired(self, sim_time: float) -> bool:
        """True when commands have been silent for `deadman` sim seconds (or never came)."""
        return self.last_sim is None or sim_time - self.last_sim > self.deadman


class LagStats:
    """Median, 95th percentile and max of the control lags of a run, in bounded memory.

    A histogram of 1 ms bins up to `span` s (lags beyond fall in the last bin; the max is kept
    exactly), not a list of every lag: that grew by one float per new wheel command, ~2.3 MB
    per hour of sim time, without end (benchmarks/bench_soak.py found it). Lags are on the
    simulator's step grid (10 ms), so the bins lose nothing the log line shows.
    """

    BIN = 0.001  # s

    def __init__(self, span: float = 2.0) -> None:
        self.counts = np.zeros(int(round(span / self.BIN)) + 1, dtype=np.int64)
        self.count = 0
        self.max = -math.inf

    def add(self, lag: float) -> None:
        self.counts[min(max(int(round(lag / self.BIN)), 0), len(self.counts) - 1)] += 1
        self.count += 1
        self.max = max(self.max, lag)

    def quantile(self, q: float) -> float:
        """The smallest bin value with at least `q` of the lags at or below it (NaN: none yet)."""
        if not self.count:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self.counts), q * self.count))
        return min(k, len(self.counts) - 1) * self.BIN

    def summary(self) -> dict[str, float]:
        """median, p95 and max (sim s); empty before any lag."""
        if not self.count:
            return {}
        return {"median": self.quantile(0.5), "p95": self.quantile(0.95), "max": self.max}


class SimNode(Node):
    """MuJoCo simulator node (see the module docstring)."""

    owns_time = True

    def __init__(self, name: str = "sim", **kw: Any) -> None:
        super().__init__(name, **kw)
        world = self.declare_param("world", "maze", "shipped world name or world file path")
        robot = declare_robot(self)
        wheel_scale = self.declare_param(
            "wheel_radius_scale", 1.0, "simulated wheel radius / robot.toml's: a miscalibrated robot (e.g. 1.015)")
        if not 0.5 < wheel_scale < 2.0:
            raise ConfigError(f"sim: wheel_radius_scale = {wheel_scale!r}: expected a factor near 1")
        seed = self.declare_param("seed", 0, "noise seed")
        wheel_model = self.declare_param("wheel_model", "capsule", "capsule | rollers")
        self.speed = parse_speed(self.declare_param("speed", 1.0, "N× real time, or \"max\"", kind=object))
        self.chunk = self.declare_param("step", 0.01, "sim seconds advanced per loop iteration")
        self.start_on = self.declare_param(
            "start_on", "", "topic whose first message starts sim time (e.g. goal); '' = at once")
        self.gate = ControlGate(
            self.declare_param("max_control_lag", 0.1, "sim s a live controller may lag before the sim waits"),
            self.declare_param("stream_timeout", 0.5, "wall s after which a silent controller is ignored"),
            self.declare_param("deadman", 0.5, "sim s of cmd/wheels silence before the wheels stop"),
        )
        # Only the run's sensors are published: a sensor the robot lacks is not there to read.
        self.sensors = node_sensors(self, robot)
        # The stack keeps robot.toml's radius: only the simulated wheels differ.
        simulated = robot if wheel_scale == 1.0 else replace(robot, wheel_radius=robot.wheel_radius * wheel_scale)
        self.sim = Simulator(world, simulated, seed=seed, lidar="lidar" in self.sensors, wheel_model=wheel_model)
        self.clock_pub = self.publisher("clock")
        published = {SIM_SENSOR[s] for s in self.sensors} | set(JUDGING)
        self.pubs = {name: self.publisher(topic, frame=frame) for name, (topic, frame) in TOPICS.items()
                     if name in published}
        self.subscribe("cmd/wheels", self.on_wheels)
        self.running = not self.start_on
        if self.start_on:
            try:
                self.subscribe(self.start_on, self.on_start_signal)
            except (KeyError, ValueError) as exc:
                raise ConfigError(f"sim: start_on = {self.start_on!r}: {exc}") from exc
        self.viewer: PassiveViewer | None = None
        if self.declare_param("viewer", False, "open MuJoCo's passive viewer on the simulation (needs a display)"):
            self.viewer = PassiveViewer(self.sim.model, self.sim.data)
        self.lockstep_timeout = self.declare_param(
            "lockstep_timeout", DEFAULT_TIMEOUT, "wall s a node may take for one lockstep round")
        self.lockstep_wait_for: list[str] = self.declare_param(
            "lockstep_wait_for", [], "lockstep: nodes that must take part before sim time starts")
        self.incomplete_speed = parse_speed(self.declare_param(
            "incomplete_speed", 1.0, "lockstep: the most N× real time while a node of lockstep_wait_for "
                                     "is gone (restarting)", kind=object))
        self.stalled = 0.0  # wall seconds spent waiting for the controller
        self.control_lags = LagStats()
        self._last_command_stamp = -math.inf
        self.coordinator: LockstepCoordinator | None = None
        self.log.info("simulator ready", world=self.sim.world.name, speed=self.speed,
                      sensors="+".join(self.sensors))

    def on_start_signal(self, msg: msgs.Message) -> None:
        if not self.running:
            self.running = True
            self.log.info("sim time starts", on=self.start_on)

    def on_wheels(self, msg: msgs.WheelSpeeds) -> None:
        self.gate.command(msg.header.stamp, self.sim.time, time.monotonic())
        self.sim.set_wheel_speeds(msg.speeds)
        # How old, in sim time, the data behind a new command is when it takes effect (a
        # command repeated with the same stamp, the kinematics node's refresh, is not new).
        if msg.header.stamp > self._last_command_stamp:
            self._last_command_stamp = msg.header.stamp
            self.control_lags.add(self.sim.time - msg.header.stamp)

    def control_lag(self) -> dict[str, float]:
        """Sim seconds from the data a wheel command was computed on to its taking effect:
        median, 95th percentile and max over the run (empty before any command)."""
        return self.control_lags.summary()

    def on_shutdown(self) -> None:
        if self.viewer is not None:
            self.viewer.close()
        lag = self.control_lag()
        if lag:
            self.log.info("control lag (sim s, data to wheels)", **{k: round(v, 4) for k, v in lag.items()},
                          commands=self.control_lags.count)

    def publish_readings(self, readings: list[tuple[str, Reading]]) -> None:
        for name, reading in readings:
            pub = self.pubs.get(name)
            if pub is not None:
                pub.publish(to_message(reading), stamp=reading.stamp)

    def publish_clock(self) -> None:
        t = self.sim.time
        self.drive_clock(t)
        self.clock_pub.publish(msgs.Clock(time=t), stamp=t)

    def advance(self) -> None:
        """One loop iteration's worth of simulation, with the deadman applied first."""
        if self.gate.expired(self.sim.time) and np.any(self.sim.wheel_setpoints() != 0.0):
            self.sim.set_wheel_speeds(np.zeros(3))
            self.log.info("cmd/wheels silent: wheels stopped", sim_time=round(self.sim.time, 3))
        self.publish_readings(self.sim.step(self.chunk))
        self.publish_clock()
        if self.viewer is not None and not self.viewer.sync():
            self.log.info("MuJoCo viewer closed: the simulator stops")
            self.viewer = None
            self.request_shutdown()

    def spin(self, until: Any = None) -> None:
        """Step, publish and serve subscriptions until shutdown (paced by `speed`)."""
        if self.lockstep is not None:
            self.spin_lockstep(until)
            return
        self.begin()
        self.publish_readings(list(self.sim.sensors().items()))
        self.publish_clock()
        wall0, sim0 = time.monotonic(), self.sim.time
        last_clock = wall0
        while not self.shutting_down and not (until and until()):
            if not self.running:  # held at the start: a run begins at a known instant
                self.spin_once(0.05)
                if time.monotonic() - last_clock > 0.5:  # for nodes that join late
                    self.publish_clock()
                    last_clock = time.monotonic()
                wall0, sim0 = time.monotonic(), self.sim.time
                continue
            self.spin_once(0.0)
            now = time.monotonic()
            if self.gate.must_wait(self.sim.time, now):
                self.spin_once(0.001)  # wakes as soon as a command arrives
                self.stalled += time.monotonic() - now
                wall0, sim0 = time.monotonic(), self.sim.time  # pacing restarts after a stall
                continue
            if math.isfinite(self.speed):
                ahead = wall0 + (self.sim.time - sim0) / self.speed - now
                if ahead > 0:
                    self.spin_once(min(ahead, 0.01))
                    continue
                if ahead < -0.25:  # too slow to keep up: don't burst to catch up
                    wall0, sim0 = now, self.sim.time
            self.advance()

    def spin_lockstep(self, until: Any = None) -> None:
        """Lockstep: step physics, then run the rounds of that step; until shutdown or `until()`.

        Held at the start (`start_on`), sim time stays at 0 and the rounds run whenever a node
        has published something, with a clock tick every 0.1 s wall for nodes that act on it.
        """
        self.begin()
        assert self.lockstep is not None
        coord = self.coordinator = LockstepCoordinator(self.ns, self.bus, self.lockstep, self.log,
                                                      timeout=self.lockstep_timeout)
        required = set(self.lockstep_wait_for)
        last_clock = last_note = -math.inf
        started = False
        was_complete = True
        wall0 = sim0 = 0.0
        try:
            while not self.shutting_down and not (until and until()):
                if not started and not coord.wait_members(0.0, required):  # the group is starting
                    if time.monotonic() - last_note > 5.0:
                        self.log.info("lockstep: waiting for nodes", missing=sorted(required - set(coord.members())),
                                      unadmitted=coord.waiting_for_hello())
                        last_note = time.monotonic()
                    self.spin_once(0.02)
                    continue
                if not self.running:
                    if coord.pending():
                        coord.settle(self.sim.time, timers=False)
                    elif time.monotonic() - last_clock > 0.1:
                        coord.wait_members(0.0)
                        self.publish_clock()
                        last_clock = time.monotonic()
                    else:
                        self.spin_once(0.005)
                    continue
                if not started:  # the first step: every node that holds a token takes part
                    started = True
                    if not coord.wait_members(2.0, required):
                        self.log.warning("lockstep: starting without", nodes=coord.waiting_for_hello())
                    self.publish_readings(list(self.sim.sensors().items()))
                    self.publish_clock()
                    coord.settle(self.sim.time)
                    wall0, sim0 = time.monotonic(), self.sim.time
                    continue
                self.spin_once(0.0)  # what arrives from outside the group (a CLI, teleop)
                complete = required <= set(coord.members())
                if complete != was_complete:  # pacing starts afresh at the new speed
                    was_complete, wall0, sim0 = complete, time.monotonic(), self.sim.time
                    if not complete:
                        self.log.info("lockstep: a node is gone; sim time at most",
                                      speed=self.incomplete_speed, missing=sorted(required - set(coord.members())))
                speed = self.speed if complete else min(self.speed, self.incomplete_speed)
                if math.isfinite(speed):
                    ahead = wall0 + (self.sim.time - sim0) / speed - time.monotonic()
                    if ahead > 0:
                        time.sleep(ahead)
                    elif ahead < -0.25:  # too slow to keep up: don't burst to catch up
                        wall0, sim0 = time.monotonic(), self.sim.time
                self.advance()
                coord.settle(self.sim.time)
        finally:
            coord.close()
