"""Entry points of studies and benchmarks (one module per subcommand)."""

from __future__ import annotations

import argparse

# BeliefConfig fields a benchmark may override from the command line: (option, help)
_BELIEF_OPTIONS = {
    "gamma": ("--gamma", "the belief's boundary softness [rad]"),
    "eta": ("--eta", "the belief's likelihood tempering"),
    "delta": ("--delta", "the belief's entropy gate [rad]"),
    "min_distance": ("--min-distance", "minimum query distance, normalised units"),
    "tree_depth": ("--tree-depth", "the fast engine's policy-tree depth"),
    "lapse": ("--lapse", "the belief's lapse rate in [0, 1)"),
    "lapse_mode": ("--lapse-mode",
                   "the outcomes a lapse produces: coin (successes and failures) or miss (failures only)"),
    "tail_table": ("--tail-table", "on or off: the pool's table of the likelihood's tails "
                                   "(8 N M bytes; off computes them at every update, the same results)"),
}


def _on_off(text: str) -> bool:
    if text.lower() not in ("on", "off"):
        raise argparse.ArgumentTypeError(f"must be on or off; got {text!r}")
    return text.lower() == "on"


_KINDS = {"tree_depth": int, "lapse_mode": str, "tail_table": _on_off}
_METAVARS = {"tail_table": "{on,off}"}


def add_belief_arguments(p: argparse.ArgumentParser, names: tuple[str, ...],
                         notes: dict[str, str] | None = None) -> None:
    """Add ``--gamma`` etc. (the BeliefConfig fields in ``names``), defaulting to
    BeliefConfig's values; ``notes`` appends a sentence to an option's help."""
    for name in names:
        flag, text = _BELIEF_OPTIONS[name]
        kind = _KINDS.get(name, float)
        extra = f"; {notes[name]}" if notes and name in notes else ""
        p.add_argument(flag, dest=name, type=kind, default=None, metavar=_METAVARS.get(name),
                       help=f"{text} (default: BeliefConfig){extra}")


def belief_config(args: argparse.Namespace, **fixed):
    """BeliefConfig with ``fixed`` and the options of :func:`add_belief_arguments` that
    were given; a bad value exits with a message naming it."""
    from ..belief import BeliefConfig

    given = {k: getattr(args, k) for k in _BELIEF_OPTIONS if getattr(args, k, None) is not None}
    try:
        return BeliefConfig(**fixed, **given)
    except ValueError as e:
        raise SystemExit(f"bad belief setting: {e}") from None


def check_out_file(parser: argparse.ArgumentParser, path) -> None:
    """For a script's ``--out FILE``: exit with the parser's usage error (status 2) when
    ``path`` cannot be written, before any work (None: nothing to check)."""
    if path is None:
        return
    from ..results import UserError, check_writable_file

    try:
        check_writable_file(path)
    except UserError as e:
        parser.error(str(e))


def real_recordings(data_dir) -> tuple[list, dict[str, str]]:
    """The readable recordings of ``data_dir`` and {file stem: error} of its unreadable
    ``.mat`` files, each printed (:func:`reach_drake.envelopes.read_learning_rom_dir`: one
    bad file does not refuse the folder). Raises :class:`~reach_drake.results.UserError`
    (one line naming the folder or the files) when the folder is missing or empty or no
    file in it is readable."""
    from ..envelopes import read_learning_rom_dir
    from ..results import UserError

    try:  # its other errors are UserErrors naming the folder or the files already
        recs, bad = read_learning_rom_dir(data_dir)
    except FileNotFoundError:
        raise UserError(f"--data-dir {data_dir} is not a folder (learning-rom .mat files)") from None
    for error in bad.values():
        print(f"left out of the real users, unreadable: {error}", flush=True)
    return recs, bad


def real_envelopes(recs, data_dir, unreadable: dict[str, str] | None = None
                   ) -> tuple[list, list, dict[str, str]]:
    """A study's real users from the recordings of ``data_dir``: the envelopes
    (:func:`reach_drake.envelopes.fit_envelopes`), the recordings they came from, and
    {name: error} of those left out, each printed: too few frames, one posture, and the
    files already found ``unreadable`` (:func:`real_recordings`, listed first). Raises
    :class:`~reach_drake.results.UserError` when there were recordings and none gives an
    envelope."""
    from ..envelopes import fit_envelopes
    from ..results import UserError

    envs, skipped = fit_envelopes(recs)
    for error in skipped.values():
        print(f"left out of the real users, no envelope: {error}", flush=True)
    left_out = {**(unreadable or {}), **skipped}
    if recs and not envs:
        raise UserError(f"--data-dir {data_dir}: no recording gives an envelope (" + "; ".join(left_out.values()) + ")")
    return envs, [r for r in recs if r.name not in skipped], left_out


def resumed_json(parser: argparse.ArgumentParser, path, resume: bool, settings: dict,
                 key: str = "settings") -> dict | None:
    """For a one-file script's ``--resume``: the data a killed run left in ``path`` when
    what it recorded under ``key`` equals ``settings`` (:func:`~reach_drake.results.resume_json`),
    None without ``resume`` or without a file; a usage error (status 2) otherwise."""
    if not resume:
        return None
    if path is None:
        parser.error("--resume needs --out (the file to resume)")
    from ..results import UserError, resume_json

    try:
        return resume_json(path, settings, key=key)
    except UserError as e:
        parser.error(str(e))
