"""ROS frame names the bridge publishes under (the [frames] table of a bridge config)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Frames:
    """ROS frame names (REP-105 defaults). `{i}` is the 1-based sensor or wheel index."""

    map: str = "map"
    odom: str = "odom"
    base: str = "base_link"
    laser: str = "laser"
    sonar: str = "sonar_{i}"
    ir: str = "ir_{i}"
    wheel_link: str = "wheel_{i}_link"
    wheel_joint: str = "wheel_{i}_joint"
    camera: str = "camera_link"

    def rename(self, frame: str) -> str:
        """An omnizen frame name as the ROS side calls it (map, odom, base_link may be renamed)."""
        return {"map": self.map, "odom": self.odom, "base_link": self.base}.get(frame, frame)
