"""Shared fixtures."""

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The learning-rom recordings in ../shared beside the repository, or in
    ``$REACH_DRAKE_TEST_DATA`` (e.g. from a git worktree elsewhere); skip without them."""
    d = Path(os.environ.get("REACH_DRAKE_TEST_DATA")
             or Path(__file__).parents[1].parent / "shared/data/learning_rom")
    if not d.is_dir():
        pytest.skip(f"learning-rom data not found at {d}")
    return d


def _wait_until(proc, until, what: str, timeout: float = 240.0) -> None:
    """Poll ``until()`` while ``proc`` runs; fail if it ends first or ``timeout`` passes."""
    import time

    t0 = time.monotonic()
    while not until():
        if proc.poll() is not None:
            pytest.fail(f"the run ended (code {proc.returncode}) before {what}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail(f"no {what} within {timeout} s")
        time.sleep(0.05)


@pytest.fixture
def wait_until():
    """``wait_until(proc, until, what, timeout=240)``: see :func:`_wait_until`."""
    return _wait_until


@pytest.fixture
def kill_after_first_row():
    """``kill_after_first_row(cmd, env, rows_file, cwd)``: start ``cmd``, SIGKILL it as soon as
    ``rows_file`` holds its header and one durable row, and wait for it to end."""
    import signal
    import subprocess

    def run(cmd, env, rows_file, cwd, timeout: float = 300.0):
        proc = subprocess.Popen(cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        _wait_until(proc, lambda: rows_file.exists() and len(rows_file.read_text().splitlines()) >= 2,
                    "the first row", timeout)
        proc.send_signal(signal.SIGKILL)
        proc.wait()

    return run
