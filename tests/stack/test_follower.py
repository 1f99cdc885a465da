import math

import numpy as np
import pytest

from omnizen.stack.core.geometry import wrap_angle
from omnizen.stack.core.robot import load_robot
from omnizen.stack.motion.follower import (
    BLOCKED,
    FOLLOWING,
    IDLE,
    REACHED,
    FollowerConfig,
    PathFollower,
)

ROBOT = load_robot()
DT = 0.02


def _integrate(pose, out, dt=DT):
    """Exact enough for small dt: body twist -> world motion."""
    x, y, th = pose
    vx = math.cos(th) * out.vx - math.sin(th) * out.vy
    vy = math.sin(th) * out.vx + math.cos(th) * out.vy
    return np.array([x + vx * dt, y + vy * dt, float(wrap_angle(th + out.wz * dt))])


def _run(follower, pose, seconds, on_step=None):
    log = []
    t = 0.0
    for _ in range(int(seconds / DT)):
        if on_step:
            on_step(follower, pose, t)
        out = follower.step(pose, t)
        log.append((t, pose.copy(), out))
        if out.state in (REACHED, BLOCKED):
            break
        pose = _integrate(pose, out)
        t += DT
    return pose, log


def _dist_to_polyline(p, xy):
    a, b = xy[:-1], xy[1:]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(1) / (ab**2).sum(1), 0, 1)
    return np.hypot(*(a + t[:, None] * ab - p).T).min()


L_PATH = np.array(
    [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 1.5, math.pi / 2], [3.0, 1.5, -math.pi / 2]]
)


@pytest.mark.parametrize("mode", ["tangent", "goal"])
def test_follows_an_l_path_to_the_end_within_limits(mode):
    cfg = FollowerConfig(heading_mode=mode)
    f = PathFollower(cfg)
    f.set_path(L_PATH)
    pose, log = _run(f, np.array([0.0, 0.0, 0.0]), 40.0)
    assert log[-1][2].state == REACHED
    assert np.hypot(*(pose[:2] - L_PATH[-1, :2])) <= cfg.goal_tolerance
    assert abs(wrap_angle(pose[2] - L_PATH[-1, 2])) <= cfg.yaw_tolerance
    # stays near the path: the right-angle corners cost < 10 cm (acceleration-limited turn)
    dev = max(_dist_to_polyline(p[:2], L_PATH[:, :2]) for _, p, _ in log)
    assert dev < 0.10
    # speed and acceleration limits (world frame)
    v = np.array(
        [
            [
                math.cos(p[2]) * o.vx - math.sin(p[2]) * o.vy,
                math.sin(p[2]) * o.vx + math.cos(p[2]) * o.vy,
            ]
            for _, p, o in log
        ]
    )
    w = np.array([o.wz for _, _, o in log])
    assert np.hypot(*v.T).max() <= cfg.max_speed + 1e-9
    dv = np.hypot(*np.diff(v, axis=0).T)
    assert (dv[:-1] / DT).max() <= cfg.max_accel + 1e-6
    # on arrival it stops from a crawl (the final approach speed at the goal tolerance)
    assert dv[-1] <= cfg.position_gain * 2 * cfg.goal_tolerance
    assert np.abs(w).max() <= cfg.max_yaw_rate + 1e-9
    # it finishes in a sensible time: path length / max speed plus ramps and turning
    assert log[-1][0] < 3.5 / cfg.max_speed + 6.0


def test_does_not_cut_inside_a_curve():
    """Planned paths wrap inflated corners in arcs; the robot must stay on them, not inside."""
    th = np.linspace(0.0, math.pi, 60)
    arc = np.column_stack([0.5 * np.cos(th), 0.5 * np.sin(th), th + math.pi / 2])
    f = PathFollower()
    f.set_path(arc)
    _, log = _run(f, arc[0].copy(), 20.0)
    assert log[-1][2].state == REACHED
    radius = np.array([np.hypot(p[0], p[1]) for _, p, _ in log])
    assert radius.min() > 0.5 - 0.015 and radius.max() < 0.5 + 0.015


def test_tangent_mode_faces_along_the_path():
    f = PathFollower(FollowerConfig(heading_mode="tangent"))
    f.set_path(np.array([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]]))  # drive +y, end facing +x
    pose, log = _run(f, np.array([0.0, 0.0, 0.0]), 30.0)
    mid = [p for _, p, _ in log if 1.0 < p[1] < 2.0]
    assert mid and all(abs(wrap_angle(p[2] - math.pi / 2)) < 0.15 for p in mid)
    assert log[-1][2].state == REACHED and abs(pose[2]) <= 0.05


def test_slows_down_before_the_goal():
    cfg = FollowerConfig()
    f = PathFollower(cfg)
    f.set_path(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
    _, log = _run(f, np.array([0.0, 0.0, 0.0]), 30.0)
    for _, p, o in log:
        remaining = 3.0 - p[0]
        assert (
            math.hypot(o.vx, o.vy)
            <= math.sqrt(2 * cfg.max_accel * max(remaining, 0)) + cfg.max_accel * DT + 1e-6
        )


def test_stops_for_an_obstacle_ahead_and_resumes_on_a_new_path():
    cfg = FollowerConfig(heading_mode="goal")  # heading stays 0: motion +x is body +x
    f = PathFollower(cfg)
    f.set_path(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
    ir = ROBOT.ir  # IR 0 faces forward

    def obstacle(follower, pose, t):
        r = np.full(ir.count, ir.max_range)
        valid = np.zeros(ir.count, dtype=bool)
        if pose[0] > 1.0:  # a wall appears 0.15 m in front of the chassis
            r[0], valid[0] = 0.15, True
        follower.observe_ranges("ir", ir.yaw, r, valid, stamp=t, cone=ir.cone)

    pose, log = _run(f, np.array([0.0, 0.0, 0.0]), 30.0, obstacle)
    last = log[-1][2]
    assert last.state == BLOCKED and "ir[0]" in last.reason
    assert (last.vx, last.vy, last.wz) == (0.0, 0.0, 0.0)
    assert 1.0 < pose[0] < 1.1
    # still blocked on later steps, until a new path arrives
    assert f.step(pose, 100.0).state == BLOCKED
    f.set_path(np.array([[pose[0], pose[1], 0.0], [pose[0], 1.0, 0.0]]))  # sideways, away from it
    out = f.step(pose, 100.02)
    assert out.state == FOLLOWING


@pytest.mark.parametrize(
    "direction_deg, blocked",
    [(-20.0, True), (-45.0, True), (0.0, False), (60.0, False), (160.0, False)],
)
def test_an_echo_in_the_swept_corridor_blocks_even_off_axis(direction_deg, blocked):
    """IR 6 (300 degrees) sees something 8 cm away, 0.29 m right of the robot centre line: in
    the way when moving ahead-right, not when moving straight ahead (the footprint clears it)."""
    f = PathFollower(FollowerConfig(heading_mode="goal", robot_radius=ROBOT.chassis_radius))
    d = math.radians(direction_deg)
    f.set_path(np.array([[0.0, 0.0, 0.0], [2.0 * math.cos(d), 2.0 * math.sin(d), 0.0]]))
    r = np.full(6, 0.8)
    valid = np.zeros(6, dtype=bool)
    r[5], valid[5] = 0.08, True
    f.observe_ranges("ir", ROBOT.ir.yaw, r, valid, stamp=0.0, mount_radius=ROBOT.ir.mount_radius)
    out = f.step(np.zeros(3), 0.01)
    assert (out.state == BLOCKED) == blocked


def test_readings_behind_or_stale_do_not_block():
    f = PathFollower(FollowerConfig(heading_mode="goal"))
    f.set_path(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]))
    sonar = ROBOT.sonar
    close = np.full(sonar.count, 0.1)
    behind = np.array([False, False, True])  # sonar 3 faces 180 degrees
    f.observe_ranges("sonar", sonar.yaw, close, behind, stamp=0.0, cone=sonar.cone)
    f.observe_ranges(
        "ir", ROBOT.ir.yaw, np.full(6, 0.1), np.ones(6, dtype=bool), stamp=-5.0
    )  # stale
    out = None
    for k in range(50):
        out = f.step(np.array([0.0, 0.0, 0.0]), k * DT)
    assert out.state == FOLLOWING and out.vx > 0


def test_idle_without_a_path_and_clear_stops():
    f = PathFollower()
    out = f.step(np.zeros(3), 0.0)
    assert out.state == IDLE and (out.vx, out.vy, out.wz) == (0.0, 0.0, 0.0)
    f.set_path(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    f.step(np.zeros(3), 0.0)
    assert f.step(np.zeros(3), 0.1).vx > 0
    f.clear()
    assert f.step(np.zeros(3), 0.2).state == IDLE
