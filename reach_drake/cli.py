"""The ``reach-drake`` command line.

Every subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported lazily so ``--help`` stays fast and a broken
optional piece does not take the whole command line down.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (group or None, name, module, one-line help)
COMMANDS: list[tuple[str | None, str, str, str]] = [
    ("study", "capacity", "reach_drake.studies.capacity",
     "Fig. 3 (right): reconstruction IoU of the compositional model vs primitives per pair"),
    ("study", "representation", "reach_drake.studies.representation",
     "Table I: IoU, islands and latent smoothness of Ours, Ours (no reg) and Implicit"),
    ("study", "sandwich", "reach_drake.studies.sandwich",
     "Fig. 6c: simulated sandwich study (calibration + four-item task per assistance condition)"),
    ("study", "arat", "reach_drake.studies.arat",
     "Fig. 6e: ARAT-style session whose band tension rises; adaptive vs plain belief"),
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
    (None, "calibrate", "reach_drake.studies.calibrate",
     "run one simulated calibration session in the Drake Diagram"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="reach-drake",
        description="Active estimation of human reachability for just-right robot assistance.",
    )
    top = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    groups: dict[str, argparse._SubParsersAction] = {}
    for group, name, module, help_ in COMMANDS:
        if group is None:
            container = top
        else:
            if group not in groups:
                gp = top.add_parser(group, help=f"{group} subcommands",
                                    description=f"{group} subcommands")
                groups[group] = gp.add_subparsers(dest="subcommand", metavar="NAME", required=True)
            container = groups[group]
        sub = container.add_parser(name, help=help_, description=help_)
        sub.set_defaults(_module=module)
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:  # pragma: no cover - only while a piece is missing
            if e.name and e.name.startswith("reach_drake"):
                sub.set_defaults(_missing=str(e))
                continue
            raise
        mod.add_arguments(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_missing", None):
        parser.error(f"this command is not available in this build: {args._missing}")
    mod = importlib.import_module(args._module)
    return int(mod.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
