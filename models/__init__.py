"""The shipped models (FR3, instruments, appendix mesh), installed as lapdrake.models."""
