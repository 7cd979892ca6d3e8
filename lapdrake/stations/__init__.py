"""lapdrake.stations."""
