"""The live view: omnizen topics shown in Foxglove's own schemas (omnizen.stack.viz.viz_node).

`scene` converts omnizen messages to Foxglove schema objects (pure, no bus); `viz_node`
serves them on foxglove-sdk's WebSocket server and/or writes them to an MCAP file. This
package's top level imports nothing heavy, so the CLI and the scenario runner can add the
node to a group (`add_view`) without loading foxglove-sdk.
"""

from __future__ import annotations

from typing import Any

from omnizen.stack.runtime.group import GroupConfig, NodeConfig

VIZ_NODE_CLASS = "omnizen.stack.viz.viz_node:VizNode"
VIZ_NODE_NAME = "viz"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


def view_node(group: GroupConfig) -> NodeConfig | None:
    """The group's viz node (the node of class VIZ_NODE_CLASS, whatever its name), if any."""
    return next((n for n in group.nodes.values() if n.cls == VIZ_NODE_CLASS), None)


def new_view_node() -> NodeConfig:
    """A viz node's group entry, as configs/viz.toml has it: not required, restarted twice at most."""
    return NodeConfig(name=VIZ_NODE_NAME, cls=VIZ_NODE_CLASS, command=None, params={},
                      restart="on-failure", max_restarts=2, required=False)


def add_view(group: GroupConfig, port: int | None = None, params: dict[str, Any] | None = None) -> NodeConfig:
    """Turn the live view on in `group` (`--view`): add the viz node, or keep the one the group
    already lists (configs/viz.toml), with `port` (None: its own or DEFAULT_PORT) and `params`
    on top. It is never required: a view that cannot start does not stop the robot."""
    node = view_node(group)
    if node is None:
        node = group.nodes[VIZ_NODE_NAME] = new_view_node()
    node.params.update(params or {})
    if port is not None:
        node.params["port"] = port
    return node
