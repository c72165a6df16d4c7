"""The ``reach-drake`` command line.

Every subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported lazily so ``--help`` stays fast and a broken
optional piece does not take the whole command line down.

Errors. A :class:`reach_drake.results.UserError` raised by a command (a bad file, flag
or output folder) is printed as one line ``reach-drake CMD: error: MESSAGE`` on stderr
and the exit status is 2 (argparse's own usage errors look and exit the same way);
Ctrl-C prints ``reach-drake CMD: interrupted`` and exits with 130 (128 + SIGINT), with
no traceback either way. ``reach-drake`` (or a group such as ``reach-drake bench``)
without a subcommand prints its help and exits with 0.
"""

from __future__ import annotations

import argparse
import importlib
import sys

PROG = "reach-drake"

# (group or None, name, module, one-line help); listed in this order by --help.
COMMANDS: list[tuple[str | None, str, str, str]] = [
    (None, "calibrate", "reach_drake.studies.calibrate",
     "run one simulated calibration session in the Drake Diagram"),
    ("study", "capacity", "reach_drake.studies.capacity",
     "Fig. 3 (right): reconstruction IoU of the compositional model vs primitives per pair"),
    ("study", "representation", "reach_drake.studies.representation",
     "Table I: IoU, islands and latent smoothness of Ours, Ours (no reg) and Implicit"),
    ("study", "sandwich", "reach_drake.studies.sandwich",
     "Fig. 6c: simulated sandwich study (calibration + four-item task per assistance condition)"),
    ("study", "arat", "reach_drake.studies.arat",
     "Fig. 6e: ARAT-style session whose band tension rises; adaptive vs plain belief"),
    ("study", "rom-text", "reach_drake.studies.rom_text",
     "Table III: ROM bounds predicted from text descriptions vs ground truth (MSE per joint bound)"),
    ("study", "prior", "reach_drake.studies.prior",
     "Table II: IoU at 0, 10 and 20 queries for uniform, grid and text priors"),
    ("bench", "active", "reach_drake.studies.bench_active",
     "Fig. 5: IoU vs number of queries for the active-calibration methods"),
    ("bench", "speed", "reach_drake.studies.bench_speed",
     "calibration-cycle rate (belief update + next query) for N=10,000, M=4,096"),
    ("bench", "field", "reach_drake.studies.bench_field",
     "field evaluation speed on the 16^4 grid (one field, 1,000 fields)"),
    ("bench", "assistance", "reach_drake.studies.bench_assistance",
     "cost of the assistance planner's task-space search (IK sweep, placement per policy)"),
    (None, "train", "reach_drake.latent.train", "train the latent auto-decoder on a synthetic population"),
    (None, "references", "reach_drake.references",
     "fit real envelopes with the compositional model (the belief's reference users)"),
]

GROUP_HELP = {
    "study": "the paper's studies (Fig. 3, Tables I-III, Fig. 6c sandwich, Fig. 6e ARAT)",
    "bench": "benchmarks (Fig. 5, calibration speed, field speed, assistance planner cost)",
}


def version() -> str:
    """The installed distribution's version (package metadata)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    try:
        return dist_version("reach_drake")
    except PackageNotFoundError:  # running from a source tree that was never installed
        from . import __version__

        return f"{__version__} (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Active estimation of human reachability for just-right robot assistance.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {version()}",
                        help="print the installed version and exit")
    parser.set_defaults(_help_parser=parser, _name=None)
    top = parser.add_subparsers(dest="command", metavar="COMMAND")
    groups: dict[str, argparse._SubParsersAction] = {}
    for group, name, module, help_ in COMMANDS:
        if group is None:
            container = top
        else:
            if group not in groups:
                text = GROUP_HELP.get(group, f"{group} subcommands")
                gp = top.add_parser(group, help=text, description=text)
                gp.set_defaults(_help_parser=gp, _name=group)
                groups[group] = gp.add_subparsers(dest="subcommand", metavar="NAME")
            container = groups[group]
        sub = container.add_parser(name, help=help_, description=help_)
        sub.set_defaults(_module=module, _help_parser=None,
                         _name=name if group is None else f"{group} {name}")
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:  # pragma: no cover - only while a piece is missing
            if e.name and e.name.startswith("reach_drake"):
                sub.set_defaults(_missing=str(e))
                continue
            raise
        mod.add_arguments(sub)
    return parser


def _one_line(text: str) -> str:
    return " ".join(part.strip() for part in str(text).splitlines() if part.strip())


def main(argv: list[str] | None = None) -> int:
    name = None
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        name = args._name
        if getattr(args, "_module", None) is None:  # no (sub)command: help
            args._help_parser.print_help()
            return 0
        if getattr(args, "_missing", None):
            parser.error(f"this command is not available in this build: {args._missing}")
        mod = importlib.import_module(args._module)
        return int(mod.run(args) or 0)
    except KeyboardInterrupt:
        print(f"{PROG}{' ' + name if name else ''}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        from .results import UserError

        if not isinstance(e, UserError):
            raise
        print(f"{PROG}{' ' + name if name else ''}: error: {_one_line(e)}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
