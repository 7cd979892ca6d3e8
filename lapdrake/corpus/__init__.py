"""lapdrake.corpus."""
