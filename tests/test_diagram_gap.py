"""studies/diagram_gap.py on one real arm: the replay's pools are the Diagram's, its
results file has every protocol cell, and a bad --arms is refused before any work."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
import diagram_gap  # noqa: E402

ARM = "ROM_Subject1_healthyL_Active"


def test_the_presentable_pool_is_the_diagrams_pool():
    from reach_drake.scenario import PoolConfig, pool_mask
    from reach_drake.space import SPACE

    q = SPACE.grid(8)
    keep = diagram_gap.presentable(q)
    np.testing.assert_array_equal(keep, pool_mask(q, config=PoolConfig(), p_WShoulder=[1.10, -0.20, 0.72 + 0.333]))
    assert 1000 < keep.sum() < 1396  # the clear-path rule drops the postures in the table


@pytest.mark.slow  # the whole replay on one arm: ~2 min on 2 cores (`pytest -m slow tests/test_diagram_gap.py`)
def test_diagram_gap_on_one_arm_writes_every_cell(tmp_path, data_dir):
    out = tmp_path / "gap"
    assert diagram_gap.main(["--out", str(out), "--data-dir", str(data_dir), "--arms", ARM,
                             "--seeds", "1", "--ref-seeds", "1"]) == 0
    r = json.loads((out / "results.json").read_text())
    assert r["complete"] is True and r["arms"] == [ARM]
    assert r["pools"]["uniform"] == 4096 and r["pools"]["grid"] == 4096
    assert set(r["cells"]) == {f"{p}/{o}/{b}" for p in diagram_gap.POOLS for o in diagram_gap.OUTCOMES
                               for b in diagram_gap.BANKS}
    for cell in r["cells"].values():
        assert list(cell["per_arm"]) == [ARM]
        assert all(0.0 <= v <= 1.0 for v in cell["iou"].values())


def test_diagram_gap_refuses_an_unknown_arm_before_any_work(tmp_path, data_dir):
    with pytest.raises(SystemExit):
        diagram_gap.main(["--out", str(tmp_path / "gap"), "--data-dir", str(data_dir), "--arms", "ROM_nobody"])
    assert not (tmp_path / "gap").exists()
