"""omnizen.stack.evaluation: harnesses that run and score whole scenarios (imported only by cli)."""
