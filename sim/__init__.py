"""omnizen.sim."""
