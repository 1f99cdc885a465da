"""omnizen.stack.runtime: the node runtime (messages, nodes, transport, supervisor); no algorithms."""
