"""studies/cycle_profile.py: bad arguments are refused before the bank is built (the
profile itself is a timing diagnosis, printed, not asserted)."""
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "cycle_profile.py"


def test_cycle_profile_refuses_bad_arguments():
    r = subprocess.run([sys.executable, str(SCRIPT), "--reps", "0"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--reps" in r.stderr
