"""omnizen.stack."""
