"""Which packages the distribution installs (everything else is in pyproject.toml).

``reach_drake`` and all its sub-packages, plus the repository's top-level ``models/``
and ``diagrams/`` folders (the project layout keeps them there), installed as the
package resources ``reach_drake.models`` and ``reach_drake.diagrams``. Found at run time
through ``importlib.resources`` (reach_drake/resources.py), so ``pip install .``, a wheel
and ``pip install -e .`` all work from any working directory. The package list is
computed here, not spelled out in pyproject.toml, so a new sub-package of reach_drake is
never left out of the wheel.
"""

from setuptools import find_packages, setup

RESOURCE_PACKAGES = {"reach_drake.models": "models", "reach_drake.diagrams": "diagrams"}

setup(
    packages=find_packages(include=["reach_drake", "reach_drake.*"]) + list(RESOURCE_PACKAGES),
    package_dir=RESOURCE_PACKAGES,
)
