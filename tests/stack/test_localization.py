"""Monte Carlo localization: likelihood field, building blocks, and synthetic runs (tracking,
global localization, kidnapped robot) in a ray-cast room."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omnizen.planners.synthetic import add_box, walled_box
from omnizen.stack.core.geometry import compose, inverse_pose, wrap_angle
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.estimation.likelihood import BeamModel, Beams, LikelihoodField
from omnizen.stack.estimation.localization import (
    MCLParams,
    MonteCarloLocalizer,
    PoseHistory,
    cluster_estimate,
    kld_bound,
    low_variance_indices,
    rotational_symmetry,
    sample_motion,
)
from omnizen.stack.runtime.errors import ConfigError
from tests.stack.mcl_world import SPEC, cast, drive, lidar_reading, ring_reading, room

GRID = room()
SONAR = BeamModel(sigma=0.05, sigma_rel=0.01, cone_rays=3)
IR = BeamModel(sigma=0.04, sigma_rel=0.03)
LIDAR = BeamModel(sigma=0.15, weight=0.3, no_echo="ignore")


def sensor_beams(pose: np.ndarray, rng: np.random.Generator, lidar: bool) -> list[Beams]:
    if lidar:
        r = lidar_reading(GRID, pose, 60, rng)  # the 60 beams the filter would keep of 360
        lid = SPEC.lidar
        return [Beams.from_scan(0.0, 2 * math.pi / 60, r, lid.min_range, lid.max_range, LIDAR)]
    out = []
    for spec, model in ((SPEC.sonar, SONAR), (SPEC.ir, IR)):
        r, v = ring_reading(GRID, pose, spec, rng)
        out.append(
            Beams.from_ring(
                r, v, spec.yaw, spec.mount_radius, spec.min_range, spec.max_range, spec.cone, model
            )
        )
    return out


def localize(mcl: MonteCarloLocalizer, run, lidar: bool, seed: int = 7) -> np.ndarray:
    """Feed a drive to the filter; returns the position error at every step."""
    rng = np.random.default_rng(seed)
    err = np.zeros(len(run.t))
    for k in range(len(run.t)):
        mcl.set_odom(run.odom[k])
        mcl.update(sensor_beams(run.truth[k], rng, lidar))
        err[k] = np.hypot(*(mcl.pose_now()[:2] - run.truth[k, :2]))
    return err


# -- likelihood field -------------------------------------------------------------------------


def test_field_is_the_distance_to_the_nearest_wall_face() -> None:
    occ = np.zeros((40, 40), dtype=bool)
    occ[:, 20] = True  # a wall one cell thick, faces at x = 1.00 and 1.05
    f = LikelihoodField(GridMap.from_occupancy(occ, 0.05), max_distance=0.5)
    x = np.array([0.575, 0.775, 0.975, 1.025, 1.375, 0.1])  # cell centres
    d = f.distance_at(x, np.full_like(x, 1.0))
    assert np.allclose(d, [0.425, 0.225, 0.025, 0.0, 0.325, 0.5], atol=1e-6)  # capped at 0.5
    assert f.distance_at([-1.0, 5.0], [1.0, 1.0]).tolist() == [0.5, 0.5]  # off the map


def test_a_beam_scores_best_at_the_pose_that_explains_it() -> None:
    f = LikelihoodField(GRID)
    truth = np.array([1.2, 2.0, 0.0])
    beams = sensor_beams(truth, np.random.default_rng(0), lidar=True)[0]
    poses = np.array([truth, truth + [0.2, 0, 0], truth + [0, 0.2, 0], truth + [0, 0, 0.2]])
    ll = f.log_likelihood(poses, beams)
    assert np.argmax(ll) == 0 and np.all(ll[1:] < ll[0] - 1.0)


def test_sonar_cone_takes_the_best_ray() -> None:
    occ = np.zeros((60, 60), dtype=bool)
    occ[40, :] = True  # wall at y = 2.0 .. 2.05
    f = LikelihoodField(GridMap.from_occupancy(occ, 0.05))
    # a sonar 1.5 m from the wall, aimed 30° off its normal: the echo comes from the cone's
    # edge ray (22.5° off), whose end point is on the wall; the boresight's is 9 cm short
    pose = np.array([[1.5, 0.5, math.pi / 2 - math.radians(30.0)]])
    cone = math.radians(15.0)
    r = [1.5 / math.cos(math.radians(22.5))]
    wide = Beams.from_ring(r, [True], [0.0], 0.0, 0.02, 4.0, cone, BeamModel(cone_rays=5))
    thin = Beams.from_ring(r, [True], [0.0], 0.0, 0.02, 4.0, 0.0, BeamModel(cone_rays=1))
    assert f.log_likelihood(pose, wide)[0] > f.log_likelihood(pose, thin)[0] + 0.5


def test_no_echo_means_the_beam_path_is_clear() -> None:
    f = LikelihoodField(GRID)
    ir = SPEC.ir
    model = BeamModel(p_no_echo_blocked=0.3)
    nothing = Beams.from_ring(
        np.full(6, ir.max_range),
        np.zeros(6, bool),
        ir.yaw,
        ir.mount_radius,
        ir.min_range,
        ir.max_range,
        0.0,
        model,
    )
    assert nothing.used == 6 and not nothing.hit.any()
    open_floor = np.array([4.0, 2.0, 0.0])  # > 1 m from every wall
    by_wall = np.array([2.1, 2.0, 0.0])  # the x = 2.5 wall is 0.15 m ahead of the front IR
    yaw = np.asarray(ir.yaw)
    seen = cast(
        GRID,
        2.1 + ir.mount_radius * np.cos(yaw),
        2.0 + ir.mount_radius * np.sin(yaw),
        yaw,
        ir.max_range,
    )
    blocked = int(np.isfinite(seen).sum())
    assert 0 < blocked < 6
    ll = f.log_likelihood(np.array([open_floor, by_wall]), nothing)
    assert ll[0] == 0.0
    assert ll[1] == pytest.approx(blocked * math.log(0.3))  # the rangers that should have seen it
    ignored = Beams.from_ring(
        np.full(6, ir.max_range),
        np.zeros(6, bool),
        ir.yaw,
        ir.mount_radius,
        ir.min_range,
        ir.max_range,
        0.0,
        BeamModel(no_echo="ignore"),
    )
    assert ignored.used == 0
    assert np.all(f.log_likelihood(np.array([open_floor, by_wall]), ignored) == 0.0)


def test_beams_from_ring_and_scan_classify_readings() -> None:
    b = Beams.from_ring(
        [0.05, 0.5, 0.8, 0.3],
        [True, True, True, False],
        [0.0, 1.0, 2.0, 3.0],
        0.25,
        0.1,
        0.8,
        0.0,
        BeamModel(),
    )
    assert b.hit.tolist() == [False, True, False, False]  # below min / at max carry no range
    assert b.no_echo.tolist() == [False, False, False, True]
    assert np.allclose(b.origin[1], [0.25 * math.cos(1.0), 0.25 * math.sin(1.0)])
    s = Beams.from_scan(-1.0, 0.5, [1.0, np.inf, 0.05, 2.0], 0.1, 8.0, BeamModel(), max_beams=2)
    assert np.allclose(s.yaw, [-1.0, 0.0]) and s.hit.tolist() == [True, False]
    assert s.no_echo.tolist() == [False, False]  # 0.05 < range_min is junk, not "no echo"
    # REP-117: NaN (invalid) and -inf (too close) are neither hits nor "no echo"
    s = Beams.from_scan(0.0, 0.5, [np.nan, -np.inf, np.inf, 1.0], 0.1, 8.0, BeamModel())
    assert s.hit.tolist() == [False, False, False, True]
    assert s.no_echo.tolist() == [False, False, True, False]
    with pytest.raises(ConfigError):
        BeamModel(sigma=0.0)
    with pytest.raises(ConfigError):
        BeamModel(no_echo="maybe")


# -- building blocks ----------------------------------------------------------------------------


def test_low_variance_resampling_is_proportional_and_low_variance() -> None:
    rng = np.random.default_rng(1)
    w = np.array([0.5, 0.25, 0.125, 0.125, 0.0])
    idx = low_variance_indices(w, 800, rng)
    counts = np.bincount(idx, minlength=5)
    assert counts.tolist() == [400, 200, 100, 100, 0]  # systematic: exact up to one sample
    assert np.all(np.diff(idx) >= 0)


def test_kld_bound_grows_with_the_spread_of_the_particles() -> None:
    n = kld_bound([2, 10, 100, 1000], epsilon=0.05, z=2.33)
    assert np.all(np.diff(n) > 0)
    assert 1000 < n[2] < 2000  # Fox (2003): ~ (k-1)/2ε · (1 - 2/9(k-1) + √(2/9(k-1)) z)³


def test_motion_noise_scales_with_the_motion() -> None:
    p = MCLParams(alpha=(0.01, 0.0, 0.01, 0.0), motion_floor=(0.0, 0.0))
    rng = np.random.default_rng(2)
    start = np.zeros((20000, 3))
    moved = sample_motion(start, np.array([1.0, 0.0, 0.5]), p, rng)
    assert np.allclose(moved.mean(axis=0), [1.0, 0.0, 0.5], atol=0.01)
    assert moved[:, 0].std() == pytest.approx(0.1, rel=0.05)  # σ = √α1 · 1 m
    assert moved[:, 1].std() == pytest.approx(0.1, rel=0.05)  # holonomic: sideways too
    assert moved[:, 2].std() == pytest.approx(0.05, rel=0.05)  # σ = √α3 · 0.5 rad
    assert np.all(sample_motion(start, np.zeros(3), p, rng) == 0.0)


def test_estimate_takes_the_heavier_cluster_and_wraps_the_yaw() -> None:
    rng = np.random.default_rng(3)
    a = np.column_stack(
        [
            rng.normal(2.0, 0.05, 700),
            rng.normal(1.0, 0.05, 700),
            wrap_angle(rng.normal(math.pi, 0.05, 700)),
        ]
    )
    b = np.column_stack(
        [rng.normal(6.0, 0.05, 300), rng.normal(4.0, 0.05, 300), rng.normal(0.0, 0.05, 300)]
    )
    est = cluster_estimate(np.vstack([a, b]), np.full(1000, 1e-3), MCLParams())
    assert np.allclose(est.pose[:2], [2.0, 1.0], atol=0.02)
    assert abs(wrap_angle(est.pose[2] - math.pi)) < 0.02  # not ~0, the naive mean of ±π
    assert est.mass == pytest.approx(0.7, abs=0.01)
    assert np.allclose(np.sqrt(np.diag(est.covariance)), 0.05, rtol=0.15)
    assert est.converged


def test_map_to_odom_maps_the_odometry_pose_onto_the_estimate() -> None:
    mcl = MonteCarloLocalizer(GRID, MCLParams(particles=300, adaptive=False, seed=4))
    mcl.init_pose([3.0, 2.0, 1.0], np.diag([1e-4, 1e-4, 1e-4]))
    odom = np.array([0.7, -0.4, -2.5])
    mcl.set_odom(odom)
    assert mcl.update([], force=True)
    assert np.allclose(compose(mcl.map_to_odom(), odom), mcl.estimate().pose, atol=1e-9)
    # odometry not yet applied carries the estimate forward
    mcl.set_odom(compose(odom, [0.01, 0.0, 0.0]))
    assert not mcl.moved_enough()
    assert np.allclose(mcl.pose_now(), compose(mcl.estimate().pose, [0.01, 0.0, 0.0]))


def test_updates_wait_for_motion() -> None:
    mcl = MonteCarloLocalizer(GRID, MCLParams(particles=300, adaptive=False, seed=5))
    beams = sensor_beams(np.array([1.2, 1.0, 0.3]), np.random.default_rng(0), lidar=True)
    mcl.set_odom([0.0, 0.0, 0.0])
    assert mcl.update(beams)  # the first update after initialisation always runs
    assert not mcl.update(beams)  # standing still: the same view is not counted twice
    mcl.set_odom([0.06, 0.0, 0.0])
    assert mcl.update(beams)
    assert mcl.updates == 2


def test_bad_parameters_raise_config_error() -> None:
    with pytest.raises(ConfigError):
        MCLParams(particles=10, max_particles=5)
    with pytest.raises(ConfigError):
        MCLParams(alpha_slow=0.5, alpha_fast=0.1)
    full = GridMap.from_occupancy(np.ones((10, 10), bool), 0.05)
    with pytest.raises(ConfigError):
        MonteCarloLocalizer(full)


def test_global_prior_covers_the_free_space_only() -> None:
    mcl = MonteCarloLocalizer(GRID, MCLParams(global_particles=4000, clearance=0.2, seed=6))
    p = mcl.particles
    assert len(p) == 4000
    assert np.all(mcl.field.distance_at(p[:, 0], p[:, 1]) >= 0.2 - GRID.resolution)
    assert np.all((p[:, 2] > -math.pi) & (p[:, 2] <= math.pi))
    assert abs(np.mean(np.cos(p[:, 2]))) < 0.05  # headings uniform
    assert p[:, 0].min() < 1.0 and p[:, 0].max() > 7.0  # spread over the whole room


# -- synthetic runs -----------------------------------------------------------------------------


@pytest.mark.parametrize(("lidar", "rmse_max"), [(False, 0.08), (True, 0.04)])
def test_tracking_from_a_rough_initial_pose(lidar: bool, rmse_max: float) -> None:
    run = drive(45.0, seed=11)
    mcl = MonteCarloLocalizer(
        GRID, MCLParams(particles=500, adaptive=False, clearance=0.2, seed=11)
    )
    mcl.init_pose(run.truth[0] + [0.15, -0.1, 0.1], np.diag([0.15**2, 0.15**2, 0.1**2]))
    err = localize(mcl, run, lidar)
    odom_err = np.hypot(*(compose(run.truth[0], run.odom[-1])[:2] - run.truth[-1, :2]).T)
    assert odom_err > 0.2  # dead reckoning alone drifts
    assert math.sqrt(np.mean(err[40:] ** 2)) < rmse_max
    assert err[-1] < 2 * rmse_max
    assert mcl.estimate().converged


@pytest.mark.parametrize("seed", [21, 22])
def test_global_localization_converges_within_30_s(seed: int) -> None:
    run = drive(30.0, seed=seed, start_leg=seed % 5)
    params = MCLParams(particles=500, max_particles=5000, clearance=0.2, seed=seed)
    mcl = MonteCarloLocalizer(GRID, params)
    err = localize(mcl, run, lidar=True, seed=seed)
    assert np.all(err[-40:] < 0.1)  # the last 2 s
    assert mcl.estimate().converged
    assert len(mcl.particles) < 2000  # KLD shrank the set once localized


def test_kidnapped_robot_is_found_again() -> None:
    carried_to = np.array([6.4, 4.5, 2.0])
    run = drive(60.0, seed=31, kidnap=(15.0, carried_to))
    params = MCLParams(particles=500, max_particles=5000, clearance=0.2, seed=31)
    mcl = MonteCarloLocalizer(GRID, params)
    mcl.init_pose(run.truth[0], np.diag([0.05**2, 0.05**2, 0.05**2]))
    err = localize(mcl, run, lidar=True, seed=31)
    k_kidnap = int(round(15.0 / (run.t[1] - run.t[0])))
    assert err[k_kidnap - 1] < 0.1  # tracked before
    assert err[k_kidnap + 1] > 3.0  # the filter cannot know at first
    assert mcl.injected > 0
    assert np.all(err[-100:] < 0.1)  # and relocalized well before the end


def test_beams_moved_places_a_reading_taken_at_another_pose() -> None:
    f = LikelihoodField(GRID)
    then = np.array([1.3, 2.0, 0.4])
    delta = np.array([0.06, -0.02, 0.05])  # odometry from the reading's instant to the update
    now = compose(then, delta)
    beams = sensor_beams(then, np.random.default_rng(5), lidar=True)[0]
    moved = beams.moved(inverse_pose(delta))  # the reading, expressed in the frame of `now`
    ll = f.log_likelihood(np.array([then, now]), beams)
    ll_moved = f.log_likelihood(np.array([then, now]), moved)
    assert ll_moved[1] == pytest.approx(ll[0], abs=1e-9)  # same end points, same score
    assert ll_moved[1] > ll[1] + 0.5


def test_pose_history_interpolates_across_the_yaw_cut() -> None:
    h = PoseHistory(horizon=1.0)
    h.add(0.0, [0.0, 0.0, math.pi - 0.1])
    h.add(0.1, [1.0, 2.0, -math.pi + 0.1])
    assert np.allclose(h.at(0.05), [0.5, 1.0, math.pi])
    assert np.allclose(h.at(0.12), [1.0, 2.0, -math.pi + 0.1])  # within tolerance of the end
    assert h.at(0.5) is None and h.at(-0.5) is None
    h.add(1.5, [3.0, 3.0, 0.0])  # the horizon drops old poses
    assert len(h) == 1
    h.add(0.2, [0.0, 0.0, 0.0])  # the clock went back: start over
    assert len(h) == 1 and h.latest is not None and h.latest[0] == 0.2


# -- symmetric maps -----------------------------------------------------------------------------


def walled(width: float, height: float, box: tuple[float, float, float, float] | None = None) -> GridMap:
    """An empty room (walls 0.1 m thick), with an optional box x0, y0, x1, y1."""
    grid = walled_box(width, height, 0.05)
    if box is not None:
        add_box(grid, *box)
    return grid


def test_rotational_symmetry_of_maps() -> None:
    assert rotational_symmetry(LikelihoodField(walled(6.0, 6.0))) == 4  # a square: 4 look-alike poses
    assert rotational_symmetry(LikelihoodField(walled(7.0, 5.0))) == 2  # a rectangle: 2
    assert rotational_symmetry(LikelihoodField(walled(6.0, 6.0, (2.8, 2.8, 3.2, 3.2)))) == 4  # centred pillar
    assert rotational_symmetry(LikelihoodField(walled(6.0, 6.0, (1.0, 1.0, 1.6, 1.4)))) == 1  # a box in a corner
    assert rotational_symmetry(LikelihoodField(GRID)) == 1


def test_a_global_belief_on_a_symmetric_map_is_never_converged_but_a_given_pose_is() -> None:
    mcl = MonteCarloLocalizer(walled(6.0, 6.0), MCLParams(particles=500, clearance=0.2, seed=4))
    assert mcl.symmetry == 4 and mcl.ambiguous
    # the belief collapsed onto one of the four poses that see the same: still not localized
    rng = np.random.default_rng(4)
    mcl.particles = np.array([1.5, 1.0, 0.3]) + rng.normal(0.0, 0.02, (500, 3))
    mcl.weights = np.full(500, 1.0 / 500)
    mcl.update([], force=True)
    est = mcl.estimate()
    assert est.mass > 0.99 and not est.converged
    assert cluster_estimate(mcl.particles, mcl.weights, mcl.params).converged  # (by the cluster alone)
    mcl.init_pose([1.5, 1.0, 0.3], np.diag([0.02**2, 0.02**2, 0.02**2]))  # told where it is
    assert not mcl.ambiguous and mcl.estimate().converged
    mcl.init_global()
    assert mcl.ambiguous


def test_a_move_of_the_converged_estimate_to_another_hypothesis_is_counted_as_a_jump() -> None:
    mcl = MonteCarloLocalizer(GRID, MCLParams(particles=500, adaptive=False, clearance=0.2, seed=8))
    rng = np.random.default_rng(8)
    a, b = np.array([2.2, 1.2, 0.3]), np.array([6.2, 4.2, 1.2])  # (off the cluster histogram's cell edges)
    mcl.particles = np.vstack([a + rng.normal(0.0, 0.02, (320, 3)), b + rng.normal(0.0, 0.02, (180, 3))])
    mcl.weights = np.full(500, 1.0 / 500)
    mcl.set_odom(np.zeros(3))
    mcl.update(sensor_beams(a, rng, lidar=False), force=True)  # the readings of a: a stays
    assert mcl.estimate().converged and np.hypot(*(mcl.estimate().pose[:2] - a[:2])) < 0.1
    assert mcl.jumps == 0
    mcl.particles = np.vstack([a + rng.normal(0.0, 0.02, (320, 3)), b + rng.normal(0.0, 0.02, (180, 3))])
    mcl.weights = np.full(500, 1.0 / 500)
    mcl.update(sensor_beams(b, rng, lidar=False), force=True)  # the robot is at b after all
    assert mcl.estimate().converged and np.hypot(*(mcl.estimate().pose[:2] - b[:2])) < 0.1
    assert mcl.jumps == 1
