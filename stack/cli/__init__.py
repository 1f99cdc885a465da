"""omnizen.stack.cli."""
