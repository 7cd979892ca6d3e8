"""lapdrake: from a surgeon's instrument-mounted logger recordings to a bimanual FR3 policy, in Drake."""

__version__ = "0.1.0"
