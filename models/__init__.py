"""The scene's SDFormat models (Drake packages ``reach_drake_models`` and, in ``panda/``,
``reach_drake_panda``).

The folder is the repository's top-level ``models/``; it is installed as the package
resource ``reach_drake.models`` (see ``setup.py``) and found through
``importlib.resources`` by :mod:`reach_drake.resources`. No Python code lives here.
"""
