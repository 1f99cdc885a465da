"""omnizen.stack.behaviours."""
