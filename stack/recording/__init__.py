"""Recording and replay: omnizen bags (MCAP), the recorder and player nodes, replay into nodes."""
