"""lapdrake.modeling."""
