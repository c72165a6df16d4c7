"""One Parser recipe for every model the project loads (offline by construction).

Drake's Parser registers the remote ``drake_models`` package, which downloads on first
use; the project's models never name it, so it is removed. (``DRAKE_ALLOW_NETWORK=none``
cannot be used instead: with an empty download cache it makes every Parser constructor
raise in Drake 1.51.) The project's own packages (``reach_drake_models``,
``reach_drake_panda``) are registered from the installed ``models/`` folder
(:mod:`reach_drake.resources`), so ``package://`` URLs resolve wherever the package is
installed.
"""

from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from ..resources import drake_package_xmls

REMOTE_PACKAGE = "drake_models"


def register_packages(parser: Parser) -> Parser:
    """Add the project's Drake packages to ``parser``'s package map (idempotent)."""
    package_map = parser.package_map()
    for name, xml in drake_package_xmls().items():
        if not package_map.Contains(name):
            package_map.AddPackageXml(str(xml))
    return parser


def make_parser(plant: MultibodyPlant, parser: Parser | None = None) -> Parser:
    """A Parser for ``plant`` that resolves the project's packages and nothing remote.

    With ``parser`` given, it is checked to belong to ``plant`` and gets the project's
    packages (its other packages are left alone); otherwise a new Parser is made and
    :data:`REMOTE_PACKAGE` removed from it.
    """
    if parser is None:
        parser = Parser(plant)
        if parser.package_map().Contains(REMOTE_PACKAGE):
            parser.package_map().Remove(REMOTE_PACKAGE)
    elif parser.plant() is not plant:
        raise ValueError("parser belongs to a different MultibodyPlant than plant")
    return register_packages(parser)
