"""lapdrake.systems."""
