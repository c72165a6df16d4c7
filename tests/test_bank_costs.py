"""studies/bank_costs.py: its memory probe reads the process's resident memory, which grows
by what an allocation keeps (the script's numbers themselves are printed, not asserted)."""
import runpy
from pathlib import Path

import numpy as np

SCRIPT = Path(__file__).resolve().parents[1] / "studies" / "bank_costs.py"


def test_rss_probe_sees_a_kept_allocation():
    rss_gb = runpy.run_path(str(SCRIPT))["rss_gb"]
    before = rss_gb()
    block = np.ones((64, 2**20))  # 0.5 GiB, touched
    grown = rss_gb() - before
    assert 0.45 < grown < 0.6
    del block
