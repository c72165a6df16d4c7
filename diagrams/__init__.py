"""Scenario files (``*.yaml``, :class:`reach_drake.scenario.Scenario`).

The folder is the repository's top-level ``diagrams/``; it is installed as the package
resource ``reach_drake.diagrams`` (see ``setup.py``) and found through
``importlib.resources`` by :mod:`reach_drake.resources`. No Python code lives here.
"""
