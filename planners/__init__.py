"""omnizen.planners."""
