"""lapdrake.recording."""
