"""The pose graph: keyframe poses joined by odometry, scan-match and loop-closure factors.

GTSAM (PyPI `gtsam` 4.3) holds and solves it: `Pose2` variables, `BetweenFactorPose2`
measurements with Gaussian noise, loop closures under a Cauchy robust kernel (a closure that
disagrees with the rest of the graph is down-weighted instead of bending the map), and
iSAM2 so that each new keyframe costs an incremental update, not a batch solve. Why GTSAM
and not a hand-written Gauss-Newton or Ceres: it is the library pose-graph SLAM is taught
and benchmarked with, it ships manylinux wheels, it has the robust kernels and the marginal
covariances we publish, and iSAM2 keeps per-keyframe cost flat as the graph grows.
"""

from __future__ import annotations

import gtsam
import numpy as np
import numpy.typing as npt

from omnizen.stack.core.geometry import FloatArray


def _pose2(p: npt.ArrayLike) -> gtsam.Pose2:
    x, y, th = (float(v) for v in np.asarray(p, dtype=np.float64).reshape(3))
    return gtsam.Pose2(x, y, th)


def _array(p: gtsam.Pose2) -> FloatArray:
    return np.array([p.x(), p.y(), p.theta()])


def _noise(covariance: npt.ArrayLike) -> gtsam.noiseModel.Base:
    cov = np.asarray(covariance, dtype=np.float64).reshape(3, 3)
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (cov + cov.T))


class PoseGraph:
    """Keyframe poses (ids 0, 1, ...) in the map frame and the factors between them."""

    def __init__(self, relinearize_threshold: float = 0.01) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        self._isam = gtsam.ISAM2(params)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._estimate = gtsam.Values()
        self.size = 0
        self.loops = 0

    def add_first(self, pose: npt.ArrayLike, covariance: npt.ArrayLike) -> int:
        """The first keyframe, anchored by a prior (where the robot was told it starts)."""
        if self.size:
            raise ValueError("the graph already has its first keyframe")
        self._new_factors.add(gtsam.PriorFactorPose2(0, _pose2(pose), _noise(covariance)))
        self._new_values.insert(0, _pose2(pose))
        self.size = 1
        return 0

    def add_next(self, guess: npt.ArrayLike) -> int:
        """A new keyframe with an initial guess of its pose; its factors follow."""
        key = self.size
        self._new_values.insert(key, _pose2(guess))
        self.size += 1
        return key

    def add_between(self, a: int, b: int, measured: npt.ArrayLike, covariance: npt.ArrayLike,
                    robust_scale: float | None = None) -> None:
        """Pose of `b` in `a`'s frame was measured (odometry, a scan match, a loop closure).

        `robust_scale` (whitened units, σ of `covariance`): a Cauchy kernel of that scale, so
        a residual far beyond it fades out. A loop closure passes the residual it had when it
        was accepted (the drift it corrects, which may be many of its own σ): it is trusted
        as far as it was checked, and down-weighted only if the graph later disagrees more.
        """
        noise = _noise(covariance)
        if robust_scale is not None:
            kernel = gtsam.noiseModel.mEstimator.Cauchy.Create(max(1.0, float(robust_scale)))
            noise = gtsam.noiseModel.Robust.Create(kernel, noise)
            self.loops += 1
        self._new_factors.add(gtsam.BetweenFactorPose2(a, b, _pose2(measured), noise))

    def whitened_residual(self, a: int, b: int, measured: npt.ArrayLike, covariance: npt.ArrayLike) -> float:
        """‖error‖ in σ units that a between factor a → b would have at the current estimate."""
        factor = gtsam.BetweenFactorPose2(a, b, _pose2(measured), _noise(covariance))
        return float(np.sqrt(2.0 * factor.error(self._estimate)))

    def optimise(self, iterations: int = 1) -> None:
        """Fold the new factors in; extra iterations after a loop closure let it settle."""
        self._isam.update(self._new_factors, self._new_values)
        for _ in range(max(0, iterations - 1)):
            self._isam.update()
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._estimate = self._isam.calculateEstimate()

    def pose(self, key: int) -> FloatArray:
        return _array(self._estimate.atPose2(key))

    def poses(self) -> FloatArray:
        """(N, 3) optimised poses of every keyframe."""
        return np.array([_array(self._estimate.atPose2(k)) for k in range(self.size)]).reshape(-1, 3)

    def covariance(self, key: int) -> FloatArray:
        """Marginal covariance of a keyframe pose (in its own frame, GTSAM's convention)."""
        return np.asarray(self._isam.marginalCovariance(key), dtype=np.float64)
