"""studies/lapse_split.py: bad arguments are refused before any work (the diagnosis itself
runs for about 20 minutes and is measured in the README, not here)."""
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "lapse_split.py"


@pytest.mark.parametrize("args, needle", [(["--seeds", "0"], "--seeds"),
                                          (["--setting", "in_distribution"], "invalid choice")])
def test_lapse_split_refuses_bad_arguments(args, needle, tmp_path):
    r = subprocess.run([sys.executable, str(SCRIPT), *args, "--out", str(tmp_path / "r.json")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and needle in r.stderr
    assert not (tmp_path / "r.json").exists()
