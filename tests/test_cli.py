"""The ``reach-drake`` command line: help, version, option help, one-line errors."""

import argparse
import subprocess
import sys
import types

import pytest

from reach_drake import cli
from reach_drake.results import UserError


def run_cli(*args, cwd=None, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "reach_drake.cli", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=timeout)


def test_no_subcommand_prints_help_and_exits_0():
    done = run_cli()
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: reach-drake") and "calibrate" in done.stdout
    assert done.stderr == ""


def test_group_without_subcommand_prints_its_help(capsys):
    assert cli.main(["bench"]) == 0
    out = capsys.readouterr().out
    assert "reach-drake bench" in out and "active" in out and "speed" in out


def test_version_comes_from_the_package_metadata(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"reach-drake {version('reach_drake')}"


def test_calibrate_is_listed_first():
    parser = cli.build_parser()
    (top,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    listed = [a.dest for a in top._choices_actions]  # the order --help lists them in
    assert listed[0] == "calibrate", listed
    assert set(listed) == {"calibrate", "study", "bench", "train", "references"}
    help_text = parser.format_help()
    assert help_text.index("calibrate") < min(help_text.index(n) for n in ("study", "bench", "train"))


def _parsers(parser, path=()):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, path + (name,))


def test_every_option_has_help_text():
    missing = []
    for path, parser in _parsers(cli.build_parser()):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            if not action.help or action.help == argparse.SUPPRESS:
                missing.append(f"{' '.join(path)} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, missing


@pytest.fixture
def fake_command(monkeypatch):
    """Route ``reach-drake calibrate`` to a fake module whose run() does ``behaviour``."""
    module = types.ModuleType("reach_drake_fake_command")
    module.add_arguments = lambda p: None
    module.behaviour = None

    def run(args):
        return module.behaviour()

    module.run = run
    monkeypatch.setitem(sys.modules, module.__name__, module)
    commands = [(g, n, module.__name__ if n == "calibrate" else m, h) for g, n, m, h in cli.COMMANDS]
    monkeypatch.setattr(cli, "COMMANDS", commands)
    return module


def test_user_error_is_one_line_and_exit_2(fake_command, capsys):
    def fail():
        raise UserError("--out /x/y cannot be created:\nPermission denied")

    fake_command.behaviour = fail
    assert cli.main(["calibrate"]) == 2
    err = capsys.readouterr().err
    assert err == "reach-drake calibrate: error: --out /x/y cannot be created: Permission denied\n"


def test_keyboard_interrupt_is_one_line_and_exit_130(fake_command, capsys):
    def interrupted():
        raise KeyboardInterrupt

    fake_command.behaviour = interrupted
    assert cli.main(["calibrate"]) == 130
    assert capsys.readouterr().err == "reach-drake calibrate: interrupted\n"


def test_other_exceptions_are_not_swallowed(fake_command):
    def bug():
        raise ZeroDivisionError("a bug")

    fake_command.behaviour = bug
    with pytest.raises(ZeroDivisionError):
        cli.main(["calibrate"])


def test_exit_status_of_run_is_returned(fake_command):
    fake_command.behaviour = lambda: 3
    assert cli.main(["calibrate"]) == 3


def test_a_bad_belief_option_names_the_value_before_any_work(tmp_path, capsys):
    """--lapse-mode (and the other belief options) reach BeliefConfig's checks: a bad value
    is one message naming it, and no output folder is made."""
    out = tmp_path / "speed"
    with pytest.raises(SystemExit, match="lapse_mode must be one of \\('coin', 'miss'\\); got 'guess'"):
        cli.main(["bench", "speed", "--out", str(out), "--lapse-mode", "guess", "--quiet"])
    assert not out.exists()
