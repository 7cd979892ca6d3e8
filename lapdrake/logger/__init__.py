"""lapdrake.logger."""
