"""The scenario runner: one behaviour, one simulated world, real processes, one result.

It launches `configs/<behaviour>.toml` (the sim group plus the behaviour's nodes) through
the supervisor, sends the goal, watches `behaviour/status`, `sim/truth`, `sim/contacts` and
the stack's own pose estimate, and reports what happened. Ground truth is only read here, to
score the run: the stack never sees it.

Sensors: the run uses robot.toml's default set (the SBU robot's own: encoders, sonar, IR)
unless `sensors` names another ("robot+lidar", "webots" for the seed's simulator GPS and
compass); the result lists them.

Frames: the world frame is `map`. The runner tells the estimators where the robot starts
(an `initialpose` in `map`: the world's start pose, as a user would with rviz's 2D Pose
Estimate or `omnizen pose set`) unless `initial_pose` is off, and sends goals in `map`; the
behaviours put them into their pose's frame. Without GPS, odom then coincides with map at
t = 0 and drifts with the wheels; `pose_rmse_m` measures that drift against truth.

`navigate` is the exception: the robot is not told where it starts, the goal is given in
`map` (the world's frame), and the estimate scored is the localizer's `state/pose_map`: its
error at the end of the run (`pose_error_m`), its RMSE from the moment it converged for good,
and that moment (`localization_time_s`, from the localizer's status).

SLAM (`slam`, for explore, plan and navigate): the group is configs/slam_<behaviour>.toml,
where the slam node takes the place of the mapper, the map server and the localizer and the
behaviour's nodes drive on its map pose. The runner tells it the start pose (navigate too:
the SLAM map is anchored there), scores `state/pose_map` (`pose_rmse_m`) and the SLAM map
(`map_agreement`), and adds `slam`: the trajectory error after SE(2) alignment (`ate_m`),
the relative error per metre (`rpe_m_per_m`, `rpe_deg_per_m`), the loop closures the node
accepted and rejected and how many accepted ones were false on truth
(`omnizen.stack.evaluation.trajectory`). `odometry` holds the same trajectory errors of
fusion's odometry (`state/pose`) in the same run, and, with `odometry_map`, the
`map_agreement` of the mapper run beside the SLAM node on that odometry alone (on
`map_odom`): the two side by side.

Chaos (`chaos`: a period in sim s; through processes, in lockstep): every period the runner
SIGKILLs a random node but the simulator and the observers, seeded by `seed`
(`omnizen.stack.evaluation.chaos`), and the supervisor restarts it. The nodes the run may
kill get a restart policy that survives every kill the run can make. What a restart loses
comes back: the fusion and bug2 nodes resume from the state they kept in a file of the run
(their `state_file`, set in every run through processes: STATE_FILES), the runner sends a
restarted behaviour its goal again, and the kinematics node needs nothing. While a node is down, sim time runs
at no more than real time (the simulator's `incomplete_speed`). The result counts the
supervisor's `restarts` and lists the `kills`: which node, when, when it was back, and how
long the robot took to stand still after it (from truth).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import tempfile
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import zenoh

from omnizen.planners.clearance import ClearanceMap, InflationConfig
from omnizen.planners.planner import Planner, PlannerConfig
from omnizen.sim.world import load_world, resolve_world
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.mapio import save_map
from omnizen.stack.core.robot import config_path, load_robot
from omnizen.stack.evaluation.chaos import Chaos, kills_in, restart_policy, victims
from omnizen.stack.evaluation.trajectory import ate_rmse, judge_loop, relative_error
from omnizen.stack.recording.bag import BagReader
from omnizen.stack.recording.recorder_node import (
    RECORDER,
    RECORDER_CLASS,
    RecorderNode,
    ready_token_key,
    recorder_config,
)
from omnizen.stack.runtime import msgs
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import GroupConfig, NodeConfig, load_group
from omnizen.stack.runtime.inprocess import InProcessGroup
from omnizen.stack.runtime.introspect import list_nodes, open_session, token_alive
from omnizen.stack.runtime.lockstep import member_prefix
from omnizen.stack.runtime.node import Node, endpoint_token_key
from omnizen.stack.runtime.supervisor import Supervisor
from omnizen.stack.runtime.transport import TransportConfig, tcp_endpoint_open
from omnizen.stack.viz import DEFAULT_PORT as DEFAULT_VIEW_PORT
from omnizen.stack.viz import VIZ_NODE_CLASS, VIZ_NODE_NAME, add_view, new_view_node, view_node

# Nodes outside the lockstep rounds, that sim time and the goal do not wait for: the live view
# (a view that cannot start, its port taken say, must not hold the run) and the recorder
# (the runner waits for its own ready token instead).
OBSERVER_CLASSES = frozenset({VIZ_NODE_CLASS, RECORDER_CLASS})
BEHAVIOURS = ("bug2", "wallfollow", "plan", "explore", "navigate")
SUCCESS = {"reached"}
REACHED_TOLERANCE = 0.25  # m: a goal counts as reached when the true final position is this close
# Nodes that take the runner's initial pose (they must listen before it is sent).
POSE_TAKERS = ("fusion", "localization", "slam")
START_POSE_STD = (0.02, 0.02, 0.02)  # m, m, rad: how well the start pose is known
# behaviour -> (the node that must be alive before the run starts, the `behaviour` field of
# the status that ends the run, the nodes that act on the runner's goal, whose subscriptions
# the first goal must find: none when the runner sends no goal)
MAIN_STATUS: dict[str, tuple[str, str, tuple[str, ...]]] = {
    "bug2": ("bug2", "bug2", ("bug2",)),
    "wallfollow": ("wallfollow", "wallfollow", ("wallfollow",)),
    "plan": ("follower", "follow_path", ("planner", "follower")),
    "explore": ("explore", "explore", ()),
    "navigate": ("navigate", "navigate", ("navigate",)),
}
# behaviour -> the frame its goal is given in, and the pose estimate the run is scored on
# (others: odom, state/pose)
GOAL_FRAME = {"navigate": "map"}
ESTIMATE_TOPIC = {"navigate": "state/pose_map"}
LOCALIZER_STATUS = "status/localization"  # the group's localizer, if it has one
SLAM_BEHAVIOURS = ("explore", "plan", "navigate")  # those with a SLAM variant, configs/slam_<b>.toml
SLAM_POSE = "state/pose_map"  # the SLAM node's pose (frame map): what a SLAM run is scored on
ODOMETRY_POSE = "state/pose"  # fusion's odometry, scored beside it
SLAM_LOOPS, SLAM_STATUS = "slam/loops", "status/slam"
# The odometry-only mapper of a SLAM run (`odometry_map`): the explore group's mapper on
# fusion's pose, publishing here instead of on `map`.
ODOMETRY_MAPPER, ODOMETRY_MAP_TOPIC = "odom_mapper", "map_odom"
MAP_BUILDERS = ("mapper", "slam", ODOMETRY_MAPPER)  # nodes whose grid covers the world (build_group)
# Nodes that keep their state in a file of the run, to resume from it after a restart: node ->
# the parameter naming the file (through processes; in one process nothing restarts).
STATE_FILES = {"fusion": "state_file", "bug2": "state_file"}


@dataclass
class ScenarioOptions:
    world: str
    behaviour: str = "bug2"
    goal: tuple[float, float] | None = None
    speed: float | str = "max"
    # Bug2 through the maze takes one of two routes, set by which wall it latches onto at its
    # last hit: ~35 m (~150 s sim) or ~98 m (~360 s), the latter in 4 of 10 runs through
    # processes. The limit must let the long one finish.
    max_sim_time: float = 600.0
    seed: int = 0
    map_file: str | None = None
    wall_timeout: float = 600.0
    save_map: str | None = None  # write the last `map` as map_server files NAME.yaml/.pgm
    sensors: str = ""  # robot.toml sensor set or '+' sum; "": its default (the robot's own)
    lidar: bool = False  # shorthand for sensors "+lidar"
    # Tell the estimators the world's start pose (initialpose, frame map)? None: yes, except for
    # navigate, whose point is global localization.
    initial_pose: bool | None = None
    laps: int = 0  # wallfollow: end after this many laps round the first boundary (no goal)
    group_file: str | None = None  # default configs/<behaviour>.toml
    # Sim time waits for every node (omnizen.stack.runtime.lockstep): the same seed, the same run.
    lockstep: bool = True
    in_process: bool = False  # the group's node classes in this process, on the in-memory bus
    extra_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    # SLAM (explore, plan, navigate): configs/slam_<behaviour>.toml, scored on state/pose_map
    slam: bool = False
    # With `slam`: also run the mapper on fusion's odometry alone (to `map_odom`), scored beside
    odometry_map: bool = False
    record: str | None = None  # a bag (NAME.mcap) of every topic of the run, truth included
    # The live view for Foxglove (omnizen.stack.viz): the viz node in the group, serving on
    # ws://127.0.0.1:<view_port> (0: any free port, logged)
    view: bool = False
    view_port: int = DEFAULT_VIEW_PORT
    # SIGKILL a random node every `chaos` sim s (omnizen.stack.evaluation.chaos), drawn from
    # `chaos_nodes` (empty: every node but the simulator and the observers)
    chaos: float | None = None
    chaos_nodes: tuple[str, ...] = ()


@dataclass
class ScenarioResult:
    world: str
    behaviour: str
    reached: bool
    outcome: str
    sim_time_s: float
    wall_time_s: float
    path_length_m: float
    collisions: int
    min_clearance_m: float
    final_pose: list[float]
    goal: list[float] | None
    pose_rmse_m: float
    goal_reachable: bool | None
    shortest_path_m: float | None
    hit_points: list[list[float]]
    leave_points: list[list[float]]
    seed: int
    message: str = ""
    map_agreement: dict[str, float] | None = None  # explore: built map vs world (map_agreement)
    # sim time at which the runner last sent the goal before the behaviour acknowledged it
    # (the run's t = 0; sim time starts with the first send)
    sim_time_before_goal_s: float = 0.0
    # where each collision began: the world contact point (x, y), or the robot's if none came
    collision_points: list[list[float]] = field(default_factory=list)
    min_clearance_at: list[float] | None = None  # the robot's (x, y) at its closest approach
    lockstep: bool = True
    in_process: bool = False
    sensors: list[str] = field(default_factory=list)  # robot.toml names of the sensors the run used
    initial_pose: bool = True  # the estimators were told the start pose
    # With a localizer in the group (navigate): sim s from the start until the localizer
    # converged for the last time (it stayed converged, on one hypothesis, to the end; None:
    # not converged at the end) and how often it lost convergence or jumped to another
    # hypothesis after first having it. pose_error_m: the distance from the last estimate
    # (the scored one: state/pose_map for navigate, else state/pose) to the true position.
    # (For navigate pose_rmse_m counts from the convergence on: before it is a search.)
    localization_time_s: float | None = None
    localization_breaks: int | None = None
    pose_error_m: float | None = None
    # SLAM runs (see the module docstring): ate_m, rpe_m_per_m, rpe_deg_per_m, loops_accepted,
    # loops_rejected, loops_false (accepted, false on truth), loops_unjudged, keyframes
    slam: dict[str, Any] | None = None
    # SLAM runs: fusion's odometry in the same run (ate_m, rpe_*, pose_rmse_m) and, with
    # `odometry_map`, the map_agreement of the mapper on that odometry alone
    odometry: dict[str, Any] | None = None
    # With `record`: the bag's files, and the messages the recorder received (in all, per topic)
    recording: dict[str, Any] | None = None
    # Through processes: node restarts by the supervisor during the run. With `chaos`: its
    # period (sim s) and the kills (omnizen.stack.evaluation.chaos.Kill: node, pid, at_s, back_s
    # and stopped_s in run time, sim s; speed_mps and turn_radps at the kill, from truth)
    restarts: int = 0
    chaos_period_s: float | None = None
    kills: list[dict[str, Any]] = field(default_factory=list)

    @property
    def success(self) -> bool:
        """Exit-code verdict: goal reached, or an unreachable goal correctly reported."""
        if self.reached:
            return True
        return self.outcome == "unreachable" and self.goal_reachable is False

    def summary(self) -> str:
        verdict = "OK" if self.success else "FAILED"
        line = (f"{verdict}: {self.behaviour} in {self.world}: {self.outcome or 'no outcome'} after "
                f"{self.sim_time_s:.1f} s sim ({self.wall_time_s:.1f} s wall), path {self.path_length_m:.2f} m, "
                f"{self.collisions} collisions, min clearance {self.min_clearance_m:.3f} m, "
                f"pose RMSE {self.pose_rmse_m:.3f} m")
        if self.slam is not None:
            odom = (self.odometry or {}).get("ate_m")
            line += (f"; SLAM ATE {_fmt(self.slam.get('ate_m'))} m (odometry {_fmt(odom)} m), loops "
                     f"{self.slam['loops_accepted']} accepted ({self.slam['loops_false']} false), "
                     f"{self.slam['loops_rejected']} rejected")
        if self.chaos_period_s is not None:
            per_node: dict[str, int] = {}
            for k in self.kills:
                per_node[k["node"]] = per_node.get(k["node"], 0) + 1
            line += (f"; chaos every {self.chaos_period_s:g} s: {len(self.kills)} kills ("
                     f"{', '.join(f'{n} {c}' for n, c in sorted(per_node.items())) or 'none'}), "
                     f"{self.restarts} restarts")
        return line

    def to_json(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}


def _fmt(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.3f}"


class ScenarioObserver(Node):
    """The runner's node: it gives the goal and records what the run did, by sim time.

    It records stamped messages as they come, outside the lockstep rounds (the rounds do not
    wait for an observer), and the result is cut at the sim time the run ended: the stamp of
    the outcome, or `max_sim_time` after the start. So a lockstep run's result does not
    depend on how long the runner took to notice the end. In a lockstep group it sends the
    goal once the simulator has taken in every node named in `wait_for` (so the goal is
    handled at sim time 0, in the same round, however the group started); free-running, it
    sends it again until the behaviour acknowledges it. A behaviour that took the goal and then
    reports none (its node was restarted: chaos) is sent it again. Ground truth is read only here.
    """

    def __init__(self, behaviour: str, goal: tuple[float, float] | None, max_sim_time: float,
                 wait_for: set[str] | frozenset[str] = frozenset(), name: str = "scenario",
                 initial_pose: tuple[float, float, float] | None = None, goal_frame: str = "map",
                 estimate_topic: str = "state/pose", localizer_status: str | None = None,
                 slam: bool = False, **kw: Any) -> None:
        super().__init__(name, **kw)
        self.behaviour = behaviour
        self.goal = goal
        self.initial_pose = initial_pose
        self._initial_pose_sent = False
        self.goal_id = 1
        self.max_sim_time = max_sim_time
        self.goal_frame = goal_frame
        self.lock = threading.Lock()  # the runner's thread reads what the callbacks write
        self.truth: list[tuple[float, float, float, float]] = []  # t, x, y, yaw
        self.truth_speed: list[tuple[float, float, float]] = []  # t, speed (m/s), |turn rate| (rad/s)
        self.estimate: list[tuple[float, float, float, float]] = []  # t, x, y, yaw
        self.odometry: list[tuple[float, float, float, float]] = []  # SLAM runs: state/pose, t, x, y, yaw
        self.loops: list[msgs.LoopClosure] = []  # SLAM runs: every loop closure tried
        self.slam_status: list[msgs.Status] = []
        self.odom_maps: list[msgs.OccupancyGrid] = []  # the odometry-only mapper's, if it runs
        self.contacts: list[msgs.Contacts] = []
        self.maps: list[msgs.OccupancyGrid] = []
        self.paths: list[msgs.Path] = []
        self.converged: list[tuple[float, bool, int]] = []  # the localizer's reports: t, converged, jumps
        self.status: msgs.BehaviourStatus | None = None
        self.sim_time = 0.0  # the newest stamp heard
        self.ready = threading.Event()  # set by the runner once the goal takers listen
        self.sim_start: float | None = None if goal is not None else 0.0  # the run's t = 0
        self.outcome = ""
        self.end_time = math.inf  # sim time the run ended
        self.finished = threading.Event()
        self._goal_sent_wall = -math.inf
        self._wait_for = set(wait_for) | {name}  # itself too: its goal must be counted
        self._members: set[str] = set()
        self._member_ids: set[str] = set()  # the same, as participant ids (name/incarnation)
        self._acknowledged_once = False  # the behaviour has taken the goal (a restart loses it)
        self.goal_pub = self.publisher("goal", frame="map")
        self.initial_pose_pub = self.publisher("initialpose", frame="map")
        for topic, handler in (("sim/truth", self._on_truth), (estimate_topic, self._on_pose),
                               ("behaviour/status", self._on_status), ("sim/contacts", self._on_contacts),
                               ("plan/path", self._on_path), ("map", self._on_map)):
            self.subscribe(topic, handler, in_lockstep=False)
        if localizer_status:
            self.subscribe(localizer_status, self._on_localizer, msgs.Status, in_lockstep=False)
        if slam:
            self.subscribe(ODOMETRY_POSE, self._on_odometry, msgs.Odometry, in_lockstep=False)
            self.subscribe(SLAM_LOOPS, self._keep(self.loops), msgs.LoopClosure, in_lockstep=False)
            self.subscribe(SLAM_STATUS, self._keep(self.slam_status), msgs.Status, in_lockstep=False)
            self.subscribe(ODOMETRY_MAP_TOPIC, self._keep(self.odom_maps), msgs.OccupancyGrid,
                           latched=True, in_lockstep=False)
        if self.lockstep is not None:
            self.bus.watch_tokens(member_prefix(self.ns) + "**", self._on_member)
        else:
            self.subscribe("clock", self._on_clock)

    # ------------------------------------------------------------------ the goal
    def _on_member(self, key: str, alive: bool) -> None:
        pid = key[len(member_prefix(self.ns)):]
        with self.lock:
            (self._member_ids.add if alive else self._member_ids.discard)(pid)
            self._members = {m.partition("/")[0] for m in self._member_ids}
        self.call_soon(self.send_goal)

    def member_ids(self) -> set[str]:
        """The lockstep participants now (`name/incarnation`: a restarted node is a new one)."""
        with self.lock:
            return set(self._member_ids)

    def send_goal(self) -> None:
        """Send the start pose and the goal if it is time: once in lockstep, when every node
        takes part; else every 0.5 s wall until the behaviour acknowledges the goal (the
        robot stands still until then, so the start pose is still true)."""
        if not self.ready.is_set():
            return
        if self.goal is None:
            if self.lockstep is not None:
                with self.lock:
                    if not self._wait_for <= self._members:
                        return
            self._send_initial_pose(once=True)
            return
        if self.acknowledged:
            return
        if self.lockstep is not None:
            with self.lock:
                if self.sim_start is not None or not self._wait_for <= self._members:
                    return
        elif time.monotonic() - self._goal_sent_wall < 0.5:
            return
        self._send_initial_pose(once=False)
        msg = msgs.Goal(x=self.goal[0], y=self.goal[1], goal_id=self.goal_id)
        msg.header.frame = self.goal_frame
        self.goal_pub.publish(msg)
        self._goal_sent_wall = time.monotonic()
        self.sim_start = self.now()

    def _send_initial_pose(self, once: bool) -> None:
        if self.initial_pose is None or (once and self._initial_pose_sent):
            return
        self.initial_pose_pub.publish(msgs.PoseEstimate(pose=np.array(self.initial_pose),
                                                        covariance=np.diag(np.square(START_POSE_STD))))
        self._initial_pose_sent = True

    def resend_goal(self) -> None:
        """Send the goal again, alone: the behaviour's node was restarted and lost it (its
        status names no goal, or another). Not the start pose: the robot has moved since."""
        if self.goal is None or self.finished.is_set():
            return
        msg = msgs.Goal(x=self.goal[0], y=self.goal[1], goal_id=self.goal_id)
        msg.header.frame = self.goal_frame
        self.goal_pub.publish(msg)
        self.log.info("goal sent again: the behaviour lost it (restarted)", goal_id=self.goal_id,
                      sim_time=round(self.sim_time, 3))

    @property
    def acknowledged(self) -> bool:
        st = self.status
        return st is not None and (st.goal_id == self.goal_id or self.goal is None)

    def stop_behaviour(self) -> None:
        """Pre-empt the behaviour (a run that timed out or was aborted)."""
        self.goal_pub.publish(msgs.Goal(command="stop", goal_id=self.goal_id + 1))

    def _finish(self, outcome: str, t: float) -> None:
        if not self.finished.is_set():
            self.outcome, self.end_time = outcome, t
            self.finished.set()

    # ------------------------------------------------------------------ records
    def _heard(self, t: float) -> None:
        """Sim time `t` was heard: the run times out `max_sim_time` after its start."""
        self.sim_time = max(self.sim_time, t)
        if self.sim_start is not None and t - self.sim_start >= self.max_sim_time:
            self._finish("timed_out", self.sim_start + self.max_sim_time)

    def _on_clock(self, m: msgs.Clock) -> None:
        self._heard(m.time)
        self.send_goal()

    def _on_truth(self, m: msgs.Truth) -> None:
        with self.lock:
            self.truth.append((m.header.stamp, *m.pose.tolist()))
            self.truth_speed.append((m.header.stamp, math.hypot(m.twist[0], m.twist[1]), abs(float(m.twist[2]))))
        self._heard(m.header.stamp)

    def _on_pose(self, m: msgs.Odometry | msgs.PoseEstimate) -> None:
        with self.lock:
            self.estimate.append((m.header.stamp, *(float(v) for v in m.pose[:3])))  # type: ignore[arg-type]

    def _on_odometry(self, m: msgs.Odometry) -> None:
        with self.lock:
            self.odometry.append((m.header.stamp, *(float(v) for v in m.pose[:3])))  # type: ignore[arg-type]

    def _keep(self, into: list[Any]) -> Any:
        """A callback that appends each message to `into` (under the lock)."""
        def keep(m: msgs.Message) -> None:
            with self.lock:
                into.append(m)
        return keep

    def _on_localizer(self, m: msgs.Status) -> None:
        with self.lock:
            self.converged.append((m.header.stamp, m.counters.get("converged", 0.0) > 0.5,
                                   int(m.counters.get("jumps", 0.0))))

    def _on_status(self, m: msgs.BehaviourStatus) -> None:
        if m.behaviour != self.behaviour or self.finished.is_set():
            return
        self.status = m
        if self.acknowledged:
            self._acknowledged_once = True
            if m.outcome:
                self._finish(m.outcome, m.header.stamp)
        elif self._acknowledged_once:  # a restarted behaviour node, without the goal
            self.resend_goal()

    def _on_map(self, m: msgs.OccupancyGrid) -> None:
        with self.lock:
            self.maps.append(m)

    def _on_contacts(self, m: msgs.Contacts) -> None:
        with self.lock:
            self.contacts.append(m)

    def _on_path(self, m: msgs.Path) -> None:
        with self.lock:
            self.paths.append(m)

    # ------------------------------------------------------------------ the run, cut at its end
    def record(self) -> RunRecord:
        """What happened from the start to the end of the run (sim time), in stamp order."""
        start = self.sim_start or 0.0
        end = self.end_time if math.isfinite(self.end_time) else self.sim_time

        def during(items: list[Any]) -> list[Any]:
            return sorted((m for m in items if start <= m.header.stamp <= end), key=lambda m: m.header.stamp)

        def rows(items: Sequence[tuple[float, ...]], width: int) -> np.ndarray:
            arr = np.asarray(sorted(items), dtype=float).reshape(-1, width)
            return arr[(arr[:, 0] >= start) & (arr[:, 0] <= end)]

        with self.lock:
            truth, est, odom = rows(self.truth, 4), rows(self.estimate, 4), rows(self.odometry, 4)
            speeds = rows(self.truth_speed, 3)
            contacts, maps, paths = during(self.contacts), during(self.maps), during(self.paths)
            loops, status, odom_maps = during(self.loops), during(self.slam_status), during(self.odom_maps)
            converged = sorted(c for c in self.converged if start <= c[0] <= end)
        return RunRecord(start, end, truth, est, contacts, maps[-1] if maps else None,
                         paths[-1].poses.copy() if paths else None, converged, odom, loops,
                         status[-1].counters if status else {}, odom_maps[-1] if odom_maps else None, speeds)


@dataclass
class RunRecord:
    """A run as the observer saw it, from its start to its end (sim time)."""

    start: float
    end: float
    truth: np.ndarray  # rows t, x, y, yaw
    estimate: np.ndarray  # rows t, x, y, yaw
    contacts: list[msgs.Contacts]
    map: msgs.OccupancyGrid | None
    path: np.ndarray | None
    converged: list[tuple[float, bool, int]] = field(default_factory=list)  # the localizer's reports
    odometry: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # SLAM runs: state/pose rows
    loops: list[msgs.LoopClosure] = field(default_factory=list)  # SLAM runs: the closures tried
    slam_counters: dict[str, float] = field(default_factory=dict)  # the SLAM node's last status
    odometry_map: msgs.OccupancyGrid | None = None  # the odometry-only mapper's last map
    speeds: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # truth: t, speed, |turn rate|

    def loop_scores(self) -> dict[str, int]:
        """The loop closures tried: accepted, rejected, and the accepted ones false on truth
        (`trajectory.judge_loop`); a closure whose stamps truth does not cover is unjudged."""
        verdicts = [(c.accepted, judge_loop(self.truth, c)) for c in self.loops]
        return {"loops_accepted": sum(a for a, _ in verdicts),
                "loops_rejected": sum(not a for a, _ in verdicts),
                "loops_false": sum(a and v is not None and v.false for a, v in verdicts),
                "loops_rejected_false": sum(not a and v is not None and v.false for a, v in verdicts),
                "loops_unjudged": sum(v is None for _, v in verdicts)}

    def localization(self) -> tuple[float | None, int | None]:
        """When the localizer converged for the last time (s after the start; None if it was
        not converged at the end), and how often it lost convergence, or jumped to another
        hypothesis, after first having it (None: no localizer reports)."""
        if not self.converged:
            return None, None
        onset: float | None = None
        breaks, was, jumps_before = 0, False, self.converged[0][2]
        for t, now, jumps in self.converged:
            jumped = jumps != jumps_before
            if now and (not was or jumped):
                breaks += int(was)
                onset = t
            elif was and not now:
                breaks += 1
                onset = None
            was, jumps_before = now, jumps
        return (None if onset is None else onset - self.start), breaks

    def final_error(self) -> float | None:
        """Distance from the last estimate to the true position at its stamp (None: none)."""
        if len(self.estimate) == 0 or len(self.truth) == 0:
            return None
        t, x, y = self.estimate[-1, :3]
        tx, ty = np.interp(t, self.truth[:, 0], self.truth[:, 1]), np.interp(t, self.truth[:, 0], self.truth[:, 2])
        return float(math.hypot(x - tx, y - ty))

    def robot_xy(self, t: float) -> list[float] | None:
        """The robot's true (x, y) at the last truth sample up to `t`, to the mm."""
        k = int(np.searchsorted(self.truth[:, 0], t, side="right")) - 1
        return [round(float(v), 3) for v in self.truth[k, 1:3]] if k >= 0 else None

    def collisions(self) -> tuple[int, list[list[float]]]:
        """How many contacts began, and where: the world contact point, or the robot's position."""
        points: list[list[float]] = []
        before = 0
        for m in self.contacts:
            if m.events > before:
                where = [round(float(v), 3) for v in m.points[0]] if len(m.points) else self.robot_xy(m.header.stamp)
                points.append(where or [math.nan, math.nan])
            before = max(before, m.events)
        return (int(self.contacts[-1].events) if self.contacts else 0), points

    def closest_approach(self) -> tuple[float, list[float] | None]:
        """The smallest clearance to the world, and where the robot was then (the first time)."""
        best, at = math.inf, None
        for m in self.contacts:
            if m.clearance < best:
                best, at = m.clearance, self.robot_xy(m.header.stamp)
        return best, at


def path_length(xy: np.ndarray) -> float:
    if len(xy) < 2:
        return 0.0
    return float(np.hypot(*np.diff(xy, axis=0).T).sum())


def pose_rmse(truth: np.ndarray, estimate: np.ndarray) -> float:
    """RMS position error of the estimate against truth interpolated at the estimate's stamps."""
    if len(truth) < 2 or len(estimate) == 0:
        return math.nan
    t = estimate[:, 0]
    inside = (t >= truth[0, 0]) & (t <= truth[-1, 0])
    if not inside.any():
        return math.nan
    t = t[inside]
    tx = np.interp(t, truth[:, 0], truth[:, 1])
    ty = np.interp(t, truth[:, 0], truth[:, 2])
    return float(np.sqrt(np.mean((estimate[inside, 1] - tx) ** 2 + (estimate[inside, 2] - ty) ** 2)))


def trajectory_scores(truth: np.ndarray, estimate: np.ndarray) -> dict[str, float | None]:
    """ATE after SE(2) alignment and relative error per metre of an estimate (rows t, x, y,
    yaw) against truth, rounded, None where undefined (`omnizen.stack.evaluation.trajectory`)."""
    rpe = relative_error(truth, estimate)

    def num(v: float, digits: int) -> float | None:
        return round(v, digits) if math.isfinite(v) else None

    return {"ate_m": num(ate_rmse(truth, estimate), 4), "rpe_m_per_m": num(rpe.translation_per_m, 5),
            "rpe_deg_per_m": num(rpe.rotation_deg_per_m, 4), "pose_rmse_m": num(pose_rmse(truth, estimate), 4)}


def map_agreement(world: Any, grid: msgs.OccupancyGrid, free_below: int = 25,
                  occupied_above: int = 65, band: float = 0.10,
                  inflation: InflationConfig | None = None) -> dict[str, float]:
    """How well a built map matches the world, scored on the world rasterised at the map's
    resolution:

    - `free`: share of the reachable free space (free cells connected to the start) that the
      map reads free, leaving out a `band` (m) along the walls, where a 15° sonar cone cannot
      place a wall to better than a couple of cells;
    - `free_strict`: the same with no band;
    - `free_centre`: share of the cells the robot's centre can reach (the world inflated by
      `inflation`, default the robot's radius + 0.05 m; connected to the start) read free:
      the space a frontier explorer drives through, so what it can be sure to map;
    - `false_obstacles`: share of those cells read occupied;
    - `walls`: share of the occupied cells bordering the reachable space with a cell read
      occupied within one cell of them (the cone again);
    - `walls_strict`: the share read occupied on the cell itself.

    Unknown counts as wrong everywhere. benchmarks/bench_explore.py scores its runs with this.
    """
    from scipy import ndimage


    built = GridMap.from_msg(grid)
    truth = world.occupancy(built.resolution)
    start_rc = tuple(int(v) for v in truth.cell_of(world.start[:2]))
    reachable = _connected(~truth.grid, start_rc)
    if inflation is None:
        inflation = InflationConfig(robot_radius=load_robot().chassis_radius)
    centre = _connected(ClearanceMap(truth.to_gridmap(), inflation).traversable, start_rc)
    border = ndimage.binary_dilation(reachable, structure=np.ones((3, 3), bool)) & truth.grid
    clear = ndimage.distance_transform_edt(~truth.grid) * built.resolution > band + 1e-9
    gx, gy = truth.cell_centers()
    rows, cols = built.world_to_cell(gx, gy)
    inside = built.in_bounds(rows, cols)
    # (dilated on the built map: a wall a cell off may lie beyond the world's raster)
    near_built = ndimage.binary_dilation(built.data > occupied_above, structure=np.ones((3, 3), bool))
    value = np.full(truth.grid.shape, -1, dtype=np.int16)
    value[inside] = built.data[rows[inside], cols[inside]]
    near_occupied = np.zeros(truth.grid.shape, dtype=bool)
    near_occupied[inside] = near_built[rows[inside], cols[inside]]
    known_free = (value >= 0) & (value < free_below)
    occupied = value > occupied_above

    def share(cells: np.ndarray, good: np.ndarray) -> float:
        return float((cells & good).sum() / max(1, cells.sum()))

    return {"free": share(reachable & clear, known_free), "free_strict": share(reachable, known_free),
            "free_centre": share(centre, known_free), "false_obstacles": share(centre, occupied),
            "walls": share(border, near_occupied), "walls_strict": share(border, occupied)}


def _connected(cells: np.ndarray, start_rc: tuple[int, ...]) -> np.ndarray:
    """The cells 4-connected to `start_rc` (none if the start is not among them). A* moves
    diagonally only where it could go round by the two orthogonal cells: the same sets."""
    from scipy import ndimage

    labels, _ = ndimage.label(cells)
    return labels == labels[start_rc] if labels[start_rc] else np.zeros_like(cells, dtype=bool)


def reference_path(world: Any, start: tuple[float, float], goal: tuple[float, float]) -> tuple[bool, float | None]:
    """Is the goal reachable for the robot's footprint, and how long is the shortest path?"""

    planner = Planner(PlannerConfig(algorithm="astar", fallback_to_astar=False))
    planner.set_map(world.occupancy(0.05).to_gridmap())
    result = planner.plan(np.array(start), np.array(goal), algorithm="astar")
    return result.ok, (result.length if result.ok else None)


def load_world_bounds(world_path: Path) -> tuple[float, float, float, float]:

    return load_world(world_path).bounds()


def tells_start_pose(opts: ScenarioOptions) -> bool:
    """Whether the runner sends the world's start pose (navigate localizes globally instead,
    except with SLAM, whose map is anchored at the start pose)."""
    if opts.initial_pose is not None:
        return opts.initial_pose
    return opts.behaviour != "navigate" or opts.slam


def group_file_of(opts: ScenarioOptions) -> Path:
    """The group a scenario runs: `group_file`, else configs/<behaviour>.toml, or with `slam`
    configs/slam_<behaviour>.toml. ConfigError for a behaviour without a SLAM variant."""
    if opts.group_file:
        return Path(opts.group_file)
    if opts.slam and opts.behaviour not in SLAM_BEHAVIOURS:
        raise ConfigError(f"--slam goes with --behaviour {', '.join(SLAM_BEHAVIOURS)}; not {opts.behaviour}")
    if opts.odometry_map and not opts.slam:
        raise ConfigError("the odometry-only map (--odometry-map) goes with --slam")
    return config_path(f"slam_{opts.behaviour}.toml" if opts.slam else f"{opts.behaviour}.toml")


def odometry_mapper(grid: dict[str, Any]) -> NodeConfig:
    """The odometry-only mapper of a SLAM run: the explore group's mapper, on fusion's pose,
    publishing on ODOMETRY_MAP_TOPIC, with the grid `grid` (origin_x, origin_y, width, height)."""
    base = load_group(config_path("explore.toml")).nodes["mapper"]
    params = {**base.params, **grid, "pose_topic": ODOMETRY_POSE, "map_topic": ODOMETRY_MAP_TOPIC}
    return NodeConfig(name=ODOMETRY_MAPPER, cls=base.cls, command=None, params=params, restart=base.restart,
                      max_restarts=base.max_restarts, backoff=base.backoff, required=False, after=["fusion"],
                      use_sim_time=base.use_sim_time, stop_timeout=base.stop_timeout)


def sends_goal(opts: ScenarioOptions) -> bool:
    """Whether the runner gives the behaviour a goal (a wall-follow lap run starts by itself)."""
    return bool(MAIN_STATUS[opts.behaviour][2]) and not opts.laps


def build_group(opts: ScenarioOptions, world_path: Path, start: tuple[float, float, float]) -> GroupConfig:
    """The scenario's group (`group_file_of`) with the run's world, seed, sensors, lockstep
    and parameters (and, with `odometry_map`, the odometry-only mapper added)."""
    group_file = group_file_of(opts)
    if not group_file.exists():
        raise ConfigError(f"no group file for behaviour '{opts.behaviour}' ({group_file})")
    start_on = "goal" if sends_goal(opts) else ("initialpose" if tells_start_pose(opts) else "")
    overrides: dict[str, dict[str, Any]] = {
        "sim": {"world": str(world_path), "speed": opts.speed, "seed": opts.seed,
                # Sim time starts with the goal (or the start pose): the same seed gives the
                # same run (where the world's movers are when the robot sets off), however
                # long start-up took.
                "start_on": start_on},
    }
    if opts.laps:
        overrides["wallfollow"] = {"autostart": True, "laps": opts.laps}
    group = load_group(group_file)
    if "map_server" in group.nodes:
        overrides["map_server"] = {"file": opts.map_file, "world": ""} if opts.map_file else {"world": str(world_path)}
    xmin, ymin, xmax, ymax = load_world_bounds(world_path)
    grid = {"origin_x": xmin - 1.0, "origin_y": ymin - 1.0, "width": xmax - xmin + 2.0, "height": ymax - ymin + 2.0}
    extra = {ODOMETRY_MAPPER: odometry_mapper(grid)} if opts.odometry_map else {}
    if opts.view and view_node(group) is None:
        extra[VIZ_NODE_NAME] = new_view_node()
    names = [*group.nodes, *extra]
    # The live view is an observer outside the rounds: sim time does not wait for it to start
    # (a view that cannot, its port taken say, must not hold the run).
    observers = observers_of({**group.nodes, **extra})
    for node in MAP_BUILDERS:
        if node in group.nodes:
            overrides[node] = dict(grid)
    for node, params in opts.extra_params.items():
        (extra[node].params if node in extra else overrides.setdefault(node, {})).update(params)
    if opts.in_process and not opts.lockstep:
        raise ConfigError("--in-process runs in lockstep: it cannot free-run")
    if opts.lockstep:
        # Sim time starts once every node of the group and the runner's observer take part.
        overrides["sim"]["lockstep_wait_for"] = [*(n for n in names if n != "sim" and n not in observers), "scenario"]
        if "planner" in group.nodes:  # RRT* on a fixed iteration count, seeded: the same paths
            overrides["planner"] = {"seed": opts.seed, **overrides.get("planner", {})}
        if "localization" in group.nodes:  # the same particle draws
            overrides["localization"] = {"seed": opts.seed, **overrides.get("localization", {})}
    group = load_group(group_file, overrides)
    group.nodes.update(extra)
    if opts.chaos is not None:
        for name in chaos_victims(opts, group, observers):
            group.nodes[name] = restart_policy(group.nodes[name], kills_in(opts.max_sim_time, opts.chaos))
    if opts.view:
        add_view(group, opts.view_port)
    group.lockstep = opts.lockstep
    group.sensors = "+".join(run_sensors(opts, group))
    return group


def observers_of(nodes: dict[str, NodeConfig]) -> set[str]:
    """The nodes outside the lockstep rounds (OBSERVER_CLASSES)."""
    return {name for name, node in nodes.items() if node.cls in OBSERVER_CLASSES}


def chaos_victims(opts: ScenarioOptions, group: GroupConfig, observers: set[str]) -> list[str]:
    """The nodes `opts.chaos` may kill: `opts.chaos_nodes`, else every node of the group but
    the simulator and the observers. ConfigError when chaos cannot run as asked."""
    if opts.in_process:
        raise ConfigError("--chaos kills node processes: it runs through processes, not --in-process")
    if not opts.lockstep:
        raise ConfigError("--chaos runs in lockstep (it tells a restarted node by its lockstep membership): "
                          "not with --free-run")
    if opts.chaos is None or not opts.chaos > 0:
        raise ConfigError(f"--chaos {opts.chaos}: expected a period > 0 (sim s)")
    allowed = victims(group.nodes, observers)
    chosen = list(opts.chaos_nodes) or allowed
    wrong = sorted(set(chosen) - set(allowed))
    if wrong:
        raise ConfigError(f"--chaos-nodes {', '.join(wrong)}: not a node chaos may kill here "
                          f"(choose from {', '.join(allowed)})")
    return sorted(set(chosen))


def run_sensors(opts: ScenarioOptions, group: GroupConfig) -> tuple[str, ...]:
    """The sensors a scenario uses: `opts.sensors`, else the group file's, else robot.toml's
    default set; `lidar` adds the lidar. ConfigError on an unknown name."""
    choice = opts.sensors or group.sensors
    if opts.lidar:
        choice = f"{choice or load_robot().default_sensors}+lidar"
    return load_robot().resolve_sensors(choice)


class LogTail(io.TextIOBase):
    """Where the group's log lines go: an optional file, and the last lines kept to explain a
    failure."""

    def __init__(self, file: IO[str] | None, keep: int = 40) -> None:
        self.file = file
        self.lines: deque[str] = deque(maxlen=keep)

    def write(self, text: str) -> int:
        if self.file is not None:
            self.file.write(text)
        self.lines.extend(line for line in text.splitlines() if line.strip())
        return len(text)

    def flush(self) -> None:
        if self.file is not None:
            self.file.flush()

    def isatty(self) -> bool:
        return False

    def tail(self) -> str:
        return "\n".join(self.lines)


class ScenarioRunner:
    """Runs one scenario end to end. `run()` returns the result; `progress` gets status lines."""

    def __init__(self, opts: ScenarioOptions, transport: TransportConfig | None = None,
                 namespace: str | None = None, progress: IO[str] | None = None,
                 log: IO[str] | None = None) -> None:

        if opts.behaviour not in BEHAVIOURS:
            raise ConfigError(f"--behaviour {opts.behaviour!r}: expected one of {list(BEHAVIOURS)}")
        self.opts = opts
        self.world_path = resolve_world(opts.world)
        self.world = load_world(self.world_path)
        self.main_node, self.status_name, self.goal_takers = MAIN_STATUS[opts.behaviour]
        if opts.laps and (opts.behaviour != "wallfollow" or opts.goal is not None or opts.laps < 0):
            raise ConfigError("--laps N (N > 0) goes with --behaviour wallfollow and no --goal")
        self.sends_goal = sends_goal(opts)
        goal = (opts.goal or self.world.goal) if self.sends_goal else None
        if goal is None and opts.behaviour in ("bug2", "plan", "navigate"):
            raise ConfigError(f"{self.world_path}: the world has no [goal]; pass --goal X,Y")
        self.goal = goal
        self.transport = transport or TransportConfig.from_env()
        self.group = build_group(opts, self.world_path, self.world.start)
        # the pose estimate the run is scored on
        self.estimate_topic = SLAM_POSE if opts.slam else ESTIMATE_TOPIC.get(opts.behaviour, "state/pose")
        if namespace:
            self.group.namespace = namespace
        self.transport = self.transport.with_overrides(namespace=self.group.namespace)  # guarded, if secure
        self.chaos_victims = (chaos_victims(opts, self.group, observers_of(self.group.nodes))
                              if opts.chaos is not None else [])
        self.chaos: Chaos | None = None
        self.restarts = 0
        self.progress = progress
        self.log = log
        self._last_progress = 0.0  # wall s of the last progress line
        self.recording: dict[str, Any] | None = None

    def _check_namespace_free(self) -> None:
        """Refuse to start a second simulated robot on a namespace that already has nodes: the
        two groups' topics would mix (two simulators on one `sim/truth`)."""

        if not self.transport.connect or not tcp_endpoint_open(self.transport.connect[0]):
            return  # no router yet: nothing can be running through it
        with open_session(self.transport) as session:
            alive = list_nodes(session, self.group.namespace, timeout=0.5)
        if alive:
            raise ConfigError(f"namespace '{self.group.namespace}' already has live nodes ({', '.join(alive)}); "
                              "stop that group or pass --ns NAME")

    def _takes_goals(self, session: zenoh.Session) -> bool:
        """Whether the nodes that act on the goal have announced their `goal` subscriptions.

        A node is alive before its constructor has subscribed; a first goal sent then would
        start sim time (the simulator's `start_on`) and reach only the simulator, and the
        run would begin with the robot idle while the resent goal is on its way."""
        ns = self.group.namespace
        listening = [(name, msgs.Goal.TYPE, "goal") for name in self.goal_takers] if self.sends_goal else []
        if tells_start_pose(self.opts):
            listening += [(name, msgs.PoseEstimate.TYPE, "initialpose") for name in POSE_TAKERS
                          if name in self.group.nodes]
        return all(token_alive(session, endpoint_token_key(ns, "sub", name, kind, topic), 0.5)
                   for name, kind, topic in listening)

    def _observer(self, **kw: Any) -> ScenarioObserver:
        b = self.opts.behaviour
        start = tuple(float(v) for v in self.world.start) if tells_start_pose(self.opts) else None
        return ScenarioObserver(self.status_name, self.goal, self.opts.max_sim_time, ns=self.group.namespace,
                                use_sim_time=True, lockstep=self.group.lockstep,
                                wait_for={name for name, node in self.group.nodes.items()
                                          if node.cls not in OBSERVER_CLASSES},
                                initial_pose=start,  # type: ignore[arg-type]
                                goal_frame=GOAL_FRAME.get(b, "map"), estimate_topic=self.estimate_topic,
                                localizer_status=LOCALIZER_STATUS if "localization" in self.group.nodes else None,
                                slam=self.opts.slam, **kw)

    def _progress(self, obs: ScenarioObserver, wall: float) -> None:
        if self.progress is None:
            return
        st = obs.status
        d = f"{st.distance_to_goal:6.2f} m" if st and math.isfinite(st.distance_to_goal) else "   -   "
        state = f"{st.behaviour}:{st.state}" if st else "starting"
        line = (f"  sim {obs.sim_time - (obs.sim_start or 0.0):7.1f} s  wall {wall:6.1f} s  "
                f"to goal {d}  {state:<32}")
        if self.progress.isatty():
            self.progress.write("\r" + line)
        else:
            self.progress.write(line + "\n")
        self.progress.flush()

    def _progress_due(self, wall: float) -> bool:
        every = 0.5 if self.progress is not None and self.progress.isatty() else 5.0
        if wall - self._last_progress > every:
            self._last_progress = wall
            return True
        return False

    def run(self) -> ScenarioResult:
        """Run the scenario (through processes, or in this process with `opts.in_process`)."""
        self._last_progress = 0.0
        t0 = time.monotonic()
        obs, outcome = self._run_in_process(t0) if self.opts.in_process else self._run_processes(t0)
        return self._result(obs, outcome, time.monotonic() - t0)

    def _run_processes(self, t0: float) -> tuple[ScenarioObserver, str]:
        with tempfile.TemporaryDirectory(prefix="omnizen-run-") as state_dir:
            for node, param in STATE_FILES.items():  # a restarted node resumes from its own
                if node in self.group.nodes:
                    self.group.nodes[node].params[param] = str(Path(state_dir) / f"{node}.state")
            return self._run_supervised(t0)

    def _run_supervised(self, t0: float) -> tuple[ScenarioObserver, str]:
        logs = LogTail(self.log)
        sup = Supervisor(self.group, self.transport, out=logs, colour=False)
        self._check_namespace_free()
        obs: ScenarioObserver | None = None
        if self.opts.record:  # its own process, started first: the runner's must not share its load
            self.group.nodes = {RECORDER: recorder_config(self.group, self.opts.record, overwrite=True,
                                                          run=self._run_metadata()), **self.group.nodes}
        if self.opts.chaos is not None:
            self.chaos = Chaos(self.opts.chaos, self.opts.seed, self.chaos_victims, sup.kill)
        try:
            sup.start_router()
            obs = self._observer(transport=sup.transport)
            spinner = threading.Thread(target=obs.spin, name="scenario-observer", daemon=True)
            spinner.start()
            sup.start_nodes()
            sup.supervise_in_background()
            deadline = time.monotonic() + 60.0
            while not (sup.wait_alive([self.main_node], 0.5) and self._takes_goals(obs.session)
                       and self._recording(obs.session)):
                if sup.exit_code or time.monotonic() > deadline:
                    raise RuntimeError(f"the {self.main_node} node never came up; the group's last "
                                       f"log lines:\n{logs.tail()}")
            obs.ready.set()
            obs.call_soon(obs.send_goal)
            outcome = ""
            while not obs.finished.wait(0.02):
                wall = time.monotonic() - t0
                obs.call_soon(obs.send_goal)  # (free-running: resent until acknowledged)
                if self.chaos is not None and obs.sim_start is not None:
                    kill = self.chaos.tick(obs.sim_time - obs.sim_start, obs.member_ids())
                    if kill is not None:
                        logs.write(f"[scenario] chaos: SIGKILL {kill.node} (pid {kill.pid}) at {kill.at_s:.2f} s\n")
                if wall > self.opts.wall_timeout or sup.exit_code:
                    outcome = "aborted"
                    break
                if self._progress_due(wall):
                    self._progress(obs, wall)
            outcome = obs.outcome or outcome
            if outcome in ("timed_out", "aborted"):
                obs.call_soon(obs.stop_behaviour)
                time.sleep(0.1)
            if self.progress:
                self.progress.write("\n")
            obs.request_shutdown()
            spinner.join(5.0)
            self.restarts = sup.restarts
        finally:
            sup.stop()
            if obs is not None:
                obs.close()
        if self.opts.record:
            self._read_recording()
        self.logs = logs
        return obs, outcome

    def _run_in_process(self, t0: float) -> tuple[ScenarioObserver, str]:
        logs = LogTail(self.log)
        # The nodes log to stderr; in one process that is the runner's: keep it to the log file.
        with contextlib.redirect_stderr(logs):
            return self._run_group_in_process(t0, logs)

    def _run_group_in_process(self, t0: float, logs: LogTail) -> tuple[ScenarioObserver, str]:
        self.logs = logs
        group = InProcessGroup(self.group)
        recorder: RecorderNode | None = None
        try:
            recorder = self._recorder(bus=group.bus())
            obs = self._observer(bus=group.bus())
            group.add(obs)
            obs.ready.set()  # in-process, every node listens once built
            aborted = False

            def done() -> bool:
                nonlocal aborted
                wall = time.monotonic() - t0
                if self._progress_due(wall):
                    self._progress(obs, wall)
                aborted = wall > self.opts.wall_timeout
                return obs.finished.is_set() or aborted

            group.run(done)
            if self.progress:
                self.progress.write("\n")
        finally:
            if recorder is not None:
                recorder.close()
            group.close()
        if recorder is not None:
            self._read_recording()
        return obs, obs.outcome or ("aborted" if aborted else "")

    def _run_metadata(self) -> str:
        return json.dumps({"world": str(self.world_path), "behaviour": self.opts.behaviour, "seed": self.opts.seed,
                           "goal": list(self.goal) if self.goal else None})

    def _recording(self, session: zenoh.Session) -> bool:
        """Whether the recorder (if the run has one) has subscribed: then the run may start."""
        return not self.opts.record or token_alive(session, ready_token_key(self.group.namespace), 0.5)

    def _recorder(self, **kw: Any) -> RecorderNode | None:
        """In-process with `record`: the recorder of every topic of the namespace, on the group's
        bus, built before sim time starts, so the bag holds the whole run (and the group)."""
        if not self.opts.record:
            return None
        cfg = recorder_config(self.group, self.opts.record, overwrite=True, run=self._run_metadata())
        return RecorderNode(ns=self.group.namespace, params=cfg.params, **kw)

    def _read_recording(self) -> None:
        """The result's `recording`: the bag's files and the messages the recorder wrote (its
        own tally, kept in the bag) per topic."""
        assert self.opts.record is not None
        try:
            reader = BagReader(self.opts.record)
            tally = reader.recorded_counts()
        except ConfigError as exc:
            raise RuntimeError(f"--record: the recorder left no bag ({exc})") from exc
        if tally is None:
            raise RuntimeError(f"--record: {self.opts.record} was cut short (the recorder did not finish)")
        counts, rejected = tally
        self.recording = {"files": [str(f) for f in reader.files], "messages": sum(counts.values()),
                          "topics": counts, "rejected": rejected}

    def _save_map(self, grid: msgs.OccupancyGrid | None) -> None:

        assert self.opts.save_map is not None
        if grid is None:
            raise RuntimeError("--save-map: no map was published during the run")
        self.saved_map = save_map(GridMap.from_msg(grid), Path(self.opts.save_map).with_suffix(".yaml"))

    def _result(self, obs: ScenarioObserver, outcome: str, wall: float) -> ScenarioResult:
        run = obs.record()
        truth, est = run.truth, run.estimate
        if self.opts.save_map:
            self._save_map(run.map)
        final = truth[-1, 1:].tolist() if len(truth) else list(self.world.start)
        goal = list(self.goal) if self.goal else None
        reachable, shortest = (reference_path(self.world, self.world.start[:2], self.goal)
                               if self.goal else (None, None))
        st = obs.status
        scores = (map_agreement(self.world, run.map)
                  if run.map is not None and (self.opts.behaviour == "explore" or self.opts.slam) else None)
        reached = outcome == "reached" and goal is not None and math.dist(final[:2], goal) <= REACHED_TOLERANCE
        collisions, collision_points = run.collisions()
        min_clearance, min_clearance_at = run.closest_approach()
        localized, breaks = run.localization()
        if "localization" in self.group.nodes and self.estimate_topic == "state/pose_map":  # scored once converged
            est = est[est[:, 0] >= run.start + localized] if localized is not None else est[:0]
        slam, odometry = self._slam_scores(run) if self.opts.slam else (None, None)
        final_error = run.final_error()
        self.truth_xy = truth[:, 1:3]
        self.estimate_xy = est[:, 1:3]
        self.odometry_xy = run.odometry[:, 1:3]  # SLAM runs: fusion's odometry beside the SLAM pose
        self.planned_path = run.path
        return ScenarioResult(
            world=self.world.name,
            behaviour=self.opts.behaviour,
            reached=reached if self.goal else outcome in SUCCESS,
            outcome=outcome,
            sim_time_s=round(run.end - run.start, 3),
            wall_time_s=round(wall, 3),
            path_length_m=round(path_length(truth[:, 1:3]), 3),
            collisions=collisions,
            min_clearance_m=round(min_clearance, 4),
            final_pose=[round(v, 4) for v in final],
            goal=goal,
            pose_rmse_m=round(pose_rmse(truth, est), 4),
            goal_reachable=reachable,
            shortest_path_m=None if shortest is None else round(shortest, 3),
            hit_points=st.hit_points.tolist() if st is not None else [],
            leave_points=st.leave_points.tolist() if st is not None else [],
            seed=self.opts.seed,
            message=st.message if st is not None else "",
            sim_time_before_goal_s=run.start,
            collision_points=collision_points,
            min_clearance_at=min_clearance_at,
            map_agreement=None if scores is None else {k: round(v, 4) for k, v in scores.items()},
            lockstep=self.group.lockstep,
            in_process=self.opts.in_process,
            sensors=self.group.sensors.split("+"),
            initial_pose=tells_start_pose(self.opts),
            localization_time_s=None if localized is None else round(localized, 3),
            localization_breaks=breaks,
            pose_error_m=None if final_error is None else round(final_error, 4),
            slam=slam,
            odometry=odometry,
            recording=self.recording,
            restarts=self.restarts,
            chaos_period_s=self.opts.chaos,
            kills=self._judged_kills(run),
        )

    def _judged_kills(self, run: RunRecord) -> list[dict[str, Any]]:
        """The chaos kills, with what truth says of each (`Chaos.judge`), as JSON rows."""
        if self.chaos is None:
            return []
        speeds = run.speeds.copy()
        speeds[:, 0] -= run.start  # run times, as the kills'
        self.chaos.judge(speeds)
        return [k.to_json() for k in self.chaos.kills]

    def _slam_scores(self, run: RunRecord) -> tuple[dict[str, Any], dict[str, Any]]:
        """A SLAM run's `slam` and `odometry` result fields (see the module docstring)."""
        slam: dict[str, Any] = trajectory_scores(run.truth, run.estimate)
        del slam["pose_rmse_m"]  # the result's own pose_rmse_m
        slam.update(run.loop_scores())
        if "keyframes" in run.slam_counters:
            slam["keyframes"] = int(run.slam_counters["keyframes"])
        for key in ("compute_s", "realtime_factor"):  # the SLAM node's own CPU budget
            if key in run.slam_counters:
                slam[key] = round(float(run.slam_counters[key]), 2)
        odometry: dict[str, Any] = trajectory_scores(run.truth, run.odometry)
        if run.odometry_map is not None:
            odometry["map_agreement"] = {k: round(v, 4) for k, v in map_agreement(self.world, run.odometry_map).items()}
        return slam, odometry

    def plot(self, result: ScenarioResult, out: str | Path) -> Path:
        """Top-down picture: world, M-line, trajectory (truth, the estimate, and in SLAM runs the
        odometry), hit/leave, goal, collisions and the closest approach."""
        import matplotlib.pyplot as plt

        from omnizen.sim import plot

        fig, ax = plot.new_figure(self.world)
        plot.plot_world(self.world, ax, goal=self.goal)
        if self.goal and self.opts.behaviour == "bug2":
            plot.plot_mline(ax, self.world.start, self.goal)
        if self.planned_path is not None and len(self.planned_path):
            plot.plot_path(ax, self.planned_path[:, :2])
        if len(self.estimate_xy):
            label = f"estimate ({self.estimate_topic})"
            plot.plot_trajectory(ax, self.estimate_xy, label=label, color="#ff7f0e", lw=1.0, ls="--")
        if len(self.odometry_xy):
            plot.plot_trajectory(ax, self.odometry_xy, label=f"odometry ({ODOMETRY_POSE})", color="#7f7f7f",
                                 lw=0.8, ls=":")
        plot.plot_trajectory(ax, self.truth_xy, label="trajectory (truth)", color="#1f77b4")
        if result.hit_points:
            plot.plot_points(ax, result.hit_points, "hit")
        if result.leave_points:
            plot.plot_points(ax, result.leave_points, "leave")
        if result.collision_points:
            plot.plot_points(ax, result.collision_points, "collision")
        if result.min_clearance_at is not None:
            plot.plot_points(ax, result.min_clearance_at, "closest")
        plot.plot_robot(ax, result.final_pose)
        ax.set_title(f"{result.behaviour} in {result.world}: {result.outcome}, "
                     f"{result.path_length_m:.1f} m, {result.sim_time_s:.0f} s sim")
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110)
        plt.close(fig)
        return out
