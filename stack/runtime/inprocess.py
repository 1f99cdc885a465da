"""A process group's own node classes in one process, on one in-memory bus, in lockstep.

The same classes, parameters and start order as `omnizen launch` would start as processes;
only the bus differs (omnizen.stack.runtime.bus.MemoryBus), and the simulator's rounds run the nodes
on the caller's thread. With lockstep in both, one seed gives one run either way.
"""

from __future__ import annotations

from collections.abc import Callable

from omnizen.stack.runtime.bus import MemoryBus, MemoryNetwork
from omnizen.stack.runtime.errors import ConfigError
from omnizen.stack.runtime.group import GroupConfig
from omnizen.stack.runtime.node import Node
from omnizen.stack.runtime.noderun import load_class


class InProcessGroup:
    """Builds every node of `group` on one MemoryNetwork; `run()` drives the simulator."""

    def __init__(self, group: GroupConfig) -> None:
        self.group = group
        self.network = MemoryNetwork()
        self.nodes: dict[str, Node] = {}
        try:
            for cfg in group.start_order():
                if cfg.cls is None:
                    raise ConfigError(f"node '{cfg.name}' is a command, not a node class: it cannot run in-process")
                if not group.uses_sim_time(cfg):
                    raise ConfigError(f"node '{cfg.name}' runs on wall time: it cannot run in-process")
                self.add(load_class(cfg.cls)(name=cfg.name, ns=group.namespace, params=dict(cfg.params),
                                             bus=self.network.bus(), use_sim_time=True, lockstep=True,
                                             sensors=group.sensors))
        except BaseException:
            self.close()
            raise
        owners = [n for n in self.nodes.values() if n.owns_time]
        if len(owners) != 1:
            self.close()
            raise ConfigError(f"group '{group.name}': an in-process run needs exactly one simulator, "
                              f"found {len(owners)}")
        self.simulator = owners[0]

    def add(self, node: Node) -> Node:
        """Add a node of the caller's (an observer, say) on the same bus, in lockstep."""
        if node.name in self.nodes:
            raise ConfigError(f"two nodes named '{node.name}'")
        self.nodes[node.name] = node
        return node

    def bus(self) -> MemoryBus:
        """A bus on this group's network, for a node built by the caller."""
        return self.network.bus()

    def run(self, until: Callable[[], bool]) -> None:
        """Start every node, then step the simulator until `until()` (checked every step)."""
        for node in self.nodes.values():
            if node is not self.simulator:
                node.begin()
        self.simulator.spin(until)

    def close(self) -> None:
        for node in reversed(list(self.nodes.values())):
            node.close()
