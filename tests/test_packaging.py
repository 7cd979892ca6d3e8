"""The wheel's contents: every subpackage and every shipped data file is declared in pyproject.

An editable install hides both mistakes (the checkout is on the path); `.ci/run` also builds the wheel and
runs it from /tmp in a second venv. These checks catch the omission without a build.
"""

import pathlib
import tomllib

from lapdrake.resources import diagram_file, model_file

REPO = pathlib.Path(__file__).resolve().parents[1]


def _setuptools():
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_subpackage_is_declared():
    declared = set(_setuptools()["packages"])
    found = {".".join(p.relative_to(REPO).parent.parts) for p in (REPO / "lapdrake").rglob("__init__.py")}
    assert found - declared == set(), "add these to [tool.setuptools] packages"


def test_shipped_data_dirs_map_to_packages():
    package_dir = _setuptools()["package-dir"]
    assert package_dir["lapdrake.apps"] == "apps"
    assert package_dir["lapdrake.diagrams"] == "diagrams"
    assert package_dir["lapdrake.models"] == "models"
    for name in ("lapdrake.apps", "lapdrake.diagrams", "lapdrake.models"):
        assert name in _setuptools()["packages"]


def test_data_files_are_found_as_package_data():
    for name in ("sim.yaml", "replay.yaml", "latency_exvivo.yaml", "latency_invivo.yaml",
                 "logger_exvivo.yaml", "logger_invivo.yaml", "policy_default.yaml", "policy_relabelled.yaml"):
        assert diagram_file(name).is_file()
    for parts in (("fr3", "fr3.sdf"), ("instruments", "grasper.sdf"), ("instruments", "dissector.sdf")):
        assert model_file(*parts).is_file()


def test_no_library_module_finds_data_relative_to_the_checkout():
    offenders = []
    for path in (REPO / "lapdrake").rglob("*.py"):
        text = path.read_text()
        if "parents[" in text or "REPO_ROOT" in text:
            offenders.append(str(path.relative_to(REPO)))
    assert offenders == [], "read shipped files through lapdrake.resources"
