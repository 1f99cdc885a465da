"""omnizen.drivers."""
