"""Monte Carlo localization on a known occupancy grid (pure core, no transport).

Particles are poses (x, y, θ) in `map` with normalised weights. One cycle, driven by the node:

1. `set_odom(odom_pose)` records the latest odometry pose (frame `odom`), as often as it
   comes. Particles move only when a measurement is applied, by the whole odometry increment
   since the last move: sampling the motion noise once per increment keeps it independent of
   the odometry rate (per-step sampling would shrink it as the rate rises).
2. `update(beams)` runs when the robot has moved `update_min_distance` / `update_min_angle`
   since the last update (or with force=True; the first update after an (re)initialisation
   always runs). Repeated updates at standstill would count the same view many times over.
   - Motion model (Probabilistic Robotics' odometry model, holonomic form): the increment
     δ = (dx, dy, dθ) in the previous body frame gets noise with
     σ_xy² = α1·t² + α2·|dθ|² (both body axes: the robot strafes) and
     σ_θ²  = α3·|dθ|² + α4·t², t = |(dx, dy)|, plus a small floor.
   - Measurement model: `LikelihoodField` (likelihood.py) for each set of beams (sonar cone,
     IR, lidar), summed in log space; a pose inside the footprint clearance of an obstacle is
     penalised.
   - While the filter has not converged (global localization), every beam's σ is widened by
     `search_sigma_scale`: with a sharp likelihood only a particle within a few cm and
     degrees of the truth scores well, and a uniform prior rarely has one there.
   - Augmented MCL (w_slow / w_fast over the per-beam predictive likelihood, tracked while
     converged): when recent measurements are explained much worse than in the long run, a
     fraction 1 - w_fast / w_slow of the resampled particles is drawn uniformly over free
     space: relocalisation after a kidnapping, or after converging on a look-alike place.
   - Low-variance (systematic) resampling when N_eff = 1 / Σw² falls below
     resample_ratio · N, or when particles are injected. With `adaptive`, the particle count
     follows KLD-sampling (Fox 2003) between `particles` and `max_particles`.
3. `estimate()`: the weighted mean (circular mean for θ) and covariance of the heaviest
   cluster, so a multi-modal cloud yields its best hypothesis, not the average of several.
   On a map that looks the same after a turn about some point (`rotational_symmetry`: an
   empty rectangular room, twice; a square one, four times) a belief that began as the
   uniform prior is never reported converged: its cluster is one of k poses that no reading
   can tell apart. A prior around a given pose (`init_pose`) lifts that.
   `jumps` counts updates across which the converged estimate moved to another hypothesis
   (farther than `cluster_radius` / `cluster_yaw` from where the motion took the previous
   one): the convergence before such a jump was on the wrong place, so its duration says
   nothing about the new one.
   `map_to_odom()` is the correction T_map_odom = T_map_base ⊕ T_odom_base⁻¹.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray, compose, inverse_pose, relative, wrap_angle
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.estimation.likelihood import Beams, LikelihoodField
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.params import param

_LOG_FOOTPRINT_PENALTY = math.log(1e-2)


@dataclass(frozen=True)
class MCLParams:
    """Particle filter parameters. Lengths in m, angles in rad."""

    particles: int = param(500, "tracking particle count (KLD lower bound when adaptive)")
    max_particles: int = param(5000, "KLD upper bound, and the size of a relocalisation burst")
    global_particles: int = param(20000, "uniform prior size; the first resampling shrinks it")
    adaptive: bool = param(True, "KLD-sampling of the particle count")
    alpha: tuple[float, float, float, float] = (0.01, 0.002, 0.01, 0.005)  # α1..α4, see module
    motion_floor: tuple[float, float] = (0.003, 0.003)  # std per applied increment (m, rad)
    update_min_distance: float = param(0.05, "m moved before a filter update")
    update_min_angle: float = param(0.1, "rad turned before a filter update")
    resample_ratio: float = 0.5
    alpha_slow: float = 0.001
    alpha_fast: float = 0.1
    inject_threshold: float = 0.05  # resample with injection once 1 - w_fast/w_slow exceeds it
    clearance: float = param(0.0, "m, robot footprint radius: no particles this close to obstacles")
    kld_epsilon: float = 0.05
    kld_z: float = 2.33  # upper 1 - δ quantile of the standard normal (δ = 0.01)
    kld_bin: tuple[float, float] = (0.2, math.radians(10.0))
    cluster_radius: float = 0.5
    cluster_yaw: float = 0.6
    converged_std: tuple[float, float] = (0.2, 0.2)  # cluster std below which we are localized
    converged_mass: float = 0.6  # and the cluster's share of the weight above this
    max_field_distance: float = 1.0
    search_sigma_scale: float = 3.0  # beam σ factor while not converged (a wider basin)
    seed: int | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.particles <= self.max_particles or self.global_particles < 1:
            raise ConfigError(
                f"localization: need 1 <= particles ({self.particles}) <= max_particles "
                f"({self.max_particles}) and global_particles >= 1"
            )
        if len(self.alpha) != 4 or min(self.alpha) < 0 or min(self.motion_floor) < 0:
            raise ConfigError("localization: alpha needs 4 values >= 0; motion_floor values >= 0")
        if not 0 < self.resample_ratio <= 1:
            raise ConfigError(
                f"localization: resample_ratio must be in (0, 1], got {self.resample_ratio}"
            )
        if not (0 < self.alpha_slow < self.alpha_fast <= 1):
            raise ConfigError("localization: need 0 < alpha_slow < alpha_fast <= 1")
        if not (self.kld_epsilon > 0 and min(self.kld_bin) > 0):
            raise ConfigError("localization: kld_epsilon and kld_bin must be > 0")


@dataclass(frozen=True)
class MCLEstimate:
    """The filter's answer: best-cluster pose in `map`, its covariance and confidence."""

    pose: FloatArray  # (x, y, θ)
    covariance: FloatArray  # 3×3
    mass: float  # share of the total weight in the cluster
    converged: bool


class MonteCarloLocalizer:
    """MCL with likelihood-field sensors, augmented-MCL recovery and KLD-adaptive size."""

    def __init__(self, grid: GridMap, params: MCLParams | None = None) -> None:
        self.params = params or MCLParams()
        self.rng = np.random.default_rng(self.params.seed)
        self._from_global = True  # the belief began as the uniform prior
        self.set_map(grid)
        self.particles: FloatArray = np.zeros((0, 3))
        self.weights: FloatArray = np.zeros(0)
        self._odom_now: FloatArray | None = None
        self._odom_applied: FloatArray | None = None
        self._must_update = True
        self._estimate: MCLEstimate | None = None
        self.w_slow = 0.0
        self.w_fast = 0.0
        self.inject_probability = 0.0
        self.updates = 0
        self.resamples = 0
        self.injected = 0
        self.jumps = 0
        self.init_global()

    def set_map(self, grid: GridMap) -> None:
        """Use a new map (same frame); the particles are kept."""
        field = LikelihoodField(grid, self.params.max_field_distance)
        free_xy = np.column_stack(field.free_cells(self.params.clearance))
        if len(free_xy) == 0:
            raise ConfigError("localization: the map has no free cell with the required clearance")
        self.field, self._free_xy = field, free_xy
        self.symmetry = rotational_symmetry(field)
        self._estimate = None

    @property
    def ambiguous(self) -> bool:
        """Whether the map's symmetry keeps a global localization from being sure: it looks
        the same from `symmetry` poses and the belief was not started at a given pose."""
        return self._from_global and self.symmetry > 1

    # -- initialisation -------------------------------------------------------------------

    def init_global(self, n: int | None = None) -> None:
        """Uniform prior over free space, `global_particles` poses unless n is given.

        The prior is much denser than the tracking set so that some particles start in the
        true pose's basin of attraction; the first resampling brings the count down.
        """
        self._set(self.random_poses(n or self.params.global_particles))
        self._from_global = True

    def init_pose(
        self, pose: npt.ArrayLike, covariance: npt.ArrayLike, n: int | None = None
    ) -> None:
        """Gaussian prior around a known pose (3) with a 3×3 covariance."""
        mean = np.asarray(pose, dtype=np.float64).reshape(3)
        cov = np.asarray(covariance, dtype=np.float64).reshape(3, 3)
        samples = self.rng.multivariate_normal(mean, cov, size=n or self.params.particles)
        samples[:, 2] = wrap_angle(samples[:, 2])
        self._set(samples)
        self._from_global = False

    def random_poses(self, n: int) -> FloatArray:
        """n poses uniform over the free cells (jittered within a cell), uniform heading."""
        res = self.field.grid.resolution
        xy = self._free_xy[self.rng.integers(0, len(self._free_xy), n)]
        xy = xy + self.rng.uniform(-0.5 * res, 0.5 * res, (n, 2))
        yaw = wrap_angle(self.rng.uniform(-math.pi, math.pi, n))
        return np.column_stack([xy, yaw])

    def _set(self, particles: FloatArray) -> None:
        self.particles = particles
        self.weights = np.full(len(particles), 1.0 / len(particles))
        self.w_slow = self.w_fast = 0.0
        self._must_update = True
        self._estimate = None

    # -- motion ---------------------------------------------------------------------------

    def set_odom(self, odom_pose: npt.ArrayLike) -> None:
        """Record the latest odometry pose (x, y, θ in `odom`); the first one is the baseline."""
        pose = np.asarray(odom_pose, dtype=np.float64).reshape(3).copy()
        if not np.all(np.isfinite(pose)):
            return
        self._odom_now = pose
        if self._odom_applied is None:
            self._odom_applied = pose.copy()

    def pending_motion(self) -> FloatArray:
        """Odometry increment (body frame) not yet applied to the particles."""
        if self._odom_now is None or self._odom_applied is None:
            return np.zeros(3)
        return relative(self._odom_applied, self._odom_now)

    def moved_enough(self) -> bool:
        d = self.pending_motion()
        return bool(
            math.hypot(d[0], d[1]) >= self.params.update_min_distance
            or abs(d[2]) >= self.params.update_min_angle
        )

    def apply_motion(self) -> None:
        """Move every particle by the pending increment, with sampled noise."""
        delta = self.pending_motion()
        if self._odom_now is not None:
            self._odom_applied = self._odom_now.copy()
        self.particles = sample_motion(self.particles, delta, self.params, self.rng)
        self._estimate = None

    # -- measurement ----------------------------------------------------------------------

    def update(self, beams: Sequence[Beams], force: bool = False) -> bool:
        """Motion + measurement update + resampling, if moved enough (or forced).

        Returns True when an update ran. Beam sets with no usable beam are skipped; with none
        at all only the motion is applied.
        """
        if not (force or self._must_update or self.moved_enough()):
            return False
        self.apply_motion()
        sets = [b for b in beams if b.used > 0]
        if not sets:
            return True
        n_terms = sum(b.used * b.model.weight for b in sets)
        ll = np.zeros(len(self.particles))
        before = self.estimate()  # (moved by the odometry already)
        converged = before.converged
        scale = 1.0 if converged else self.params.search_sigma_scale
        for b in sets:
            ll += self.field.log_likelihood(self.particles, b, scale)
        if self.params.clearance > 0:
            near = self.field.distance_at(self.particles[:, 0], self.particles[:, 1])
            ll += np.where(near < 0.5 * self.params.clearance, _LOG_FOOTPRINT_PENALTY, 0.0)

        log_w = np.log(np.maximum(self.weights, 1e-300)) + ll
        top = log_w.max()
        log_evidence = top + math.log(np.exp(log_w - top).sum())  # log Σ w_prior · p(z|x)
        w = np.exp(log_w - top)
        self.weights = w / w.sum()
        self._track_likelihood(math.exp(log_evidence / n_terms), converged)
        self.updates += 1
        self._must_update = False
        self._estimate = None

        n_eff = 1.0 / float(np.square(self.weights).sum())
        if n_eff < self.params.resample_ratio * len(self.weights) or (
            self.inject_probability > self.params.inject_threshold
        ):
            self.resample()
        after = self.estimate()
        if converged and after.converged and (
            math.hypot(*(after.pose[:2] - before.pose[:2])) > self.params.cluster_radius
            or abs(wrap_angle(after.pose[2] - before.pose[2])) > self.params.cluster_yaw
        ):
            self.jumps += 1
        return True

    def _track_likelihood(self, per_beam: float, converged: bool) -> None:
        """Short- and long-run averages of the per-beam measurement likelihood.

        They run only while the filter has converged: a filter still searching has nothing
        to compare against (its early, poor likelihoods would set a long-run level that any
        hypothesis beats, so a wrong one would never be questioned), and it has its large
        search set of particles anyway. They restart at the first converged update.
        """
        p = self.params
        if not converged:
            self.w_slow = self.w_fast = 0.0
            self.inject_probability = 0.0
            return
        if self.w_slow == 0.0:
            self.w_slow = self.w_fast = per_beam
        else:
            self.w_slow += p.alpha_slow * (per_beam - self.w_slow)
            self.w_fast += p.alpha_fast * (per_beam - self.w_fast)
        self.inject_probability = max(0.0, 1.0 - self.w_fast / self.w_slow)

    def resample(self) -> None:
        """Low-variance resampling (KLD-sized when adaptive), with augmented-MCL injection.

        Injected poses take part in the KLD count: spread over free space they occupy many
        bins, so when the filter is lost the particle set grows towards max_particles, which
        is what makes a relocalisation likely to find the robot.
        """
        p = self.params
        inject = self.inject_probability if self.inject_probability > p.inject_threshold else 0.0
        n = p.max_particles if p.adaptive else p.particles
        new = self.particles[low_variance_indices(self.weights, n, self.rng)]
        m = int(self.rng.binomial(n, inject)) if inject else 0
        if p.adaptive:
            self.rng.shuffle(new)  # KLD takes a prefix, so it must be a random subset
        if m:
            new[self.rng.choice(n, m, replace=False)] = self.random_poses(m)
        if p.adaptive:
            new = new[: kld_prefix_size(new, p.kld_bin, p.kld_epsilon, p.kld_z, p.particles)]
        if m:
            self.injected += m
            # Give the new hypotheses a few updates before the next batch: restart the fast
            # average at the long-run level.
            self.w_fast = self.w_slow
        self.particles = new
        self.weights = np.full(len(new), 1.0 / len(new))
        self.resamples += 1
        self._estimate = None

    # -- outputs --------------------------------------------------------------------------

    def estimate(self) -> MCLEstimate:
        """Best-cluster pose (at the last applied odometry pose) with covariance."""
        if self._estimate is None:
            est = cluster_estimate(self.particles, self.weights, self.params)
            self._estimate = replace(est, converged=False) if self.ambiguous else est
        return self._estimate

    def map_to_odom(self) -> FloatArray:
        """T_map_odom, such that pose_map = compose(map_to_odom, odom_pose)."""
        odom = self._odom_applied if self._odom_applied is not None else np.zeros(3)
        return compose(self.estimate().pose, inverse_pose(odom))

    def pose_now(self) -> FloatArray:
        """Current map pose: the estimate carried forward by odometry not yet applied."""
        return compose(self.estimate().pose, self.pending_motion())


class PoseHistory:
    """A short, time-ordered history of odometry poses, interpolated at any stamp inside it.

    Sensor readings carry their own stamps; the odometry pose at exactly that instant places
    them (see `Beams.moved`).
    """

    def __init__(self, horizon: float = 2.0) -> None:
        self.horizon = horizon
        self._t: list[float] = []
        self._p: list[FloatArray] = []

    def __len__(self) -> int:
        return len(self._t)

    @property
    def latest(self) -> tuple[float, FloatArray] | None:
        return (self._t[-1], self._p[-1]) if self._t else None

    def add(self, stamp: float, pose: npt.ArrayLike) -> None:
        """Append a pose; a stamp older than the last one (a clock reset) clears the history."""
        if self._t and stamp < self._t[-1]:
            self._t.clear()
            self._p.clear()
        self._t.append(float(stamp))
        self._p.append(np.asarray(pose, dtype=np.float64).reshape(3).copy())
        cut = bisect.bisect_left(self._t, stamp - self.horizon)
        if cut > 0:
            del self._t[:cut], self._p[:cut]

    def at(self, stamp: float, tolerance: float = 0.05) -> FloatArray | None:
        """Pose at `stamp` (linear in x, y and in the short-way yaw difference); a stamp up to
        `tolerance` outside the history takes the nearest end; further out: None."""
        if not self._t or not (self._t[0] - tolerance <= stamp <= self._t[-1] + tolerance):
            return None
        i = bisect.bisect_left(self._t, stamp)
        if i == 0:
            return self._p[0].copy()
        if i == len(self._t):
            return self._p[-1].copy()
        t0, t1 = self._t[i - 1], self._t[i]
        a = (stamp - t0) / (t1 - t0) if t1 > t0 else 1.0
        p0, p1 = self._p[i - 1], self._p[i]
        d = p1 - p0
        d[2] = wrap_angle(d[2])
        out = p0 + a * d
        out[2] = wrap_angle(out[2])
        return out


class TimedLocalizer:
    """Stamped odometry and sensor readings in, filter updates at the readings' instants out.

    The glue between asynchronous streams and `MonteCarloLocalizer`, shared by the node and
    the benchmark: `add_odom` and `add_beams` as messages arrive, `step()` at the update
    rate. A step uses the latest unused reading of each sensor: the update happens at the
    newest stamp among them, and each older set is re-placed by the odometry between its
    stamp and that instant (`Beams.moved`).
    """

    def __init__(self, mcl: MonteCarloLocalizer, max_age: float = 0.3) -> None:
        self.mcl = mcl
        self.max_age = max_age
        self.odom = PoseHistory(horizon=max(2.0, 2.0 * max_age))
        self._latest: dict[str, tuple[float, Beams]] = {}
        self.stale = 0  # readings dropped: too old, or no odometry at their stamp

    def add_odom(self, stamp: float, pose: npt.ArrayLike) -> None:
        self.odom.add(stamp, pose)

    def add_beams(self, sensor: str, stamp: float, beams: Beams) -> None:
        self._latest[sensor] = (stamp, beams)

    def step(self) -> bool:
        """Try one filter update with the buffered readings; True if the filter updated."""
        if not self._latest:
            return False
        t_update = max(stamp for stamp, _ in self._latest.values())
        odom_update = self.odom.at(t_update)
        if odom_update is None:
            return False  # odometry has not caught up with the readings yet
        sets = []
        for stamp, beams in self._latest.values():
            odom_then = self.odom.at(stamp)
            if odom_then is None or t_update - stamp > self.max_age:
                self.stale += 1
                continue
            sets.append(beams.moved(relative(odom_update, odom_then)))
        self._latest.clear()
        self.mcl.set_odom(odom_update)
        return self.mcl.update(sets)

    def current(self) -> tuple[float, FloatArray, FloatArray, FloatArray] | None:
        """(stamp, map pose, its covariance, map → odom) at the latest odometry, or None
        before the first update."""
        latest = self.odom.latest
        if latest is None or self.mcl.updates == 0:
            return None
        correction = self.mcl.map_to_odom()
        return latest[0], compose(correction, latest[1]), self.mcl.estimate().covariance, correction


# -- building blocks (pure functions) -----------------------------------------------------------


def sample_motion(
    particles: FloatArray, delta: FloatArray, params: MCLParams, rng: np.random.Generator
) -> FloatArray:
    """Apply the body-frame increment `delta` to every particle with sampled noise."""
    a1, a2, a3, a4 = params.alpha
    t2 = float(delta[0] ** 2 + delta[1] ** 2)
    r2 = float(delta[2] ** 2)
    s_xy = math.sqrt(a1 * t2 + a2 * r2 + params.motion_floor[0] ** 2)
    s_th = math.sqrt(a3 * r2 + a4 * t2 + params.motion_floor[1] ** 2)
    noise = rng.standard_normal((len(particles), 3)) * np.array([s_xy, s_xy, s_th])
    return compose(particles, delta[None, :] + noise)


def low_variance_indices(
    weights: FloatArray, n: int, rng: np.random.Generator
) -> npt.NDArray[np.intp]:
    """Systematic resampling: n indices drawn with one random offset (Probabilistic Robotics)."""
    cdf = np.cumsum(weights)
    cdf[-1] = 1.0
    u = (rng.uniform(0.0, 1.0) + np.arange(n)) / n
    return np.searchsorted(cdf, u, side="right").astype(np.intp)


def kld_bound(k: npt.ArrayLike, epsilon: float, z: float) -> FloatArray:
    """Particles needed so the KL error to the true posterior is < ε with prob. 1 - δ, for k
    occupied bins (Wilson-Hilferty approximation of the χ² quantile)."""
    k = np.maximum(np.asarray(k, dtype=np.float64) - 1.0, 1.0)
    a = 2.0 / (9.0 * k)
    return k / (2.0 * epsilon) * (1.0 - a + np.sqrt(a) * z) ** 3


def kld_prefix_size(
    candidates: FloatArray, bins: tuple[float, float], epsilon: float, z: float, n_min: int
) -> int:
    """Smallest prefix of the (randomly ordered) candidates that satisfies the KLD bound."""
    n_max = len(candidates)
    ix = np.floor(candidates[:, 0] / bins[0]).astype(np.int64)
    iy = np.floor(candidates[:, 1] / bins[0]).astype(np.int64)
    it = np.floor((candidates[:, 2] + math.pi) / bins[1]).astype(np.int64)
    ix -= ix.min()
    iy -= iy.min()
    key = (ix * (iy.max() + 1) + iy) * (it.max() + 1) + it
    _, first = np.unique(key, return_index=True)
    new_bin = np.zeros(n_max, dtype=np.int64)
    new_bin[first] = 1
    k = np.cumsum(new_bin)
    enough = np.arange(1, n_max + 1) >= kld_bound(k, epsilon, z)
    enough[: n_min - 1] = False
    hits = np.flatnonzero(enough)
    return int(hits[0] + 1) if len(hits) else n_max


def weighted_mean_cov(poses: FloatArray, weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Weighted mean (circular for θ) and covariance (θ residuals wrapped) of poses."""
    w = weights / weights.sum()
    yaw = math.atan2(float(w @ np.sin(poses[:, 2])), float(w @ np.cos(poses[:, 2])))
    mean = np.array([float(w @ poses[:, 0]), float(w @ poses[:, 1]), yaw])
    r = poses - mean
    r[:, 2] = wrap_angle(r[:, 2])
    cov = (r * w[:, None]).T @ r
    return mean, 0.5 * (cov + cov.T)


def rotational_symmetry(
    field: LikelihoodField, max_order: int = 8, tolerance_cells: float = 1.5, share: float = 0.97
) -> int:
    """The largest k in 2..max_order for which the map's obstacles, turned by 2π/k about their
    centroid, land on obstacles again (`share` of the occupied cells within `tolerance_cells`
    of one); 1 if no turn does. A turn that maps a bounded set onto itself must keep its
    centroid, so these turns are the only rigid motions to test. Global localization on a
    map with k > 1 cannot tell k poses apart.
    """
    grid = field.grid
    rows, cols = np.nonzero(grid.occupied_mask())
    if len(rows) < 3:
        return 1
    x, y = grid.cell_to_world(rows, cols)
    cx, cy = float(x.mean()), float(y.mean())
    dx, dy = x - cx, y - cy
    tolerance = tolerance_cells * grid.resolution
    for k in range(max_order, 1, -1):
        c, s = math.cos(2.0 * math.pi / k), math.sin(2.0 * math.pi / k)
        near = field.distance_at(cx + c * dx - s * dy, cy + s * dx + c * dy) <= tolerance
        if float(near.mean()) >= share:
            return k
    return 1


def cluster_estimate(particles: FloatArray, weights: FloatArray, params: MCLParams) -> MCLEstimate:
    """Mean and covariance of the heaviest cluster of particles.

    The seed is the heaviest cell of a coarse (cluster_radius, 8 headings) histogram; the
    cluster is every particle within cluster_radius and cluster_yaw of that cell's mean.
    """
    w = weights / weights.sum()
    cell = params.cluster_radius
    ix = np.floor(particles[:, 0] / cell).astype(np.int64)
    iy = np.floor(particles[:, 1] / cell).astype(np.int64)
    it = np.floor((particles[:, 2] + math.pi) / (math.pi / 4)).astype(np.int64) % 8
    key = ((ix - ix.min()) * (iy.max() - iy.min() + 1) + (iy - iy.min())) * 8 + it
    uniq, inv = np.unique(key, return_inverse=True)
    best = np.argmax(np.bincount(inv, weights=w, minlength=len(uniq)))
    seed, _ = weighted_mean_cov(particles[inv == best], w[inv == best])
    d_xy = np.hypot(particles[:, 0] - seed[0], particles[:, 1] - seed[1])
    d_th = np.abs(wrap_angle(particles[:, 2] - seed[2]))
    member = (d_xy <= params.cluster_radius) & (d_th <= params.cluster_yaw)
    mean, cov = weighted_mean_cov(particles[member], w[member])
    mass = float(w[member].sum())
    std_xy = math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2])[-1]), 0.0))
    converged = (
        mass >= params.converged_mass
        and std_xy <= params.converged_std[0]
        and math.sqrt(max(cov[2, 2], 0.0)) <= params.converged_std[1]
    )
    return MCLEstimate(mean, cov, mass, converged)
