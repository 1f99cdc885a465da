"""The map server node: a saved map, or a world's static obstacles, published on `map`.

`file` names a ROS map_server YAML (+ image); alternatively `world` names a world (shipped
name or file) whose static shapes are rasterised at `resolution` — the "known map" of a
simulated world. The map is latched, so late joiners get it; `republish_period` > 0 also
re-sends it periodically (for tools that do not use latched subscriptions).
"""

from __future__ import annotations

from typing import Any

from omnizen.sim.world import load_world
from omnizen.stack.core.gridmap import GridMap
from omnizen.stack.core.mapio import load_map
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.node import Node


def world_map(world: str, resolution: float) -> GridMap:
    """The static obstacles of a world file as a trinary GridMap (via the simulator's raster)."""
    return load_world(world).occupancy(resolution).to_gridmap()


class MapServerNode(Node):
    """Publishes one map on `map`."""

    def __init__(self, name: str = "map_server", **kw: Any) -> None:
        super().__init__(name, **kw)
        path = self.declare_param("file", "", "map YAML file (ROS map_server format)")
        world = self.declare_param("world", "", "or: a world whose obstacles are the map")
        resolution = self.declare_param("resolution", 0.05, "m per cell when rasterising a world")
        self.republish_period = self.declare_param(
            "republish_period", 0.0, "s between re-sends; 0: once"
        )
        self.frame = self.declare_param("frame", "map", "frame id of the map")
        if bool(path) == bool(world):
            raise ConfigError(f"node '{name}': set exactly one of 'file' (a map YAML) and 'world'")
        if not resolution > 0:
            raise ConfigError(f"node '{name}': resolution must be > 0")
        self.grid: GridMap = load_map(path) if path else world_map(world, resolution)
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
