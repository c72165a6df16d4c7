"""The package's files are package resources: the wheel holds models, scenarios and data,
and they are found through importlib.resources (not relative to the source tree)."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from reach_drake import resources

REPO = Path(__file__).resolve().parents[1]


def test_resources_are_found_and_complete():
    assert (resources.models_dir() / "human_arm.sdf").is_file()
    assert (resources.models_dir() / "table.sdf").is_file()
    assert set(resources.drake_package_xmls()) == {"reach_drake_models", "reach_drake_panda"}
    assert resources.default_scenario_file().name == "calibration.yaml"
    assert (resources.data_dir() / "default_model.pt").is_file()


def test_a_missing_resource_package_is_an_error_naming_it():
    with pytest.raises(FileNotFoundError, match="reach_drake.nothing_here"):
        resources._package_dir("reach_drake.nothing_here")


def test_the_wheel_holds_models_scenarios_and_data(tmp_path):
    # Built from a clean copy: setuptools builds in the source folder (build/, *.egg-info).
    source = tmp_path / "source"
    shutil.copytree(REPO, source, ignore=shutil.ignore_patterns(
        ".venv", ".git", "build", "out", "*.egg-info", "__pycache__", ".pytest_cache"))
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                           "-w", str(tmp_path), str(source)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    (wheel,) = tmp_path.glob("reach_drake-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("reach_drake/models/package.xml", "reach_drake/models/human_arm.sdf",
                 "reach_drake/models/table.sdf", "reach_drake/models/panda/package.xml",
                 "reach_drake/models/panda/panda.sdf", "reach_drake/models/panda/target.sdf",
                 "reach_drake/diagrams/calibration.yaml", "reach_drake/data/default_model.pt",
                 "reach_drake/data/references.npz", "reach_drake/systems/parsing.py",
                 "reach_drake/latent/model.py", "reach_drake/studies/calibrate.py"):
        assert name in names, name
    # every sub-package of the source tree is in the wheel
    for init in (REPO / "reach_drake").rglob("__init__.py"):
        assert init.relative_to(REPO).as_posix() in names, init
    assert not any(n.startswith(("models/", "diagrams/", "tests/")) for n in names)
