"""The SLAM core on a synthetic drive: a room, ray-cast sonar/IR/lidar, odometry 1.5 % off.

The world and the drive (tests/stack/mcl_world.py) do not share code with the SLAM: ranges
come from marching rays through a boolean grid.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.stack.core.geometry import compose, relative, wrap_angle
from omnizen.stack.estimation.likelihood import Beams, LikelihoodField
from omnizen.stack.mapping.mapping import MapperConfig
from omnizen.stack.slam.graph import PoseGraph
from omnizen.stack.slam.keyframes import KeyframeMap, Patch
from omnizen.stack.slam.matcher import SearchWindow, match
from omnizen.stack.slam.slam import PoseGraphSlam, SlamConfig, matching_models
from tests.stack import mcl_world as w

MODELS = matching_models(w.SPEC)
GRID = MapperConfig(width=9.0, height=7.0, resolution=0.05, origin=(-0.5, -0.5, 0.0))


def _ring_beams(kind: str, ranges: np.ndarray, valid: np.ndarray) -> Beams:
    spec = w.SPEC.sonar if kind == "sonar" else w.SPEC.ir
    return Beams.from_ring(ranges, valid, spec.yaw, spec.mount_radius, spec.min_range, spec.max_range,
                           spec.cone, MODELS[kind])


def run_slam(duration: float, lidar: bool, config: SlamConfig | None = None) -> tuple[PoseGraphSlam, w.Drive]:
    """Drive the room's loop, feeding SLAM odometry and (sonar + IR | lidar) at 20 Hz. The
    odometry is a wheel radius 1.5 % too large (every body increment 1.5 % long, turns too)
    with a little noise."""
    d = w.drive(duration, dt=0.05, seed=1, odom_scale=(1.015, 1.015, 1.015), odom_noise=0.0005)
    rng = np.random.default_rng(2)
    slam = PoseGraphSlam(config or SlamConfig(grid=GRID, scan_match=lidar))  # as the node chooses
    slam.reset(d.truth[0])
    start_in_odom = compose(d.truth[0], np.zeros(3))
    for t, odom, truth in zip(d.t, d.odom, d.truth, strict=True):
        slam.add_odometry(t, compose(start_in_odom, odom))
        if lidar:
            n = w.SPEC.lidar.beams
            r = w.lidar_reading(w.room(), truth, n, rng)
            inc = 2 * math.pi / n
            beams = Beams.from_scan(0.0, inc, r, w.SPEC.lidar.min_range, w.SPEC.lidar.max_range,
                                    MODELS["scan"], 60)
            slam.add_scan(t, inc * np.arange(n), r, w.SPEC.lidar.min_range, w.SPEC.lidar.max_range, beams)
            continue
        for kind in ("sonar", "ir"):
            spec = w.SPEC.sonar if kind == "sonar" else w.SPEC.ir
            ranges, valid = w.ring_reading(ROOM, truth, spec, rng)
            slam.add_ring(kind, t, spec, ranges, valid, np.ones(spec.count, bool),
                          _ring_beams(kind, ranges, valid))
    return slam, d


ROOM = w.room()


def keyframe_errors(slam: PoseGraphSlam, d: w.Drive) -> tuple[float, float]:
    """RMS position error of the keyframes: SLAM's optimised poses, and odometry's."""
    stamps = np.array([k.stamp for k in slam.keyframes])
    idx = np.searchsorted(d.t, stamps - 1e-9)
    truth = d.truth[idx, :2]
    odom = np.array([compose(d.truth[0], o) for o in d.odom[idx]])[:, :2]
    rmse = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))  # noqa: E731
    return rmse(slam.poses[:, :2] - truth), rmse(odom - truth)


def false_loops(slam: PoseGraphSlam, d: w.Drive) -> int:
    bad = 0
    for a in slam.loops:
        if not a.accepted:
            continue
        i, j = (np.searchsorted(d.t, s - 1e-9) for s in (a.match_stamp, a.current_stamp))
        true_rel = relative(d.truth[i], d.truth[j])
        if math.hypot(*(true_rel[:2] - a.relative[:2])) > 0.2 or abs(wrap_angle(true_rel[2] - a.relative[2])) > 0.17:
            bad += 1
    return bad


def test_graph_loop_closure_pulls_a_drifted_chain_back() -> None:
    g = PoseGraph()
    g.add_first([0, 0, 0], np.diag([1e-6] * 3))
    # Odometry says 1.1 m per step along x, four steps; truth 1.0 m.
    for k in range(1, 5):
        g.add_next([1.1 * k, 0, 0])
        g.add_between(k - 1, k, [1.1, 0, 0], np.diag([0.05**2, 0.05**2, 0.01**2]))
        g.optimise()
    assert g.pose(4)[0] == pytest.approx(4.4, abs=1e-6)
    loop = ([4.0, 0, 0], np.diag([0.01**2, 0.01**2, 0.005**2]))
    scale = g.whitened_residual(0, 4, *loop)
    assert scale == pytest.approx(40.0, rel=0.01)  # 0.4 m off, σ 1 cm
    g.add_between(0, 4, *loop, robust_scale=scale)
    g.optimise(3)
    assert g.pose(4)[0] == pytest.approx(4.0, abs=0.05)
    assert np.linalg.eigvalsh(g.covariance(4))[-1] < 0.05**2


def _beams_at(pose: np.ndarray, rng: np.random.Generator) -> list[Beams]:
    out = []
    for kind in ("sonar", "ir"):
        spec = w.SPEC.sonar if kind == "sonar" else w.SPEC.ir
        r, v = w.ring_reading(ROOM, pose, spec, rng)
        out.append(_ring_beams(kind, r, v))
    return out


def test_matcher_finds_the_pose_and_a_corridor_is_long_along_its_axis() -> None:
    rng = np.random.default_rng(0)
    field = LikelihoodField(ROOM, max_distance=0.5)
    truth = np.array([1.2, 2.0, 0.4])
    # A multiscan: readings over a short spin, all placed in the frame of `truth`.
    beams = []
    for k in range(12):
        at = compose(truth, [0.0, 0.0, 0.25 * k])
        for b in _beams_at(at, rng):
            beams.append(b.moved(relative(truth, at)))
    joined = [Beams.concat([b for b in beams if b.cone > 0]), Beams.concat([b for b in beams if b.cone == 0])]
    guess = compose(truth, [0.12, -0.08, math.radians(3.0)])
    m = match(field, joined, guess, SearchWindow(xy=0.2, yaw=math.radians(6.0)))
    assert math.hypot(*(m.pose[:2] - truth[:2])) < 0.03
    assert abs(wrap_angle(m.pose[2] - truth[2])) < math.radians(1.5)
    assert m.fit > 0.8 and not m.at_edge
    # Between two long parallel walls and nothing else, the match cannot tell where along.
    occ = np.zeros((40, 200), dtype=bool)
    occ[0, :] = occ[-1, :] = True
    from omnizen.stack.core.gridmap import GridMap

    corridor = GridMap.from_occupancy(occ, 0.05)
    pose = np.array([5.0, 1.0, 0.0])
    b = []
    for k in range(12):
        at = compose(pose, [0.0, 0.0, 0.5 * k])
        r, v = w.ring_reading(corridor, at, w.SPEC.sonar, rng)
        b.append(_ring_beams("sonar", r, v).moved(relative(pose, at)))
    mc = match(LikelihoodField(corridor, 0.5), [Beams.concat(b)], pose, SearchWindow(xy=0.2, yaw=math.radians(6.0)))
    assert mc.covariance[0, 0] > 10 * mc.covariance[1, 1]


def test_a_patch_rotated_onto_the_grid_leaves_no_holes_and_comes_out_again() -> None:
    xs, ys = np.meshgrid(np.arange(-1.0, 1.0, 0.05) + 0.025, np.arange(-1.0, 1.0, 0.05) + 0.025)
    patch = Patch(xs.ravel(), ys.ravel(), np.full(xs.size, 2.0))
    m = KeyframeMap(GRID)
    pose = np.array([3.0, 3.0, 0.5])
    m.add(patch, pose)
    inner = m.logodds_at(*compose(pose, np.column_stack([0.8 * xs.ravel(), 0.8 * ys.ravel(), 0 * xs.ravel()]))[:, :2].T)
    assert inner.min() > 0.9  # every cell inside the square got evidence
    m.add(patch, pose, sign=-1.0)
    assert np.abs(m.logodds).max() < 1e-9


@pytest.mark.parametrize(("lidar", "ratio"), [(False, 0.75), (True, 0.3)], ids=["sonar+ir", "lidar"])
def test_slam_beats_odometry_and_closes_loops_only_where_true(lidar: bool, ratio: float) -> None:
    """150 s round the room, spinning all the way (45 rad: the +1.5 % wheel turns the
    odometry 39° off). SLAM must close loops, none of them false, and keep its keyframes
    far closer to the truth than odometry (measured: lidar 0.24 m vs 0.92 m; sonar + IR
    0.33 m vs 0.92 m)."""
    slam, d = run_slam(150.0, lidar)
    err, odom_err = keyframe_errors(slam, d)
    assert slam.accepted >= 2
    assert false_loops(slam, d) == 0
    assert err < ratio * odom_err, (err, odom_err)
