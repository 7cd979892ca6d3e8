"""lapdrake.learning."""
