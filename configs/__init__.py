"""omnizen.configs."""
