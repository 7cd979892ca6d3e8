"""Runnable applications: one per use, each a thin layer over library functions."""
