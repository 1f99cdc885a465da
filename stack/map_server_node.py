"""The map server node: a saved map_server map (YAML + image) published on `map`, latched.

Late joiners get it from the latch; `republish_period` > 0 also re-sends it periodically
(for tools that do not use latched subscriptions).
"""

from __future__ import annotations

from typing import Any

from omnizen.stack.errors import ConfigError
from omnizen.stack.gridmap import GridMap
from omnizen.stack.mapio import load_map
from omnizen.stack.node import Node


class MapServerNode(Node):
    """Publishes one saved map on `map`."""

    def __init__(self, name: str = "map_server", **kw: Any) -> None:
        super().__init__(name, **kw)
        path = self.declare_param("map", "", "map YAML file (ROS map_server format)")
        self.republish_period = self.declare_param(
            "republish_period", 0.0, "s between re-sends; 0: once"
        )
        self.frame = self.declare_param("frame", "map", "frame id of the map")
        if not path:
            raise ConfigError(f"node '{name}': parameter 'map' (a map YAML file) is required")
        self.grid: GridMap = load_map(path)
        self.grid.frame = self.frame
        self.map_pub = self.publisher("map", frame=self.frame)
        if self.republish_period > 0:
            self.timer(self.republish_period, self.publish_map)

    def on_start(self) -> None:
        self.publish_map()
        self.log.info(
            "serving map", rows=self.grid.rows, cols=self.grid.cols, resolution=self.grid.resolution
        )

    def publish_map(self) -> None:
        self.map_pub.publish(self.grid.to_msg())
