"""The fusion node's last state on disk, so that a restarted node resumes where it was.

A robot with encoders, sonar and IR only has nothing that tells a fresh estimator where it
is: fusion restarted after a crash would start again at the origin of `odom` (or wait for a
user's `initialpose`). So the node writes, with every `state/pose`, the pose, its covariance,
the cumulative wheel angles and the stamp they belong to (as nav2's AMCL keeps its last pose
for the next start); a restarted node loads it and integrates the wheel angles from there to
its first reading, so the motion while it was down is not lost either.

Zenoh's latched topics (an advanced publisher's cache) cannot serve for this: the cache
lives in the publishing process and dies with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from omnizen.stack.core.geometry import FloatArray
from omnizen.stack.runtime.state_file import read_state, write_state


@dataclass
class PoseCheckpoint:
    """What a restarted fusion node needs: the state at `stamp` and the wheel angles then."""

    stamp: float  # s, the encoder reading's stamp (node clock: sim time in a sim group)
    pose: FloatArray  # x, y, yaw (odom)
    covariance: FloatArray  # 3×3
    wheel_angles: FloatArray  # rad, cumulative, one per wheel

    def save(self, path: str | Path) -> None:
        """Write atomically (a reader never sees half a file)."""
        write_state(path, {"stamp": self.stamp, "pose": np.asarray(self.pose).tolist(),
                           "covariance": np.asarray(self.covariance).tolist(),
                           "wheel_angles": np.asarray(self.wheel_angles).tolist()})

    @classmethod
    def load(cls, path: str | Path) -> PoseCheckpoint | None:
        """The checkpoint in `path`; None if there is none or it is not a valid one."""
        d = read_state(path)
        if d is None:
            return None
        try:
            cp = cls(float(d["stamp"]), np.asarray(d["pose"], dtype=np.float64).reshape(3),
                     np.asarray(d["covariance"], dtype=np.float64).reshape(3, 3),
                     np.asarray(d["wheel_angles"], dtype=np.float64).reshape(-1))
        except (ValueError, KeyError, TypeError):
            return None
        finite = math.isfinite(cp.stamp) and all(np.isfinite(a).all() for a in (cp.pose, cp.covariance,
                                                                                  cp.wheel_angles))
        return cp if finite else None
