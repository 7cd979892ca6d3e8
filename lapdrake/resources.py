"""The files lapdrake ships, found as package data wherever lapdrake is installed.

`diagrams/` (scenarios, latency tables, logger parameters, the policy config) and `models/` (FR3,
instruments, appendix mesh) sit at the top of the source tree and install as the packages
`lapdrake.diagrams` and `lapdrake.models` (pyproject's `package-dir`). Read them only through these
functions, never relative to a checkout: an installed wheel has no checkout.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

# The selected policy (issue 21 item 7): `--policy selected` runs the checkpoint that
# benchmarks/ship_policy.py wrote into models/policy_selected/. The environment variable names another
# folder of the same layout (a checkpoint shipped into a scratch folder, the tests' tmp_path).
SELECTED_POLICY_NAME = "selected"
SELECTED_POLICY_DIR = "policy_selected"
SELECTED_POLICY_FILE = "policy.pt"
SELECTED_POLICY_ENV = "LAPDRAKE_SELECTED_POLICY_DIR"
SHIP_COMMAND = ("benchmarks/e2e_policy.sh OUT 200 2 14000 diagrams/sim_wide.yaml, then "
                "benchmarks/ship_policy.py OUT/ckpt.pt --selection OUT/selection_deployed.json "
                "--gates OUT/gates.json --out models/policy_selected")


def _file(package: str, *parts: str) -> Path:
    traversable = resources.files(package).joinpath(*parts)
    path = Path(str(traversable))
    if not path.exists():
        raise FileNotFoundError(f"lapdrake ships no {'/'.join(parts)} in {package} (looked at {path})")
    # Drake's parsers take file names: lapdrake installs unzipped, so package data are plain files.
    return path


def diagram_file(name: str) -> Path:
    """A shipped YAML under diagrams/, e.g. diagram_file("sim.yaml")."""
    return _file("lapdrake.diagrams", name)


def model_file(*parts: str) -> Path:
    """A shipped model under models/, e.g. model_file("fr3", "fr3.sdf")."""
    return _file("lapdrake.models", *parts)


def models_dir() -> Path:
    """The folder the shipped models live in (lapdrake.modeling.generate writes there)."""
    return Path(str(resources.files("lapdrake.models")))


class NoSelectedPolicy(FileNotFoundError):
    """`--policy selected` where no selected policy ships (an input error: exit 2, lapdrake.cli)."""


def selected_policy_dir() -> Path:
    """The folder of the selected policy: $LAPDRAKE_SELECTED_POLICY_DIR, else models/policy_selected."""
    override = os.environ.get(SELECTED_POLICY_ENV)
    return Path(override) if override else models_dir() / SELECTED_POLICY_DIR


def selected_policy() -> Path:
    """The shipped selected checkpoint (its card, README.md and card.json, lies beside it); a
    NoSelectedPolicy naming the folder and the commands that make one when none ships."""
    folder = selected_policy_dir()
    path = folder / SELECTED_POLICY_FILE
    if not path.is_file():
        raise NoSelectedPolicy(f"no selected policy ships ({path} does not exist); make one with "
                               f"{SHIP_COMMAND}")
    return path


def policy_checkpoint(value: str) -> str:
    """A --policy argument as a path: `selected` is the shipped selected policy (selected_policy),
    anything else the checkpoint file it names (write ./selected for a file of that name)."""
    return str(selected_policy()) if value == SELECTED_POLICY_NAME else value
