"""The files lapdrake ships, found as package data wherever lapdrake is installed.

`diagrams/` (scenarios, latency tables, logger parameters, the policy config) and `models/` (FR3,
instruments, appendix mesh) sit at the top of the source tree and install as the packages
`lapdrake.diagrams` and `lapdrake.models` (pyproject's `package-dir`). Read them only through these
functions, never relative to a checkout: an installed wheel has no checkout.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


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
