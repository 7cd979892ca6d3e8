"""Argument types of the `lapdrake` subcommands: numbers checked where argparse reads them.

`type=duration_s` and the others turn a bad value into argparse's error for that argument (one line and
exit 2, lapdrake.cli), before the subcommand loads anything. NaN and infinities are refused with the
rest: `nan > 0` is False, but `nan <= 0` is False too, so a hand-written `if x <= 0` lets NaN through.
"""

from __future__ import annotations

import argparse
import math

# The longest episode a scenario's `duration_s` or a --duration may ask for (1 h): far beyond the
# protocol's 15 s, and short of a run that would never end.
MAX_DURATION_S = 3600.0


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def duration_s(text: str) -> float:
    """Seconds in (0, MAX_DURATION_S]."""
    value = _number(text)
    if not 0.0 < value <= MAX_DURATION_S:
        raise argparse.ArgumentTypeError(f"{text} must be > 0 and at most {MAX_DURATION_S:g} s")
    return value


def positive(text: str) -> float:
    """A finite number > 0 (a rate, a period)."""
    value = _number(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"{text} must be > 0")
    return value


def positive_int(text: str) -> int:
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be >= 1")
    return value


def non_negative_int(text: str) -> int:
    """A seed, a depth: 0, 1, 2, ..."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text} must be >= 0")
    return value


def policy_checkpoint(text: str) -> str:
    """A policy checkpoint argument (--policy, --ckpt): `selected` is the selected policy that ships
    in models/policy_selected (lapdrake.resources.selected_policy; $LAPDRAKE_SELECTED_POLICY_DIR names
    another folder), anything else the file it names (checked when it is loaded). No selected policy
    shipped is this argument's error, naming the commands that make one."""
    from lapdrake import resources
    try:
        return resources.policy_checkpoint(text)
    except resources.NoSelectedPolicy as e:
        raise argparse.ArgumentTypeError(f"{text}: {e}") from None
