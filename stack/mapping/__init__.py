"""omnizen.stack.mapping: occupancy mapping and the map server."""
