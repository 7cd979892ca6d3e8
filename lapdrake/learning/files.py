"""Reading weights files a user gives: safely (tensors only) and with an error that names the file."""

from __future__ import annotations

import os
from pathlib import Path


def load_weights_file(path: str | os.PathLike, what: str, map_location="cpu"):
    """`torch.load(path, weights_only=True)`; any failure is a ValueError naming the file and what it
    should have been. torch's own advice to retry with `weights_only=False` is not passed on: that would
    execute code from the file, which a checkpoint from elsewhere must never be allowed to do."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises pickle, zip, runtime and type errors for a bad file
        advice = ("weights_only", "torch.load", "documentation", "re-running", "pytorch", "unsafe")
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        reasons = [line for line in lines if not any(a in line.lower() for a in advice)]
        reason = (reasons[0] if reasons else "not a tensor file")[:160]
        raise ValueError(f"{path}: not a readable {what} ({reason})") from None
