"""studies/refine_member.py: bad arguments are refused before any work (the diagnosis itself
runs for minutes and is measured in the README, not here)."""
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "refine_member.py"


@pytest.mark.parametrize("args, needle", [(["--top", "0"], "--top"), (["--seeds", "0"], "--seeds"),
                                          (["--setting", "in_distribution"], "invalid choice")])
def test_refine_member_refuses_bad_arguments(args, needle, tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), *args, "--out", str(tmp_path / "r.json")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and needle in r.stderr
    assert not (tmp_path / "r.json").exists()


def test_refine_member_refuses_an_out_it_cannot_write(tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "is a folder" in r.stderr
