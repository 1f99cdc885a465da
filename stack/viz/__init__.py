"""The live view: omnizen topics shown in Foxglove's own schemas (omnizen.stack.viz.viz_node).

`scene` converts omnizen messages to Foxglove schema objects (pure, no bus); `viz_node`
serves them on foxglove-sdk's WebSocket server and/or writes them to an MCAP file. This
package's top level imports nothing heavy, so the CLI and the scenario runner can name the
node without loading foxglove-sdk.
"""

VIZ_NODE_CLASS = "omnizen.stack.viz.viz_node:VizNode"
VIZ_NODE_NAME = "viz"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
