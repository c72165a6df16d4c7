"""Where the installed package's files are: models, scenarios, shipped data.

The repository keeps ``models/`` and ``diagrams/`` at its top level; they are installed
as the package resources ``reach_drake.models`` and ``reach_drake.diagrams`` (setup.py)
and found here through :mod:`importlib.resources`, so the same code works in a source
checkout (``pip install -e .``), a ``pip install .`` and a wheel, from any working
directory. Drake's parser reads models from disk, so the resources must be plain files
(not inside a zip); anything else is an error naming the package.

Pure standard library (no Drake).
"""

import importlib.resources
import os
from pathlib import Path

MODELS_PACKAGE = "reach_drake.models"
DIAGRAMS_PACKAGE = "reach_drake.diagrams"
DATA_PACKAGE = "reach_drake"  # reach_drake/data/

#: Drake package names and their package.xml inside :func:`models_dir`.
DRAKE_PACKAGES = {
    "reach_drake_models": "package.xml",
    "reach_drake_panda": "panda/package.xml",
}

DEFAULT_SCENARIO_NAME = "calibration.yaml"


def _package_dir(package: str) -> Path:
    try:
        root = importlib.resources.files(package)
    except ModuleNotFoundError:
        raise FileNotFoundError(
            f"the package resource {package} is not installed (reinstall reach_drake)") from None
    try:
        path = Path(os.fspath(root))
    except TypeError:
        raise FileNotFoundError(
            f"the package resource {package} is not a folder on disk ({root!r}); install "
            "reach_drake unzipped") from None
    if not path.is_dir():
        raise FileNotFoundError(f"the package resource {package} is missing: {path} is not a folder")
    return path


def models_dir() -> Path:
    """The installed ``models/`` folder (``package.xml`` and the SDFormat files)."""
    return _package_dir(MODELS_PACKAGE)


def diagrams_dir() -> Path:
    """The installed ``diagrams/`` folder (the scenario files)."""
    return _package_dir(DIAGRAMS_PACKAGE)


def data_dir() -> Path:
    """The installed ``reach_drake/data/`` folder (default model, references)."""
    return _package_dir(DATA_PACKAGE) / "data"


def default_scenario_file() -> Path:
    """``diagrams/calibration.yaml`` of the installed package (must exist)."""
    path = diagrams_dir() / DEFAULT_SCENARIO_NAME
    if not path.is_file():
        raise FileNotFoundError(f"the default scenario file is missing: {path}")
    return path


def drake_package_xmls() -> dict[str, Path]:
    """Drake package name -> its ``package.xml`` (each must exist)."""
    root = models_dir()
    out = {}
    for name, rel in DRAKE_PACKAGES.items():
        path = root / rel
        if not path.is_file():
            raise FileNotFoundError(f"the model package {name} is missing: {path} does not exist")
        out[name] = path
    return out
