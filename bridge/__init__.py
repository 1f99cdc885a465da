"""omnizen.bridge."""
